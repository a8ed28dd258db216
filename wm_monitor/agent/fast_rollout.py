"""Deterministic open-loop rollout for inference, with as few torch ops as possible.

The ROS world-model node runs filter + 16-step imagination + decode every control step (30 Hz) on
one core, so the Python overhead per op matters more than the FLOPs. This module shares the
weights of the world model and actor (no copies) and drops what inference does not need: no
distributions, no unimix (argmax of the raw prior logits equals the argmax of the unimixed
probabilities, the mix being monotone), no straight-through terms. It is scripted with TorchScript
when available, which removes the per-op interpreter cost; eager otherwise. Same numbers either way
(tested against ``actor_critic.imagine(mode=True)``).
"""
from __future__ import annotations

import warnings
from typing import Optional, Tuple

import torch
import torch.nn.functional as F
from torch import nn


class FastRollout(nn.Module):
    """(h (K, deter), z (K, Z), first action) -> obs (n, K, O) raw, reward (n, K), action (n, K, A)."""

    def __init__(self, wm: nn.Module, actor: nn.Module) -> None:
        super().__init__()
        cfg = wm.cfg
        self.stoch = int(cfg.stoch)
        self.classes = int(cfg.classes)
        self.act_dim = int(actor.act_dim)
        self.use_obs = bool(cfg.actor_obs_input)
        self.img_in = wm.rssm.img_in.body
        self.gru = wm.rssm.gru
        self.prior_body = wm.rssm.prior_net.body
        self.prior_out = wm.rssm.prior_net.out
        self.actor_body = actor.net.body
        self.actor_out = actor.net.out
        self.dec_body = wm.decoder.body
        self.dec_out = wm.decoder.out
        self.rew_body = wm.reward.net.body
        self.rew_out = wm.reward.net.out
        self.register_buffer("bins", wm.reward.bins.clone(), persistent=False)
        # the same tensors as the world model's buffers (not copies): a later load stays visible
        self.register_buffer("obs_mean", wm.obs_mean, persistent=False)
        self.register_buffer("obs_std", wm.obs_std, persistent=False)

    def forward(self, h: torch.Tensor, z: torch.Tensor, first_action: Optional[torch.Tensor],
                n: int, start_obs: Optional[torch.Tensor] = None
                ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        feats = []
        actions = []
        for step in range(n):
            if step == 0 and first_action is not None:
                action = first_action
            else:
                inp = torch.cat([h, z], -1)
                if self.use_obs:
                    if step == 0 and start_obs is not None:
                        x = (start_obs - self.obs_mean) / self.obs_std
                        obs_in = torch.sign(x) * torch.log1p(torch.abs(x))
                    else:
                        obs_in = self.dec_out(self.dec_body(inp))
                    inp = torch.cat([inp, obs_in], -1)
                action = torch.tanh(self.actor_out(self.actor_body(inp))[:, : self.act_dim])
            h = self.gru(self.img_in(torch.cat([z, action], -1)), h)
            logits = self.prior_out(self.prior_body(h)).view(-1, self.stoch, self.classes)
            z = F.one_hot(logits.argmax(-1), self.classes).to(h.dtype).view(-1, self.stoch * self.classes)
            feats.append(torch.cat([h, z], -1))
            actions.append(action)
        feat = torch.stack(feats)  # (n, K, F): every predicted state decoded in one call
        dec = self.dec_out(self.dec_body(feat))
        obs = torch.sign(dec) * torch.expm1(torch.abs(dec)) * self.obs_std + self.obs_mean
        probs = torch.softmax(self.rew_out(self.rew_body(feat)), -1)
        sym = (probs * self.bins).sum(-1)
        reward = torch.sign(sym) * torch.expm1(torch.abs(sym))
        return obs, reward, torch.stack(actions)


def build_fast_rollout(wm: nn.Module, actor: nn.Module) -> nn.Module:
    """TorchScript-compiled :class:`FastRollout` (eager if scripting is unavailable)."""
    module = FastRollout(wm, actor).eval()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # TorchScript deprecation notices
            return torch.jit.script(module)
    except Exception:  # noqa: BLE001 - any scripting failure falls back to the same eager code
        return module
