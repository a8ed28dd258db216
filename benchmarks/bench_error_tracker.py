"""Monitor logic speed: the error trackers' cost per state, as ``MonitorRuntime`` drives them.

The monitor must keep up with 30 Hz (33 ms per state) with room for DDS and the node; issue 14's
odom -> ``/anomaly_score`` budget (p50 <= 1.5 ms) leaves the trackers well under 1 ms per state.

    source activate.bash
    taskset -c 0 python benchmarks/bench_error_tracker.py --steps 3000 [--json runs/tracker.json]

Per state, in the runtime's order, it times each call with the thread's CPU time
(``time.thread_time_ns``: what a loaded, shared machine does not inflate by preemption) and wall
time, and prints p50/p99 of:

    monitor.add_observation   the state tracker: early score of x_t, horizon errors completed by it
    reward.add_observation    the 1-variable reward tracker (eq. 2): the reward r_t
    monitor.add_prediction    prediction P_t (n x m) stored
    reward.add_prediction     reward prediction (n x 1) stored
    consistency.update        the kinematic consistency term's residuals (when config/monitor.yaml has one)
    decision.update           the stop decision
    state                     all of them: the monitor logic's cost per state

Two setups: ``shipped`` is exactly the runtime's (config/monitor.yaml: 12 monitored variables,
per-(row, variable) normaliser, ``max_prediction_age`` 1, and the reward tracker
``MonitorRuntime`` builds); ``generic`` is the earlier benchmark's tracker (26-dim observation, 12
monitored, every row in the early score, rewards passed to the state tracker, no reward tracker).
Both run on the same synthetic stream: truth plus noise, every state and prediction on time.
A fixed reference workload (400 256x256 float32 GEMVs, numpy) is timed in the same run; the ratio
state CPU p50 / reference CPU p50 compares across machines. ``--json`` writes everything.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from wm_monitor.monitor.error_tracker import (Decision, DecisionConfig, ErrorTracker, Normaliser,  # noqa: E402
                                              TrackerConfig, score_error_trace)
from wm_monitor.monitor.params import load_monitor_params  # noqa: E402
from wm_monitor.runtime.monitor import MonitorRuntime  # noqa: E402

from machine_jitter import reference_workload  # noqa: E402

TARGET_MS_PER_STATE = 1.0
OBS_DIM = 26        # observation contract (generic setup): 3+3+3+3+4+4+3+3
MONITORED = 12      # position, velocity, acceleration, angular_velocity
CALLS = ("monitor.add_observation", "reward.add_observation", "monitor.add_prediction",
         "reward.add_prediction", "decision.update")


def _stats(cpu_ns: List[int], wall_ns: List[int]) -> Dict[str, float]:
    cpu = np.asarray(cpu_ns, dtype=np.float64) * 1e-3
    wall = np.asarray(wall_ns, dtype=np.float64) * 1e-3
    return {"cpu_p50_us": float(np.percentile(cpu, 50)), "cpu_p99_us": float(np.percentile(cpu, 99)),
            "wall_p50_us": float(np.percentile(wall, 50)), "wall_p99_us": float(np.percentile(wall, 99))}


def _stream(steps: int, n: int, dim: int, seed: int):
    """Truth trajectory, noisy states, noisy predictions of the next n states, rewards."""
    rng = np.random.default_rng(seed)
    truth = np.cumsum(rng.normal(0.0, 0.05, size=(steps + n + 1, dim)), axis=0)
    obs = truth[:steps] + rng.normal(0.0, 0.01, size=(steps, dim))
    rows = np.arange(steps)[:, None] + np.arange(1, n + 1)[None, :]
    preds = truth[rows] + rng.normal(0.0, 0.02, size=(steps, n, dim))
    reward_truth = np.sin(np.arange(steps + n + 1) * 0.01)
    rewards = reward_truth[:steps]
    reward_preds = reward_truth[rows] + rng.normal(0.0, 0.01, size=(steps, n))
    return obs, preds, rewards, reward_preds


def _timed(calls: Dict[str, Callable[[int], object]], steps: int) -> Dict[str, Dict[str, float]]:
    cpu: Dict[str, List[int]] = {name: [] for name in calls}
    wall: Dict[str, List[int]] = {name: [] for name in calls}
    cpu_state: List[int] = []
    wall_state: List[int] = []
    thread_ns, perf_ns = time.thread_time_ns, time.perf_counter_ns
    for t in range(steps):
        state_c, state_w = 0, 0
        for name, call in calls.items():
            c0, w0 = thread_ns(), perf_ns()
            call(t)
            dc, dw = thread_ns() - c0, perf_ns() - w0
            cpu[name].append(dc)
            wall[name].append(dw)
            state_c += dc
            state_w += dw
        cpu_state.append(state_c)
        wall_state.append(state_w)
    out = {name: _stats(cpu[name], wall[name]) for name in calls}
    out["state"] = _stats(cpu_state, wall_state)
    return out


def bench_shipped(steps: int, config: str, seed: int) -> Dict[str, Dict[str, float]]:
    """The runtime's two trackers and decision, built by MonitorRuntime from config/monitor.yaml."""
    runtime = MonitorRuntime(load_monitor_params(config))
    tracker, reward_tracker, decision = runtime.tracker, runtime.reward_tracker, runtime.decision
    n, m = runtime.horizon, len(runtime.names)
    obs, preds, rewards, reward_preds = _stream(steps, n, m, seed)
    last = {}

    def observe(t: int) -> None:
        last["upd"] = tracker.add_observation(t, obs[t])

    calls: Dict[str, Callable[[int], object]] = {
        "monitor.add_observation": observe,
        "reward.add_observation": lambda t: reward_tracker.add_observation(t, np.array([rewards[t]])),
        "monitor.add_prediction": lambda t: tracker.add_prediction(t, preds[t]),
        "reward.add_prediction": lambda t: reward_tracker.add_prediction(t, reward_preds[t][:, None]),
        "decision.update": lambda t: decision.update(last["upd"].smoothed, t / 30.0, t),
    }
    # the calls in MonitorRuntime's order: state judged (and its consistency residuals), then its
    # decision, reward, prediction
    order = ("monitor.add_observation", "decision.update", "reward.add_observation",
             "monitor.add_prediction", "reward.add_prediction")
    if runtime.consistency is not None:
        # the runtime feeds it the layout's state vector; here the monitored columns are that vector
        consistency = runtime.consistency
        calls["consistency.update"] = lambda t: consistency.update(t, obs[t])
        order = order[:1] + ("consistency.update",) + order[1:]
    return _timed({name: calls[name] for name in order}, steps)


