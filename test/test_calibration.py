"""Calibration: normaliser fit, thresholds for a false-alarm target, YAML round trip and validation."""
import math
import os
import shutil

import numpy as np
import pytest
import yaml

from wm_monitor.monitor.calibration import (CalibrationConfig, calibrate_from_traces, calibrate_thresholds,
                                            error_threshold_rule, false_trip_stats, fit_normaliser, persistent_peak,
                                            persistent_peak_step,
                                            poisson_lower_bound, poisson_upper_bound, tail_threshold)
from wm_monitor.monitor.params import Calibration, CalibrationError, load_monitor_params
from wm_monitor.monitor.error_tracker import Decision, TrackerConfig, smooth_trace

HZ = 30.0
NAMES = ("a", "b")
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def nominal_errors(rng, steps=600, n=4, scales=(0.1, 5.0)):
    """|N(0, s)| errors growing with horizon i, per variable in very different units."""
    i = np.arange(1, n + 1)[None, :, None]
    return np.abs(rng.normal(0.0, 1.0, (steps, n, 2))) * np.asarray(scales) * i


def test_fit_normaliser_recovers_scales_per_horizon_and_variable():
    rng = np.random.default_rng(1)
    traces = [nominal_errors(rng) for _ in range(5)]
    traces[0][:10, 0, 0] = np.nan  # missing entries are ignored
    nz = fit_normaliser(traces, NAMES)
    # |N(0, s)| has median 0.674 s.
    expected = 0.6745 * np.array([0.1, 5.0])[None, :] * np.arange(1, 5)[:, None]
    np.testing.assert_allclose(nz.center, expected, rtol=0.05)
    assert nz.scale.shape == (4, 2) and np.all(nz.scale > 0)
    flat = fit_normaliser(traces, NAMES, CalibrationConfig(normaliser_method="mean_std", per_horizon=False))
    assert flat.center.shape == (2,)


def test_fit_normaliser_names_the_variable_without_data():
    t = np.full((50, 4, 2), np.nan)
    t[:, :, 0] = 1.0
    with pytest.raises(CalibrationError, match="'b'.*i=1"):
        fit_normaliser([t], NAMES)
    const = np.ones((50, 4, 2))  # an error that never varies: MAD 0 is floored, no division by 0
    assert np.all(fit_normaliser([const], NAMES).scale == CalibrationConfig().min_scale)


def test_persistent_peak_and_first_trip_with_unjudged_steps():
    s = np.array([0.0, 5.0, 4.0, np.nan, 6.0, 1.0, 9.0])
    assert persistent_peak(s, 1) == 9.0
    assert persistent_peak(s, 3) == 4.0      # 5, 4, (skip), 6 -> run min 4
    assert persistent_peak(s, 8) == -math.inf
    # when: the step a threshold just below the peak first trips (the run's last judged step)
    assert [persistent_peak_step(s, k) for k in (1, 3, 8)] == [6, 4, None]
    assert persistent_peak_step(np.array([np.nan, 2.0, 2.0, 1.0]), 1) == 1  # the first of equal peaks
    st = false_trip_stats([s], threshold=3.9, persistence_steps=3, control_hz=1.0)
    assert st.tripped_flights == 1 and st.trip_steps == (4,)
    assert st.exposure_hours == pytest.approx(5 / 3600)  # counted up to and including the trip step
    # Same rule as the online Decision.
    from wm_monitor.monitor.error_tracker import DecisionConfig
    # (1 s per step here: stale_trip_s above one unjudged step, so only the persistence rule acts)
    d = Decision(DecisionConfig(3.9, 3.9, persistence_steps=3, stale_trip_s=1.5))
    trips = [d.update(None if np.isnan(v) else float(v), now=float(k), step=k).tripped for k, v in enumerate(s)]
    assert trips.index(True) == 4


def test_poisson_upper_bound_known_values():
    assert poisson_upper_bound(0, 0.95) == pytest.approx(-math.log(0.05), rel=1e-6)  # "rule of three"
    assert poisson_upper_bound(1, 0.95) == pytest.approx(4.7439, rel=1e-4)


@pytest.mark.parametrize("count, lower, upper", [  # chi2.ppf(0.025, 2n) / 2 and chi2.ppf(0.975, 2n + 2) / 2
    (5, 1.6234864, 11.668332), (343, 307.65719, 381.28961), (800, 745.51699, 857.41178), (2000, 1913.2987, 2089.6174)])
