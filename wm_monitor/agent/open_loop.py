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

The action-consistency term (``ModelConfig.action_consistency_scale``) scores, on the same rollout,
what the actor would choose on each imagined state against what it chooses on the filtered state
of that time, with the observation measured then (the action the current policy flies there):

    c_k = || pi(s'_{t+k}, x'_{t+k}) - sg pi(s_{t+k}, x_{t+k}) ||^2      (pi: the actor's mean action)

with s' the imagined state and x' the actor's imagined input (the anchored decode, as ``imagine``
feeds it). Why: given the actions flown, the n-step predictions are near the simulator's noise
floor, but the monitor imagines the actions with the actor, and on imagined states it chooses
others (docs/agent_progress.md, session 27). The actor's weights are held fixed in this term: it
trains the world model to imagine states on which the policy acts as it does in flight.
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator, NamedTuple, Optional, Tuple

import torch
from torch import nn

from wm_monitor.agent.actor_critic import actor_input, anchor_offset, anchored_actor_obs
from wm_monitor.agent.networks import Actor
from wm_monitor.agent.rssm import WorldModel


class OpenLoopLosses(NamedTuple):
    """What :func:`open_loop_loss` returns."""

    prediction: torch.Tensor  # the prediction loss (scalar, with grad)
    per_k: torch.Tensor  # its mean squared error per horizon k = 1..horizon (detached)
    action: Optional[torch.Tensor]  # the action-consistency loss (scalar, with grad), or None


@contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """``module``'s parameters get no gradient from what is computed inside (inputs still do)."""
    flags = [p.requires_grad for p in module.parameters()]
    for param in module.parameters():
        param.requires_grad_(False)
    try:
        yield
    finally:
        for param, flag in zip(module.parameters(), flags):
            param.requires_grad_(flag)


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
                   anchor_cols: Optional[torch.Tensor], actor: Optional[Actor] = None,
                   actor_anchor_cols: Optional[torch.Tensor] = None) -> OpenLoopLosses:
    """The prediction loss, its error per horizon and (when ``actor`` is given) the
    action-consistency loss, on one rollout per start state.

    ``out``: :meth:`RSSM.observe`'s output for ``batch`` (with grad); ``b``, ``t``: the start states
    (:func:`open_loop_starts`); ``anchor_cols``: the anchored observation columns, or None;
    ``actor_anchor_cols``: the columns anchored in what the actor reads in imagination
    (``Agent.actor_anchor_columns``), or None.
    """
    h, z = out["h"][b, t], out["z"][b, t]
    obs = batch["obs"]
    base = wm.features(h, z)
    base_err = None
    if anchor_cols is not None and anchor_cols.numel():
        base_err = wm.decoder(base)[:, anchor_cols] - wm.normalise(obs[b, t])[:, anchor_cols]
    use_obs = wm.cfg.actor_obs_input
    offset = None
    if actor is not None and use_obs:
        offset = anchor_offset(wm, base, obs[b, t], actor_anchor_cols)
    valid = torch.ones_like(t, dtype=torch.bool)
    total, count, action_total = h.new_zeros(()), h.new_zeros(()), h.new_zeros(())
    per_k = []
    for k in range(1, horizon + 1):
        valid = valid & ~batch["is_first"][b, t + k]
        if not bool(valid.any()):  # every start has met an episode start: nothing further counts
            per_k.extend([h.new_tensor(float("nan"))] * (horizon + 1 - k))
            break
        h = wm.rssm.sequence(h, z, batch["prev_action"][b, t + k])
        z, _ = wm.rssm.prior(h, mode=True)
        feat = wm.features(h, z)
        err = wm.decoder(feat) - wm.normalise(obs[b, t + k])
        if base_err is not None:
            shift = torch.zeros_like(err)
            shift[:, anchor_cols] = base_err
            err = err - shift
        sq = err.pow(2).sum(-1) * valid
        total = total + sq.sum()
        count = count + valid.sum()
        per_k.append(sq.detach().sum() / valid.sum())
        if actor is not None:
            action_total = action_total + _action_gap(wm, actor, out, obs, b, t + k, feat, offset,
                                                      actor_anchor_cols, use_obs).mul(valid).sum()
    denom = count.clamp_min(1)
    return OpenLoopLosses(total / denom, torch.stack(per_k),
                          action_total / denom if actor is not None else None)


def _action_gap(wm: WorldModel, actor: Actor, out: dict, obs: torch.Tensor, b: torch.Tensor,
                tk: torch.Tensor, feat: torch.Tensor, offset: Optional[torch.Tensor],
                cols: Optional[torch.Tensor], use_obs: bool) -> torch.Tensor:
    """Squared distance (K,) between the actor's mean action on the imagined states ``feat`` and on
    the filtered states at ``tk`` with the observations measured there (the target, detached)."""
    with frozen(actor):
        imagined = actor.mode(actor_input(wm, feat, anchored_actor_obs(wm, feat, offset, cols), use_obs))
        with torch.no_grad():
            post = wm.features(out["h"][b, tk], out["z"][b, tk])
            flown = actor.mode(actor_input(wm, post, obs[b, tk], use_obs))
    return (imagined - flown).pow(2).sum(-1)
