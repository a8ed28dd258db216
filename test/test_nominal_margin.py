"""nominal_margin: a stored run's nominal peaks against the thresholds and the calibration's tail."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping

import numpy as np
import pytest

from wm_monitor.common.provenance import file_sha256
from wm_monitor.evaluation.detection_benchmark import alarm_trace
from wm_monitor.evaluation.detection_suite import LONG_SUITE, load_suite, repo_path
from wm_monitor.evaluation.flight_store import FlightStore, read_store
from wm_monitor.evaluation.nominal_margin import (MAX_TAIL_LEVELS, NominalFlight, detector_margin,
                                                  load_nominal_flights, main, tail_levels)
from wm_monitor.monitor.calibration import TailFit
from wm_monitor.monitor.error_tracker import DecisionConfig
from wm_monitor.monitor.params import load_monitor_params

SCORES = ("early", "one_step", "paper_horizon", "linear", "attitude_limit")
HZ = 30.0


@dataclass(frozen=True)
class Job:
    key: str
    index: int
    seed: int


def _flight(key: str, index: int, seed: int, rng: np.random.Generator, steps: int = 300) -> Dict[str, object]:
    time = np.arange(steps) / HZ
    scores = {}
    for name in SCORES:
        s = np.abs(rng.normal(1.0, 0.6, steps))
        s[:16] = np.nan  # the warm-up: not judged
        scores[name] = s
    return {"key": key, "index": index, "seed": seed, "time": time, "scores": scores}


def _store(root: Path, fingerprint: Mapping[str, str], flights: List[Dict[str, object]]) -> Path:
    jobs = [Job(str(f["key"]), int(f["index"]), int(f["seed"])) for f in flights]
    store = FlightStore(root, fingerprint, jobs, "test_reduce")
    for k, f in enumerate(flights):
        store.save(k, f)
    return root


def test_over_error_is_exactly_the_decisions_trips() -> None:
    """A flight counts over ERROR exactly when the benchmark's Decision trips on it."""
    rng = np.random.default_rng(0)
    flights = [NominalFlight(i, np.arange(300) / HZ, {"early": np.asarray(_flight("n", i, i, rng)["scores"]["early"])})
               for i in range(60)]
    for error, k in ((2.2, 3), (2.6, 3), (2.0, 10), (3.0, 1)):
        cfg = DecisionConfig(warn_threshold=error / 2, error_threshold=error, persistence_steps=k)
        row = detector_margin(flights, "early", cfg, tail=None)
        trips = sum(bool(alarm_trace(f.scores["early"], f.time, cfg)[-1]) for f in flights)
        assert row["flights_over_error"] == trips
        assert (row["margin"] > 1.0) == (trips == 0)
        assert row["hours"] == pytest.approx(60 * (299 / HZ) / 3600.0)


def test_tail_levels_and_prediction() -> None:
    tail = TailFit(u=2.0, beta=0.25, n_over=100, hours=10.0)
    assert tail_levels(tail, 3.1) == pytest.approx([2.0, 2.25, 2.5, 2.75, 3.0, 3.1])
    assert tail_levels(tail, 1.5) == [1.5]
    assert len(tail_levels(tail, 100.0)) == MAX_TAIL_LEVELS + 1
    t = np.arange(1801) / HZ
    flights = [NominalFlight(i, t, {"s": np.full(1801, 2.1 + 0.01 * i)}) for i in range(50)]  # peaks 2.10..2.59
    row = detector_margin(flights, "s", DecisionConfig(1.0, 3.1, 3), tail)
    levels = row["tail"]["levels"]
    assert [lv["observed"] for lv in levels] == [50, 34, 9, 0, 0, 0]
    assert levels[0]["predicted"] == pytest.approx(100 / 10.0 * 50 * 60 / 3600.0)  # rate at u x these hours
    lo, hi = levels[0]["observed_interval"]
    assert lo < 50 < hi and levels[-1]["observed_interval"][0] == 0.0
    assert row["peak_max"] == pytest.approx(2.59) and row["peak_max_seed"] == 49
    assert row["margin"] == pytest.approx(3.1 / 2.59)


