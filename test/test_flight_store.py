"""The flight store: a run stopped part way flies only what it lacks, with the same results as one
uninterrupted run; a folder of another run is refused, never mixed in."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from headless_helpers import hovering_checkpoint
from wm_monitor.evaluation.flight_store import FLIGHTS, FlightStore, resumed_count
from wm_monitor.evaluation.headless_flight import EARLY, FlightJob, WorkerSetup, run_flights
from wm_monitor.monitor.error_tracker import TrackerConfig

GROUPS = ("position", "velocity", "acceleration", "angular_velocity")
PUSH = ({"type": "push", "start": 0.5, "duration": 0.1, "delta_v": [0.8, 0.6, 0.0]},)
JOBS = [FlightJob("nominal", 0, 21, None, 0.8), FlightJob("push", 0, 22, PUSH, 0.8),
        FlightJob("push", 1, 23, PUSH, 0.8)]
FINGERPRINT = {"git_commit": "abc", "model": "0" * 64}
FLOWN: list = []  # seeds the reduce below saw, in this process (workers=1)


def _reduce(record, job, worker):
    FLOWN.append(job.seed)
    return {"seed": job.seed, "score": record.scores[EARLY], "obs": record.obs}


def _must_not_fly(record, job, worker):
    raise AssertionError(f"flew job {job.key}/{job.index} although the store holds it")


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    ckpt = hovering_checkpoint(tmp_path_factory.mktemp("ckpt") / "hover.pt")
    return WorkerSetup(model=str(ckpt), monitored_groups=GROUPS, tracker_config=TrackerConfig(warmup_steps=4))


def _store(root, fingerprint=FINGERPRINT, jobs=JOBS, **kw):
    return FlightStore(root, fingerprint, jobs, "test._reduce", **kw)


def test_a_stopped_run_flies_only_the_missing_flights_and_gives_the_uninterrupted_result(setup, tmp_path):
    whole = run_flights(setup, JOBS, _reduce, workers=1)
    FLOWN.clear()
    first = run_flights(setup, JOBS, _reduce, workers=1, store=_store(tmp_path))
    assert FLOWN == [21, 22, 23]
    # the machine stopped while job 1 was in flight: its file never became whole
    (tmp_path / FLIGHTS / "000001.pkl").unlink()
    (tmp_path / FLIGHTS / "000001.pkl.tmp").write_bytes(b"half a pickle")
    FLOWN.clear()
    resumed = run_flights(setup, JOBS, _reduce, workers=1, store=_store(tmp_path))
    assert FLOWN == [22]
    for a, b, c in zip(whole, first, resumed):
        assert a["seed"] == b["seed"] == c["seed"]
        np.testing.assert_array_equal(a["obs"], c["obs"])
        np.testing.assert_allclose(a["score"], c["score"], rtol=1e-6, equal_nan=True)
    done = run_flights(setup, JOBS, _must_not_fly, workers=1, store=_store(tmp_path))
    assert [r["seed"] for r in done] == [21, 22, 23]


def test_progress_counts_the_stored_flights(setup, tmp_path):
    _store(tmp_path, jobs=JOBS[:2]).save(0, {"seed": 21})
    seen = []
    out = run_flights(setup, JOBS[:2], _reduce, workers=1, progress=lambda d, t: seen.append((d, t)),
                      store=_store(tmp_path, jobs=JOBS[:2]))
    assert seen == [(2, 2)]  # one flown, after the one the store held
    assert [r["seed"] for r in out] == [21, 22]


def test_another_runs_folder_is_refused_with_what_differs(tmp_path):
    _store(tmp_path)
    with pytest.raises(ValueError, match="git_commit: stored 'abc', this run 'def'"):
        _store(tmp_path, fingerprint={**FINGERPRINT, "git_commit": "def"})
    with pytest.raises(ValueError, match="model"):
        _store(tmp_path, fingerprint={"git_commit": "abc"})
    other_seed = [JOBS[0], dataclasses.replace(JOBS[1], seed=99), JOBS[2]]
    with pytest.raises(ValueError, match="first difference at job 1"):
        _store(tmp_path, jobs=other_seed)
    with pytest.raises(ValueError, match="jobs: 3 stored, 2 in this run"):
        _store(tmp_path, jobs=JOBS[:2])
    with pytest.raises(ValueError, match="reduce"):
        FlightStore(tmp_path, FINGERPRINT, JOBS, "another_reduce")
    _store(tmp_path)  # the same run opens it again


def test_a_run_that_may_not_resume_can_start_a_store_but_not_open_one(tmp_path):
    _store(tmp_path / "new", resume_refused="the tree has uncommitted changes")
    with pytest.raises(ValueError, match="holds a started run, and the tree has uncommitted changes"):
        _store(tmp_path / "new", resume_refused="the tree has uncommitted changes")


def test_a_store_of_other_jobs_than_the_run_is_refused(setup, tmp_path):
    with pytest.raises(ValueError, match="holds 2 jobs, this run 3"):
        run_flights(setup, JOBS, _reduce, workers=1, store=_store(tmp_path, jobs=JOBS[:2]))
    with pytest.raises(IndexError, match="job index 3"):
        _store(tmp_path / "x").save(3, {})


def test_a_manifest_that_is_not_json_is_named(tmp_path):
    _store(tmp_path)
    (tmp_path / "manifest.json").write_text("{half", encoding="utf-8")
    with pytest.raises(ValueError, match="manifest.json is not JSON"):
        _store(tmp_path)


def test_resumed_count_says_what_the_store_already_holds(tmp_path):
    assert resumed_count(None) == (0, "")
    store = _store(tmp_path)
    assert resumed_count(store) == (0, f", 0 already flown in {tmp_path}")
    store.save(0, {"seed": 21})
    store.save(2, {"seed": 23})
    assert resumed_count(_store(tmp_path)) == (2, f", 2 already flown in {tmp_path}")
