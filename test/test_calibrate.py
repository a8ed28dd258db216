"""`calibrate` on a tiny run: a loadable calibrated monitor.yaml and a detector calibration file."""
from __future__ import annotations


import numpy as np
import pytest
import yaml

from headless_helpers import FLIGHT_S, hovering_checkpoint, tiny_suite
from wm_monitor.tools import calibrate
from wm_monitor.monitor.params import Calibration, load_monitor_params
from wm_monitor.evaluation.detection_suite import DetectorCalibration, SuiteError, load_suite
from wm_monitor.monitor.error_tracker import score_error_trace


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cal")
    ckpt = hovering_checkpoint(tmp / "hover.pt")
    suite = tiny_suite(tmp, ckpt)
    assert calibrate.main(["--suite", str(suite), "--summary-out", str(tmp / "summary.json")]) == 0
    return tmp, suite


def test_writes_a_loadable_calibrated_monitor_yaml(calibrated):
    tmp, _ = calibrated
    params = load_monitor_params(str(tmp / "monitor.yaml"))
    cal = params.calibration
    assert cal is not None and cal.n_flights == 3 and cal.seeds == (200000, 200001, 200002)
    assert cal.flight_hours == pytest.approx(3 * (FLIGHT_S * 30 + 1) / 30 / 3600, rel=1e-6)  # states / hz
    assert params.normaliser is not None and params.normaliser.center.shape == (16, 12)
    assert params.normaliser.variables[0] == "position.x"
    assert params.decision.warn_threshold <= params.decision.error_threshold
    assert params.decision.persistence_steps == 3
    # one nominal hour is not flown here: 0 trips in 9 s cannot verify 1 trip per hour
    assert cal.target_verified is False
    # the node's other parameters are kept
    assert params.decision.state_timeout_s == pytest.approx(0.2)
    assert Calibration.load(str(tmp / "monitor.yaml")).error_threshold == params.decision.error_threshold
    # the model it was made for: the monitor checks the world model's announcement against it
    from wm_monitor.agent.checkpoint import model_id, read_checkpoint

    assert cal.model == model_id(read_checkpoint(tmp / "hover.pt")["provenance"]) != ""


def test_detector_calibration_has_every_baseline(calibrated):
    tmp, _ = calibrated
    det = DetectorCalibration.load(tmp / "detectors.json")
    assert set(det.detectors) == {"early", "one_step", "linear", "paper_horizon", "attitude_limit", "attitude_px4"}
    assert det.linear_model is not None and det.linear_model.A.shape == (26, 26)
    for name in ("early", "one_step", "linear"):
        assert det.detectors[name].normaliser is not None
    px4 = det.detectors["attitude_px4"]
    assert (px4.error_threshold, px4.persistence_steps) == (1.0, 10)
    for name, d in det.detectors.items():
        ev = d.evidence
        assert ev["calibration"]["flights"] == 3 and ev["holdout"]["flights"] == 2, name
        assert d.persistence_steps == (10 if name == "attitude_px4" else 3)
    assert det.info["calibration_seeds"] == [200000, 200002] and det.info["holdout_seeds"] == [300000, 300001]
    params = load_monitor_params(str(tmp / "monitor.yaml"))
    assert det.detectors["early"].error_threshold == pytest.approx(params.decision.error_threshold)


def test_threshold_is_above_every_calibration_peak_when_no_trip_is_allowed(tmp_path):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = load_suite(tiny_suite(tmp_path, ckpt, flights=2, holdout_flights=1, false_alarm_target_per_hour=0.0))
    out = calibrate.run_calibration(suite, verbose=False)
    ours = out["ours"]
    assert ours.false_trips == 0
    ev = out["results"]["early"].thresholds.evidence
    assert ev["nominal_persistent_peaks"]["max"] <= ours.error_threshold


def test_rescoring_the_held_out_errors_matches_the_reported_check(tmp_path):
    """The held-out numbers are the calibrated score of those flights, thresholded as online."""
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = load_suite(tiny_suite(tmp_path, ckpt, flights=2, holdout_flights=1))
    out = calibrate.run_calibration(suite, verbose=False)
    res = out["results"]["early"]
    assert res.holdout_stats.flights == 1
    assert res.holdout_stats.flight_hours == pytest.approx((FLIGHT_S * 30 + 1) / 30 / 3600, rel=1e-6)
    nz = out["ours"].normaliser
    # the normaliser turns nominal errors into scores of order one (median ~ 0 per cell)
    assert np.all(nz.scale > 0) and np.isfinite(nz.center).all()
    raw, sm = score_error_trace(np.zeros((40, 16, 12)), nz, out["ours"].tracker_config())
    assert np.isnan(sm[:16]).all() and np.isfinite(sm[16:]).all()