def test_poisson_bounds_match_the_chi_square_relation_for_large_counts(count, lower, upper):
    """Above ~700 events exp(-lam) alone underflows to 0: the bounds must not go wrong there."""
    assert poisson_lower_bound(count, 0.975) == pytest.approx(lower, rel=1e-6)
    assert poisson_upper_bound(count, 0.975) == pytest.approx(upper, rel=1e-6)


def test_thresholds_meet_the_target_on_calibration_flights():
    rng = np.random.default_rng(2)
    flights = [rng.normal(0.0, 1.0, 900) for _ in range(20)]   # 20 x 30 s = 1/6 flight-hour
    flights[3][400:460] = np.linspace(4.0, 8.0, 60)             # one flight with a long nominal excursion
    cfg = CalibrationConfig(false_alarm_target_per_hour=0.0, warn_exceedance=0.01, error_exceedance=0.001)
    th = calibrate_thresholds(flights, persistence_steps=3, control_hz=HZ, config=cfg)
    assert th.stats.tripped_flights == 0
    # Just at the excursion's persistent peak: the 3rd-highest of the ramp.
    assert th.error_threshold == pytest.approx(persistent_peak(flights[3], 3))
    assert th.error_threshold == pytest.approx(4.0 + 4.0 * 57 / 59)
    assert th.warn_threshold == pytest.approx(np.quantile(np.concatenate(flights), 0.99))
    assert th.stats.flight_hours == pytest.approx(20 * 900 / HZ / 3600)
    assert th.stats.rate_upper_per_hour == pytest.approx(-math.log(0.05) / th.stats.exposure_hours, rel=1e-6)
    assert not th.target_verified                               # 0 trips in 1/6 h cannot prove a 0 rate
    # A lenient target keeps the quantile threshold and accepts the excursion's trip.
    loose = calibrate_thresholds(flights, 3, HZ, CalibrationConfig(false_alarm_target_per_hour=100.0))
    assert loose.error_threshold == pytest.approx(np.quantile(np.concatenate(flights), 0.999))
    # 0.1 % of 18 000 steps is 18: the quantile sits at the ramp's 19th-highest value (j = 41 of
    # 0..59, above every N(0, 1) sample), so the ramp exceeds it from j = 42 and the 3rd step in a
    # row, j = 44 (step 444), trips; no noise flight has 3 steps in a row that high.
    assert loose.error_threshold == pytest.approx(4.0 + 4.0 * 41 / 59, abs=4.0 / 59)
    assert loose.stats.trip_steps == tuple(444 if k == 3 else None for k in range(20))
    # exposure: 19 whole flights + steps 0..444 of the tripped one
    assert loose.stats.rate_per_hour == pytest.approx(1 / ((19 * 900 + 445) / HZ / 3600))


def test_calibrate_from_traces_end_to_end_and_yaml_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    traces = [nominal_errors(rng, steps=300) for _ in range(6)]
    tcfg = TrackerConfig(horizon=4, ema_alpha=0.3)
    cal = calibrate_from_traces(traces, NAMES, seeds=list(range(10, 16)), control_hz=HZ, tracker_config=tcfg,
                                persistence_steps=3, config=CalibrationConfig(false_alarm_target_per_hour=0.0))
    assert cal.n_flights == 6 and cal.false_trips == 0 and cal.seeds == tuple(range(10, 16))
    assert cal.warn_threshold <= cal.error_threshold
    assert cal.normaliser is not None and cal.normaliser.scale.shape == (4, 2)
    # Save into a copy of the shipped monitor.yaml: other keys survive, the node's loader reads it back.
    path = str(tmp_path / "monitor.yaml")
    shutil.copy(os.path.join(REPO, "config", "monitor.yaml"), path)
    cal.save(path)
    back = Calibration.load(path)
    assert back.seeds == cal.seeds and back.error_threshold == cal.error_threshold
    np.testing.assert_array_equal(back.normaliser.scale, cal.normaliser.scale)
    params = load_monitor_params(path)
    assert params.calibration is not None and params.normaliser is not None
    assert params.decision.error_threshold == cal.error_threshold
    assert params.decision.state_timeout_s == 0.2                 # untouched key kept
    assert params.tracker.horizon == 4
    assert params.monitored_groups == ("position", "velocity", "acceleration", "angular_velocity")


