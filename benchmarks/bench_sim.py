"""Headless simulator speed: control steps per second and multiple of real time.

Single process, one thread. For a clean number on a shared machine, pin it to one core:

    taskset -c 0 .venv/bin/python benchmarks/bench_sim.py --steps 3000

Target: >= 10x real time at 30 Hz control.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from sim_bridge.faults import FaultSchedule  # noqa: E402
from sim_bridge.quadcopter import QuadcopterSim, SimConfig  # noqa: E402

TARGET_REAL_TIME_FACTOR = 10.0


def commands(sim: QuadcopterSim, n: int):
    """A gentle, deterministic manoeuvre near hover (what a flying controller sends)."""
    for k in range(n):
        t = k / sim.config.control_hz
        yield [0.3 * math.sin(t), 0.3 * math.cos(1.3 * t), 0.2 * math.sin(0.7 * t), sim.hover_thrust]


def measure(sim: QuadcopterSim, steps: int, episode: int) -> float:
    """Seconds for ``steps`` control steps, resetting every ``episode`` steps (resets included)."""
    start = time.perf_counter()
    done = 0
    while done < steps:
        sim.reset()
        n = min(episode, steps - done)
        for command in commands(sim, n):
            sim.step(command)
        done += n
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="control steps per case")
    parser.add_argument("--episode", type=int, default=600, help="steps between resets")
    args = parser.parse_args()

    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    print(f"cpu affinity: {affinity} (pin with taskset -c 0 for a one-core number)")
    config = SimConfig()
    cases = {
        "no faults": FaultSchedule(),
        "paper push + wind + sensor": FaultSchedule.from_config([
            {"type": "push", "start": 8.0, "duration": 0.1, "delta_v": [0.8, 0.6, 0.0]},
            {"type": "wind", "start": 2.0, "force": [0.01, 0.0, 0.0]},
            {"type": "sensor", "start": 5.0, "field": "linear_velocity", "noise_std": 0.05},
        ]),
    }
    t0 = time.perf_counter()
    sim = QuadcopterSim(config)
    measure(sim, 30, 30)  # warm-up: numba compiles PyFlyt's kernels on first use
    print(f"construction + warm-up: {time.perf_counter() - t0:.2f} s")
    t0 = time.perf_counter()
    for _ in range(20):
        sim.reset()
    print(f"reset: {(time.perf_counter() - t0) / 20 * 1e3:.1f} ms")
    for name, schedule in cases.items():
        sim.faults = schedule
        seconds = measure(sim, args.steps, args.episode)
        rate = args.steps / seconds
        factor = rate / config.control_hz
        verdict = "ok" if factor >= TARGET_REAL_TIME_FACTOR else "BELOW TARGET"
        print(
            f"{name:28s}: {rate:8.1f} control steps/s = {factor:5.1f}x real time at "
            f"{config.control_hz} Hz ({config.substeps} physics sub-steps each) "
            f"[target {TARGET_REAL_TIME_FACTOR:g}x: {verdict}]"
        )
    sim.close()


if __name__ == "__main__":
    main()
