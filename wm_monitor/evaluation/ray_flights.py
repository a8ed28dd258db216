"""Flights on a Ray cluster: ``run_flights(..., ray_address=...)`` (``--ray ADDRESS`` of calibrate,
evaluate_detectors and score_selection), so that a team calibrates on hundreds of flight-hours.

    calibrate --ray auto ...                 # the cluster this machine belongs to (``ray start``)
    calibrate --ray ray://head:10001 ...     # a remote cluster through Ray Client
    calibrate --ray local ...                # a Ray instance started here for this run

Each Ray actor (one CPU) is what a local worker process is: it builds a
:class:`~wm_monitor.evaluation.headless_flight._Worker` once (agent, detectors, sim) and flies
jobs. Results come back in job order, exactly as the local pool returns them (the flights are
deterministic per seed; tested against the in-process path).

What travels: our code and ``config/`` as the job's ``working_dir`` (without the virtual
environment, build outputs, runs and models), and the model file's bytes through the object store
(a path on this machine means nothing on another node). The cluster's nodes need the Python
dependencies of ``requirements-core.txt``.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Callable, List, Optional, Sequence, Tuple

from wm_monitor.common.paths import REPO_ROOT

# not shipped to the cluster: environments, build outputs, results, tests, and the models (sent as bytes)
WORKING_DIR_EXCLUDES = [".git", ".venv", "build", "install", "log", "runs", "models", "docs", "test", "benchmarks",
                        "**/__pycache__", "*.mcap", "*.pt"]
RAY_PIN = "ray==2.60.0"  # = requirements-core.txt


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RuntimeError(f"--ray needs the ray package: pip install {RAY_PIN}") from None
    return ray


def _shipped_setup(setup: Any, model_bytes: bytes, vehicle: Optional[Tuple[str, bytes]]) -> Any:
    """``setup`` with the model (and a vehicle file given as a path) written to this node's disk."""
    import dataclasses

    folder = Path(tempfile.mkdtemp(prefix="wm_monitor_ray_"))
    model = folder / "model.pt"
    model.write_bytes(model_bytes)
    changes = {"model": str(model)}
    if vehicle is not None:
        name, data = vehicle
        path = folder / name
        path.write_bytes(data)
        changes["vehicle_file"] = str(path)
    return dataclasses.replace(setup, **changes)


def _vehicle_payload(vehicle_file: str) -> Optional[Tuple[str, bytes]]:
    """A vehicle file given as a path travels as bytes; a shipped name (in config/) or "" does not."""
    if not vehicle_file:
        return None
    from sim_bridge.airframe import NAME_PATTERN

    if NAME_PATTERN.match(vehicle_file):
        return None
    path = Path(vehicle_file).expanduser()
    return path.name, path.read_bytes()


def add_ray_argument(parser: Any) -> None:
    """The ``--ray ADDRESS`` option of the flight-flying commands (one definition)."""
    parser.add_argument("--ray", metavar="ADDRESS",
                        help="fly on a Ray cluster instead of local worker processes: 'auto' (the cluster of "
                             "this machine, `ray start`), ray://HOST:PORT (Ray Client), or 'local' (start one "
                             "here); --workers then counts actors (default: one per CPU of the cluster)")


def flight_workers(workers: Optional[int], suite_workers: int, ray_address: Optional[str]) -> Optional[int]:
    """Workers to fly with: as given; else the suite's locally, or every CPU of a Ray cluster (None)."""
    if workers is not None:
        return int(workers)
    return None if ray_address else suite_workers


def workers_label(workers: Optional[int], ray_address: Optional[str]) -> str:
    """How the flights are flown, for logs and reports."""
    if ray_address:
        return f"Ray cluster {ray_address!r}, " + ("one actor per CPU" if workers is None else f"{workers} actors")
    return f"{workers} workers"


def run_flights_on_ray(setup: Any, jobs: Sequence[Any], reduce_fn: Callable, address: str,
                       workers: Optional[int] = None, progress: Optional[Callable[[int, int], None]] = None,
                       on_result: Optional[Callable[[int, Any], None]] = None) -> List[Any]:
    """Fly ``jobs`` on the Ray cluster at ``address`` ("local" starts one here); returns
    ``reduce_fn(record, job, worker)`` per job, in job order. ``workers``: actors to start (one
    CPU each; default: every CPU of the cluster). ``on_result(k, result)`` is called as each job
    comes back (run_flights keeps its flight store with it)."""
    ray = _ray()
    from ray.util import ActorPool

    from wm_monitor.evaluation.headless_flight import _Worker

    if not address:
        raise ValueError("ray address must not be empty (use 'local', 'auto' or ray://HOST:PORT)")
    model_bytes = Path(setup.model).read_bytes()
    vehicle = _vehicle_payload(setup.vehicle_file)
    started = not ray.is_initialized()
    if started:
        runtime_env = {"working_dir": str(REPO_ROOT), "excludes": WORKING_DIR_EXCLUDES,
                       "env_vars": {"OMP_NUM_THREADS": "1"}}
        ray.init(address=None if address == "local" else address, runtime_env=runtime_env,
                 include_dashboard=False, log_to_driver=False,
                 **({"num_cpus": workers or os.cpu_count()} if address == "local" else {}))
    try:
        cpus = int(ray.cluster_resources().get("CPU", 1))
        n = max(1, min(workers or cpus, len(jobs)))

        @ray.remote(num_cpus=1)
        class FlightActor:
            """A local worker process's state, on a cluster node."""

            def __init__(self, model_ref: Any, vehicle_data: Optional[Tuple[str, bytes]]) -> None:
                # the object store hands a top-level ObjectRef argument over as its value
                self.worker = _Worker(_shipped_setup(setup, model_ref, vehicle_data))

            def fly(self, k: int, job: Any) -> Tuple[int, Any]:
                return k, reduce_fn(self.worker.fly(job), job, self.worker)

        model_ref = ray.put(model_bytes)
        pool = ActorPool([FlightActor.remote(model_ref, vehicle) for _ in range(n)])
        results: List[Any] = [None] * len(jobs)
        done = 0
        for k, res in pool.map_unordered(lambda actor, item: actor.fly.remote(*item), list(enumerate(jobs))):
            results[k] = res
            done += 1
            if on_result:
                on_result(k, res)
            if progress:
                progress(done, len(jobs))
        return results
    finally:
        if started:
            ray.shutdown()


__all__ = ["RAY_PIN", "WORKING_DIR_EXCLUDES", "add_ray_argument", "flight_workers", "run_flights_on_ray",
           "workers_label"]
