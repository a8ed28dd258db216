"""One DreamerV3 gradient step, shared by every trainer (the quadcopter's and the other systems').

    learner = Learner(agent, settings, device)
    row = learner.update(replay, rng, rl_weight, bc_weight)   # world model, then actor + critic

World model on a replay batch (B windows of T steps), then actor and critic on rollouts imagined
from ``imag_starts`` of its posterior states. Behaviour cloning (``bc_weight`` > 0) uses the steps
that carry an expert action (``ReplayBuffer``: ``has_expert``); with ``bc_weight`` 0 it is pure RL in
imagination. The first ``burn_in`` steps of a window that does not start at an episode start are
kept out of behaviour cloning and imagination starts (their latents know little).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from wm_monitor.agent.actor_critic import actor_input
from wm_monitor.agent.agent import Agent
from wm_monitor.agent.open_loop import open_loop_loss, open_loop_starts
from wm_monitor.agent.replay import ReplayBuffer


@dataclass(frozen=True)
class UpdateSettings:
    """Batch shape, optimisers and gradient clipping of one update; the defaults of every trainer's
    config (``train.TrainConfig`` flat, ``train_env.EnvTrainConfig`` under ``update``)."""

    batch_size: int = 16
    seq_len: int = 64
    imag_starts: int = 256  # imagination start states drawn from the batch's posteriors
    burn_in: int = 8
    lr_model: float = 3e-4
    lr_actor: float = 1e-4
    lr_critic: float = 1e-4
    adam_eps: float = 1e-6
    clip_model: float = 1000.0
    clip_actor: float = 100.0
    clip_critic: float = 100.0

    def __post_init__(self) -> None:
        for name in ("batch_size", "seq_len", "imag_starts"):
            if getattr(self, name) < 1:
                raise ValueError(f"update.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.burn_in < self.seq_len:
            raise ValueError(f"update.burn_in must be in [0, seq_len), got {self.burn_in}")


class Learner:
    """The agent's three Adam optimisers and the update that uses them."""

    def __init__(self, agent: Agent, settings: UpdateSettings, device: torch.device) -> None:
        self.agent = agent
        self.settings = settings
        self.device = device
        wm, ac = agent.wm, agent.ac
        self.opt_model = torch.optim.Adam(wm.parameters(), lr=settings.lr_model, eps=settings.adam_eps)
        self.opt_actor = torch.optim.Adam(ac.actor.parameters(), lr=settings.lr_actor, eps=settings.adam_eps)
        self.opt_critic = torch.optim.Adam(ac.critic.parameters(), lr=settings.lr_critic,
                                           eps=settings.adam_eps)

    def update(self, replay: ReplayBuffer, rng: np.random.Generator, rl_weight: float,
               bc_weight: float) -> dict:
        """World-model step, then actor/critic step on imagined rollouts from its posteriors;
        returns the step's losses (floats)."""
        cfg, agent = self.settings, self.agent
        wm, ac = agent.wm, agent.ac
        batch = {k: v.to(self.device) for k, v in replay.sample(cfg.batch_size, cfg.seq_len, rng).items()}
        steps = batch["obs"].shape[1]
        informed = ((torch.arange(steps, device=self.device) >= cfg.burn_in)[None, :]
                    | (torch.cumsum(batch["episode_start"].int(), 1) > 0))  # (B, T)
        wm_losses, out = wm.loss(batch)
        total = wm_losses.total
        mcfg = agent.cfg
        open_loop = consistency = float("nan")
        if mcfg.open_loop_scale > 0 or mcfg.action_consistency_scale > 0:
            b, t = open_loop_starts(informed, mcfg.open_loop_horizon, mcfg.open_loop_starts)
            ol = open_loop_loss(wm, out, batch, b, t, mcfg.open_loop_horizon,
                                agent.anchor_columns_tensor(self.device),
                                ac.actor if mcfg.action_consistency_scale > 0 else None,
                                agent.actor_anchor_columns(self.device))
            total = total + mcfg.open_loop_scale * ol.prediction
            open_loop = ol.prediction.item()
            if ol.action is not None:
                total = total + mcfg.action_consistency_scale * ol.action
                consistency = ol.action.item()
        self.opt_model.zero_grad(set_to_none=True)
        total.backward()
        model_norm = torch.nn.utils.clip_grad_norm_(wm.parameters(), cfg.clip_model)
        self.opt_model.step()

        h = out["h"].detach().reshape(-1, agent.cfg.deter)
        z = out["z"].detach().reshape(-1, agent.cfg.stoch_flat)
        feat = wm.features(h, z)
        informed = informed.reshape(-1)  # (B*T,)
        expert = batch["has_expert"].reshape(-1) & informed
        obs_flat = batch["obs"].reshape(-1, agent.obs_dim)
        with torch.no_grad():
            bc_input = actor_input(wm, feat[expert], obs_flat[expert], agent.cfg.actor_obs_input)
        bc_action = batch["expert_action"].reshape(-1, agent.act_dim)[expert]
        candidates = torch.nonzero(informed).squeeze(-1)
        # drawn on the CPU generator whatever the device: the same run on every device
        pick = candidates[torch.randperm(candidates.shape[0])[: cfg.imag_starts].to(self.device)]
        ac_losses = ac.loss(wm, h[pick], z[pick], rl_weight, bc_input, bc_action, bc_weight,
                            start_obs=obs_flat[pick], anchor_cols=agent.actor_anchor_columns(self.device))
        self.opt_actor.zero_grad(set_to_none=True)
        self.opt_critic.zero_grad(set_to_none=True)
        (ac_losses.actor + ac_losses.critic).backward()
        torch.nn.utils.clip_grad_norm_(ac.actor.parameters(), cfg.clip_actor)
        torch.nn.utils.clip_grad_norm_(ac.critic.parameters(), cfg.clip_critic)
        self.opt_actor.step()
        self.opt_critic.step()
        ac.update_slow_critic()
        return {
            "loss_model": total.item(), "loss_decoder": wm_losses.decoder, "loss_open_loop": open_loop,
            "loss_action_consistency": consistency,
            "loss_decoder_diff": wm_losses.decoder_diff,
            "loss_reward": wm_losses.reward, "loss_cont": wm_losses.cont,
            "kl_dyn": wm_losses.kl_dyn, "kl_rep": wm_losses.kl_rep,
            "grad_norm_model": float(model_norm), "loss_actor": ac_losses.actor.item(),
            "loss_bc": ac_losses.bc, "bc_weight": bc_weight, "loss_reinforce": ac_losses.reinforce,
            "loss_critic": ac_losses.critic.item(), "actor_entropy": ac_losses.entropy,
            "imag_return": ac_losses.imag_return, "return_scale": ac_losses.return_scale,
        }

    def state_dict(self) -> dict:
        """The optimisers' states (for a training state file)."""
        return {"opt_model": self.opt_model.state_dict(), "opt_actor": self.opt_actor.state_dict(),
                "opt_critic": self.opt_critic.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Inverse of :meth:`state_dict`."""
        self.opt_model.load_state_dict(state["opt_model"])
        self.opt_actor.load_state_dict(state["opt_actor"])
        self.opt_critic.load_state_dict(state["opt_critic"])


def fit_observation_normaliser(agent: Agent, replay: ReplayBuffer, std_min: float) -> None:
    """The world model's observation mean / std over the replay's steps, std floored at ``std_min``."""
    obs = torch.from_numpy(replay.data["obs"][: len(replay)]).double()
    mean = obs.mean(0)
    std = obs.std(0).clamp_min(std_min)
    agent.wm.set_normaliser(mean.float(), std.float())
