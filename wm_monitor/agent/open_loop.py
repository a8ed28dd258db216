"""The open-loop prediction loss (``ModelConfig.open_loop_*``): what the monitor compares, trained.

DreamerV3 trains the prior one step at a time (the KL terms) and the decoder on posterior latents
only; the monitor compares n-step predictions, made by rolling the prior with argmax latents and
decoding. This term scores exactly that on replay windows, with the actions the vehicle took:

    from a posterior state s_t:  h_{t+k} = GRU(h_{t+k-1}, [z_{t+k-1}, a_{t+k-1}]),  z_{t+k} = argmax p(z | h_{t+k})
    e_k = D(h_{t+k}, z_{t+k}) - N(x_{t+k})          (N: the decoder's target, standardised symlog)
    e_k[anchored] -= D(s_t)[anchored] - N(x_t)[anchored]   (the published predictions are anchored)
    loss = mean over starts and valid k of sum_o e_k^2

Straight-through gradients pass the argmax (``rssm.sample_onehot``), so the prior, the sequence
model and the decoder all learn from it. A step k is valid when no episode starts in (t, t + k].
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch

from wm_monitor.agent.rssm import WorldModel


def open_loop_starts(informed: torch.Tensor, horizon: int, count: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """(batch, time) indices of up to ``count`` start states drawn from ``informed`` (B, T) bool,
    the states past burn-in, among those with ``horizon`` steps left in their window."""
    steps = informed.shape[1]
    if horizon >= steps:
        raise ValueError(f"model.open_loop_horizon {horizon} needs update.seq_len > {horizon}, got {steps}")
    room = torch.zeros_like(informed)
    room[:, : steps - horizon] = True
    candidates = torch.nonzero(informed & room)
    # drawn on the CPU generator whatever the device (as the imagination starts are)
    pick = torch.randperm(candidates.shape[0])[:count].to(candidates.device)
    return candidates[pick, 0], candidates[pick, 1]


def open_loop_loss(wm: WorldModel, out: dict, batch: dict, b: torch.Tensor, t: torch.Tensor, horizon: int,
                   anchor_cols: Optional[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
    """The loss (scalar, with grad) and the mean squared error per horizon k = 1..horizon (detached).

    ``out``: :meth:`RSSM.observe`'s output for ``batch`` (with grad); ``b``, ``t``: the start states
    (:func:`open_loop_starts`); ``anchor_cols``: the anchored observation columns, or None.
    """
    h, z = out["h"][b, t], out["z"][b, t]
    base_err = None
    if anchor_cols is not None and anchor_cols.numel():
        base_err = wm.decoder(wm.features(h, z))[:, anchor_cols] - wm.normalise(batch["obs"][b, t])[:, anchor_cols]
    valid = torch.ones_like(t, dtype=torch.bool)
    total = h.new_zeros(())
    count = h.new_zeros(())
    per_k = []
    for k in range(1, horizon + 1):
        valid = valid & ~batch["is_first"][b, t + k]
        if not bool(valid.any()):  # every start has met an episode start: nothing further counts
            per_k.extend([h.new_tensor(float("nan"))] * (horizon + 1 - k))
            break
        h = wm.rssm.sequence(h, z, batch["prev_action"][b, t + k])
        z, _ = wm.rssm.prior(h, mode=True)
        err = wm.decoder(wm.features(h, z)) - wm.normalise(batch["obs"][b, t + k])
        if base_err is not None:
            shift = torch.zeros_like(err)
            shift[:, anchor_cols] = base_err
            err = err - shift
        sq = err.pow(2).sum(-1) * valid
        total = total + sq.sum()
        count = count + valid.sum()
        per_k.append(sq.detach().sum() / valid.sum())
    return total / count.clamp_min(1), torch.stack(per_k)
