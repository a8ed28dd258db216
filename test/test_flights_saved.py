"""flights_saved: the crashing flights flown again with each detector's stop in the loop."""
from __future__ import annotations

import json

import pytest
import yaml

from headless_helpers import hovering_checkpoint, tiny_suite
from wm_monitor.evaluation import flights_saved as fs
from wm_monitor.evaluation.detection_benchmark import REPORTED
from wm_monitor.tools import calibrate


def test_summary_counts_saved_flights_and_lead_times():
    crashes = [{"key": "a", "index": 0, "seed": 1, "end_time_s": 10.0},
               {"key": "a", "index": 1, "seed": 2, "end_time_s": 8.0}]
    flown = {"early": [{"key": "a", "index": 0, "landed": True, "termination": None, "trip_time_s": 7.5},
                       {"key": "a", "index": 1, "landed": False, "termination": "crash", "trip_time_s": 7.9}],
             "linear": [{"key": "a", "index": 0, "landed": False, "termination": "crash", "trip_time_s": None},
                        {"key": "a", "index": 1, "landed": False, "termination": "crash", "trip_time_s": 9.0}]}
    s = fs.summarise_saved(crashes, flown)
    ours = s["detectors"]["early"]
    assert (ours["saved"], ours["flights"], ours["saved_fraction"]) == (1, 2, 0.5)
    assert ours["lead_time_median_s"] == pytest.approx((2.5 + 0.1) / 2) and ours["lead_time_min_s"] == pytest.approx(0.1)
    assert s["detectors"]["linear"]["not_stopped_before_the_crash"] == 2  # no trip; a trip after the crash time
    assert s["detectors"]["linear"]["lead_time_median_s"] is None
    assert s["scenarios"]["a"] == {"crashing": 2, "saved": {"early": 1, "linear": 0}}


def test_flights_saved_end_to_end_on_a_tiny_suite(tmp_path):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = tiny_suite(tmp_path, ckpt, flights=2, holdout_flights=1)
    doc = yaml.safe_load(suite.read_text())
    # a motor nearly out: the hovering agent flips and the flight ends early
    doc["scenarios"].append({"name": "motor_out", "fault": {"type": "actuator", "motor": 0, "factor": 0.05},
                             "start": 1.0, "episodes": 1, "seed_base": 420000, "episode_seconds": 3.0})
    suite.write_text(yaml.safe_dump(doc))
    assert calibrate.main(["--suite", str(suite)]) == 0
    out = tmp_path / "saved.json"
    assert fs.main(["--suite", str(suite), "--out", str(out), "--workers", "1"]) == 0
    res = json.loads(out.read_text())
    crashes = res["crashes"]
    assert any(c["key"] == "motor_out" for c in crashes) and all(c["termination"] for c in crashes)
    assert set(res["flights"]) == set(REPORTED)
    for det, rows in res["flights"].items():
        assert [(r["key"], r["index"]) for r in rows] == [(c["key"], c["index"]) for c in crashes], det
        for r in rows:  # a landing that touched down did not also end in a termination
            assert not (r["landed"] and r["termination"]), (det, r)
    assert res["summary"]["crashing_flights"] == len(crashes)
    md = out.with_suffix(".md").read_text()
    assert "| ours (early score) |" in md and "motor_out" in md


def test_crashes_read_from_a_benchmark_must_be_this_suites_flights(tmp_path):
    from wm_monitor.evaluation.detection_suite import load_suite

    suite_file = tiny_suite(tmp_path, hovering_checkpoint(tmp_path / "hover.pt"), flights=2, holdout_flights=1)
    suite = load_suite(str(suite_file))
    sc = suite.faulty[0]
    crash = {"index": 0, "seed": sc.seeds[0], "termination": "crash", "end_time_s": 2.0}
    bench = {"metrics": {"scenarios": {s.name: {"terminated_flights": []} for s in suite.faulty}}}
    bench["metrics"]["scenarios"][sc.name]["terminated_flights"] = [crash]
    assert fs.crashing_flights(suite, bench, None, None, None) == [dict(crash, key=sc.name)]
    bench["metrics"]["scenarios"][sc.name]["terminated_flights"] = [dict(crash, seed=sc.seeds[0] + 1)]
    with pytest.raises(ValueError, match="not this suite's"):
        fs.crashing_flights(suite, bench, None, None, None)
