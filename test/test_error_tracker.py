"""ErrorTracker (early and horizon errors, robustness) and Decision, on hand-made streams."""
import math

import numpy as np
import pytest

from wm_monitor.monitor.error_tracker import (Decision, DecisionConfig, ErrorTracker, ExponentialSmoother,
                                      MonitorState, Normaliser, TrackerConfig, early_score,
                                      score_error_trace, smooth_trace)

N = 4          # short horizon keeps the hand computations readable
D = 5          # observation size; variables 0, 2, 3 are monitored
IDX = [0, 2, 3]
NAMES = ["a", "b", "c"]


def truth(t: int) -> np.ndarray:
    """Observation at step t: distinct, non-linear so pairing mistakes show."""
    return np.array([t, 100.0 + t, t * t, -t, 7.0])


def perfect_prediction(t: int, offset: np.ndarray = np.zeros(D)) -> np.ndarray:
    return np.stack([truth(t + i) + offset for i in range(1, N + 1)])


def make(**kw) -> ErrorTracker:
    kw.setdefault("warmup_steps", 0)
    return ErrorTracker(IDX, NAMES, TrackerConfig(horizon=N, ema_alpha=kw.pop("alpha", 1.0), **kw))


def test_perfect_predictions_give_zero_and_pairing_is_by_step():
    tr = make()
    for t in range(10):
        upd = tr.add_observation(t, truth(t), reward=float(t))
        if t > 0:
            assert upd.score == pytest.approx(0.0)
            assert upd.n_predictions == min(t, N)
        tr.add_prediction(t, perfect_prediction(t), np.arange(t + 1, t + N + 1, dtype=float))
    assert tr.counters.uncovered_steps == 1  # step 0 only


def test_early_error_compares_every_covering_prediction():
    """Prediction made at base b has error (b + 1) on variable 'b' (obs col 2), zero elsewhere."""
    tr = make()
    for t in range(8):
        upd = tr.add_observation(t, truth(t))
        if t == 6:
            # covered by bases 5, 4, 3, 2 -> errors 6, 5, 4, 3 at horizons i = 1..4
            assert upd.abs_errors[:, 1].tolist() == [6.0, 5.0, 4.0, 3.0]
            assert upd.per_variable_error.tolist() == pytest.approx([0.0, 4.5, 0.0])
            assert upd.score == pytest.approx(4.5 / 3)  # mean over 3 variables, identity normaliser
        off = np.zeros(D)
        off[2] = t + 1
        tr.add_prediction(t, perfect_prediction(t, off))


def test_horizon_error_is_paper_eq1_and_emitted_at_t_plus_n():
    """Prediction at base b is off by i on variable 'a' at horizon i: e_obs = mean(1..n) / 3 vars."""
    tr = make()
    emitted = {}
    for t in range(12):
        upd = tr.add_observation(t, truth(t), reward=1.0)
        for h in upd.horizon:
            emitted[h.base_step] = (t, h)
        pred = perfect_prediction(t)
        pred[:, 0] += np.arange(1, N + 1)
        tr.add_prediction(t, pred, np.full(N, 1.5))
    for base, (arrived_at, h) in emitted.items():
        assert arrived_at == base + N
        assert h.steps_used == N
        assert h.per_variable.tolist() == pytest.approx([2.5, 0.0, 0.0])
        assert h.obs_error == pytest.approx(2.5 / 3)
        assert h.reward_error == pytest.approx(0.5)
    assert sorted(emitted) == list(range(12 - N))


