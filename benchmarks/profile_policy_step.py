"""Where the policy node's step goes: thread CPU p50 of each part of ``PolicyRuntime.step``, in order,
on recorded flight messages (one core, torch 1 thread), then the two compiled calls alone in a
tight loop (their weights hot in cache), so the Python around the kernels shows as the difference.

    python benchmarks/profile_policy_step.py [--backend jit_fp32] [--steps 600] [--json runs/policy_parts.json]

Parts (the calls ``PolicyRuntime.step`` makes, in its order):
    course     CourseTracker.step (reward, waypoints, termination)
    observe    THE observation function from the Odometry + Imu messages
    filter     LatentFilter.update (checks, the backend's filter step, the Latent)
    act        Agent.act (the backend's actor)
    command    ActionScaling.to_command
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_world_model_step import record_flight, state_inputs  # noqa: E402
from machine_jitter import pin_to_core  # noqa: E402
from wm_monitor.agent import load_agent  # noqa: E402
from wm_monitor.common.paths import default_model_path  # noqa: E402
from wm_monitor.ros import conversions as rc  # noqa: E402
from wm_monitor.runtime.node_configs import WorldModelNodeConfig  # noqa: E402
from wm_monitor.runtime.policy import PolicyRuntime  # noqa: E402

PARTS = ("course", "observe", "filter", "act", "command")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(default_model_path()))
    ap.add_argument("--backend", default="jit_fp32")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--core", type=int, default=None, help="CPU core to pin to (default: the last allowed)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    pin_to_core(args.core)
    torch.set_num_threads(1)
    agent = load_agent(args.model, backend=args.backend)
    messages, _ = record_flight(args.steps + args.warmup, 0)
    policy = PolicyRuntime(agent)
    layout, gravity = agent.layout, WorldModelNodeConfig.gravity
    clock = time.thread_time_ns
    us: Dict[str, List[float]] = {p: [] for p in PARTS + ("total",)}
    for i, (odom, imu) in enumerate(messages):
        _, position, orientation, _ = state_inputs(layout, odom, imu, gravity)
        c0 = clock()
        policy.tracker.step(position, orientation)
        c1 = clock()
        obs = rc.observation_from_messages(layout, odom, imu, policy.last_action, policy.tracker.course, gravity)
        c2 = clock()
        latent = policy.filter.update(obs, policy.last_action)
        c3 = clock()
        action = np.asarray(agent.act(latent), np.float64)
        c4 = clock()
        agent.action_scaling.to_command(action)
        c5 = clock()
        policy.last_action = action
        if i >= args.warmup:
            for name, dt in zip(PARTS + ("total",), (c1 - c0, c2 - c1, c3 - c2, c4 - c3, c5 - c4, c5 - c0)):
                us[name].append(dt / 1e3)
    result: Dict[str, object] = {"model": args.model, "backend": agent.backend, "steps": args.steps,
                                 "parts_cpu_us_p50": {k: float(np.median(v)) for k, v in us.items()}}
    if agent.compiled:  # the bare kernel calls, hot
        fast = agent.fast_kernel()
        h, zi, x = latent.h.numpy()[0], latent.z_index, latent.obs.numpy()[0]
        a32 = np.zeros(agent.act_dim, np.float32)
        bare: Dict[str, float] = {}
        for name, call in (("filter_step", lambda: fast.filter_step(h, zi, a32, x)),
                           ("act_index", lambda: fast.act_index(h, zi, x))):
            v = []
            for _ in range(args.steps):
                c = clock()
                call()
                v.append((clock() - c) / 1e3)
            bare[name] = float(np.median(v))
        result["kernel_hot_cpu_us_p50"] = bare
    print(f"policy step parts, {agent.backend}, thread CPU p50 (us):")
    for k, v in result["parts_cpu_us_p50"].items():
        print(f"  {k:8s} {v:8.1f}")
    for k, v in result.get("kernel_hot_cpu_us_p50", {}).items():
        print(f"  kernel {k} alone, hot: {v:.1f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