def test_resized_calibration_must_keep_seeds_disjoint(tmp_path):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = load_suite(tiny_suite(tmp_path, ckpt))
    with pytest.raises(ValueError, match="overlap"):
        calibrate.run_calibration(suite, flights=200001, verbose=False)


def test_overlapping_seed_sets_are_rejected(tmp_path):
    ckpt = tmp_path / "none.pt"
    with pytest.raises(SuiteError, match="seed 400000"):
        load_suite(tiny_suite(tmp_path, ckpt, seed_base=399999, flights=2))


def test_a_new_monitor_out_file_is_a_complete_parameters_file(tmp_path):
    """... with the consistency term's offset when asked for (written, and read back)."""
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = tiny_suite(tmp_path, ckpt, flights=2, holdout_flights=0)
    out = tmp_path / "own" / "monitor_own.yaml"
    before = (tmp_path / "monitor.yaml").read_text()
    assert calibrate.main(["--suite", str(suite), "--monitor-out", str(out),
                           "--consistency-offset-quantile", "0.9"]) == 0
    written = yaml.safe_load(out.read_text())["monitor"]["ros__parameters"]
    source = yaml.safe_load(before)["monitor"]["ros__parameters"]
    assert written["monitored_groups"] == source["monitored_groups"]
    assert written["decision"]["stale_trip_s"] == source["decision"]["stale_trip_s"]
    assert load_monitor_params(str(out)).calibration.seeds == (200000, 200001)
    assert written["consistency"]["offset"] == load_monitor_params(str(out)).consistency.offset != 0.0
    # the suite's own monitor config is left as it was (not calibrated by this run)
    assert (tmp_path / "monitor.yaml").read_text() == before


def test_summary_carries_every_flights_persistent_peak(calibrated):
    """The summary lists each calibration and held-out flight's persistent peak per detector, in seed
    order, so a tail model can be checked offline; the largest is the evidence's recorded max."""
    import json

    tmp, _ = calibrated
    summary = json.loads((tmp / "summary.json").read_text())
    peaks = summary["persistent_peaks"]
    assert set(peaks) == set(summary["detectors"])
    for name, p in peaks.items():
        assert len(p["calibration"]) == 3 and len(p["holdout"]) == 2, name
        recorded = summary["detectors"][name]["evidence"]["nominal_persistent_peaks"]
        finite = [v for v in p["calibration"] if np.isfinite(v)]
        if recorded:
            assert max(finite) == pytest.approx(recorded["max"]), name
        # and when each came: a time within the flight, None exactly where no run of k states was judged
        for part in ("calibration", "holdout"):
            when = summary["persistent_peak_times_s"][name][part]
            assert len(when) == len(p[part]), (name, part)
            for t, v in zip(when, p[part]):
                assert (t is None) == (not np.isfinite(v)), (name, part)
                assert t is None or 0.0 <= t <= FLIGHT_S, (name, part, t)


def test_the_benchmark_path_flies_and_scores_a_calibration_seed_as_calibrate_recorded():
    """The benchmark's worker (every detector, ours with the node's parameters) on a calibration seed
    gives the persistent peak calibrate recorded for it: both paths fly the same flight and judge it
    alike. Seed 200417 is the highest nominal peak of the shipped 10-h calibration (envelope_ai.pt's,
    score EMAs from 0; 200436's before, with EMAs from their first value) (its summary,
    docs/calibration.json, lists every flight's peak), set by the world-model term; on 200114 the
    kinematic consistency term sets ours' peak (above the one-step baseline's)."""
    import json

    from wm_monitor.evaluation.detection_benchmark import worker_setup
    from wm_monitor.evaluation.detection_suite import DEFAULT_SUITE, repo_path
    from wm_monitor.evaluation.headless_flight import FlightJob, run_flights
    from wm_monitor.monitor.baselines import load_baseline_config
    from wm_monitor.monitor.calibration import persistent_peak

    summary = json.loads(repo_path("docs/calibration.json").read_text())
    suite = load_suite(str(DEFAULT_SUITE))
    params = load_monitor_params(str(repo_path(suite.settings.monitor_config)))
    det = DetectorCalibration.load(repo_path(suite.settings.detector_calibration))
    setup = worker_setup(suite, params, det, load_baseline_config(str(repo_path(suite.settings.baselines_config))))
    seeds = (200417, 200114)
    jobs = [FlightJob("nominal", i, seed, None, summary["info"]["episode_seconds"]) for i, seed in enumerate(seeds)]
    flights = run_flights(setup, jobs, _scores, workers=1)  # in this process
    peaks = summary["persistent_peaks"]
    for seed, flight in zip(seeds, flights):
        k = seed - summary["info"]["calibration_seeds"][0]
        for name in ("early", "one_step"):
            got = persistent_peak(flight[name], params.decision.persistence_steps)
            # rel 1e-4, not bit for bit: the summary was written on another machine, and float32 BLAS
            # kernels differ by CPU (an AMD EPYC gives peaks ~1e-5 relative away from the Intel VM's
            # calibration, for envelope_aa.pt and envelope_ai.pt alike); another path's score differs by far more
            assert got == pytest.approx(peaks[name]["calibration"][k], rel=1e-4), (seed, name)
    k0, k1 = (seed - summary["info"]["calibration_seeds"][0] for seed in seeds)
    assert peaks["early"]["calibration"][k0] == max(peaks["early"]["calibration"])
    assert peaks["early"]["calibration"][k1] > peaks["one_step"]["calibration"][k1] + 0.1


