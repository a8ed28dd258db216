"""benchmarks/bench_column_imagination.py: the predictions computed lazily (one batched step of the
open rollouts per control step) are the rollouts' predictions, to float rounding."""
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_column_imagination as bc  # noqa: E402
from wm_monitor.agent import Agent, jit_kernel, preset  # noqa: E402
from wm_monitor.task.observation import ActionScaling, default_layout  # noqa: E402

N = 5


def lazy_predictions(kernel, step, h, zi, firsts, offsets, bases):
    rollouts, out = [], {t: {} for t in range(bases)}
    for t in range(bases + N + 1):
        if t < bases:
            rollouts.append(bc.Open(t, h[t], zi[t], firsts[t], offsets[t]))
        for base, k, pred in step(kernel, rollouts, N):
            out[base][k] = pred
    return out


@pytest.mark.parametrize("anchored", [False, True])
def test_lazy_column_steps_give_each_rollouts_predictions(anchored):
    torch.manual_seed(0)
    cfg = preset("tiny", actor_obs_input=True, anchor_groups=["position"] if anchored else [],
                 actor_anchored_input=anchored)
    agent = Agent(cfg, default_layout(), ActionScaling())
    ref = agent.inference()
    rng = np.random.default_rng(1)
    bases = 7
    h = (rng.normal(size=(bases, cfg.deter)) * 0.5).astype(np.float32)
    zi = np.arange(cfg.stoch) * cfg.classes + rng.integers(0, cfg.classes, (bases, cfg.stoch))
    firsts = rng.uniform(-1, 1, (bases, agent.act_dim)).astype(np.float32)
    starts = rng.normal(size=(bases, agent.obs_dim)).astype(np.float32)
    cols = ref.actor_anchor_cols
    offsets = [ref.anchor_shift(h[t], ref.onehot(zi[t]), starts[t], cols) if cols.size else None
               for t in range(bases)]
    rolled = [ref.rollout(h[t], ref.onehot(zi[t]), firsts[t], N, starts[t], actor_offset=offsets[t])[0]
              for t in range(bases)]
    steppers = [(ref, bc.column_step)]
    if jit_kernel.available() is None:
        steppers.append((jit_kernel.JitKernel(ref), bc.jit_column_step))
    for kernel, step in steppers:
        lazy = lazy_predictions(kernel, step, h, zi, firsts, offsets, bases)
        for t in range(bases):
            assert sorted(lazy[t]) == list(range(1, N + 1))  # every age, once
            got = np.stack([lazy[t][k] for k in range(1, N + 1)])
            np.testing.assert_allclose(got, rolled[t], rtol=1e-4, atol=1e-4)
