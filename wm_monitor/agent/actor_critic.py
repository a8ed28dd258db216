"""Actor and critic trained on imagined rollouts (DreamerV3), plus a behaviour-cloning term.

Actor loss (REINFORCE with normalised advantages, as DreamerV3):
    L = -sum_t w_t [ log pi(a_t | s_t) * sg((R_t - v(s_t)) / max(1, S)) + eta * H(pi(.|s_t)) ]
      + bc_weight * E_demo[-log pi(a_expert | s_post)]
Critic: two-hot distribution over returns, regressed to the lambda-returns R_t and regularised
towards the slow (EMA) critic's prediction. w_t is the imagined discount-continue product.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import nn

from wm_monitor.agent.dreamer_math import (ReturnNormaliser, lambda_returns, make_bins, symlog,
                                           twohot)
from wm_monitor.agent.networks import Actor, TwoHotHead
from wm_monitor.agent.presets import ModelConfig
from wm_monitor.agent.rssm import WorldModel


@dataclass
class ActorCriticLosses:
    """Losses of one actor-critic update (``actor``/``critic`` carry grad)."""

    actor: torch.Tensor
    critic: torch.Tensor
    bc: float
    reinforce: float
    entropy: float
    imag_return: float
    return_scale: float


def actor_input(wm: WorldModel, feat: torch.Tensor, obs: torch.Tensor | None,
                use_obs: bool) -> torch.Tensor:
    """What the actor reads: feat (..., F), plus the standardised observation if ``use_obs``.

    ``obs`` is a raw observation (..., O); when None the decoder's reconstruction of ``feat`` is
    used instead (imagined states have no real observation).
    """
    if not use_obs:
        return feat
    obs_in = wm.normalise(obs) if obs is not None else wm.decoder(feat)
    return torch.cat([feat, obs_in], -1)


def anchor_offset(wm: WorldModel, feat: torch.Tensor, start_obs: torch.Tensor | None,
                  cols: torch.Tensor | None) -> torch.Tensor | None:
    """Raw shift (..., len(cols)) of the anchored columns: ``start_obs - D(feat)`` at the base
    state (``ModelConfig.anchor_groups``); None when nothing is anchored."""
    if cols is None or cols.numel() == 0:
        return None
    if start_obs is None:
        raise ValueError("anchored predictions need start_obs, the observation the start states "
                         "were filtered from (model.anchor_groups)")
    return start_obs[..., cols] - wm.denormalise(wm.decoder(feat))[..., cols]


def anchored_actor_obs(wm: WorldModel, feat: torch.Tensor, offset: torch.Tensor | None,
                       cols: torch.Tensor | None) -> torch.Tensor | None:
    """The raw anchored prediction of ``feat`` (the decode with ``offset`` added to ``cols``), or
    None (the actor then reads the bare decode) when ``offset`` is None."""
    if offset is None:
        return None
    raw = wm.denormalise(wm.decoder(feat))
    raw[..., cols] += offset
    return raw


def imagine(wm: WorldModel, actor: Actor, h: torch.Tensor, z: torch.Tensor, horizon: int,
            mode: bool = False, first_action: torch.Tensor | None = None,
            start_obs: torch.Tensor | None = None,
            anchor_cols: torch.Tensor | None = None,
            actions: torch.Tensor | None = None) -> dict:
    """Roll the prior forward ``horizon`` steps with the actor choosing actions.

    h (K, deter), z (K, Z) -> feat (H + 1, K, F) for steps 0..H, action (H, K, A) where
    action[i] is taken at step i, and actor_in (H, K, .): what the actor read at steps 0..H-1.
    ``mode`` uses the actor's mean and the prior's argmax (deterministic prediction); otherwise
    both are sampled. ``first_action`` (K, A) overrides the actor at step 0. ``start_obs`` (K, O):
    the real observation of the start states (for an actor with observation input).
    ``anchor_cols``: the anchored observation columns, for an actor that reads the anchored
    prediction (``ModelConfig.actor_anchored_input``; None or empty: the bare decode).
    ``actions`` (G, K, A), G <= horizon: the actions of steps 0..G-1 given instead of the actor's
    (what the model predicts for a known action sequence; ``first_action`` is the case G = 1).
    """
    if actions is not None:
        if first_action is not None:
            raise ValueError("imagine: give first_action or actions, not both")
        if actions.dim() != 3 or actions.shape[0] > horizon or actions.shape[1] != h.shape[0]:
            raise ValueError(f"imagine: actions must be (G <= {horizon}, K = {h.shape[0]}, A), "
                             f"got {tuple(actions.shape)}")
    given = actions if actions is not None else (None if first_action is None else first_action[None])
    use_obs = wm.cfg.actor_obs_input
    feats = [wm.features(h, z)]
    taken = []
    inputs = []
    offset = anchor_offset(wm, feats[0], start_obs, anchor_cols) if use_obs else None
    for step in range(horizon):
        obs = start_obs if step == 0 else anchored_actor_obs(wm, feats[-1], offset, anchor_cols)
        inp = actor_input(wm, feats[-1], obs, use_obs)
        if given is not None and step < given.shape[0]:
            action = given[step]
        elif mode:
            action = actor.mode(inp)
        else:
            action = actor(inp).sample().clamp(-1.0, 1.0)
        h = wm.rssm.sequence(h, z, action)
        z, _ = wm.rssm.prior(h, mode=mode)
        feats.append(wm.features(h, z))
        taken.append(action)
        inputs.append(inp)
    return {"feat": torch.stack(feats), "action": torch.stack(taken),
            "actor_in": torch.stack(inputs)}


class ActorCritic(nn.Module):
    """Actor, critic and slow critic with DreamerV3's imagination losses."""

    def __init__(self, cfg: ModelConfig, act_dim: int, obs_dim: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.actor_obs_input and obs_dim < 1:
            raise ValueError("actor_obs_input needs obs_dim >= 1")
        in_dim = cfg.feat_dim + (obs_dim if cfg.actor_obs_input else 0)
        self.actor = Actor(in_dim, act_dim, cfg.hidden, cfg.mlp_layers,
                           cfg.actor_min_std, cfg.actor_max_std)
        bins = make_bins(cfg.reward_bins, cfg.bin_low, cfg.bin_high)
        self.critic = TwoHotHead(cfg.feat_dim, cfg.hidden, cfg.mlp_layers, bins)
        self.slow_critic = copy.deepcopy(self.critic)
        for param in self.slow_critic.parameters():
            param.requires_grad_(False)
        self.returns = ReturnNormaliser(cfg.return_decay, cfg.return_low_percentile,
                                        cfg.return_high_percentile, cfg.return_limit)

    @torch.no_grad()
    def update_slow_critic(self) -> None:
        """slow <- (1 - f) slow + f critic."""
        frac = self.cfg.slow_critic_fraction
        for slow, fast in zip(self.slow_critic.parameters(), self.critic.parameters()):
            slow.mul_(1.0 - frac).add_(fast, alpha=frac)

    def loss(self, wm: WorldModel, h: torch.Tensor, z: torch.Tensor, rl_weight: float,
             bc_feat: torch.Tensor | None = None, bc_action: torch.Tensor | None = None,
             bc_weight: float = 0.0, start_obs: torch.Tensor | None = None,
             anchor_cols: torch.Tensor | None = None) -> ActorCriticLosses:
        """Imagination losses from start states h (K, deter), z (K, Z) (detached here).

        ``bc_feat`` (N, .) / ``bc_action`` (N, A): actor inputs (see :func:`actor_input`) at
        posterior states and expert actions for the behaviour-cloning term (skipped when None or
        ``bc_weight`` is 0). ``start_obs`` (K, O): raw observations of the start states.
        ``anchor_cols``: see :func:`imagine`.
        """
        cfg = self.cfg
        with torch.no_grad():
            traj = imagine(wm, self.actor, h.detach(), z.detach(), cfg.imag_horizon,
                           start_obs=start_obs, anchor_cols=anchor_cols)
            feat, action = traj["feat"], traj["action"]  # (H+1, K, F), (H, K, A)
            reward = wm.reward.mean(feat[1:])  # (H, K)
            cont = torch.sigmoid(wm.cont(feat[1:]).squeeze(-1))  # (H, K)
            value = self.critic.mean(feat)  # (H+1, K)
            slow_value = self.slow_critic.mean(feat[:-1])  # (H, K)
            ret = lambda_returns(reward, cont, value, cfg.gamma, cfg.lam)  # (H, K)
            # weight of step t: probability the imagined episode is still running, discounted
            weight = torch.cumprod(
                torch.cat([torch.ones_like(cont[:1]), cfg.gamma * cont[:-1]]), 0)  # (H, K)
            scale = self.returns.update(ret)
            adv = (ret - value[:-1]) / scale
        dist = self.actor(traj["actor_in"])
        logp = dist.log_prob(action).sum(-1)  # (H, K)
        entropy = dist.entropy().sum(-1)
        reinforce = -(weight * (logp * adv + cfg.entropy_scale * entropy)).mean()
        actor_loss = rl_weight * reinforce
        bc_value = 0.0
        if bc_feat is not None and bc_action is not None and bc_weight > 0 and len(bc_feat):
            bc = -self.actor(bc_feat.detach()).log_prob(bc_action).sum(-1).mean()
            actor_loss = actor_loss + bc_weight * bc
            bc_value = bc.item()
        # one critic forward serves both targets: the lambda-return and the slow critic's value
        logp_bins = torch.log_softmax(self.critic(feat[:-1]), -1)  # (H, K, bins)
        bins = self.critic.bins
        target = twohot(symlog(ret), bins) + cfg.slow_critic_scale * twohot(symlog(slow_value), bins)
        critic_loss = (weight * -(target * logp_bins).sum(-1)).mean()
        return ActorCriticLosses(
            actor=actor_loss, critic=critic_loss, bc=bc_value, reinforce=reinforce.item(),
            entropy=entropy.mean().item(), imag_return=ret.mean().item(), return_scale=scale)

    def bc_loss(self, bc_feat: torch.Tensor, bc_action: torch.Tensor) -> torch.Tensor:
        """Behaviour cloning alone (pretraining): mean -log pi(a_expert | s)."""
        return -self.actor(bc_feat.detach()).log_prob(bc_action).sum(-1).mean()
