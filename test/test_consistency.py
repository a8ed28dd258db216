"""The kinematic consistency term: residuals by hand, blame, the file section, online = offline,
and a calibration that sets its gain."""
from __future__ import annotations

import numpy as np
import pytest

from wm_monitor.monitor.calibration import (CalibrationConfig, calibrate_with_consistency,
                                            monitor_statistic_traces)
from wm_monitor.monitor.consistency import (CHANNELS, ConsistencyConfig, KinematicConsistency, blamed_group,
                                            combined_statistic, consistency_residuals)
from wm_monitor.monitor.error_tracker import Normaliser, score_error_trace
from wm_monitor.monitor.params import CalibrationError, monitor_params_from_dict, monitor_params_to_params
from wm_monitor.runtime.monitor import MonitorNodeConfig, MonitorRuntime
from wm_monitor.task.observation import ObservationLayout
from wm_monitor.task.sensed_state import ImuReading, OdometryReading

GROUPS = ("position", "velocity", "acceleration", "angular_velocity")
NAMES = ObservationLayout(groups=GROUPS, monitored=GROUPS).monitored_names
CFG = MonitorNodeConfig()
DT = 1.0 / CFG.control_hz
N = 16
W = 5


def state(t: float, v_bias=(0.0, 0.0, 0.0), p_bias=(0.0, 0.0, 0.0), a_bias=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A monitored vector of a constant-acceleration flight (exactly integrable by the trapezoid
    rule), with biases on the reported position, velocity or acceleration."""
    a = np.array([0.3, -0.2, 0.1])
    v0 = np.array([1.0, 0.5, 0.0])
    p = np.array([0.0, 0.0, 1.0]) + v0 * t + 0.5 * a * t * t
    v = v0 + a * t
    return np.concatenate([p + p_bias, v + v_bias, a + a_bias, np.zeros(3)])


def test_an_integrable_flight_has_zero_residuals_and_the_window_fills_first():
    kc = KinematicConsistency(NAMES, DT, W)
    out = [kc.update(k, state(k * DT)) for k in range(20)]
    assert all(r is None for r in out[:W]), "W + 1 states make the first window"
    assert max(float(np.max(r)) for r in out[W:]) < 1e-12


def test_a_velocity_bias_grows_the_position_residual_by_bias_times_window():
    b = np.array([0.2, 0.0, 0.0])
    kc = KinematicConsistency(NAMES, DT, W)
    out = [kc.update(k, state(k * DT, v_bias=b if k >= 10 else (0, 0, 0))) for k in range(30)]
    # window fully inside the bias (states 10 .. 10 + W): R_p = -dt * W * b, R_v = 0
    np.testing.assert_allclose(out[10 + W][:3], DT * W * np.abs(b), atol=1e-12)
    np.testing.assert_allclose(out[10 + W][3:], 0.0, atol=1e-12)
    # the window across the onset: the velocity jumped by b without an acceleration
    np.testing.assert_allclose(out[10][3:], np.abs(b), atol=1e-12)


def test_a_skipped_step_or_a_non_finite_value_restarts_the_window():
    kc = KinematicConsistency(NAMES, DT, W)
    for k in range(W + 1):
        kc.update(k, state(k * DT))
    assert kc.update(W + 2, state((W + 2) * DT)) is None  # step W + 1 never came
    bad = state(0.0)
    bad[4] = np.nan
    kc2 = KinematicConsistency(NAMES, DT, W)
    for k in range(W + 1):
        kc2.update(k, state(k * DT))
    assert kc2.update(W + 1, bad) is None
    assert all(kc2.update(k, state(k * DT)) is None for k in range(W + 2, 2 * W + 2))
    assert kc2.update(2 * W + 2, state((2 * W + 2) * DT)) is not None


def window_reference(xs: np.ndarray, steps: np.ndarray, k: int, names, window: int):
    """|R| at state k by the module's formula on the stacked raw rows (the window: the last W + 1
    consecutive finite states ending at k), or None."""
    cols = [[names.index(f"{g}.{a}") for a in "xyz"] for g in ("position", "velocity", "acceleration")]
    lo = k - window
    if lo < 0 or not np.isfinite(xs[lo:k + 1]).all() or np.any(np.diff(steps[lo:k + 1]) != 1):
        return None
    w = np.stack([np.stack([xs[j][c] for c in cols]) for j in range(lo, k + 1)])
    rates = w[:, 1:3]
    integral = DT * (rates.sum(axis=0) - 0.5 * (rates[0] + rates[-1]))
    return np.abs((w[-1, 0:2] - w[0, 0:2]) - integral).reshape(-1)


def test_the_ring_window_equals_the_stacked_window_bit_for_bit_through_gaps_and_nans():
    rng = np.random.default_rng(3)
    xs = rng.normal(size=(400, len(NAMES)))
    steps = np.arange(400)
    steps[150:] += 2          # a skipped step
    xs[220, 4] = np.nan       # a non-finite velocity
    xs[221, 0] = np.inf       # and the next state too
    kc = KinematicConsistency(NAMES, DT, W)
    for k in range(400):
        got, want = kc.update(int(steps[k]), xs[k]), window_reference(xs, steps, k, list(NAMES), W)
        assert (got is None) == (want is None), k
        if want is not None:
            assert got.tobytes() == want.tobytes(), k


def test_the_term_names_the_groups_it_needs():
    with pytest.raises(ValueError, match="acceleration.x"):
        KinematicConsistency(("position.x", "position.y", "position.z", "velocity.x", "velocity.y", "velocity.z"),
                             DT, W)


def _normaliser(scale: float = 0.01) -> Normaliser:
    return Normaliser(CHANNELS, np.zeros(6), np.full(6, scale))


# nominal spread of |R| over W = 30 on envelope flights (measured 2026-12-16): ~0.7 mm for R_p,
# ~1 cm/s for R_v; blame compares normalised residuals, so their ratio matters
NOMINAL = Normaliser(CHANNELS, np.zeros(6), np.array([7e-4] * 3 + [1e-2] * 3))


@pytest.mark.parametrize("bias, group", [({"v_bias": (0.5, 0.0, 0.0)}, "velocity"),
                                         ({"p_bias": (0.5, 0.0, 0.0)}, "position"),
                                         ({"a_bias": (0.0, 0.0, 4.9)}, "acceleration")])
def test_blame_follows_the_residuals_that_disagree(bias, group):
    """A velocity bias breaks both residuals (the reading they share), a position offset only the
    position one, an accelerometer offset (or a gravity that is not the nominal one) only R_v."""
    kc = KinematicConsistency(NAMES, DT, W)
    onset = 10
    res = None
    for k in range(onset + 3):  # 3 states into the fault: where a persistence of 3 trips
        r = kc.update(k, state(k * DT, **bias) if k >= onset else state(k * DT))
        res = r if r is not None else res
    assert blamed_group(res, NOMINAL) == group


def test_the_combined_statistic_is_the_larger_and_never_judges_what_the_world_model_does_not():
    cfg = ConsistencyConfig(W, 2.0, _normaliser())
    res = np.array([0.03, 0, 0, 0, 0, 0])  # z = 3 -> 6 in score units
    assert combined_statistic(1.0, res, cfg) == (pytest.approx(6.0), True)
    assert combined_statistic(9.0, res, cfg) == (9.0, False)
    assert combined_statistic(None, res, cfg) == (None, False)
    assert combined_statistic(1.0, None, cfg) == (1.0, False)
    assert combined_statistic(1.0, res, None) == (1.0, False)


PARAMS = {
    "horizon": N, "monitored_groups": list(GROUPS),
    "score.ema_alpha": 1.0, "score.combine": "mean", "score.min_predictions": 1, "score.warmup_steps": 4,
    "decision.warn_threshold": 0.5, "decision.error_threshold": 1.0,
    "decision.persistence_steps": 3, "decision.latch": True,
    "consistency.window_steps": W, "consistency.gain": 0.5,
    "consistency.center": [0.0] * 6, "consistency.scale": [float(v) for v in NOMINAL.scale],
}


def test_the_section_round_trips_and_bad_values_name_the_key():
    mp = monitor_params_from_dict(PARAMS)
    assert mp.consistency is not None and mp.consistency.window_steps == W and mp.consistency.gain == 0.5
    again = monitor_params_from_dict(monitor_params_to_params(mp))
    assert again.consistency == mp.consistency
    with pytest.raises(CalibrationError, match="consistency.gain"):
        monitor_params_from_dict({**PARAMS, "consistency.gain": 0.0})
    with pytest.raises(CalibrationError, match="6 variables|shape"):
        monitor_params_from_dict({**PARAMS, "consistency.scale": [0.001] * 5})
    with pytest.raises(CalibrationError, match="consistency.window_steps"):
        monitor_params_from_dict({k: v for k, v in PARAMS.items() if k != "consistency.window_steps"})
    without = {k: v for k, v in PARAMS.items() if not k.startswith("consistency.")}
    assert monitor_params_from_dict(without).consistency is None
    # a node declares every defaulted parameter: the offset at its default alone is no term, set alone
    # it is an incomplete one
    assert monitor_params_from_dict({**without, "consistency.offset": 0.0}).consistency is None
    with pytest.raises(CalibrationError, match="consistency.window_steps"):
        monitor_params_from_dict({**without, "consistency.offset": 0.5})
    assert monitor_params_from_dict({**PARAMS, "consistency.offset": 0.5}).consistency.offset == 0.5


def _readings(x: np.ndarray):
    q = np.array([0.0, 0.0, 0.0, 1.0])  # level: body = world, so the readings carry x's vectors
    odom = OdometryReading(position=x[0:3], orientation=q, body_velocity=x[3:6], angular_velocity=x[9:12])
    imu = ImuReading(orientation=q, angular_velocity=x[9:12], specific_force=x[6:9] + np.array([0, 0, CFG.gravity]))
    return odom, imu


def test_a_velocity_bias_the_world_model_carries_trips_the_stop_and_offline_scoring_agrees():
    """The predictions follow the biased readings exactly (what an anchored world model does), so
    the world-model score stays 0; the consistency term trips, blames velocity, and the offline
    re-scoring (calibrate's) gives the runtime's statistic state by state."""
    params = monitor_params_from_dict(PARAMS)
    rt = MonitorRuntime(params, CFG)
    onset = 30
    bias = (0.05, 0.0, 0.0)
    xs = [state(k * DT, v_bias=bias if k >= onset else (0, 0, 0)) for k in range(60)]
    results, abs_errors = [], []
    for k, x in enumerate(xs):
        odom, imu = _readings(x)
        rt.add_imu(int(round(k * 1e9 / CFG.control_hz)), imu, wall_s=0.0)
        res = rt.add_odometry(int(round(k * 1e9 / CFG.control_hz)), odom, wall_s=0.0)
        results.append(res)
        abs_errors.append(res.update.abs_errors)
        # exact, carrying the bias of the state it is made at (as an anchored world model does)
        pred = np.array([state((k + i) * DT, v_bias=bias if k >= onset else (0, 0, 0)) for i in range(1, N + 1)])
        rt.add_prediction(int(round(k * 1e9 / CFG.control_hz)), pred, None)
    trips = [r.step for r in results if r.stop]
    assert trips and onset <= trips[0] <= onset + 3
    assert rt.blamed is not None and rt.blamed.group == "velocity"
    assert "largest error: velocity" in rt.trip_reason and "kinematic consistency score" in rt.trip_reason
    report = dict(rt.report(results[-1].verdict))
    assert report["consistency.drives_score"] is True and report["consistency.score"] > 1.0
    assert report["consistency.offset"] == 0.0  # none in these parameters
    # offline, as calibrate scores a recorded flight
    wm = score_error_trace(np.array(abs_errors), params.normaliser or Normaliser.identity(NAMES),
                           params.tracker)[1]
    # the monitor's state vector is float32 (ObservationLayout.build), as calibrate's recorded obs
    residuals = consistency_residuals(np.array(xs, dtype=np.float32), NAMES, DT, W)
    offline = monitor_statistic_traces([wm], [residuals], params.consistency)[0]
    online = np.array([np.nan if r.score is None else r.score for r in results])
    np.testing.assert_allclose(offline, online, rtol=1e-9, atol=1e-12, equal_nan=True)



def _nominal_traces(seed: int, flights: int):
    """Synthetic nominal flights: |errors| (300, N, 12) and |residuals| (300, 6), the first W unfilled."""
    rng = np.random.default_rng(seed)
    errors = [np.abs(rng.normal(0.0, 0.01, (300, N, 12))) for _ in range(flights)]
    residuals = []
    for _ in range(flights):
        r = np.abs(rng.normal(0.0, 0.002, (300, 6)))
        r[:W] = np.nan
        residuals.append(r)
    return errors, residuals

def test_calibration_sets_the_gain_so_each_term_alone_trips_at_the_world_model_threshold():
    flights = 12
    errors, residuals = _nominal_traces(0, flights)
    cfg = CalibrationConfig(false_alarm_target_per_hour=1.0)
    cal = calibrate_with_consistency(errors, residuals, NAMES, list(range(flights)), CFG.control_hz, W,
                                     persistence_steps=3, config=cfg)
    assert cal.consistency is not None and cal.consistency.window_steps == W and cal.consistency.gain > 0
    assert cal.consistency.normaliser.variables == CHANNELS and cal.consistency.normaliser.horizon is None
    # the thresholds are those of the combined statistic: at least the world-model score's alone
    from wm_monitor.monitor.calibration import calibrate_from_traces

    wm_alone = calibrate_from_traces(errors, NAMES, list(range(flights)), CFG.control_hz, persistence_steps=3,
                                     config=cfg)
    assert cal.error_threshold >= wm_alone.error_threshold
    # and the record goes into the parameters file and back
    again = monitor_params_from_dict(cal.to_params() | {"monitored_groups": list(GROUPS)}, strict=False)
    assert again.consistency == cal.consistency
    with pytest.raises(CalibrationError, match="residual_traces"):
        calibrate_with_consistency(errors, residuals[:-1], NAMES, list(range(flights)), CFG.control_hz, W)


def test_an_offset_shifts_the_term_and_calibration_maps_its_threshold_to_the_same_point():
    """With an offset quantile the term is gain * (c - offset): its nominal states mostly fall below
    0 (they no longer lift the combined score), and its own threshold still maps to the world-model
    threshold, as without the offset."""
    from wm_monitor.monitor.calibration import calibrate_from_traces, calibrate_thresholds
    from wm_monitor.monitor.consistency import consistency_score
    from wm_monitor.monitor.error_tracker import TrackerConfig

    flights = 12
    errors, residuals = _nominal_traces(1, flights)
    cfg = CalibrationConfig(false_alarm_target_per_hour=1.0)
    args = (errors, residuals, NAMES, list(range(flights)), CFG.control_hz, W)
    plain = calibrate_with_consistency(*args, persistence_steps=3, config=cfg)
    shifted = calibrate_with_consistency(*args, persistence_steps=3, config=cfg, offset_quantile=0.99)
    assert plain.consistency.offset == 0.0 and shifted.consistency.offset > 0.0
    assert shifted.consistency.normaliser == plain.consistency.normaliser
    # on the states the monitor judges (the world-model statistic is finite there), as calibrate
    wm = calibrate_from_traces(errors, NAMES, list(range(flights)), CFG.control_hz, persistence_steps=3, config=cfg)
    judged = [np.isfinite(score_error_trace(e, wm.normaliser, TrackerConfig())[1]) for e in errors]

    def term(config):
        return [np.array([consistency_score(row, config) if ok else np.nan for row, ok in zip(r, m)])
                for r, m in zip(residuals, judged)]

    c = np.concatenate(term(ConsistencyConfig(W, 1.0, plain.consistency.normaliser)))
    assert shifted.consistency.offset == pytest.approx(np.quantile(c[np.isfinite(c)], 0.99))
    # the term alone: its own threshold is the world-model term's threshold, with and without offset
    for cal in (plain, shifted):
        t = calibrate_thresholds(term(cal.consistency), 3, CFG.control_hz, cfg).error_threshold
        assert t == pytest.approx(wm.error_threshold, rel=1e-9)
    # 99 % of the judged nominal states of the shifted term are below 0
    shifted_c = np.concatenate(term(shifted.consistency))
    assert np.mean(shifted_c[np.isfinite(shifted_c)] < 0) == pytest.approx(0.99, abs=0.002)
    again = monitor_params_from_dict(shifted.to_params() | {"monitored_groups": list(GROUPS)}, strict=False)
    assert again.consistency == shifted.consistency
    with pytest.raises(CalibrationError, match="offset_quantile"):
        calibrate_with_consistency(*args, offset_quantile=1.0)
    with pytest.raises(ValueError, match="consistency.offset"):
        ConsistencyConfig(W, 1.0, plain.consistency.normaliser, float("nan"))

def test_the_one_step_baseline_is_the_world_model_term_of_the_shipped_monitor():
    """What the docs say: the benchmark's one-step baseline scores the shipped world-model term
    alone (same predictions and settings), so its row reads as ours without the consistency term."""
    import dataclasses
    from pathlib import Path

    from wm_monitor.monitor.baselines import baseline_tracker_config, load_baseline_config
    from wm_monitor.monitor.params import load_monitor_params

    repo = Path(__file__).resolve().parents[1]
    params = load_monitor_params(str(repo / "config" / "monitor.yaml"))
    one_step = load_baseline_config(str(repo / "config" / "baselines.yaml")).one_step
    cfg = dataclasses.replace(baseline_tracker_config(params.tracker, one_step.ema_alpha), min_predictions=1,
                              max_prediction_age=1)
    assert cfg == params.tracker


def test_the_benchmark_scores_ours_with_every_section_of_the_node_parameters():
    """The benchmark's ours is the node's MonitorRuntime with the node's parameters, whole: the
    MonitorParams the node loads from config/monitor.yaml, with only the decision replaced (the
    benchmark records, then applies each detector's thresholds). A new section reaches it by
    construction; the worker builds its bank from what worker_setup ships."""
    import dataclasses
    import pickle

    from wm_monitor.evaluation.detection_benchmark import worker_setup
    from wm_monitor.evaluation.detection_suite import DEFAULT_SUITE, DetectorCalibration, load_suite, repo_path
    from wm_monitor.evaluation.headless_flight import RECORD_ONLY, DetectorBank, monitored_variables
    from wm_monitor.monitor.baselines import load_baseline_config
    from wm_monitor.monitor.params import load_monitor_params
    from wm_monitor.task.observation import default_layout

    suite = load_suite(str(DEFAULT_SUITE))
    st = suite.settings
    params = load_monitor_params(str(repo_path(st.monitor_config)))
    setup = worker_setup(suite, params, DetectorCalibration.load(repo_path(st.detector_calibration)),
                         load_baseline_config(str(repo_path(st.baselines_config))))
    setup = pickle.loads(pickle.dumps(setup))  # as a worker process receives it
    layout = default_layout()
    idx, names = monitored_variables(layout, setup.monitored_groups)
    bank = DetectorBank(idx, names, layout.slice("attitude").start, setup.tracker_config, setup.baseline_config,
                        dict(setup.normalisers), setup.linear_model, ("early", "one_step"), agent_names=layout.names,
                        monitor_params=setup.monitor_params)
    assert bank.early.runtime.params == dataclasses.replace(params, decision=RECORD_ONLY)
    assert bank.tracker_config == params.tracker  # the baselines' trackers derive from the same config
    assert params.consistency is not None, "the shipped calibration has the consistency term"


def test_a_bank_refuses_ours_given_twice():
    """With the node's parameters, ours' normaliser and tracker are theirs; a second, different copy
    is refused rather than one silently winning."""
    import dataclasses

    from wm_monitor.evaluation.detection_suite import DEFAULT_SUITE, load_suite, repo_path
    from wm_monitor.evaluation.headless_flight import DetectorBank, monitored_variables
    from wm_monitor.monitor.params import load_monitor_params
    from wm_monitor.task.observation import default_layout

    params = load_monitor_params(str(repo_path(load_suite(str(DEFAULT_SUITE)).settings.monitor_config)))
    layout = default_layout()
    idx, names = monitored_variables(layout, params.monitored_groups)
    args = (idx, names, layout.slice("attitude").start)
    with pytest.raises(ValueError, match="normaliser"):
        DetectorBank(*args, normalisers={"early": params.normaliser}, detectors=("early",),
                     agent_names=layout.names, monitor_params=params)
    other = dataclasses.replace(params.tracker, ema_alpha=params.tracker.ema_alpha / 2)
    with pytest.raises(ValueError, match="tracker"):
        DetectorBank(*args, other, detectors=("early",), agent_names=layout.names, monitor_params=params)
    with pytest.raises(ValueError, match="groups"):
        DetectorBank(*args[:1], names[:3], args[2], detectors=("early",), agent_names=layout.names,
                     monitor_params=params)
