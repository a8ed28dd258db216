"""evaluate_detectors: suite files (coverage, seeds, validation), metric wiring on synthetic flights,
and the whole command on a tiny suite with a tiny checkpoint."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import yaml

from headless_helpers import hovering_checkpoint, tiny_suite
from wm_monitor.common.paths import REPO_ROOT, SHIPPED_MODEL
from sim_bridge.faults import Fault
from wm_monitor.tools import calibrate
from wm_monitor.evaluation import detection_benchmark as db
from wm_monitor.evaluation.detection_metrics import auroc
from wm_monitor.evaluation.detection_suite import (DEFAULT_SUITE, DetectorCalibration, LONG_SUITE, QUICK_SUITE, SuiteError, load_suite,
                                        suite_from_dict)
from wm_monitor.monitor.params import load_monitor_params
from wm_monitor.monitor.error_tracker import DecisionConfig

SIM_FAULT_TYPES = set(Fault._registry)  # every fault type the sim registers


@pytest.mark.parametrize("path, min_magnitudes, min_hours", [(DEFAULT_SUITE, 2, 1.0), (LONG_SUITE, 2, 10.0),
                                                             (QUICK_SUITE, 1, 0.0)])
def test_shipped_suites_cover_every_fault_type(path, min_magnitudes, min_hours):
    suite = load_suite(path)  # also checks that all seed sets are disjoint
    assert {s.fault["type"] for s in suite.faulty} == SIM_FAULT_TYPES  # profiled ones are types of their own
    for ft in SIM_FAULT_TYPES:  # every abrupt type at min_magnitudes magnitudes (the profiled ones on top)
        assert len([s for s in suite.faulty if s.fault_type == ft]) >= min_magnitudes, ft
    assert suite.nominal_hours() >= min_hours
    cal = set(suite.calibration.seeds) | set(suite.calibration.holdout_seeds)
    assert not cal & set(suite.evaluation_seeds())


def test_default_and_quick_share_the_calibration_flights():
    assert load_suite(DEFAULT_SUITE).calibration == load_suite(QUICK_SUITE).calibration


def _doc(**scenario):
    base = {"name": "push", "episodes": 2, "seed_base": 10, "fault": {"type": "push", "duration": 0.1,
                                                                       "delta_v": [1.0, 0.0, 0.0]},
            "start": 2.0, "episode_seconds": 5.0}
    base.update(scenario)
    return {"calibration": {"seed_base": 1000, "flights": 2, "holdout_seed_base": 2000, "holdout_flights": 1},
            "scenarios": [base]}


@pytest.mark.parametrize("change, message", [
    ({"episodes": 0}, r"scenarios\[0\]\.episodes"),
    ({"fault": {"type": "push", "duration": 0.1, "delta_v": [1, 0]}}, r"scenarios\[0\]\.fault: .*delta_v"),
    ({"fault": {"type": "laser", "duration": 0.1}}, r"scenarios\[0\]\.fault"),
    ({"fault": {"type": "wind", "force": [0, 0, 0], "start": 1.0}}, r"fault.start"),
    ({"start": 6.0}, r"not before the episode ends"),
    ({"colour": "red"}, r"unknown key"),
    ({"seed_base": 1001}, r"seed 1001 .* disjoint"),
])
def test_bad_suites_name_the_field(change, message):
    with pytest.raises(SuiteError, match=message):
        suite_from_dict(_doc(**change))


def test_bad_sections_name_the_field():
    with pytest.raises(SuiteError, match=r"suite\.workers must be a number"):
        suite_from_dict({"suite": {"workers": "two"}})
    with pytest.raises(SuiteError, match=r"unknown key\(s\) in config section 'calibration'"):
        suite_from_dict({"calibration": {"flight": 3}})


def test_fault_start_is_jittered_per_seed_reproducibly():
    s = suite_from_dict(_doc(start_jitter_s=1.0, episodes=20)).scenarios[0]
    starts = [s.faults_for(seed)[0]["start"] for seed in s.seeds]
    assert all(2.0 <= t < 3.0 for t in starts) and len(set(starts)) == len(starts)
    assert starts == [s.faults_for(seed)[0]["start"] for seed in s.seeds]


# ====================================================================== metrics on synthetic flights
def _flight(key, onset, fault_len, steps=300, hz=30.0, bump=None, noise_seed=0):
    t = np.arange(steps) / hz
    active = np.zeros(steps, bool)
    if onset is not None:
        active[onset:onset + fault_len] = True
    rng = np.random.default_rng(noise_seed)
    base = rng.normal(0.0, 0.1, steps)
    scores = {}
    for det in (db.EARLY, db.PAPER, db.ONE_STEP, db.LINEAR, db.ATTITUDE):
        s = base.copy()
        if onset is not None and bump is not None and det in bump:
            s[onset + bump[det]:onset + fault_len + 10] += 5.0
        scores[det] = s
    pvs = np.ones((steps, 6))
    pvs[active, 3:] = 5.0  # the velocity variables carry the largest normalised score while the fault acts
    return {"key": key, "index": 0, "seed": noise_seed, "time": t, "fault_active": active, "scores": scores,
            "termination": None,
            "groups": {"position": np.where(active, 2.0, 1.0), "velocity": np.where(active, 5.0, 1.0)},
            "per_variable_evidence": pvs, "group_columns": {"position": [0, 1, 2], "velocity": [3, 4, 5]}}


def test_score_flights_detection_delay_false_alarms_auroc():
    suite = suite_from_dict({"calibration": {"seed_base": 1000, "flights": 1, "holdout_seed_base": 2000},
                             "scenarios": [{"name": "nominal", "episodes": 2, "seed_base": 0, "episode_seconds": 10.0},
                                           _doc(episodes=3, seed_base=10)["scenarios"][0]]})
    # ours rises 1 step after onset, the paper baseline 16 steps later, the rest never
    bump = {db.EARLY: 1, db.PAPER: 16}
    flights = [_flight("nominal", None, 0, noise_seed=k) for k in range(2)]
    flights += [_flight("push", 100, 30, bump=bump, noise_seed=10 + k) for k in range(3)]
    cfg = DecisionConfig(1.0, 1.0, persistence_steps=3)
    decisions = {d: cfg for d in (db.EARLY, db.PAPER, db.ONE_STEP, db.LINEAR, db.ATTITUDE, "attitude_px4")}
    m = db.score_flights(flights, decisions, suite, paper_lag_steps=16)
    ours = m["scenarios"]["push"]["detectors"][db.EARLY]
    assert ours["detected"] == 3 and ours["delay_median_s"] == pytest.approx(3 / 30)  # 1 + (k - 1) steps
    paper = m["scenarios"]["push"]["detectors"][db.PAPER]
    assert paper["detected"] == 3 and paper["delay_median_s"] == pytest.approx(18 / 30)
    assert m["scenarios"]["push"]["detectors"][db.LINEAR]["detected"] == 0
    # 30 fault-active steps, 29 of them bumped by +5 (N(0, 0.1) noise: above every negative), the
    # first not: AUROC = 29/30 + (1/30) * P(noise > noise) lies in [29/30, 1]
    assert 29 / 30 <= ours["auroc"] <= 1.0
    assert ours["auroc"] > 0.9 > m["scenarios"]["push"]["detectors"][db.LINEAR]["auroc"]
    assert m["overall"][db.EARLY]["false_stops_in_nominal_flights"] == 0
    assert m["overall"][db.EARLY]["nominal_flights"] == 2
    assert m["scenarios"]["nominal"]["detectors"][db.EARLY]["false_alarm_seeds"] == []
    assert m["scenarios"]["push"]["groups"]["top_group"] == "velocity"
    # ours trips in all 3 push flights and blames velocity; a push is expected as acceleration first
    assert m["scenarios"]["push"]["attribution"] == {"expected": "acceleration", "attributed": 3, "correct": 0,
                                                     "blamed_counts": {"velocity": 3}}
    assert m["fault_types"]["push"]["attribution"]["accuracy"] == 0.0
    assert db.expected_group({"type": "sensor", "field": "linear_velocity"}) == "velocity"
    assert db.expected_group({"type": "actuator"}) == "angular_velocity"
    fpr, tpr = np.asarray(m["roc"]["push"][db.EARLY]["fpr"]), np.asarray(m["roc"]["push"][db.EARLY]["tpr"])
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0)
    assert np.trapz(tpr, fpr) == pytest.approx(m["fault_types"]["push"]["detectors"][db.EARLY]["auroc"], abs=0.02)
    # the paper score is bumped from 16 steps after the onset to 10 past the fault's end: of the 30
    # fault-active steps 14 are bumped (above every negative); aligned to its base (shifted back 16)
    # the bump covers the fault's first 24 steps. AUROC = bumped/30 + (the rest)/30 * P(noise > noise)
    paper_ft = m["fault_types"]["push"]["detectors"][db.PAPER]
    assert 14 / 30 <= paper_ft["auroc"] <= 1.0 and 24 / 30 <= paper_ft["auroc_aligned_to_base"] <= 1.0
    assert paper_ft["auroc_aligned_to_base"] > paper_ft["auroc"]
    targets = db.check_targets(m, suite)
    push = [t for t in targets if t["target"].startswith("push")][0]
    assert push["met"]  # 3/3 within 0.1 s
    auc = [t for t in targets if "AUROC" in t["target"]][0]
    assert auc["met"]


def test_alarm_trace_is_latched_and_skips_unjudged_steps():
    score = np.array([np.nan, 2.0, 2.0, np.nan, 2.0, 0.0, 0.0])
    alarm = db.alarm_trace(score, np.arange(7) / 30.0, DecisionConfig(1.0, 1.0, persistence_steps=3))
    assert alarm.tolist() == [False, False, False, False, True, True, True]


def test_roc_points_agree_with_auroc():
    rng = np.random.default_rng(1)
    neg, pos = rng.normal(0, 1, 3000), rng.normal(1.5, 1, 500)
    fpr, tpr = db.roc_points(neg, pos, max_points=2000)
    assert np.trapz(tpr, fpr) == pytest.approx(auroc(neg, pos), abs=0.01)


# ====================================================================== the command, end to end
def test_evaluate_detectors_on_a_tiny_suite(tmp_path):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = tiny_suite(tmp_path, ckpt, flights=2, holdout_flights=1)
    assert calibrate.main(["--suite", str(suite)]) == 0
    out = tmp_path / "out" / "tiny.json"
    assert db.main(["--suite", str(suite), "--out", str(out), "--workers", "1"]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["metrics"]["scenarios"]) == {"nominal", "push"}
    push = doc["metrics"]["scenarios"]["push"]["detectors"]
    assert set(push) == set(db.REPORTED)
    for det, v in push.items():
        assert v["faulty_flights"] == 2, det
        # both classes present (push-active steps after the warm-up; nominal steps): defined
        assert isinstance(v["auroc"], float) and 0.0 <= v["auroc"] <= 1.0, (det, v["auroc"])
    assert doc["info"]["git_commit"] and doc["info"]["command"].startswith("evaluate_detectors")
    assert doc["info"]["flights"] == 3
    # the thresholds used are those calibrate wrote for this suite (its 2 calibration flights)
    mon = load_monitor_params(yaml.safe_load(suite.read_text())["suite"]["monitor_config"])
    assert mon.calibration.seeds == (200000, 200001)
    early = doc["thresholds"]["early"]
    assert (early["warn_threshold"], early["error_threshold"]) == (mon.decision.warn_threshold,
                                                                   mon.decision.error_threshold)
    det_cal = DetectorCalibration.load(str(tmp_path / "detectors.json"))
    for det in db.REPORTED[1:]:
        assert doc["thresholds"][det]["error_threshold"] == det_cal.detectors[det].error_threshold, det
    assert any(t["target"].startswith("push") for t in doc["targets"])
    md = (tmp_path / "out" / "tiny.md").read_text()
    assert "| ours (early score) |" in md and "## Targets" in md and "## Attribution" in md
    # a result made on a modified tree says so at the top (this test runs on either)
    assert doc["info"]["clean_tree"] == (not doc["info"]["git_commit"].endswith("-dirty"))
    assert ("NOT A COMMITTED RESULT" in md) == (not doc["info"]["clean_tree"])
    figs = tmp_path / "out" / "tiny_figures"
    assert {p.name for p in figs.iterdir()} == {"roc.png", "delays.png", "flight_push.png"}


def test_a_run_with_a_checkpoint_folder_goes_on_where_it_stopped_and_refuses_another_run(tmp_path, monkeypatch):
    from wm_monitor.common import provenance

    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = tiny_suite(tmp_path, ckpt, flights=2, holdout_flights=1)
    assert calibrate.main(["--suite", str(suite)]) == 0
    monkeypatch.setattr(provenance, "git_commit", lambda *a: "c0ffee")  # a clean tree at one commit
    store = tmp_path / "flights"
    args = ["--suite", str(suite), "--workers", "1", "--no-figures", "--checkpoint-dir", str(store)]
    assert db.main(args + ["--out", str(tmp_path / "a.json")]) == 0
    assert len(list((store / "flights").glob("*.pkl"))) == 3

    def must_not_fly(*a):
        raise AssertionError("flew a flight the checkpoint folder holds")

    monkeypatch.setattr(db, "_benchmark_reduce", must_not_fly)
    assert db.main(args + ["--out", str(tmp_path / "b.json")]) == 0
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("a.json", "b.json"))
    assert a["metrics"] == b["metrics"] and a["targets"] == b["targets"]
    assert (a["info"]["resumed_flights"], b["info"]["resumed_flights"]) == (0, 3)
    monkeypatch.setattr(provenance, "git_commit", lambda *a: "c0ffee-dirty")
    with pytest.raises(ValueError, match="uncommitted changes"):
        db.main(args + ["--out", str(tmp_path / "c.json")])
    monkeypatch.setattr(provenance, "git_commit", lambda *a: "beef")
    with pytest.raises(ValueError, match="git_commit: stored 'c0ffee'"):
        db.main(args + ["--out", str(tmp_path / "c.json")])
    monkeypatch.setattr(provenance, "git_commit", lambda *a: "c0ffee")
    cal = tmp_path / "detectors.json"
    cal.write_text(cal.read_text() + "\n")
    with pytest.raises(ValueError, match="detector_calibration: stored"):
        db.main(args + ["--out", str(tmp_path / "c.json")])


def test_uncalibrated_monitor_is_refused(tmp_path):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = tiny_suite(tmp_path, ckpt)
    doc = yaml.safe_load(suite.read_text())
    mon = yaml.safe_load(open(doc["suite"]["monitor_config"]))
    mon["monitor"]["ros__parameters"]["calibration"] = {"calibrated": False}
    mon["monitor"]["ros__parameters"].pop("normaliser", None)
    with open(doc["suite"]["monitor_config"], "w") as fh:
        yaml.safe_dump(mon, fh)
    with pytest.raises(ValueError, match="not calibrated"):
        db.main(["--suite", str(suite), "--out", str(tmp_path / "x.json")])


# ====================================================================== the files the benchmark loads
def _shipped_calibration_suite(tmp_path, scenario_seed_base=400000, error_threshold=None):
    """A suite on copies of the shipped config/monitor.yaml and config/detector_calibration.json."""
    monitor, detectors = tmp_path / "monitor.yaml", tmp_path / "detectors.json"
    shutil.copy(REPO_ROOT / "config" / "monitor.yaml", monitor)
    shutil.copy(REPO_ROOT / "config" / "detector_calibration.json", detectors)
    if error_threshold is not None:
        doc = yaml.safe_load(monitor.read_text())
        doc["monitor"]["ros__parameters"]["decision"]["error_threshold"] = error_threshold
        monitor.write_text(yaml.safe_dump(doc))
    suite = {"suite": {"name": "t", "model": SHIPPED_MODEL, "monitor_config": str(monitor),
                       "detector_calibration": str(detectors)},
             "calibration": {"seed_base": 1, "flights": 1, "holdout_seed_base": 2, "holdout_flights": 1},
             "scenarios": [{"name": "nominal", "episodes": 2, "seed_base": scenario_seed_base}]}
    path = tmp_path / "suite.yaml"
    path.write_text(yaml.safe_dump(suite))
    return load_suite(path)


def test_the_shipped_calibration_files_agree_and_the_shipped_suites_fly_fresh_seeds():
    for path in (DEFAULT_SUITE, LONG_SUITE, QUICK_SUITE):
        suite = load_suite(path)
        db.load_decisions(suite)  # raises on disagreeing thresholds or a reused seed


def test_thresholds_that_differ_between_the_two_files_are_refused(tmp_path):
    shipped = load_monitor_params(str(REPO_ROOT / "config" / "monitor.yaml")).decision.error_threshold
    suite = _shipped_calibration_suite(tmp_path, error_threshold=shipped * 1.001)
    with pytest.raises(SuiteError, match="error_threshold .* differs from the detector calibration"):
        db.load_decisions(suite)


def test_a_scenario_on_a_calibration_seed_is_refused(tmp_path):
    info = DetectorCalibration.load(REPO_ROOT / "config" / "detector_calibration.json").info
    holdout_first = info["holdout_seeds"][0]
    with pytest.raises(SuiteError, match=f"flies seed {holdout_first}, which the detector calibration's holdout_seeds"):
        db.load_decisions(_shipped_calibration_suite(tmp_path, scenario_seed_base=holdout_first))
    monitor_seed = load_monitor_params(str(REPO_ROOT / "config" / "monitor.yaml")).calibration.seeds[5]
    with pytest.raises(SuiteError, match=f"flies seed {monitor_seed}, which monitor.yaml calibration.seeds"):
        db.check_seeds_unused(_shipped_calibration_suite(tmp_path, scenario_seed_base=monitor_seed - 1),
                              [monitor_seed], {})


def test_a_calibration_of_another_model_is_refused():
    info = {"model_provenance": {"git_commit": "abc", "created_utc": "2026-12-12T14:55:16Z"}}
    db.check_same_model({"git_commit": "abc", "created_utc": "2026-12-12T14:55:16Z", "seed": 3}, info)
    with pytest.raises(SuiteError, match="created_utc '2026-12-12T14:55:16Z', this model's '2026-12-16"):
        db.check_same_model({"git_commit": "abc", "created_utc": "2026-12-16T08:00:00Z"}, info)
    db.check_same_model({"git_commit": "x"}, {})  # a calibration that records no model: nothing to compare


def test_the_targets_come_from_the_suite_file_with_intervals_beside_them():
    for path in (DEFAULT_SUITE, LONG_SUITE, QUICK_SUITE):
        assert load_suite(path).targets.push_median_delay_s == 0.2  # stated in every shipped suite
    lo, hi = db.wilson_interval(12, 12, 0.95)
    assert lo == pytest.approx(12 / (12 + 1.959964 ** 2), abs=1e-6) and hi == 1.0
    with pytest.raises(SuiteError, match=r"unknown key\(s\) in config section 'targets'"):
        suite_from_dict({"targets": {"push_rate": 0.9}})
    with pytest.raises(SuiteError, match=r"targets.other_detection_rate must be in \[0, 1\]"):
        suite_from_dict({"targets": {"other_detection_rate": 90}})


def test_a_stricter_suite_target_is_not_met_and_the_auroc_rule_uses_the_bootstrap_interval():
    doc = {"calibration": {"seed_base": 1000, "flights": 1, "holdout_seed_base": 2000},
           "scenarios": [{"name": "nominal", "episodes": 2, "seed_base": 0, "episode_seconds": 10.0},
                         _doc(episodes=3, seed_base=10)["scenarios"][0]]}
    flights = [_flight("nominal", None, 0, noise_seed=k) for k in range(2)]
    flights += [_flight("push", 100, 30, bump={db.EARLY: 1, db.PAPER: 16}, noise_seed=10 + k) for k in range(3)]
    cfg = DecisionConfig(1.0, 1.0, persistence_steps=3)
    decisions = {d: cfg for d in (db.EARLY, db.PAPER, db.ONE_STEP, db.LINEAR, db.ATTITUDE, "attitude_px4")}
    strict = suite_from_dict({**doc, "targets": {"push_median_delay_s": 0.05}})
    m = db.score_flights(flights, decisions, strict)
    push = [t for t in db.check_targets(m, strict) if t["target"].startswith("push")][0]
    assert not push["met"] and "interval" in push["value"]  # median 0.1 s > 0.05 s
    # a baseline whose paired interval lies entirely above ours fails the AUROC target
    m["fault_types"]["push"]["auroc_diff_ci95"] = {db.PAPER: [-0.3, -0.1], db.ONE_STEP: [-0.1, 0.2]}
    auc = [t for t in db.check_targets(m, strict) if "AUROC" in t["target"]][0]
    assert not auc["met"]
    m["fault_types"]["push"]["auroc_diff_ci95"] = {db.PAPER: [-0.1, 0.3]}
    assert [t for t in db.check_targets(m, strict) if "AUROC" in t["target"]][0]["met"]


def test_a_profiled_fault_is_a_type_of_its_own_and_twins_are_flown():
    from wm_monitor.evaluation.detection_suite import scenario_jobs

    doc = _doc(fault={"type": "wind", "force": [0.02, 0, 0], "profile": {"shape": "ramp", "ramp_s": 2.0}},
               twin=True)
    suite = suite_from_dict(doc)
    sc = suite.scenarios[0]
    assert sc.fault_type == "wind_ramp" and suite.fault_types == ["wind_ramp"]
    jobs = scenario_jobs(suite.scenarios)
    twins = [j for j in jobs if j.key == sc.twin_key]
    assert [(j.seed, j.faults) for j in sorted(twins, key=lambda j: j.index)] == [(10, None), (11, None)]
    assert {j.seed for j in jobs if j.key == sc.name} == {10, 11}
    with pytest.raises(SuiteError, match=r"twin: a nominal scenario"):
        suite_from_dict({"scenarios": [{"name": "n", "episodes": 1, "seed_base": 0, "twin": True}]})
    with pytest.raises(SuiteError, match=r"twin must be a bool"):
        suite_from_dict(_doc(twin="yes"))


def test_drift_is_caught_in_time_when_ours_alarms_before_the_vehicle_leaves_its_twin():
    suite = suite_from_dict({"calibration": {"seed_base": 1000, "flights": 1, "holdout_seed_base": 2000},
                             "targets": {"drift_tracking_error_m": 0.2, "drift_detection_rate": 0.5},
                             "scenarios": [{"name": "nominal", "episodes": 1, "seed_base": 0, "episode_seconds": 10.0},
                                           _doc(episodes=2, seed_base=10, twin=True)["scenarios"][0]]})
    steps, onset = 300, 100
    drift = np.zeros((steps, 3))
    drift[onset:, 0] = 0.01 * np.arange(steps - onset)  # 1 cm per step: beyond 0.2 m from step onset + 21
    flights = [_flight("nominal", None, 0)]
    # flight 0: ours alarms 5 steps after the onset (caught); flight 1: 40 steps after (too late)
    for k, lag in enumerate((5, 40)):
        f = _flight("push", onset, 200, bump={db.EARLY: lag, db.PAPER: 100}, noise_seed=3 + k)
        f["index"], f["true_position"] = k, drift + k
        twin = _flight("push/twin", None, 0, noise_seed=7 + k)
        twin["index"], twin["true_position"] = k, np.zeros((steps, 3)) + k
        flights += [f, twin]
    flights[0]["true_position"] = np.zeros((steps, 3))
    cfg = DecisionConfig(1.0, 1.0, persistence_steps=1)
    decisions = {d: cfg for d in (db.EARLY, db.PAPER, db.ONE_STEP, db.LINEAR, db.ATTITUDE, "attitude_px4")}
    m = db.score_flights(flights, decisions, suite)
    drift_row = m["scenarios"]["push"]["drift"]
    ours = drift_row["detectors"][db.EARLY]
    assert ours["flights"] == 2 and ours["caught_in_time"] == 1 and ours["exceeded_limit"] == 2
    assert ours["deviation_at_alarm_median_m"] == pytest.approx((0.05 + 0.40) / 2)
    assert drift_row["detectors"][db.PAPER]["caught_in_time"] == 0
    assert drift_row["detectors"][db.LINEAR]["alarmed_after_onset"] == 0
    target = [t for t in db.check_targets(m, suite) if "fault-free twin" in t["target"]]
    assert len(target) == 1 and target[0]["met"] and target[0]["value"].startswith("1/2")
    md = db.markdown_summary(m, db.check_targets(m, suite), {"suite_name": "t", "command": "c", "git_commit": "g",
                                                              "model": "m", "flights": 5, "flight_hours": 0.1,
                                                              "nominal_flight_hours": 0.1, "wall_s": 1, "workers": "1",
                                                              "grace_s": 1.0}, {}, [])
    assert "fault-free twin: alarmed before the vehicle was 0.2 m from it" in md


def test_the_flights_that_false_stopped_are_named_by_seed():
    """A nominal flight that alarms is listed by its seed (to be flown again), per detector."""
    suite = suite_from_dict({"calibration": {"seed_base": 1000, "flights": 1, "holdout_seed_base": 2000},
                             "scenarios": [{"name": "nominal", "episodes": 3, "seed_base": 0, "episode_seconds": 10.0}]})
    flights = [_flight("nominal", None, 0, noise_seed=k) for k in range(3)]
    flights[1]["scores"][db.EARLY][50:60] += 5.0  # ours alone alarms in the second flight
    cfg = DecisionConfig(1.0, 1.0, persistence_steps=3)
    m = db.score_flights(flights, {db.EARLY: cfg, db.LINEAR: cfg}, suite)
    nominal = m["scenarios"]["nominal"]["detectors"]
    assert nominal[db.EARLY]["false_alarm_seeds"] == [1] and nominal[db.LINEAR]["false_alarm_seeds"] == []
    assert m["overall"][db.EARLY]["false_stops_in_nominal_flights"] == 1
    # and when: the third state of the bump completes the persistence
    assert nominal[db.EARLY]["false_alarm_times_s"] == [[pytest.approx(flights[1]["time"][52])]]
    md = db.markdown_summary(m, [], {"suite_name": "t", "command": "c", "git_commit": "g", "model": "m", "flights": 3,
                                     "flight_hours": 0.1, "nominal_flight_hours": 0.1, "wall_s": 1, "workers": "1",
                                     "grace_s": 1.0}, {}, [])
    assert f"ours (early score): seed 1 at {flights[1]['time'][52]:.2f} s" in md


def test_drift_outcome_counts_a_stop_before_the_onset_as_a_false_stop_not_a_catch():
    from wm_monitor.evaluation.detection_metrics import drift_outcome

    t = np.arange(10) / 10.0
    active = np.arange(10) >= 4
    pos, twin = np.zeros((10, 3)), np.zeros((10, 3))
    pos[4:, 2] = 0.05 * np.arange(1, 7)  # 5 cm per step after the onset: beyond 0.2 m at step 8
    early = drift_outcome(t, pos, twin, np.arange(10) >= 2, active, 0.2)
    assert early.false_stop_before_onset and not early.caught_in_time and early.alarm_time is None
    late = drift_outcome(t, pos, twin, np.arange(10) >= 9, active, 0.2)
    assert late.exceed_time == pytest.approx(0.8) and late.alarm_time == pytest.approx(0.9) and not late.caught_in_time
    at_limit = drift_outcome(t, pos, twin, np.arange(10) >= 8, active, 0.2)
    assert at_limit.caught_in_time and at_limit.deviation_at_alarm_m == pytest.approx(0.25)
    never = drift_outcome(t, np.zeros((10, 3)), twin, np.arange(10) >= 6, active, 0.2)
    assert never.exceed_time is None and never.caught_in_time and never.max_deviation_m == 0.0
    # a crash ends the faulty flight early: scored over the steps both flew
    short = drift_outcome(t, pos[:7], twin, np.zeros(10, bool), active, 0.2)
    assert short.exceed_time is None and short.alarm_time is None and not short.caught_in_time


def test_results_record_paths_inside_the_repository_relative_to_it(tmp_path):
    """A result written in a worktree or a clone names the file every checkout has."""
    from wm_monitor.common.paths import REPO_ROOT, recorded_path

    assert recorded_path("config/monitor.yaml") == "config/monitor.yaml"
    assert recorded_path(REPO_ROOT / "config" / "monitor.yaml") == "config/monitor.yaml"
    assert recorded_path(tmp_path / "own.yaml") == str((tmp_path / "own.yaml").resolve())
