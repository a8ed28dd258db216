"""World-model node step time on one core: filter update + 16-step imagination + decode, as the
``world_model`` node runs it (target: p99 <= 5 ms).

    python benchmarks/bench_world_model_step.py [--model models/envelope_aa.pt] [--steps 1000]
        [--backend numpy|jit_fp32|jit_int16|jit_int8] [--json runs/wm_step.json]

Per part it prints wall p50/p99 (time.perf_counter) and the thread's CPU time p50/p99
(time.thread_time_ns: what a loaded, shared machine does not inflate by preemption), then the
policy node's step (course, observation, filter update + actor, ``PolicyRuntime``) on the same
states, twice: right after each world-model step on the same core (``policy_step``: the two
nodes sharing a core), and alone over the same states (``policy_step_alone``: the policy node on a
core of its own, as deployed), a fixed
reference workload (400 256x256 float32 GEMVs, numpy) timed in the same run with the step's ratio
to it (compare machines by ratios), and the stall probe.

Times ``WorldModelRuntime`` (wm_monitor/runtime/) on recorded flight messages, i.e. exactly
the node's per-state work without DDS:

    observe   course update + THE observation function (ros_common.observation_from_messages,
              from Odometry + Imu messages) + filter update
    predict   imagination of n steps from the received command + decode (obs and reward)
    messages  the JointTrajectory and Path the node publishes
    step      observe + predict            <- "world-model step" of the issue
    total     step + messages

It then times a fixed allocation-free workload of the step's median length on the same core
(``machine_jitter.py``): the p99 that workload reaches is the machine's preemption noise, which no
code change removes; read the step's p99 against it. Last, a clock-spin probe
(``machine_jitter.stalls``) counts the gaps in which this core ran nothing of ours.

(``benchmarks/bench_agent.py`` times the bare agent calls, filter / act / imagine, on random input;
this script adds what the node does around them.) Inputs: a scripted-controller flight of the
square (FlightEnv), its states converted to messages with the bridge's conversions, and the
actions it flew as the commands. The process is pinned to one CPU core and torch to one thread.
Without a model file, a freshly initialised agent of the ``default`` preset is timed (same shapes,
same cost).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Tuple

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from wm_monitor.ros import conversions as rc  # noqa: E402

from wm_monitor.ros import topics as rt  # noqa: E402
from wm_monitor.agent import Agent, load_agent, preset  # noqa: E402
from wm_monitor.task.flight_env import FlightEnv  # noqa: E402
from wm_monitor.common.paths import default_model_path  # noqa: E402
from wm_monitor.runtime.node_configs import WorldModelNodeConfig  # noqa: E402
from wm_monitor.runtime.policy import PolicyRuntime  # noqa: E402
from wm_monitor.runtime.world_model import WorldModelRuntime  # noqa: E402
from wm_monitor.task.observation import ActionScaling, default_layout  # noqa: E402
from wm_monitor.task.scripted_controller import ControllerParams, make_controller  # noqa: E402
from wm_monitor.ros.wire_formats import prediction_message  # noqa: E402
from wm_monitor.ros.world_model_node import path_message  # noqa: E402

from machine_jitter import (describe, describe_stalls, fixed_work_percentiles, pin_to_core,  # noqa: E402
                            reference_workload, stalls)

TARGET_P99_MS = 5.0


def record_flight(steps: int, seed: int) -> Tuple[List[Tuple[object, object]], np.ndarray]:
    """(odom, imu) messages of a scripted flight and the commands flown, ``steps`` long
    (episodes are chained when one ends)."""
    env = FlightEnv(episode_seconds=steps / 30.0 + 1.0)
    messages, commands = [], []
    try:
        while len(messages) < steps:
            env.reset(seed)
            ctrl = make_controller(env, ControllerParams(noise_std=0.0), seed)
            obs, done = env.layout.build(env.state, env.last_action, env.course), False
            while not done and len(messages) < steps:
                stamp = rc.stamp_from_seconds(len(messages) * env.dt)  # increasing over chained episodes
                messages.append((rc.state_to_odometry(env.state, stamp), rc.state_to_imu(env.state, stamp)))
                action = ctrl(obs)
                commands.append(env.scaling.to_command(np.clip(action, -1.0, 1.0)))
                obs, _, term, trunc, _ = env.step(np.clip(action, -1.0, 1.0))
                done = term or trunc
            seed += 1
    finally:
        env.close()
    return messages, np.asarray(commands)


def state_inputs(layout: Any, odom: Any, imu: Any, gravity: float) -> Tuple[int, np.ndarray, np.ndarray, Any]:
    """What a node's runtime step takes from one (odom, imu) pair: the stamp (ns), position,
    orientation, and the observation closure over the messages (as the nodes build it)."""
    p, o = odom.pose.pose.position, odom.pose.pose.orientation

    def observe(last_action: np.ndarray, course: Any) -> np.ndarray:
        return rc.observation_from_messages(layout, odom, imu, last_action, course, gravity)

    return (rc.stamp_to_nanoseconds(odom.header.stamp), np.array([p.x, p.y, p.z]),
            np.array([o.x, o.y, o.z, o.w]), observe)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=str(default_model_path()))
    parser.add_argument("--preset", default="default", help="used when --model does not exist")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--n", type=int, default=WorldModelNodeConfig.horizon)
    parser.add_argument("--core", type=int, default=None, help="CPU core to pin to (default: the last allowed)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backend", default="", help="inference backend (default: load_agent's default)")
    parser.add_argument("--json", default=None, help="write the figures to this file")
    parser.add_argument("--stall-probe-s", type=float, default=10.0,
                        help="seconds of clock spinning at the end, to measure the machine's own stalls")
    args = parser.parse_args()

    pin_to_core(args.core)
    torch.set_num_threads(1)
    if Path(args.model).is_file():
        agent = load_agent(args.model, backend=args.backend or None)
        source = args.model
    else:
        torch.manual_seed(args.seed)
        agent = Agent(preset(args.preset), default_layout(), ActionScaling(), backend=args.backend or "numpy")
        agent.warm_up(args.n)
        source = f"untrained '{args.preset}' preset ({args.model} not found)"
    messages, commands = record_flight(args.steps + args.warmup, args.seed)
    runtime = WorldModelRuntime(agent, horizon=args.n)
    gravity = WorldModelNodeConfig.gravity
    layout, names = agent.layout, tuple(agent.layout.names)
    pos_slice, att_slice = layout.slice("position"), layout.slice("attitude")
    dt_ns = int(round(rc.NANOSECONDS_PER_SECOND / WorldModelNodeConfig.control_hz))

    parts: Dict[str, List[float]] = {"observe": [], "predict": [], "messages": [], "step": [], "total": []}
    cpu: Dict[str, List[float]] = {"observe": [], "predict": [], "step": [], "policy_step": []}
    policy = PolicyRuntime(agent)
    policy_wall: List[float] = []
    thread_ns = time.thread_time_ns
    for i, ((odom, imu), command) in enumerate(zip(messages, commands)):
        stamp, position, orientation, observe = state_inputs(layout, odom, imu, gravity)
        c0 = thread_ns()
        t0 = time.perf_counter()
        skipped, _ = runtime.observe(stamp, position, orientation, observe)
        t1 = time.perf_counter()
        c1 = thread_ns()
        runtime.add_command(stamp, command)
        prediction = runtime.predict()
        t2 = time.perf_counter()
        c2 = thread_ns()
        prediction_message(prediction.obs, prediction.reward, names, odom.header.stamp, rt.ODOM_FRAME, dt_ns)
        path_message(prediction, pos_slice, att_slice, stamp, rt.ODOM_FRAME, dt_ns)
        t3 = time.perf_counter()
        if skipped is not None or prediction is None:
            raise RuntimeError(f"step {i} was not predicted: {skipped}")
        c3 = thread_ns()
        t4 = time.perf_counter()
        pstep = policy.step(stamp, position, orientation, observe)
        t5 = time.perf_counter()
        c4 = thread_ns()
        if pstep.action is None:
            raise RuntimeError(f"policy step {i}: {pstep.skipped}")
        if i >= args.warmup:
            policy_wall.append(t5 - t4)
            for name, value in (("observe", c1 - c0), ("predict", c2 - c1), ("step", c2 - c0),
                                ("policy_step", c4 - c3)):
                cpu[name].append(value * 1e-9)
            for name, value in (("observe", t1 - t0), ("predict", t2 - t1), ("messages", t3 - t2),
                                ("step", t2 - t0), ("total", t3 - t0)):
                parts[name].append(value)

    # The policy node alone on its core (as deployed, a process of its own): the same states through
    # a fresh PolicyRuntime with no world-model step in between to evict its weights from the caches.
    alone = PolicyRuntime(agent)
    alone_wall: List[float] = []
    cpu["policy_step_alone"] = []
    for i, (odom, imu) in enumerate(messages):
        stamp, position, orientation, observe = state_inputs(layout, odom, imu, gravity)
        c0 = thread_ns()
        t0 = time.perf_counter()
        pstep = alone.step(stamp, position, orientation, observe)
        t1 = time.perf_counter()
        c1 = thread_ns()
        if pstep.action is None:
            raise RuntimeError(f"policy step {i} (alone): {pstep.skipped}")
        if i >= args.warmup:
            alone_wall.append(t1 - t0)
            cpu["policy_step_alone"].append((c1 - c0) * 1e-9)

    core_text = f"core {sorted(os.sched_getaffinity(0))}" if hasattr(os, "sched_getaffinity") else "1 core"
    print(f"world-model node step, {source}, backend {agent.backend}, {core_text}, 1 torch thread, "
          f"n={args.n}, {args.steps} steps")
    result: Dict[str, object] = {"model": source, "backend": agent.backend, "steps": args.steps, "n": args.n,
                                 "wall_ms": {}, "cpu_ms": {}}
    parts["policy_step"] = policy_wall  # right after the world-model step, on the same core
    parts["policy_step_alone"] = alone_wall
    for name, values in parts.items():
        ms = np.asarray(values) * 1e3
        line = (f"  {name:17s} wall p50 {np.percentile(ms, 50):6.3f} p99 {np.percentile(ms, 99):6.3f} ms"
                f" max {ms.max():6.3f}")
        result["wall_ms"][name] = {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
                                   "max": float(ms.max())}
        if name in cpu:
            c = np.asarray(cpu[name]) * 1e3
            result["cpu_ms"][name] = {"p50": float(np.percentile(c, 50)), "p99": float(np.percentile(c, 99))}
            line += f"   thread CPU p50 {np.percentile(c, 50):6.3f} p99 {np.percentile(c, 99):6.3f} ms"
        print(line)
    step_ms = np.asarray(parts["step"]) * 1e3
    p50, p99 = float(np.percentile(step_ms, 50)), float(np.percentile(step_ms, 99))
    print(f"  step: {100 * np.mean(step_ms > 2 * p50):.1f}% of steps > 2x median")
    ref = reference_workload()
    result["reference"] = ref
    cpu_step = result["cpu_ms"]["step"]
    ratios = {"step_cpu_p50": cpu_step["p50"] / ref["cpu_p50_ms"], "step_cpu_p99": cpu_step["p99"] / ref["cpu_p50_ms"],
              "policy_cpu_p50": result["cpu_ms"]["policy_step"]["p50"] / ref["cpu_p50_ms"],
              "policy_alone_cpu_p50": result["cpu_ms"]["policy_step_alone"]["p50"] / ref["cpu_p50_ms"]}
    result["ratios_to_reference_cpu_p50"] = ratios
    print(f"reference workload (400 GEMV 256x256 fp32, numpy, same core): wall p50 {ref['wall_p50_ms']:.3f} ms"
          f"   thread CPU p50 {ref['cpu_p50_ms']:.3f} p99 {ref['cpu_p99_ms']:.3f} ms;  step CPU p50 / ref "
          f"{ratios['step_cpu_p50']:.2f}, p99 / ref {ratios['step_cpu_p99']:.2f}, policy CPU p50 / ref "
          f"{ratios['policy_cpu_p50']:.2f} (alone {ratios['policy_alone_cpu_p50']:.2f})")
    noise = fixed_work_percentiles(p50, len(step_ms))
    result["machine_noise"] = noise
    print(describe(noise))
    stall = stalls(args.stall_probe_s)
    result["stalls"] = stall
    print(describe_stalls(stall))
    verdict = "meets" if p99 <= TARGET_P99_MS else "MISSES"
    print(f"world-model step wall p99 {p99:.3f} ms {verdict} the target p99 <= {TARGET_P99_MS} ms; issue 14 targets: "
          f"step p50 <= 1.0 ms, CPU p99 <= 2.0 ms, policy p50 <= 0.3 ms")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