def test_parts_join_and_refusals(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    fp = {"git_commit": "abc", "suite": "s1"}
    a = _store(tmp_path / "a", fp, [_flight("nominal", i, 100 + i, rng) for i in range(3)])
    # a second part numbers its own slice from 0; the flights are told apart by (key, index)
    b = _store(tmp_path / "b", fp, [_flight("nominal", 3, 103, rng), _flight("push_1.0", 0, 900, rng)])
    got_fp, flights = load_nominal_flights([a, b], ["nominal"], {"suite": "s1"})
    assert got_fp == fp and [f.seed for f in flights] == [100, 101, 102, 103]  # the push flight is not nominal
    with pytest.raises(ValueError, match="another suite"):
        load_nominal_flights([a], ["nominal"], {"suite": "s2"})
    c = _store(tmp_path / "c", {"git_commit": "def", "suite": "s1"}, [_flight("nominal", 4, 104, rng)])
    with pytest.raises(ValueError, match="another run.*git_commit"):
        load_nominal_flights([a, c], ["nominal"], {})
    with pytest.raises(ValueError, match="counted twice"):
        load_nominal_flights([a, a], ["nominal"], {})
    with pytest.raises(ValueError, match="not a --checkpoint-dir"):
        read_store(tmp_path / "missing")


def test_command_on_a_store_of_the_shipped_inputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The command reads the suite's thresholds and refuses a store flown with other inputs."""
    suite = load_suite(LONG_SUITE)
    st = suite.settings
    inputs = {"suite": suite.path, "model": repo_path(st.model), "baselines_config": repo_path(st.baselines_config),
              "monitor_config": repo_path(st.monitor_config), "detector_calibration": repo_path(st.detector_calibration)}
    fp = {"git_commit": "abc", **{k: file_sha256(p) for k, p in inputs.items()}}
    rng = np.random.default_rng(2)
    store = _store(tmp_path / "run", fp, [_flight("nominal", i, 5900000 + i, rng) for i in range(5)])
    out = tmp_path / "margin.json"
    md = tmp_path / "margin.md"
    assert main([str(store), "--suite", str(LONG_SUITE), "--json", str(out), "--md", str(md)]) == 0
    assert md.read_text().startswith("5 nominal flights")
    result = json.loads(out.read_text())
    assert result["flights"] == 5 and set(result["detectors"]) >= {"early", "linear", "attitude_px4"}
    early = result["detectors"]["early"]
    assert early["error_threshold"] == load_monitor_params(str(inputs["monitor_config"])).decision.error_threshold
    assert "tail" in early and "tail" not in result["detectors"]["attitude_px4"]  # PX4's limit is not calibrated
    assert "ours (early score)" in capsys.readouterr().out
    bad = _store(tmp_path / "other", {**fp, "monitor_config": "0" * 64}, [_flight("nominal", 0, 5900000, rng)])
    with pytest.raises(SystemExit):
        main([str(bad), "--suite", str(LONG_SUITE)])
    assert "another monitor_config" in capsys.readouterr().err



def test_when_the_peaks_came() -> None:
    t = np.arange(1801) / HZ
    flights = []
    for i, at in enumerate((10, 20, 100, 900)):  # states: 0.33 s, 0.67 s, 3.3 s, 30 s
        s = np.full(1801, 1.0)
        s[at - 2:at + 1] = 5.0 + i  # a 3-state run ending at state `at`
        flights.append(NominalFlight(i, t, {"s": s}))
    row = detector_margin(flights, "s", DecisionConfig(1.0, 9.0, 3), tail=None)
    assert row["peaks_in_first_s"] == {"1.0": 2, "5.0": 3}
    assert [p["seed"] for p in row["top_peaks"]] == [3, 2, 1, 0]
    assert row["peak_max_time_s"] == pytest.approx(30.0) and row["peak_time_median_s"] == pytest.approx((20 + 100) / 60)