def bench_generic(steps: int, n: int, seed: int) -> Dict[str, Dict[str, float]]:
    """The earlier benchmark's tracker: every row in the early score, rewards in the state tracker."""
    names = [f"v{i}" for i in range(MONITORED)]
    nz = Normaliser(tuple(names), np.full((n, MONITORED), 0.1), np.full((n, MONITORED), 0.05))
    tracker = ErrorTracker(range(MONITORED), names, TrackerConfig(horizon=n), nz)
    decision = Decision(DecisionConfig(warn_threshold=3.0, error_threshold=5.0))
    obs, preds, rewards, reward_preds = _stream(steps, n, OBS_DIM, seed)
    last = {}
    errors: List[np.ndarray] = []

    def observe(t: int) -> None:
        last["upd"] = upd = tracker.add_observation(t, obs[t], float(rewards[t]))
        errors.append(upd.abs_errors)

    calls: Dict[str, Callable[[int], object]] = {
        "monitor.add_observation": observe,
        "decision.update": lambda t: decision.update(last["upd"].smoothed, t / 30.0, t),
        "monitor.add_prediction": lambda t: tracker.add_prediction(t, preds[t], reward_preds[t]),
    }
    out = _timed(calls, steps)
    c0 = time.thread_time_ns()
    score_error_trace(np.stack(errors), nz, tracker.config)
    out["offline_rescoring_per_state"] = {"cpu_p50_us": (time.thread_time_ns() - c0) * 1e-3 / steps}
    return out


def _print(title: str, res: Dict[str, Dict[str, float]], ref_ms: float) -> None:
    print(title)
    for name, s in res.items():
        if "cpu_p99_us" not in s:
            print(f"  {name:26s} cpu {s['cpu_p50_us']:8.1f} us (mean)")
            continue
        print(f"  {name:26s} cpu p50 {s['cpu_p50_us']:8.1f} us  p99 {s['cpu_p99_us']:8.1f} us   "
              f"wall p50 {s['wall_p50_us']:8.1f} us  p99 {s['wall_p99_us']:8.1f} us")
    state = res["state"]
    print(f"  state cpu p50 / reference cpu p50 = {state['cpu_p50_us'] * 1e-3 / ref_ms:.4f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--horizon", type=int, default=16, help="horizon of the generic setup")
    ap.add_argument("--config", default=os.path.join(REPO, "config", "monitor.yaml"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default="", help="write the figures to this file")
    args = ap.parse_args()
    ref = reference_workload()
    shipped = bench_shipped(args.steps, args.config, args.seed)
    generic = bench_generic(args.steps, args.horizon, args.seed)
    ref_after = reference_workload()
    ref_ms = 0.5 * (ref["cpu_p50_ms"] + ref_after["cpu_p50_ms"])
    print(f"reference workload (400 GEMV 256x256 fp32, numpy): cpu p50 {ref['cpu_p50_ms']:.3f} ms before, "
          f"{ref_after['cpu_p50_ms']:.3f} ms after the trackers (wall p50 {ref['wall_p50_ms']:.3f} ms)")
    _print(f"shipped ({args.config}: runtime trackers + decision), {args.steps} states", shipped, ref_ms)
    _print(f"generic (26-dim obs, 12 monitored, all {args.horizon} rows, rewards), {args.steps} states",
           generic, ref_ms)
    p50_ms = shipped["state"]["cpu_p50_us"] * 1e-3
    print(f"shipped state cpu p50 {p50_ms:.3f} ms (target <= {TARGET_MS_PER_STATE} ms) "
          f"{'OK' if p50_ms <= TARGET_MS_PER_STATE else 'SLOW'}")
    if args.json:
        result = {"steps": args.steps, "machine": platform.platform(), "cpus": os.cpu_count(),
                  "load_average": list(os.getloadavg()), "reference_before": ref, "reference_after": ref_after,
                  "reference_cpu_p50_ms": ref_ms, "shipped": shipped, "generic": generic,
                  "shipped_state_ratio": shipped["state"]["cpu_p50_us"] * 1e-3 / ref_ms,
                  "generic_state_ratio": generic["state"]["cpu_p50_us"] * 1e-3 / ref_ms}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
