"""Inference step latency of the agent: filter update + actor + 16-step imagination + decode.

    python benchmarks/bench_agent.py [--model models/envelope_aa.pt] [--steps 1000]

One torch thread (as the nodes run). Without a model file, a freshly initialised agent of the
``default`` preset is timed (same shapes, so the same cost). Prints p50 / p99 / max in ms.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wm_monitor.agent import Agent, load_agent, preset  # noqa: E402
from wm_monitor.common.paths import SHIPPED_MODEL  # noqa: E402
from wm_monitor.task.observation import ActionScaling, default_layout  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--model", default=SHIPPED_MODEL)
    parser.add_argument("--preset", default="default", help="used when --model does not exist")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--n", type=int, default=16)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if Path(args.model).is_file():
        agent = load_agent(args.model)
        source = args.model
    else:
        torch.manual_seed(0)
        agent = Agent(preset(args.preset), default_layout(), ActionScaling())
        source = f"untrained '{args.preset}' preset ({args.model} not found)"
    rng = np.random.default_rng(0)
    filt = agent.new_filter()
    obs = rng.normal(0.0, 0.5, (args.steps + args.warmup, agent.obs_dim)).astype(np.float32)
    action = np.zeros(4, np.float32)
    parts = {"filter": [], "act": [], "imagine": [], "total": []}
    for i in range(args.steps + args.warmup):
        t0 = time.perf_counter()
        latent = filt.update(obs[i], action)
        t1 = time.perf_counter()
        action = agent.act(latent)
        t2 = time.perf_counter()
        agent.imagine(latent, n=args.n, first_action=action)
        t3 = time.perf_counter()
        if i >= args.warmup:
            parts["filter"].append(t1 - t0)
            parts["act"].append(t2 - t1)
            parts["imagine"].append(t3 - t2)
            parts["total"].append(t3 - t0)
    print(f"agent inference step, {source}, 1 thread, n={args.n}, {args.steps} steps")
    for name, values in parts.items():
        ms = np.asarray(values) * 1e3
        print(f"  {name:8s} p50 {np.percentile(ms, 50):6.3f} ms   p99 {np.percentile(ms, 99):6.3f} ms"
              f"   max {ms.max():6.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
