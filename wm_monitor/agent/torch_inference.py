"""Inference through the torch modules (filter step, actor mean), for models the numpy kernel
(``fast_rollout``) does not run: image world models (``ModelConfig.obs_kind == "image"``, a CNN).
Imagination goes through ``Agent.imagine_reference`` (``actor_critic.imagine(mode=True)``).
Deterministic like the kernel: posterior argmax, actor mean.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np
import torch

from wm_monitor.agent.networks import Actor
from wm_monitor.agent.rssm import WorldModel

KERNEL_REFUSAL = ("the numpy inference kernel (fast_rollout) and the compiled backends (jit_*, ort_*) run "
                  "MLP world models on vector observations; this model has model.obs_kind {kind!r} (a CNN "
                  "encoder / decoder) and runs through torch (agent.torch_inference)")


def filter_step(wm: WorldModel, h: np.ndarray, z: np.ndarray, action: np.ndarray,
                obs: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """h_t = GRU(h_{t-1}, [z_{t-1}, a_{t-1}]), z_t = argmax q(z | h_t, enc(x_t)): (deter,), (Z,),
    (A,), (O,) float32 -> (h_t (deter,), z_t one-hot (Z,))."""
    dev = wm.obs_mean.device  # the model may sit on a training device

    def tensor(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(x)[None].to(dev)

    with torch.inference_mode():
        h_new = wm.rssm.sequence(tensor(h), tensor(z), tensor(action))
        z_new, _ = wm.rssm.posterior(h_new, wm.embed(tensor(obs)), mode=True)
    return h_new[0].cpu().numpy().copy(), z_new[0].cpu().numpy().copy()


def act(wm: WorldModel, actor: Actor, h: torch.Tensor, z: torch.Tensor) -> np.ndarray:
    """Actor mean (A,) float32 of the latent (h (1, deter), z (1, Z))."""
    dev = wm.obs_mean.device
    with torch.inference_mode():
        return actor.mode(wm.features(h.to(dev), z.to(dev)))[0].cpu().numpy().astype(np.float32)
