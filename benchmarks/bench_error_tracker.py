"""Monitor logic speed: cost of one control step (add_observation + add_prediction + Decision.update).

The monitor must keep up with 30 Hz (33 ms per step) with room for DDS and the node; target
<= 1 ms per step on one core. Also times offline re-scoring (calibration, benchmark).

    taskset -c 0 .venv/bin/python benchmarks/bench_error_tracker.py --steps 3000
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from wm_monitor.monitor.error_tracker import (Decision, DecisionConfig, ErrorTracker, Normaliser,  # noqa: E402
                                      TrackerConfig, score_error_trace)

TARGET_MS_PER_STEP = 1.0
OBS_DIM = 26        # observation contract: 3+3+3+3+4+4+3+3
MONITORED = 12      # position, velocity, acceleration, angular_velocity


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--horizon", type=int, default=16)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = args.horizon
    names = [f"v{i}" for i in range(MONITORED)]
    nz = Normaliser(tuple(names), np.full((n, MONITORED), 0.1), np.full((n, MONITORED), 0.05))
    tracker = ErrorTracker(range(MONITORED), names, TrackerConfig(horizon=n), nz)
    decision = Decision(DecisionConfig(warn_threshold=3.0, error_threshold=5.0))
    obs = rng.normal(size=(args.steps, OBS_DIM))
    preds = rng.normal(size=(args.steps, n, OBS_DIM))
    rewards = rng.normal(size=(args.steps, n))
    errors = []
    start = time.perf_counter()
    for t in range(args.steps):
        upd = tracker.add_observation(t, obs[t], 0.0)
        decision.update(upd.smoothed, now=t / 30.0, step=t)
        tracker.add_prediction(t, preds[t], rewards[t])
        errors.append(upd.abs_errors)
    online = (time.perf_counter() - start) / args.steps * 1e3
    start = time.perf_counter()
    score_error_trace(np.stack(errors), nz, tracker.config)
    offline = (time.perf_counter() - start) / args.steps * 1e3
    print(f"online step (observation + prediction + decision): {online:.3f} ms "
          f"(target <= {TARGET_MS_PER_STEP} ms) {'OK' if online <= TARGET_MS_PER_STEP else 'SLOW'}")
    print(f"offline re-scoring: {offline:.3f} ms per step")


if __name__ == "__main__":
    main()