def test_normaliser_counts_each_variable_in_its_own_units():
    nz = Normaliser(tuple(NAMES), np.array([0.0, 1.0, 0.0]), np.array([2.0, 4.0, 0.5]))
    err = np.full((N, 3), np.nan)
    err[0] = [2.0, 5.0, 0.5]   # z = 1, 1, 1
    err[2] = [4.0, 9.0, 1.5]   # z = 2, 2, 3
    score, per_var, used = early_score(err, nz, TrackerConfig(horizon=N))
    assert used == 2
    assert per_var.tolist() == pytest.approx([1.5, 1.5, 2.0])
    assert score == pytest.approx(5.0 / 3)
    score_max, _, _ = early_score(err, nz, TrackerConfig(horizon=N, combine="max"))
    assert score_max == pytest.approx(2.0)
    one, _, used1 = early_score(err, nz, TrackerConfig(horizon=N, max_prediction_age=1))
    assert (one, used1) == (pytest.approx(1.0), 1)


def test_per_horizon_normaliser_shape_is_checked():
    with pytest.raises(ValueError, match="horizon rows"):
        ErrorTracker(IDX, NAMES, TrackerConfig(horizon=N),
                     Normaliser(tuple(NAMES), np.zeros((N + 1, 3)), np.ones((N + 1, 3))))
    with pytest.raises(ValueError, match="scale must be > 0"):
        Normaliser(tuple(NAMES), np.zeros(3), np.array([1.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="differ from monitored names"):
        ErrorTracker(IDX, NAMES, TrackerConfig(horizon=N), Normaliser(("a", "b", "x"), np.zeros(3), np.ones(3)))


def test_nonfinite_values_never_make_a_nan_score():
    tr = make()
    for t in range(3):
        tr.add_observation(t, truth(t))
        pred = perfect_prediction(t)
        if t == 1:
            pred[0, 0] = np.nan   # the i=1 row for step 2, variable 'a'
            pred[1, :] = np.inf   # the whole i=2 row for step 3
        tr.add_prediction(t, pred)
    upd = tr.add_observation(3, truth(3))
    assert upd.score == pytest.approx(0.0) and upd.n_predictions == 2  # bases 2 and 0; base 1 row is inf
    bad = truth(4)
    bad[0] = np.nan
    upd = tr.add_observation(4, bad, reward=math.inf)
    assert upd.score is not None and math.isfinite(upd.score)
    assert tr.counters.nonfinite_prediction_values == 1 + len(IDX)  # monitored values only
    assert tr.counters.nonfinite_observation_values == 1
    assert tr.counters.nonfinite_reward_values == 1
    # A state whose monitored values are all non-finite cannot be judged: None, not NaN.
    upd = tr.add_observation(5, np.full(D, np.nan))
    assert upd.score is None and upd.accepted


def test_gaps_duplicates_out_of_order_and_bounded_memory():
    tr = make()
    for t in range(5):
        tr.add_observation(t, truth(t))
        tr.add_prediction(t, perfect_prediction(t))
    tr.add_prediction(4, perfect_prediction(4) + 50.0)  # duplicate base: ignored
    assert tr.counters.duplicate_predictions == 1
    assert not tr.add_observation(4, truth(4)).accepted
    assert tr.counters.duplicate_observations == 1
    upd = tr.add_observation(7, truth(7))  # steps 5, 6 lost
    assert tr.counters.missed_steps == 2
    assert upd.score == pytest.approx(0.0) and upd.n_predictions == 2  # bases 4 and 3 cover 7
    late = tr.add_observation(6, truth(6))  # arrives after 7
    assert not late.accepted and tr.counters.out_of_order_observations == 1
    assert not tr.add_observation(1, truth(1)).accepted
    assert tr.counters.dropped_old_observations == 1
    for t in range(8, 200):
        tr.add_prediction(t, perfect_prediction(t))  # predictions with no states: ring stays bounded
    assert len(tr._pending) <= N
    assert len(tr._obs_ring) <= N


def test_late_prediction_is_back_filled_for_the_horizon_error():
    tr = make()
    tr.add_observation(0, truth(0))
    tr.add_observation(1, truth(1))           # state 1 arrives before the prediction of base 0
    tr.add_prediction(0, perfect_prediction(0) + 1.0)
    assert tr.counters.late_predictions == 1
    out = []
    for t in range(2, 6):
        out += tr.add_observation(t, truth(t)).horizon
    (h,) = [h for h in out if h.base_step == 0]
    assert h.steps_used == N and h.obs_error == pytest.approx(1.0)


def test_input_shapes_are_checked_with_the_field_named():
    tr = make()
    with pytest.raises(ValueError, match="obs_pred must have shape"):
        tr.add_prediction(0, np.zeros((N + 1, D)))
    with pytest.raises(ValueError, match="reward_pred"):
        tr.add_prediction(0, np.zeros((N, D)), np.zeros(N + 2))
    tr.add_observation(0, truth(0))
    with pytest.raises(ValueError, match="obs has 4 columns"):
        tr.add_observation(1, np.zeros(4))
    with pytest.raises(ValueError, match="step must be an int"):
        tr.add_observation(1.5, truth(1))


def test_smoothing_matches_offline_rescoring():
    rng = np.random.default_rng(0)
    tr = make(alpha=0.25)
    errs, smoothed = [], []
    for t in range(40):
        upd = tr.add_observation(t, truth(t) + rng.normal(0, 0.1, D))
        errs.append(upd.abs_errors)
        smoothed.append(np.nan if upd.smoothed is None else upd.smoothed)
        tr.add_prediction(t, perfect_prediction(t))
    raw, off = score_error_trace(np.stack(errs), Normaliser.identity(NAMES), tr.config)
    assert np.isnan(raw[0]) and np.isnan(off[0])
    np.testing.assert_allclose(off[1:], np.array(smoothed[1:]))
    ema = ExponentialSmoother(0.5)
    assert ema.value is None
    assert [ema.update(v) for v in (2.0, None, 4.0)] == [1.0, 1.0, 2.5]  # from 0, not from the first value
    np.testing.assert_allclose(smooth_trace(np.array([np.nan, 2.0, np.nan, 4.0]), 0.5),
                               [np.nan, 1.0, np.nan, 2.5])


# ---------------------------------------------------------------------- Decision
CFG = DecisionConfig(warn_threshold=1.0, error_threshold=2.0, persistence_steps=3, state_timeout_s=0.1)


def test_decision_persistence_and_latch():
    d = Decision(CFG)
    assert d.poll(0.0).state is MonitorState.STALE  # before any state: cannot judge
    scores = [0.5, 1.5, 2.5, 2.5, 0.1, 2.5, 2.5, 2.5, 0.0]
    states = [d.update(s, now=0.033 * k, step=k).state for k, s in enumerate(scores)]
    assert states == [MonitorState.OK, MonitorState.WARN, MonitorState.WARN, MonitorState.WARN, MonitorState.OK,
                      MonitorState.WARN, MonitorState.WARN, MonitorState.ERROR, MonitorState.ERROR]
    v = d.poll(100.0)
    assert v.tripped and v.state is MonitorState.ERROR and v.trip_step == 7  # latched, even when stale
    d.reset()
    assert d.poll(0.0).state is MonitorState.STALE and not d.tripped


def test_decision_stale_steps_neither_count_nor_reset():
    d = Decision(CFG)
    seq = [2.5, None, 2.5, None, 2.5]
    out = [d.update(s, now=0.03 * k) for k, s in enumerate(seq)]
    assert out[1].state is MonitorState.STALE and out[3].state is MonitorState.STALE
    assert out[-1].state is MonitorState.ERROR
    d2 = Decision(CFG)
    for k, s in enumerate([2.5, 2.5, 0.0, 2.5, 2.5]):
        v = d2.update(s, now=0.03 * k)
    assert not v.tripped  # a judged step below resets the count


def test_decision_timeout_and_unlatched_mode():
    d = Decision(CFG)
    d.update(0.2, now=1.0)
    assert d.poll(1.05).state is MonitorState.OK
    assert d.poll(1.2).state is MonitorState.STALE
    u = Decision(DecisionConfig(1.0, 2.0, persistence_steps=1, latch=False))
    assert u.update(3.0, now=0.0).state is MonitorState.ERROR
    assert u.update(0.0, now=0.1).state is MonitorState.OK and not u.tripped


def test_decision_config_rejects_bad_values():
    with pytest.raises(ValueError, match="warn_threshold"):
        DecisionConfig(warn_threshold=3.0, error_threshold=2.0)
    with pytest.raises(ValueError, match="persistence_steps"):
        DecisionConfig(1.0, 2.0, persistence_steps=0)
    with pytest.raises(ValueError, match="error_threshold"):
        DecisionConfig(1.0, math.nan)
    with pytest.raises(ValueError, match="ema_alpha"):
        TrackerConfig(ema_alpha=0.0)


def test_fault_fires_within_a_few_steps_while_paper_score_waits_n_steps():
    """A step of 5 in one variable at step F: the early score shows its full size (5/3) at F; e_obs_t
    reaches it only for base F-1, whose horizon is all faulty, known at F-1+n."""
    tr = make()
    F = 10
    full = 5.0 / 3 * 0.99
    first_early, first_horizon_arrival = None, None
    for t in range(30):
        x = truth(t) + (np.array([0, 0, 5.0, 0, 0]) if t >= F else 0.0)
        upd = tr.add_observation(t, x)
        if first_early is None and upd.score is not None and upd.score > full:
            first_early = t
        for h in upd.horizon:
            if first_horizon_arrival is None and h.obs_error > full:
                first_horizon_arrival = t
        tr.add_prediction(t, perfect_prediction(t))  # the model never learns of the fault
    assert first_early == F
    assert first_horizon_arrival == F - 1 + N


def test_per_horizon_normaliser_online():
    """Cell (i, var) statistics: an error equal to each cell's center + scale scores 1 everywhere."""
    center = np.arange(N * 3, dtype=float).reshape(N, 3) * 0.1
    scale = np.full((N, 3), 0.5)
    tr = ErrorTracker(IDX, NAMES, TrackerConfig(horizon=N, ema_alpha=1.0, warmup_steps=0),
                      Normaliser(tuple(NAMES), center, scale))
    for t in range(10):
        upd = tr.add_observation(t, truth(t))
        if t >= N:
            assert upd.score == pytest.approx(1.0)
            np.testing.assert_allclose(upd.per_variable_score, 1.0)
        pred = np.stack([truth(t + i) for i in range(1, N + 1)])
        pred[:, IDX] += center + scale   # error at horizon i on variable j is center[i-1, j] + scale
        tr.add_prediction(t, pred)
    assert tr.counters.as_dict()["observations"] == 10


def test_warmup_steps_are_not_judged_online_or_offline():
    tr = make(warmup_steps=3, alpha=0.5)
    ups = []
    for t in range(5, 12):  # a flight whose steps start at 5
        ups.append(tr.add_observation(t, truth(t) + 1.0))
        tr.add_prediction(t, perfect_prediction(t))
    assert [u.score is None for u in ups] == [True, True, True, False, False, False, False]
    assert np.isfinite(ups[1].abs_errors[0]).all()   # errors still computed during warm-up
    assert tr.counters.warmup_steps == 3
    raw, smoothed = score_error_trace(np.stack([u.abs_errors for u in ups]), Normaliser.identity(NAMES),
                                      tr.config, steps=np.arange(5, 12))
    np.testing.assert_allclose(smoothed[3:], [u.smoothed for u in ups[3:]])
    assert np.isnan(raw[:3]).all()


# ---------------------------------------------------------------------- accumulated evidence (CUSUM)
def test_cusum_adds_up_a_small_persistent_excess_on_one_variable_and_ignores_one_below_the_allowance():
    """S_v <- max(0, S_v + z_v - k) per variable, combined over variables: an excess of 1.5 units on
    one variable with k = 1 grows its sum by 0.5 per judged step (the mean over 3 variables by 1/6),
    where the EMA of the mean score would settle at 0.5; an excess at or below k never accumulates."""
    for combine, per_step in (("mean", 0.5 / 3), ("max", 0.5)):
        tr = make(accumulate="cusum", cusum_allowance=1.0, combine=combine)
        offset = np.zeros(D)
        offset[IDX[1]] = 1.5  # variable "b" (identity normaliser: z = |error|)
        values = []
        for t in range(12):
            values.append(tr.add_observation(t, truth(t)).smoothed)
            tr.add_prediction(t, perfect_prediction(t, offset))
        assert values[0] is None  # nothing covers step 0
        np.testing.assert_allclose(values[1:], per_step * np.arange(1, 12), rtol=1e-12)
        np.testing.assert_allclose(tr.evidence, [0.0, 0.5 * 11, 0.0])
    tr = make(accumulate="cusum", cusum_allowance=1.0)
    offset = np.full(D, 1.0)
    for t in range(12):
        upd = tr.add_observation(t, truth(t))
        tr.add_prediction(t, perfect_prediction(t, offset))
    assert upd.smoothed == 0.0 and upd.score == pytest.approx(1.0)


def test_cusum_online_equals_offline_rescoring_with_gaps_nonfinite_values_and_warmup():
    rng = np.random.default_rng(4)
    center, scale = np.full((N, 3), 0.05), np.full((N, 3), 0.1)
    nz = Normaliser(tuple(NAMES), center, scale)
    for age in (0, 1, 2):
        cfg = TrackerConfig(horizon=N, accumulate="cusum", cusum_allowance=0.5, warmup_steps=3,
                            max_prediction_age=age, combine="max" if age == 2 else "mean")
        tr = ErrorTracker(IDX, NAMES, cfg, nz)
        ups, steps = [], []
        for t in range(60):
            if t in (20, 21):
                continue  # lost states
            x = truth(t) + rng.normal(0, 0.1 + 0.2 * (t > 40), D)  # more noise later: sums grow
            if t == 30:
                x[IDX[0]] = np.nan
            ups.append(tr.add_observation(t, x))
            steps.append(t)
            if t != 33:  # a lost prediction
                tr.add_prediction(t, perfect_prediction(t))
        online = np.array([np.nan if u.smoothed is None or u.score is None else u.smoothed for u in ups])
        raw, offline = score_error_trace(np.stack([u.abs_errors for u in ups]), nz, cfg, np.array(steps))
        np.testing.assert_array_equal(np.isnan(offline), np.isnan(online))
        np.testing.assert_allclose(offline[~np.isnan(offline)], online[~np.isnan(online)], rtol=1e-12)
        assert np.nanmax(offline) > 0.0 and np.isnan(offline[:3]).all()
        tr.reset()
        assert tr.smoothed is None and np.isnan(tr.evidence).all()  # nothing judged since


def test_accumulate_settings_are_checked():
    for bad in ({"accumulate": "sum"}, {"cusum_allowance": -0.1}, {"cusum_allowance": math.nan},
                {"cusum_allowance": True}):
        with pytest.raises(ValueError, match="accumulate|cusum_allowance"):
            TrackerConfig(**bad)


def test_the_baselines_stay_ema_detectors_whatever_ours_accumulates():
    from wm_monitor.monitor.baselines import baseline_tracker_config
    from wm_monitor.tools.calibrate import one_step_config

    ours = TrackerConfig(accumulate="cusum", cusum_allowance=2.0, ema_alpha=0.3)
    for cfg in (baseline_tracker_config(ours, 0.5), one_step_config(ours, 0.5)):
        assert cfg.accumulate == "ema" and cfg.ema_alpha == 0.5 and cfg.horizon == ours.horizon