def test_shipped_monitor_yaml_is_valid_and_self_consistent():
    """The shipped file loads strictly and is calibrated: it carries its record and a normaliser over
    the monitored variables (`calibrate` wrote it)."""
    path = os.path.join(REPO, "config", "monitor.yaml")
    params = load_monitor_params(path)
    assert params.tracker.horizon == 16
    assert params.calibration is not None, "config/monitor.yaml is shipped calibrated"
    cal = Calibration.load(path)
    assert params.calibration == cal and cal.score == "early"
    assert cal.n_flights == len(cal.seeds) > 0 and cal.flight_hours > 0
    assert params.decision.error_threshold == cal.error_threshold >= cal.warn_threshold
    assert params.normaliser is not None and len(params.normaliser.variables) == 12


def _write(tmp_path, params):
    path = str(tmp_path / "m.yaml")
    with open(path, "w") as fh:
        yaml.safe_dump({"monitor": {"ros__parameters": params}}, fh)
    return path


def _valid_params():
    rng = np.random.default_rng(4)
    cal = calibrate_from_traces([nominal_errors(rng, steps=100)], NAMES, seeds=[0], control_hz=HZ,
                                tracker_config=TrackerConfig(horizon=4))
    p = cal.to_params()
    p["monitored_groups"] = ["position"]
    p["decision"]["state_timeout_s"] = 0.2
    return p


@pytest.mark.parametrize("mutate, message", [
    (lambda p: p["decision"].pop("error_threshold"), "decision.error_threshold"),
    (lambda p: p["decision"].update(warn_threshold="high"), "decision.warn_threshold must be a number"),
    (lambda p: p["calibration"].update(seeds=[1, 2]), "one seed per flight"),
    (lambda p: p["calibration"].update(schema_version=99), "schema_version"),
    (lambda p: p["calibration"].update(colour="red"), "unknown key.*colour"),
    (lambda p: p["normaliser"].update(scale=[1.0, 2.0]), "normaliser.scale has 2 values"),
    (lambda p: p["normaliser"].update(rows=3), "normaliser.center has 8 values; rows=3"),
    (lambda p: p["score"].update(combine="median"), "combine"),
    (lambda p: p.update(horizon=0), "horizon"),
    (lambda p: p.update(thresholds=1), "unknown monitor parameter"),
])
def test_invalid_files_give_clear_errors(tmp_path, mutate, message):
    p = _valid_params()
    mutate(p)
    with pytest.raises(CalibrationError, match=message):
        load_monitor_params(_write(tmp_path, p))


def test_dotted_parameter_names_as_rclpy_gives_them():
    p = _valid_params()
    flat = {}
    for sec, val in p.items():
        if isinstance(val, dict):
            flat.update({f"{sec}.{k}": v for k, v in val.items()})
        else:
            flat[sec] = val
    assert Calibration.from_params(flat) == Calibration.from_params(p)