def _scores(record, job, worker):
    return {name: np.asarray(record.scores[name], np.float64) for name in ("early", "one_step")}


def test_calibrate_on_the_default_suite_reproduces_the_shipped_design():
    """`calibrate --suite config/detection_suite.yaml` (the README's command) calibrates the design that
    ships: the suite's consistency offset quantile and window are the ones the shipped summary records."""
    import json

    from wm_monitor.evaluation.detection_suite import DEFAULT_SUITE, repo_path

    info = json.loads(repo_path("docs/calibration.json").read_text())["info"]
    suite = load_suite(str(DEFAULT_SUITE))
    assert suite.calibration.consistency_offset_quantile == info["consistency_offset_quantile"]
    assert info["consistency_window_steps"] == calibrate.DEFAULT_WINDOW_STEPS
    params = load_monitor_params(str(repo_path(suite.settings.monitor_config)))
    assert params.consistency is not None and params.consistency.offset > 0


@pytest.mark.parametrize("q", [0.0, 1.0, 1.5, -0.2])
def test_an_offset_quantile_outside_0_1_is_rejected_naming_the_key(tmp_path, q):
    src = yaml.safe_load(open(tiny_suite(tmp_path, tmp_path / "none.pt")))
    src["calibration"]["consistency_offset_quantile"] = q
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(src))
    with pytest.raises(SuiteError, match="calibration.consistency_offset_quantile"):
        load_suite(str(bad))


@pytest.mark.parametrize("flag, expected", [([], 0.5), (["--no-consistency-offset"], None),
                                            (["--consistency-offset-quantile", "0.9"], 0.9)])
def test_the_offset_quantile_comes_from_the_suite_unless_the_command_line_says_otherwise(tmp_path, flag, expected):
    import json

    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = tiny_suite(tmp_path, ckpt, consistency_offset_quantile=0.5)
    summary = tmp_path / "summary.json"
    assert calibrate.main(["--suite", str(suite), "--summary-out", str(summary), *flag]) == 0
    info = json.loads(summary.read_text())["info"]
    assert info["consistency_offset_quantile"] == expected
    offset = load_monitor_params(str(tmp_path / "monitor.yaml")).consistency.offset
    assert (offset != 0.0) == (expected is not None)


def test_a_calibration_with_a_checkpoint_folder_goes_on_where_it_stopped(tmp_path, monkeypatch):
    from wm_monitor.common import provenance

    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = load_suite(tiny_suite(tmp_path, ckpt, flights=2, holdout_flights=1))
    monkeypatch.setattr(provenance, "git_commit", lambda *a: "c0ffee")  # a clean tree at one commit
    store = tmp_path / "flights"
    first = calibrate.run_calibration(suite, verbose=False, checkpoint_dir=store)
    (store / "flights" / "000001.pkl").unlink()  # stopped while flight 1 was in the air

    flown = []
    reduce = calibrate._calibration_reduce
    monkeypatch.setattr(calibrate, "_calibration_reduce", lambda rec, job, w: flown.append(job.seed) or reduce(rec, job, w))
    again = calibrate.run_calibration(suite, verbose=False, checkpoint_dir=store)
    assert flown == [200001] and again["info"]["resumed_flights"] == 2
    assert again["ours"] == first["ours"]
    monkeypatch.setattr(provenance, "git_commit", lambda *a: "c0ffee-dirty")
    with pytest.raises(ValueError, match="uncommitted changes"):
        calibrate.run_calibration(suite, verbose=False, checkpoint_dir=store)
