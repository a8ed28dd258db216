"""Flights on a Ray cluster (``--ray``): a local Ray instance flies the same flights, in job order,
as this process does; the model travels as bytes; the options resolve as documented."""
from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from headless_helpers import hovering_checkpoint
from wm_monitor.evaluation.flight_store import FlightStore
from wm_monitor.evaluation.headless_flight import ATTITUDE, EARLY, PAPER, FlightJob, WorkerSetup, run_flights
from wm_monitor.evaluation.ray_flights import flight_workers, workers_label
from wm_monitor.monitor.error_tracker import TrackerConfig
from wm_monitor.tools.calibrate import _calibration_reduce

ray = pytest.importorskip("ray")

GROUPS = ("position", "velocity", "acceleration", "angular_velocity")
PUSH = ({"type": "push", "start": 0.6, "duration": 0.1, "delta_v": [0.8, 0.6, 0.0]},)


def test_a_local_ray_instance_flies_what_this_process_flies(tmp_path):
    ckpt = hovering_checkpoint(tmp_path / "here" / "hover.pt")
    setup = WorkerSetup(model=str(ckpt), monitored_groups=GROUPS, tracker_config=TrackerConfig(warmup_steps=4),
                        detectors=(EARLY, PAPER, ATTITUDE), vehicle_file="quad_600g")
    jobs = [FlightJob("calibration", 0, 11, None, 1.0), FlightJob("holdout", 0, 12, PUSH, 1.2),
            FlightJob("calibration", 1, 13, None, 0.8)]
    here = run_flights(setup, jobs, _calibration_reduce, workers=1)
    # a flight store that holds job 1 already: the cluster flies jobs 0 and 2, and they land in the store
    store = FlightStore(tmp_path / "store", {"git_commit": "c0ffee"}, jobs, "calibrate._calibration_reduce")
    store.save(1, here[1])
    # the model is read once on this side and shipped as bytes: the path need not exist over there
    done = []
    there = run_flights(dataclasses.replace(setup, model=str(ckpt)), jobs, _calibration_reduce, workers=2,
                        progress=lambda d, t: done.append((d, t)), ray_address="local", store=store)
    assert not ray.is_initialized()  # the instance it started is shut down
    assert [d for d, _ in done] == [2, 3] and done[-1] == (3, 3)
    assert store.finished() == [0, 1, 2]
    np.testing.assert_array_equal(store.load()[2]["obs"], there[2]["obs"])
    assert [r["seed"] for r in there] == [11, 12, 13]  # job order, whatever order they finished in
    for a, b in zip(here, there):
        assert a["key"] == b["key"] and a["termination"] == b["termination"]
        np.testing.assert_array_equal(a["obs"], b["obs"])
        np.testing.assert_array_equal(a["actions"], b["actions"])
        np.testing.assert_allclose(a["abs_errors"], b["abs_errors"], rtol=1e-6, equal_nan=True)
        np.testing.assert_allclose(a[PAPER], b[PAPER], rtol=1e-6, equal_nan=True)


def test_a_vehicle_file_given_as_a_path_travels_too(tmp_path):
    from sim_bridge.airframe import resolve_vehicle_file
    from wm_monitor.evaluation.ray_flights import _shipped_setup, _vehicle_payload

    own = tmp_path / "my_quad.yaml"
    shutil.copy(resolve_vehicle_file("quad_600g"), own)
    assert _vehicle_payload("") is None and _vehicle_payload("quad_600g") is None  # in config/ over there
    name, data = _vehicle_payload(str(own))
    assert name == "my_quad.yaml" and data == own.read_bytes()
    shipped = _shipped_setup(WorkerSetup(model="gone.pt", monitored_groups=GROUPS, vehicle_file=str(own)),
                             b"model bytes", (name, data))
    assert open(shipped.model, "rb").read() == b"model bytes"
    assert open(shipped.vehicle_file, "rb").read() == data and shipped.vehicle_file != str(own)


def test_worker_options():
    assert flight_workers(None, 2, None) == 2          # the suite's, locally
    assert flight_workers(None, 2, "auto") is None      # every CPU of the cluster
    assert flight_workers(8, 2, "auto") == 8
    assert workers_label(2, None) == "2 workers"
    assert workers_label(None, "auto") == "Ray cluster 'auto', one actor per CPU"
    with pytest.raises(ValueError, match="workers must be given"):
        run_flights(WorkerSetup(model="x", monitored_groups=GROUPS), [], lambda *a: None, workers=None)