def test_missing_section_and_bad_yaml(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("monitor: [1, 2")
    with pytest.raises(CalibrationError, match="not valid YAML"):
        Calibration.load(str(path))
    path.write_text("other_node: {ros__parameters: {}}\n")
    with pytest.raises(CalibrationError, match="no 'monitor: ros__parameters:' section"):
        Calibration.load(str(path))
    uncalibrated = {"horizon": 16, "decision": {"warn_threshold": 0.3, "error_threshold": 0.5},
                    "calibration": {"calibrated": False}}
    with pytest.raises(CalibrationError, match="calibrated is false"):
        Calibration.load(_write(tmp_path, uncalibrated))


def test_calibration_gives_the_configs_it_was_made_for():
    rng = np.random.default_rng(5)
    tcfg = TrackerConfig(horizon=4, ema_alpha=0.2, combine="max")
    cal = calibrate_from_traces([nominal_errors(rng, steps=200)], NAMES, seeds=[7], control_hz=HZ,
                                tracker_config=tcfg, persistence_steps=4)
    dc = cal.decision_config(state_timeout_s=0.5)
    assert (dc.error_threshold, dc.persistence_steps, dc.state_timeout_s) == (cal.error_threshold, 4, 0.5)
    assert cal.tracker_config() == TrackerConfig(horizon=4, ema_alpha=0.2, combine="max")
    with pytest.raises(CalibrationError, match="seeds has 2 entries for 1 flights"):
        calibrate_from_traces([nominal_errors(rng, steps=50)], NAMES, seeds=[1, 2], control_hz=HZ,
                              tracker_config=tcfg)


def test_warmup_steps_are_left_out_of_the_normaliser_and_thresholds():
    rng = np.random.default_rng(6)
    traces = [nominal_errors(rng, steps=300) for _ in range(3)]
    for t in traces:
        t[:5] = 1000.0  # take-off transient inside the warm-up
    tcfg = TrackerConfig(horizon=4, warmup_steps=5)
    cal = calibrate_from_traces(traces, NAMES, seeds=[0, 1, 2], control_hz=HZ, tracker_config=tcfg)
    clean = calibrate_from_traces([t[5:] for t in traces], NAMES, seeds=[0, 1, 2], control_hz=HZ,
                                  tracker_config=TrackerConfig(horizon=4, warmup_steps=0))
    assert cal.normaliser == clean.normaliser
    assert cal.error_threshold == pytest.approx(clean.error_threshold)
    assert Calibration.from_params(cal.to_params() | {"monitored_groups": ["x"]}).warmup_steps == 5


def test_tail_fit_extrapolates_exponential_peaks_to_a_rate_below_the_data():
    # per-flight peaks drawn from u0 + Exp(beta): the fitted tail recovers beta, and the threshold
    # it gives for a rate 10x below one trip per calibration span lies where the exponential says
    rng = np.random.default_rng(0)
    beta_true, flights, hours = 0.5, 600, 10.0
    peaks = 2.0 + rng.exponential(beta_true, flights)
    cfg = CalibrationConfig(tail_fraction=0.3)
    tail = tail_threshold(peaks, hours, cfg)
    assert tail is not None and tail.n_over == 180
    assert tail.beta == pytest.approx(beta_true, rel=0.15)
    # exact for the true distribution: P(peak > θ) = exp(-(θ - 2) / beta); rate = 60 flights/h * P
    target = 0.01
    expected = 2.0 + beta_true * math.log(flights / hours / target)
    assert tail.threshold_for(target) == pytest.approx(expected, abs=0.3)
    assert tail_threshold(peaks[:20], hours, cfg) is None  # 6 tail flights < min_tail_flights
    assert tail_threshold(peaks, hours, CalibrationConfig(tail_fraction=0.0)) is None


# 40 peaks by construction: 30 below the tail (0.0, 0.1, .., 2.9) and 10 in it, 2.9 + (0.1, .., 0.9, 2.5)
# (a skewed tail: its mean excess 0.7 is not its median 0.55)
KNOWN_PEAKS = np.concatenate([0.1 * np.arange(30), 2.9 + 0.1 * np.array([1, 2, 3, 4, 5, 6, 7, 8, 9, 25])])
KNOWN_TAIL = CalibrationConfig(tail_fraction=0.25, min_tail_flights=10)  # 0.25 * 40 = 10 flights


def test_tail_fit_known_answer():
    # u = the largest peak below the tail = 2.9; excesses 0.1..0.9, 2.5: mean (MLE of beta) = 0.7
    tail = tail_threshold(np.random.default_rng(0).permutation(KNOWN_PEAKS), 2.0, KNOWN_TAIL)
    assert (tail.u, tail.n_over, tail.hours) == (pytest.approx(2.9), 10, 2.0)
    assert tail.beta == pytest.approx(0.7)
    # rate(θ) = 10 flights / 2 h * exp(-(θ - 2.9) / 0.7)
    assert tail.rate_per_hour(2.9) == pytest.approx(5.0)
    assert tail.rate_per_hour(2.9 + 0.7) == pytest.approx(5.0 / math.e)
    assert tail.threshold_for(0.5) == pytest.approx(2.9 + 0.7 * math.log(10))   # 10x below 5/h: 4.5118
    assert tail.threshold_for(0.5) == pytest.approx(4.51181, abs=1e-5)
    assert tail.threshold_for(50.0) == pytest.approx(2.9)  # never below u
    assert tail.threshold_for(0.0) == math.inf
    assert tail_threshold(KNOWN_PEAKS[:39], 2.0, KNOWN_TAIL) is None  # floor(0.25 * 39) = 9 < 10


def test_thresholds_from_constructed_peaks():
    # one 3-step plateau per flight at its peak (persistence 3: the persistent peak is the plateau),
    # 40 flights x 900 steps at 30 Hz = 1/3 flight-hour, tail rate at u: 10 / (1/3 h) = 30 per hour
    traces = []
    for v in KNOWN_PEAKS:
        t = np.zeros(900)
        t[500:503] = v
        traces.append(t)
    kw = dict(false_alarm_target_per_hour=0.3, warn_exceedance=0.01, error_exceedance=0.001)
    # empirically one trip in 1/3 h is 3/h > 0.3/h: ERROR rises to the highest peak, 5.4 (> is strict)
    empirical = calibrate_thresholds(traces, 3, HZ, CalibrationConfig(tail_fraction=0.0, **kw))
    assert empirical.error_threshold == pytest.approx(5.4) and empirical.stats.tripped_flights == 0
    assert empirical.warn_threshold == 0.0  # 99 % of the steps are 0 (only 120 of 36 000 are not)
    # the tail says 0.3/h is 100x below 30/h: θ = 2.9 + 0.7 ln 100 = 6.1236, above every peak
    with_tail = calibrate_thresholds(traces, 3, HZ, CalibrationConfig(tail_fraction=0.25, min_tail_flights=10, **kw))
    assert with_tail.error_threshold == pytest.approx(2.9 + 0.7 * math.log(100))
    assert with_tail.error_threshold == pytest.approx(6.12362, abs=1e-5)
    assert with_tail.stats.tripped_flights == 0
    assert with_tail.stats.exposure_hours == pytest.approx(1 / 3)
    # upper bound after 0 trips at 95 %: -ln(0.05) = 2.9957 trips in 1/3 h = 8.987/h > 0.3: not verified
    assert with_tail.stats.rate_upper_per_hour == pytest.approx(3 * 2.995732, rel=1e-5)
    assert not with_tail.target_verified


def test_thresholds_rise_to_the_tail_extrapolation_for_a_budget_below_the_data():
    rng = np.random.default_rng(1)
    # smoothed noise (as the monitor's EMA score), 2 h at 30 Hz; the ERROR search starts low (1 %)
    traces = [smooth_trace(rng.exponential(1.0, 1800), 0.3) for _ in range(120)]
    kw = dict(false_alarm_target_per_hour=0.1, warn_exceedance=0.05, error_exceedance=0.01)
    empirical = calibrate_thresholds(traces, 3, 30.0, CalibrationConfig(tail_fraction=0.0, **kw))
    with_tail = calibrate_thresholds(traces, 3, 30.0, CalibrationConfig(**kw))
    assert empirical.tail is None and with_tail.tail is not None
    assert with_tail.error_threshold > empirical.error_threshold  # beyond the highest calibration peak
    assert with_tail.stats.tripped_flights == 0
    # 120 flights x 1800 steps at 30 Hz = 2 h; the tail is floor(0.3 * 120) = 36 flights
    assert (with_tail.tail.hours, with_tail.tail.n_over) == (pytest.approx(2.0), 36)


def test_error_rule_on_peaks_alone_is_calibrates_rule():
    # 40 flights in 1/3 h: by hand, at budget 6/h (2 trips allowed) the empirical ERROR is the third
    # highest peak (two flights above it); without a tail fit that is the threshold
    cfg = CalibrationConfig(false_alarm_target_per_hour=6.0, tail_fraction=0.0)
    rule = error_threshold_rule(KNOWN_PEAKS, 1 / 3, cfg)
    assert rule.tail is None and rule.threshold == rule.empirical == sorted(KNOWN_PEAKS)[-3]
    # with the tail and a budget below the data: raised to the tail's threshold, as calibrate_thresholds does
    low = CalibrationConfig(false_alarm_target_per_hour=0.3, tail_fraction=0.25, min_tail_flights=10)
    rule = error_threshold_rule(KNOWN_PEAKS, 1 / 3, low)
    assert rule.empirical == pytest.approx(5.4) and rule.threshold == pytest.approx(2.9 + 0.7 * math.log(100))
    traces = []
    for v in KNOWN_PEAKS:
        t = np.zeros(900)
        t[500:503] = v
        traces.append(t)
    assert calibrate_thresholds(traces, 3, HZ, low).error_threshold == rule.threshold
    # a zero budget: the highest peak (no finite tail threshold)
    zero = CalibrationConfig(false_alarm_target_per_hour=0.0, tail_fraction=0.25, min_tail_flights=10)
    assert error_threshold_rule(KNOWN_PEAKS, 1 / 3, zero).threshold == max(KNOWN_PEAKS)
    with pytest.raises(CalibrationError, match="hours must be > 0"):
        error_threshold_rule(KNOWN_PEAKS, 0.0, cfg)
    with pytest.raises(CalibrationError, match="no finite persistent peak"):
        error_threshold_rule([-math.inf], 1.0, cfg)
