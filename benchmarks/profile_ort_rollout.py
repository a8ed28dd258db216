"""Where the time of the onnxruntime 16-step rollout goes: onnxruntime's own per-node profile, by op type.

    python benchmarks/profile_ort_rollout.py [--quantise fp32|int8] [--runs 200] [--json runs/ort_profile.json]

Builds the ``ort_kernel`` rollout graph of the shipped model (the world-model node's call: first
action given, n = 16), runs it ``--runs`` times in a single-threaded profiling session on a fixed
start state and sums onnxruntime's kernel times per op type. Profiling adds its own cost per node,
so read the shares (fraction of the summed kernel time) and the node counts, not the absolute
times. First, un-profiled, the thread CPU p50 of the kernel calls (onnxruntime rollout, filter
step, actor, and the numpy reference's same calls) on the same state in the same run.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wm_monitor.agent import load_agent  # noqa: E402
from wm_monitor.agent.ort_kernel import OrtKernel, THREADS, onnx, ort  # noqa: E402
from wm_monitor.common.paths import default_model_path  # noqa: E402

HORIZON = 16
WARMUP = 20
KERNEL_SUFFIX = "_kernel_time"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(default_model_path()))
    ap.add_argument("--quantise", default="fp32", choices=["fp32", "int8"])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    agent = load_agent(args.model, warm_up=False)
    kernel = OrtKernel(agent.inference(), args.quantise)
    rng = np.random.default_rng(0)
    h = rng.normal(0.0, 0.3, (1, kernel.deter)).astype(np.float32)
    z = (rng.integers(0, kernel.classes, (1, kernel.stoch)) + np.arange(kernel.stoch) * kernel.classes).astype(np.int64)
    feed = {"h": h, "z": z, "action": np.zeros((1, kernel.act_dim), np.float32)}

    plain = kernel._session(("rollout", HORIZON, True, False))
    ref = agent.inference()
    obs = np.zeros(kernel.obs_dim, np.float32)
    act = np.zeros(kernel.act_dim, np.float32)
    z_hot = ref.onehot(z[0])
    calls = {"ort_rollout": lambda: plain.run(None, feed),
             "ort_filter_step": lambda: kernel.filter_step(h[0], z[0], act, obs),
             "ort_actor": lambda: kernel.act_index(h[0], z[0], obs),
             "numpy_rollout": lambda: ref.rollout(h[0], z_hot, act, HORIZON),
             "numpy_filter_step": lambda: ref.posterior(ref.sequence(h[0], act, z_hot), obs),
             "numpy_actor": lambda: ref.act(h[0], ref.normalise(obs), z_hot)}
    kernel_cpu: Dict[str, float] = {}
    for name, call in calls.items():
        for _ in range(WARMUP):
            call()
        cpu = []
        for _ in range(args.runs):
            c0 = time.thread_time_ns()
            call()
            cpu.append((time.thread_time_ns() - c0) * 1e-6)
        kernel_cpu[name] = float(np.percentile(cpu, 50))
    print("kernel calls, thread CPU p50 (ms), same state, same run: " +
          ", ".join(f"{k} {v:.3f}" for k, v in kernel_cpu.items()))

    model = kernel._rollout_model(HORIZON, True, False)
    data = kernel._quantised(model) if args.quantise == "int8" else model.SerializeToString()
    with tempfile.TemporaryDirectory() as tmp:
        options = ort.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = THREADS
        options.enable_profiling = True
        options.profile_file_prefix = os.path.join(tmp, "rollout")
        options.optimized_model_filepath = os.path.join(tmp, "optimised.onnx")
        options.log_severity_level = 3
        session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        for _ in range(WARMUP + args.runs):
            session.run(None, feed)
        events = json.loads(Path(session.end_profiling()).read_text())
        nodes = len(onnx.load(options.optimized_model_filepath).graph.node)
    times: Dict[str, float] = collections.defaultdict(float)
    counts: Dict[str, int] = collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith(KERNEL_SUFFIX):
            times[e["args"]["op_name"]] += e["dur"]
            counts[e["args"]["op_name"]] += 1
    total = sum(times.values())
    runs = WARMUP + args.runs
    rows = sorted(times, key=lambda k: -times[k])
    result = {"quantise": args.quantise, "runs": args.runs, "nodes_after_optimisation": nodes,
              "thread_cpu_ms_p50_unprofiled": kernel_cpu["ort_rollout"], "kernel_cpu_ms_p50": kernel_cpu,
              "weights_mb_fp32": sum(int(np.prod(i.dims)) for i in model.graph.initializer) * 4 / 1e6,
              "ops": {k: {"share": times[k] / total, "nodes": counts[k] // runs,
                          "profiled_us_per_run": times[k] / runs} for k in rows}}
    print(f"ort {args.quantise} rollout (n={HORIZON}): {nodes} nodes after optimisation, thread CPU p50 "
          f"{result['thread_cpu_ms_p50_unprofiled']:.3f} ms un-profiled")
    for k in rows:
        o = result["ops"][k]
        print(f"  {k:28s} share {100 * o['share']:5.1f} %  nodes {o['nodes']:4d}  {o['profiled_us_per_run']:8.1f} us/run"
              " (profiled)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
