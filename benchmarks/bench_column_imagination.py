"""The world model's n predictions per state computed lazily: one batched step of the n open
rollouts per control step, instead of one n-step rollout (a feasibility measurement for the
inference issue; the nodes do not do this).

    python benchmarks/bench_column_imagination.py [--model M] [--seconds 10] [--reps 300] [--core C] [--json F]

Step k of the rollout from base s depends only on that rollout (its first action is the command
sent at s, the others the actor's choices on its own imagined states), so it can be computed at
time s + k, just when x_{s+k} arrives to be compared with it. Each control step then advances the n
open rollouts by one step as one batch (decode, actor, sequence model and prior on up to n rows),
and every weight is read once per step instead of n times.

1. Equivalence, on a recorded nominal flight (seed 943000, an envelope course, flown by the fp32
   reference): every base's n predictions computed lazily against the same base's rollout, both on
   the numpy reference kernel (``fast_rollout.InferenceKernel``; raw decoded observations, before
   the agent's anchoring / integration, which are per-base affine and unchanged): the largest
   difference in nominal MADs of the monitor's normaliser, and the share of predictions that are
   bit for bit equal (a batched sum may round differently and flip a near-tied imagined latent).
   The same for a compiled column step (``_jit_column``: jit_kernel's fp32 pieces, batched).
2. Cost, thread CPU, interleaved in one run: one n-step rollout from one state (what the world
   model node computes per step today) against one column step of n open rollouts, on the numpy
   reference and on jit_fp32, on the core the process is pinned to (``--core``). The fixed reference
   workload of every benchmark (``machine_jitter.reference_workload``) is timed beside them.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from sim_bridge.quadcopter import SimConfig  # noqa: E402
from wm_monitor.agent import jit_kernel as jk  # noqa: E402
from wm_monitor.agent.agent import load_agent  # noqa: E402
from wm_monitor.common.paths import REPO_ROOT, SHIPPED_MODEL  # noqa: E402
from wm_monitor.common.provenance import write_result  # noqa: E402
from wm_monitor.evaluation.evaluate_agent import fly_episode  # noqa: E402
from wm_monitor.evaluation.headless_flight import monitored_variables  # noqa: E402
from wm_monitor.monitor.params import load_monitor_params  # noqa: E402
from wm_monitor.task.course_envelope import load_course_envelope  # noqa: E402
from wm_monitor.task.flight_env import FlightEnv  # noqa: E402
from machine_jitter import pin_to_core, reference_workload  # noqa: E402

SEED = 943_000  # no suite, calibration, training or evaluation seed


@jk.njit(cache=True, fastmath=jk._FASTMATH)
def _jit_column(f, q, lin, mlp, dims, H, Z, K, first, acols, offsets, n, pred, Hn, Zn):
    """The compiled column step (jit_kernel's pieces, batched over the open rollouts): H (B, deter),
    Z (B, S) indices, K (B,) steps done, first (B, A) (rows with K = 0), offsets (B, cols) ->
    pred (B, O) raw decode of the rollouts with K >= 1, Hn / Zn (B, .) the next states of those
    with K < n."""
    deter, stoch, classes, width, obs_dim, norm_off, act_dim, use_obs = (
        dims[0], dims[1], dims[2], dims[3], dims[4], dims[5], dims[6], dims[7])
    nb = H.shape[0]
    bufa = np.empty(nb * width, np.float32)
    bufb = np.empty(nb * width, np.float32)
    dec = jk._mlp(f, q, lin, mlp, jk.DEC, H, Z, True, bufa, bufb).copy()
    for b in range(nb):
        for j in range(obs_dim):
            pred[b, j] = jk._symexp(dec[b, j]) * f[norm_off + obs_dim + j] + f[norm_off + j]
    raw = np.empty(obs_dim, np.float32)
    dense = np.empty((nb, deter + obs_dim), np.float32)
    for b in range(nb):
        dense[b, :deter] = H[b]
        dense[b, deter:] = dec[b]
        if acols.shape[0]:
            jk._anchor_input(f, norm_off, obs_dim, acols, offsets[b], dense[b, deter:], raw)
    out = jk._mlp(f, q, lin, mlp, jk.ACTOR, dense if use_obs else H, Z, True, bufa, bufb)
    action = np.empty((nb, act_dim), np.float32)
    for b in range(nb):
        for j in range(act_dim):
            action[b, j] = first[b, j] if K[b] == 0 else np.tanh(out[b, j])
    e = jk._mlp(f, q, lin, mlp, jk.IMG, action, Z, True, bufa, bufb).copy()
    gi = np.empty((nb, 3 * deter), np.float32)
    gh = np.empty((nb, 3 * deter), np.float32)
    jk._gru(f, q, lin, mlp, e, H, Z, gi, gh, Hn)
    logits = jk._mlp(f, q, lin, mlp, jk.PRIOR, Hn, Z, False, bufa, bufb)
    jk._argmax_index(logits, stoch, classes, Zn)


def jit_column_step(kernel: Any, rollouts: List[Open], n: int) -> List[Tuple[int, int, np.ndarray]]:
    """As :func:`column_step` on a ``jit_kernel.JitKernel`` (all rows in one compiled call: the
    decode and actor of the new rollouts and the advance of the closing ones are computed and
    not used, which keeps the batch one block)."""
    b = len(rollouts)
    if not b:
        return []
    H = np.ascontiguousarray(np.stack([r.h for r in rollouts]), np.float32)
    Z = np.ascontiguousarray(np.stack([r.zi for r in rollouts]), np.int64)
    K = np.array([r.k for r in rollouts], np.int64)
    first = np.ascontiguousarray(np.stack([r.first for r in rollouts]), np.float32)
    cols = kernel._actor_cols
    offsets = np.zeros((b, cols.size), np.float32) if not cols.size else \
        np.ascontiguousarray(np.stack([r.offset for r in rollouts]), np.float32)
    pred = np.empty((b, kernel.obs_dim), np.float32)
    Hn = np.empty_like(H)
    Zn = np.empty_like(Z)
    _jit_column(kernel.f, kernel.q, kernel.lin, kernel.mlp, kernel.dims, H, Z, K, first, cols, offsets, n, pred, Hn, Zn)
    out = [(r.base, r.k, pred[i]) for i, r in enumerate(rollouts) if r.k >= 1]
    open_after = []
    for i, r in enumerate(rollouts):
        if r.k < n:  # those at n made their last prediction now and close
            r.h, r.zi, r.k = Hn[i], Zn[i], r.k + 1
            open_after.append(r)
    rollouts[:] = open_after
    return out


class Open:
    """One open rollout: its base step, the steps done, its state (h, z indices) and anchor offset."""

    def __init__(self, base: int, h: np.ndarray, zi: np.ndarray, first: np.ndarray, offset: Optional[np.ndarray]):
        self.base, self.k, self.h, self.zi, self.first, self.offset = base, 0, h, zi, first, offset


def column_step(kernel: Any, rollouts: List[Open], n: int) -> List[Tuple[int, int, np.ndarray]]:
    """Advance every open rollout by one step, batched; returns (base, k, raw prediction of
    x_{base+k}) for each rollout that reached a new state this step (k = 1..n) and drops those at n."""
    decode = [r for r in rollouts if r.k >= 1]
    closing = [r for r in decode if r.k == n]  # their last prediction is made now
    out: List[Tuple[int, int, np.ndarray]] = []
    actions: Dict[int, np.ndarray] = {}
    if decode:
        h = np.stack([r.h for r in decode])
        zi = np.stack([r.zi for r in decode])
        dec = kernel.decode(h, z_index=zi)
        raw = kernel.denormalise(dec)
        out = [(r.base, r.k, raw[i]) for i, r in enumerate(decode)]
        act_rows = [i for i, r in enumerate(decode) if r.k < n]
        if act_rows:
            rows = np.asarray(act_rows)
            offsets = [decode[i].offset for i in act_rows]
            offset = None if offsets[0] is None else np.stack(offsets)
            acts = kernel.act(h[rows], kernel._anchored_in(dec[rows], offset), z_index=zi[rows])
            for i, a in zip(act_rows, acts):
                actions[id(decode[i])] = a
    advance = [r for r in rollouts if r.k < n]
    if advance:
        a = np.stack([r.first if r.k == 0 else actions[id(r)] for r in advance]).astype(np.float32)
        h = kernel.sequence(np.stack([r.h for r in advance]), a, None, np.stack([r.zi for r in advance]))
        zi = kernel.z_index(kernel.prior(h))
        for i, r in enumerate(advance):
            r.h, r.zi, r.k = h[i], zi[i], r.k + 1
    rollouts[:] = [r for r in rollouts if not any(r is c for c in closing)]
    return out


def thread_ms(fn: Callable[[], Any], reps: int) -> Tuple[float, float]:
    """(p50, p99) thread CPU ms of ``fn`` over ``reps`` calls, after 20 warm-up calls."""
    for _ in range(20):
        fn()
    times = []
    for _ in range(reps):
        t = time.thread_time_ns()
        fn()
        times.append(time.thread_time_ns() - t)
    return float(np.percentile(times, 50) / 1e6), float(np.percentile(times, 99) / 1e6)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(REPO_ROOT / SHIPPED_MODEL))
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--json", default=None)
    ap.add_argument("--core", type=int, default=None, help="CPU core to pin to (default: the last allowed)")
    args = ap.parse_args(argv)
    pin_to_core(args.core)
    agent = load_agent(args.model)
    kernel = agent.inference()
    n = 16
    params = load_monitor_params(str(REPO_ROOT / "config" / "monitor.yaml"))
    idx, _ = monitored_variables(agent.layout, params.monitored_groups)
    mad = np.asarray(params.normaliser.scale, dtype=np.float64)  # (n, m)
    env = FlightEnv(SimConfig(), episode_seconds=args.seconds, course_envelope=load_course_envelope())
    try:
        ep = fly_episode(agent, env, SEED)
    finally:
        env.close()
    steps = ep["steps"]
    cols = agent.layout.slice("last_action")
    cfg = agent.cfg
    h_all = ep["h"].numpy()
    z_all = ep["z"].numpy()
    zi_all = z_all.reshape(steps, cfg.stoch, cfg.classes).argmax(-1) + np.arange(cfg.stoch) * cfg.classes
    anchor_cols = kernel.actor_anchor_cols

    def base_inputs(t: int) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        first = ep["obs"][t + 1][cols].astype(np.float32)  # a_t, the command sent at t
        offset = None
        if anchor_cols.size:
            offset = kernel.anchor_shift(h_all[t], z_all[t], ep["obs"][t].astype(np.float32), anchor_cols)
        return first, offset

    # 1. equivalence over every base with n steps after it
    bases = steps - n
    rolled = {}
    for t in range(bases):
        first, offset = base_inputs(t)
        obs, _, _ = kernel.rollout(h_all[t], z_all[t], first, n, ep["obs"][t].astype(np.float32), actor_offset=offset)
        rolled[t] = obs
    fast = jk.JitKernel(kernel)
    steppers = {"numpy": (kernel, column_step), "jit_fp32": (fast, jit_column_step)}
    equivalence: Dict[str, Dict[str, float]] = {}
    for name, (kern, step) in steppers.items():
        lazy = {t: np.empty((n, agent.obs_dim), np.float32) for t in range(bases)}
        rollouts: List[Open] = []
        for t in range(steps + n):
            if t < bases:
                first, offset = base_inputs(t)
                rollouts.append(Open(t, h_all[t], zi_all[t], first, offset))
            for base, k, pred in step(kern, rollouts, n):
                lazy[base][k - 1] = pred
        diff = np.stack([np.abs(lazy[t][:, idx] - rolled[t][:, idx]) for t in range(bases)]) / mad[None]  # (B, n, m)
        equal = float(np.mean([np.array_equal(lazy[t], rolled[t]) for t in range(bases)]))
        equivalence[name] = {"max_diff_mad": float(diff.max()), "p99_diff_mad": float(np.percentile(diff, 99)),
                             "bases_bit_equal": equal}
        print(f"{name:8s} lazy over {bases} bases of a {args.seconds:g}-s flight against the numpy rollout: max |diff| "
              f"{diff.max():.3g} nominal MADs (p99 {np.percentile(diff, 99):.3g}); bases bit-for-bit equal "
              f"{100 * equal:.1f} %")

    # 2. cost: one rollout vs one column step of n open rollouts (states from the flight)
    t0 = min(bases - 1, steps // 2)
    first, offset = base_inputs(t0)
    start = ep["obs"][t0].astype(np.float32)

    def rollout_of(kern: Any) -> Callable[[], None]:
        return lambda: kern.rollout(h_all[t0], z_all[t0], first, n, start, actor_offset=offset)

    def column_of(kern: Any, step: Callable[..., Any]) -> Callable[[], None]:
        def run() -> None:
            live = []
            for j in range(n + 1):  # a steady state: rollouts at steps 0..n (the one at n closes)
                r = Open(t0 - j, h_all[t0 - j], zi_all[t0 - j], first, offset)
                r.k = j
                live.append(r)
            step(kern, live, n)
        return run

    timed = {"numpy rollout": rollout_of(kernel), "numpy column": column_of(kernel, column_step),
             "jit_fp32 rollout": rollout_of(fast), "jit_fp32 column": column_of(fast, jit_column_step)}
    costs: Dict[str, List[Tuple[float, float]]] = {name: [] for name in [*timed, "reference"]}
    for _ in range(2):
        for name, fn in timed.items():
            costs[name].append(thread_ms(fn, args.reps))
        ref = reference_workload()  # machine_jitter's, as every benchmark's ratios use
        costs["reference"].append((ref["cpu_p50_ms"], ref["cpu_p99_ms"]))
    for name, runs in costs.items():
        print(f"{name:17s} thread CPU p50 / p99 ms: " + ", ".join(f"{a:.3f} / {b:.3f}" for a, b in runs))
    ratio = {k: [r[0] / c[0] for r, c in zip(costs[f"{k} rollout"], costs[f"{k} column"])] for k in ("numpy", "jit_fp32")}
    print("rollout / column step (p50): " + "; ".join(f"{k} {', '.join(f'{x:.2f}' for x in v)}" for k, v in ratio.items())
          + "  (the column step includes building its batch)")
    if args.json:
        write_result(args.json, {"model": args.model, "seed": SEED, "seconds": args.seconds, "n": n, "bases": bases,
                                 "equivalence": equivalence, "thread_cpu_ms_p50_p99": costs,
                                 "rollout_over_column": ratio},
                     ["python benchmarks/bench_column_imagination.py", *(sys.argv[1:] if argv is None else argv)])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
