"""The agent: world model + actor + critic, and the inference API the ROS nodes use.

    agent = load_agent(path)                  # validates; raises CheckpointError naming the problem
    filt = agent.new_filter()                 # owns the recurrent state (like SheepRL's PlayerDV3)
    latent = filt.update(obs, prev_action)    # obs (obs_dim,) raw; prev_action (4,) in [-1, 1]
    action = agent.act(latent)                # (4,) in [-1, 1], actor mean (deterministic)
    imag = agent.imagine(latent, n=16, first_action=None)
    imag.obs (n, obs_dim) raw units, imag.reward (n,), imag.action (n, 4)

Timeline at control step t (x_t has just arrived):

    t-1            t                                   t+1 ... t+n
    a_{t-1} ──►  latent_t = filt.update(x_t, a_{t-1})
                 a_t = act(latent_t)  (or first_action = the command actually sent)
                 imagine: h_{t+1} = GRU(h_t, [z_t, a_t]), z_{t+1} ~ prior (argmax) ...
                 imag.obs[i-1] ≈ x_{t+i}, imag.reward[i-1] ≈ r_{t+i},
                 imag.action[i-1] = a_{t+i-1} (action[0] = a_t)

After ``filt.reset()`` the next update starts from the zero state and ignores ``prev_action``
(the training data has zero previous action at an episode's first step).
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from wm_monitor.agent.actor_critic import ActorCritic, imagine as imagine_rollout
from wm_monitor.agent.checkpoint import (FORMAT, SCHEMA_VERSION, CheckpointError,
                                         check_state_dict, read_checkpoint, save_checkpoint)
from wm_monitor.agent.fast_rollout import InferenceKernel, weight_tensors, weights_version
from wm_monitor.agent import jit_kernel, torch_inference
from wm_monitor.agent.presets import OBS_VECTOR, ModelConfig
from wm_monitor.agent.rssm import WorldModel
from wm_monitor.task.observation import ACTION_SIZE, ActionScaling, LayoutError, ObservationLayout, finite_vector

DEFAULT_HORIZON = 16
# encoder input / decoder target: symlog((x - obs_mean) / obs_std), statistics in the weights
OBS_NORMALISATION = "standardise_symlog"


@dataclass(frozen=True)
class Latent:
    """Model state s_t = (h_t, z_t), each (1, dim) float32 tensors (batch of one), and the raw
    observation x_t (1, obs_dim) it was filtered from (read by an actor with observation input)."""

    h: torch.Tensor
    z: torch.Tensor
    obs: Optional[torch.Tensor] = None
    # z as flat class indices (stoch,), kept by a compiled-backend filter (saves re-deriving them)
    z_index: Optional[np.ndarray] = None


@dataclass(frozen=True)
class Imagination:
    """Open-loop prediction for steps t+1..t+n (raw units, float32 arrays)."""

    obs: np.ndarray  # (n, obs_dim)
    reward: np.ndarray  # (n,)
    action: np.ndarray  # (n, act_dim); action[0] is the action at the base step t


class Agent:
    """World model, actor and critic with their observation layout and action scaling."""

    def __init__(self, cfg: ModelConfig, layout: ObservationLayout,
                 action_scaling: ActionScaling, act_dim: int = ACTION_SIZE,
                 backend: str = jit_kernel.REFERENCE_BACKEND) -> None:
        self.cfg = cfg
        self.layout = layout
        self.action_scaling = action_scaling
        self.obs_dim = layout.size
        self.act_dim = act_dim
        self.wm = WorldModel(cfg, self.obs_dim, act_dim)
        self.ac = ActorCritic(cfg, act_dim, self.obs_dim)
        self.provenance: dict = {}
        self._kernel: Optional[InferenceKernel] = None
        self._fast: Any = None  # the backend's kernel (the reference kernel itself for "numpy")
        self._kernel_version = -1
        self._weights = weight_tensors((self.wm, self.ac.actor))
        self._anchor = anchor_columns(cfg, layout)
        self._integrated = integrated_columns(cfg, layout)
        # image models run through torch (agent.torch_inference), not the numpy / compiled kernels
        self.torch_path = cfg.obs_kind != OBS_VECTOR
        self.backend = jit_kernel.REFERENCE_BACKEND
        self.set_backend(backend)

    def set_backend(self, backend: str) -> None:
        """Select the inference backend (``jit_kernel.BACKENDS``; docs/inference_speed.md). A
        backend that cannot run here (numba missing or disabled for ``jit_*``, onnxruntime or onnx
        missing for ``ort_*``) raises RuntimeError naming the package."""
        if backend not in jit_kernel.BACKENDS:
            raise ValueError(f"inference backend must be one of {list(jit_kernel.BACKENDS)}, got {backend!r}")
        if self.torch_path and backend != jit_kernel.REFERENCE_BACKEND:
            raise RuntimeError(f"inference backend {backend!r}: "
                               + torch_inference.KERNEL_REFUSAL.format(kind=self.cfg.obs_kind))
        missing = jit_kernel.backend_unavailable(backend)
        if missing is not None:
            raise RuntimeError(f"inference backend {backend!r}: {missing}")
        self.backend = backend
        self._fast = None

    @property
    def compiled(self) -> bool:
        """A backend other than the numpy reference (numba or onnxruntime) is selected."""
        return self.backend != jit_kernel.REFERENCE_BACKEND

    # ------------------------------------------------------------------ inference
    def new_filter(self) -> "LatentFilter":
        """A fresh stateful filter (zero state)."""
        return LatentFilter(self)

    def inference(self) -> InferenceKernel:
        """The numpy inference kernel (filter step, actor, imagination) of the current weights;
        rebuilt when a parameter or buffer changed in place since it was made."""
        if self.torch_path:
            raise RuntimeError(torch_inference.KERNEL_REFUSAL.format(kind=self.cfg.obs_kind))
        version = weights_version(self._weights)
        if self._kernel is None or version != self._kernel_version:
            with torch.no_grad():
                self._kernel = InferenceKernel(self.wm, self.ac.actor, self._actor_anchor)
            self._kernel_version = version
            self._fast = None
        return self._kernel

    def fast_kernel(self) -> Any:
        """The selected backend's kernel (``InferenceKernel`` for "numpy", else a
        ``jit_kernel.JitKernel`` or ``ort_kernel.OrtKernel``), rebuilt with the reference kernel."""
        ref = self.inference()
        if self._fast is None:
            self._fast = jit_kernel.make_kernel(ref, self.backend)
        return self._fast

    def _z_index(self, kernel: Any, latent: Latent) -> np.ndarray:
        return latent.z_index if latent.z_index is not None else kernel.indices(latent.z[0].numpy())

    def act(self, latent: Latent) -> np.ndarray:
        """Deterministic action (actor mean) (act_dim,) in [-1, 1] for ``latent``."""
        if self.torch_path:
            return torch_inference.act(self.wm, self.ac.actor, latent.h, latent.z)
        if self.compiled:
            fast = self.fast_kernel()
            # .numpy()[0], not [0].numpy(): a numpy view costs a fraction of a torch index
            obs = None if latent.obs is None or not self.cfg.actor_obs_input else latent.obs.numpy()[0]
            return fast.act_index(latent.h.numpy()[0], self._z_index(fast, latent), obs)
        kernel = self.inference()
        obs_in = None if latent.obs is None or not self.cfg.actor_obs_input else \
            kernel.normalise(latent.obs[0].numpy())
        return kernel.act(latent.h[0].numpy(), obs_in, latent.z[0].numpy()).astype(np.float32)

    @property
    def _actor_anchor(self) -> Optional[np.ndarray]:
        """The anchored columns the actor reads in imagination (``actor_anchored_input``), or None."""
        return self._anchor if self.cfg.actor_anchored_input else None  # (validated: obs input, groups)

    def anchor_columns_tensor(self, device: Optional[torch.device] = None) -> Optional[torch.Tensor]:
        """The anchored observation columns (``ModelConfig.anchor_groups``) as a tensor, or None."""
        return torch.from_numpy(self._anchor).to(device) if self._anchor.size else None

    def actor_anchor_columns(self, device: Optional[torch.device] = None) -> Optional[torch.Tensor]:
        """:attr:`_actor_anchor` as a tensor (for ``ActorCritic.loss`` in training), or None."""
        return self.anchor_columns_tensor(device) if self.cfg.actor_anchored_input else None

    def set_anchor_groups(self, groups: Sequence[str],
                          actor_anchored_input: Optional[bool] = None) -> None:
        """Anchor these observation groups from now on (``ModelConfig.anchor_groups``), and (when
        given) whether the actor reads the anchored prediction in imagination. The weights are
        unchanged, so a model trained with one choice can be predicted with another, e.g. to compare."""
        if actor_anchored_input is None:  # kept, unless nothing is anchored any more
            reads = self.cfg.actor_anchored_input and bool(groups)
        else:
            reads = bool(actor_anchored_input)
        cfg = dataclasses.replace(self.cfg, anchor_groups=tuple(groups), actor_anchored_input=reads)
        self._anchor = anchor_columns(cfg, self.layout)  # raises naming a group the layout lacks
        self.cfg = cfg
        self._kernel = None  # the kernels hold the actor's anchored columns
        self._fast = None

    def _anchor_shift(self, h: np.ndarray, z: np.ndarray, start_obs: Optional[np.ndarray]) -> Optional[np.ndarray]:
        """The base step's reconstruction error ``start_obs - D(h, z)`` on the anchored groups
        (``ModelConfig.anchor_groups``), (..., len(cols)); None when nothing is anchored. Decoded by
        the numpy reference kernel whatever the backend (one decoder pass; the predictions' own
        arithmetic stays the backend's), once per prediction: the actor's input reuses it."""
        cols = self._anchor
        if cols.size == 0:
            return None
        if start_obs is None:
            raise ValueError(f"model.anchor_groups {list(self.cfg.anchor_groups)}: anchored predictions "
                             "need the observation the start state was filtered from (start_obs)")
        return self.inference().anchor_shift(h, z, start_obs, cols)

    def _anchored(self, obs: np.ndarray, shift: Optional[np.ndarray],
                  start_obs: Optional[np.ndarray] = None) -> np.ndarray:
        """The predictions ``obs`` (n, ..., O) as published: the anchored groups shifted by ``shift``
        (:meth:`_anchor_shift`), then the integrated groups (``ModelConfig.integrated_groups``) made
        the integral of their rates from the measured ``start_obs`` (..., O)."""
        if shift is None and not self._integrated:
            return obs
        out = np.array(obs, dtype=np.float32, copy=True)
        if shift is not None:
            out[..., self._anchor] += shift
        if self._integrated:
            if start_obs is None:
                raise ValueError(f"model.integrated_groups {[list(p) for p in self.cfg.integrated_groups]}: "
                                 "integrated predictions need the observation the start state was filtered "
                                 "from (start_obs)")
            integrate_rates(out, start_obs, self._integrated, self.cfg.integration_dt)
        return out

    def imagine(self, latent: Latent, n: int = DEFAULT_HORIZON,
                first_action: Optional[np.ndarray] = None) -> Imagination:
        """Predict n observations, rewards and the actor's actions after ``latent`` (see module doc)."""
        if n < 1:
            raise ValueError(f"imagination horizon n must be >= 1, got {n}")
        first = None if first_action is None else np.clip(
            finite_vector(first_action, self.act_dim, "first_action").astype(np.float32), -1.0, 1.0)
        start = None if latent.obs is None else latent.obs[0].numpy()
        if self.torch_path:
            obs, reward, action = self.imagine_reference(
                latent.h, latent.z, n, None if first is None else torch.from_numpy(first)[None], None)
            return Imagination(obs=obs[:, 0].numpy(), reward=reward[:, 0].numpy(), action=action[:, 0].numpy())
        h, z = latent.h[0].numpy(), latent.z[0].numpy()
        shift = self._anchor_shift(h, z, start)
        if self.compiled:
            fast = self.fast_kernel()
            obs, reward, action = fast.rollout_index(h, self._z_index(fast, latent), first, n, start,
                                                     self._actor_shift(shift))
        else:
            # a batch of one runs on 1-D vectors: the fastest numpy path (see fast_rollout)
            obs, reward, action = self.inference().rollout(h, z, first, n, start,
                                                           actor_offset=self._actor_shift(shift))
        return Imagination(obs=self._anchored(obs, shift, start), reward=reward, action=action)

    def _actor_shift(self, shift: Optional[np.ndarray]) -> Optional[np.ndarray]:
        """``shift`` when the actor reads the anchored prediction (the kernel's columns are the same)."""
        return shift if self._actor_anchor is not None else None

    def imagine_batch(self, h: torch.Tensor, z: torch.Tensor, n: int,
                      first_action: Optional[torch.Tensor] = None,
                      start_obs: Optional[torch.Tensor] = None) -> tuple:
        """Batched open-loop prediction: h (K, deter), z (K, Z) -> obs (n, K, O) raw,
        reward (n, K), action (n, K, A) (torch tensors). Deterministic (actor mean, prior argmax).
        ``start_obs`` (K, O): the raw observations the start states were filtered from (used by
        an actor with observation input; the decoded observation otherwise)."""
        if n < 1:
            raise ValueError(f"imagination horizon n must be >= 1, got {n}")
        if self.torch_path:
            return self.imagine_reference(h, z, n, first_action, start_obs)

        def arr(t: Optional[torch.Tensor]) -> Optional[np.ndarray]:
            return None if t is None else t.detach().numpy().astype(np.float32, copy=False)

        hs, zs, x0 = arr(h), arr(z), arr(start_obs)
        shift = self._anchor_shift(hs, zs, x0)
        # the actor's anchored input reuses the shift (onnxruntime refuses that actor)
        obs, reward, action = self.fast_kernel().rollout(hs, zs, arr(first_action), n, x0, self._actor_shift(shift))
        obs = self._anchored(obs, shift, x0)
        return tuple(torch.from_numpy(np.ascontiguousarray(x)) for x in (obs, reward, action))

    def imagine_reference(self, h: torch.Tensor, z: torch.Tensor, n: int,
                          first_action: Optional[torch.Tensor] = None,
                          start_obs: Optional[torch.Tensor] = None,
                          actions: Optional[torch.Tensor] = None) -> tuple:
        """:meth:`imagine_batch` through the training code path (slower; for tests and
        diagnostics). ``actions`` (G, K, A): the first G actions given instead of the actor's."""
        with torch.inference_mode():
            traj = imagine_rollout(self.wm, self.ac.actor, h, z, n, mode=True,
                                   first_action=first_action, start_obs=start_obs,
                                   anchor_cols=self.actor_anchor_columns(), actions=actions)
            feat = traj["feat"][1:]  # (n, K, F): all predicted states decoded in one call
            obs = self.wm.denormalise(self.wm.decoder(feat))
            reward = self.wm.reward.mean(feat)
            cols = self.anchor_columns_tensor()
            if cols is not None:
                if start_obs is None:
                    raise ValueError("anchored predictions need start_obs (model.anchor_groups)")
                base = self.wm.denormalise(self.wm.decoder(self.wm.features(h, z)))
                obs = obs.clone()
                obs[..., cols] += start_obs[..., cols] - base[..., cols]
            if self._integrated:
                if start_obs is None:
                    raise ValueError("integrated predictions need start_obs (model.integrated_groups)")
                out = obs.numpy().copy()
                integrate_rates(out, start_obs.numpy(), self._integrated, self.cfg.integration_dt)
                obs = torch.from_numpy(out)
        return obs, reward, traj["action"]

    def set_integrated_groups(self, pairs: Sequence[Sequence[str]], dt: Optional[float] = None) -> None:
        """Predict these (integral, rate) group pairs by integration from now on
        (``ModelConfig.integrated_groups``; ``dt`` defaults to the model's ``integration_dt``). The
        weights and the imagined actions are unchanged, so the two predictions can be compared."""
        cfg = dataclasses.replace(self.cfg, integrated_groups=tuple(tuple(p) for p in pairs),
                                  integration_dt=self.cfg.integration_dt if dt is None else dt)
        self._integrated = integrated_columns(cfg, self.layout)  # raises naming a group the layout lacks
        self.cfg = cfg

    def warm_up(self, n: int = DEFAULT_HORIZON) -> None:
        """Run the inference path a few times so the first real step is not the slow one
        (the kernel is built and numpy/BLAS allocate their buffers on the first calls)."""
        filt = self.new_filter()
        for _ in range(3):
            latent = filt.update(np.zeros(self.obs_dim, np.float32), np.zeros(self.act_dim))
            self.imagine(latent, n)
            self.imagine(latent, n, first_action=np.zeros(self.act_dim))

    # ------------------------------------------------------------------ checkpoints
    def modules(self) -> dict:
        """The weight groups saved in a checkpoint."""
        return {"world_model": self.wm, "actor": self.ac.actor, "critic": self.ac.critic}

    def checkpoint_payload(self, provenance: Mapping[str, Any]) -> dict:
        """The checkpoint dict (see :mod:`wm_monitor.agent.checkpoint`)."""
        return {
            "format": FORMAT,
            "schema_version": SCHEMA_VERSION,
            "model_config": self.cfg.to_dict(),
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "layout": self.layout.to_dict(),
            "action_scaling": self.action_scaling.to_dict(),
            "normalisation": {"observation": OBS_NORMALISATION, "reward": "symlog_twohot",
                              "obs_mean": self.wm.obs_mean.detach().cpu().clone(),
                              "obs_std": self.wm.obs_std.detach().cpu().clone(),
                              "return": self.ac.returns.state_dict()},
            "weights": {name: {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
                        for name, module in self.modules().items()},
            "provenance": dict(provenance),
        }

    def save(self, path: str | os.PathLike, provenance: Mapping[str, Any]) -> Path:
        """Write a checkpoint atomically."""
        return save_checkpoint(self.checkpoint_payload(provenance), path)


def anchor_columns(cfg: ModelConfig, layout: ObservationLayout) -> np.ndarray:
    """Observation columns (int64, vector order) of ``cfg.anchor_groups``; a group the layout
    lacks raises ValueError naming it."""
    unknown = [g for g in cfg.anchor_groups if g not in layout.groups]
    if unknown:
        raise ValueError(f"model.anchor_groups {unknown} are not groups of the observation layout "
                         f"{list(layout.groups)}")
    return np.array([i for g in layout.groups if g in cfg.anchor_groups
                     for i in range(*layout.slice(g).indices(layout.size))], dtype=np.int64)


def integrated_columns(cfg: ModelConfig, layout: ObservationLayout) -> Tuple[Tuple[np.ndarray, np.ndarray], ...]:
    """(integral columns, rate columns) of each pair of ``cfg.integrated_groups``; a group the
    layout lacks, or a pair of groups of different sizes, raises ValueError naming it."""
    out = []
    for integral, rate in cfg.integrated_groups:
        unknown = [g for g in (integral, rate) if g not in layout.groups]
        if unknown:
            raise ValueError(f"model.integrated_groups {unknown} are not groups of the observation layout "
                             f"{list(layout.groups)}")
        cols = [np.arange(layout.size)[layout.slice(g)] for g in (integral, rate)]
        if cols[0].size != cols[1].size:
            raise ValueError(f"model.integrated_groups [{integral}, {rate}]: {integral} has {cols[0].size} "
                             f"values, {rate} {cols[1].size}")
        out.append((cols[0].astype(np.int64), cols[1].astype(np.int64)))
    return tuple(out)


def integrate_rates(obs: np.ndarray, start_obs: np.ndarray,
                    pairs: Sequence[Tuple[np.ndarray, np.ndarray]], dt: float) -> None:
    """In place: ``obs`` (n, ..., O) predicts steps t+1..t+n; each pair's integral columns become
    the measured value at t (``start_obs`` (..., O)) plus the trapezoid integral of the predicted
    rate, starting from the measured rate at t (float64 sums)."""
    x0 = np.asarray(start_obs, dtype=np.float64)
    for ic, rc in pairs:
        rates = np.concatenate([x0[None][..., rc], obs[..., rc].astype(np.float64)], axis=0)  # (n + 1, ..., k)
        obs[..., ic] = x0[..., ic] + dt * np.cumsum(0.5 * (rates[1:] + rates[:-1]), axis=0)


class LatentFilter:
    """Stateful posterior filter: one observation and the previous action in, latent out."""

    def __init__(self, agent: Agent) -> None:
        self.agent = agent
        self.reset()

    def reset(self) -> None:
        """Back to the zero state; the next update is treated as an episode's first step."""
        cfg = self.agent.cfg
        self._h = np.zeros(cfg.deter, np.float32)
        self._z = np.zeros(cfg.stoch_flat, np.float32)  # one-hot (zeros before the first step)
        self._zi = np.full(cfg.stoch, -1, np.int64)  # the same as flat indices (-1: none set)
        self._first = True
        self.latent: Optional[Latent] = None

    def update(self, obs: np.ndarray, prev_action: np.ndarray) -> Latent:
        """Fold in x_t with a_{t-1}; returns latent_t (posterior argmax, deterministic)."""
        agent = self.agent
        x = finite_vector(obs, agent.obs_dim, "obs").astype(np.float32)
        a = finite_vector(prev_action, agent.act_dim, "prev_action").astype(np.float32)
        if self._first:
            a = np.zeros_like(a)
        zi = None
        if agent.torch_path:
            h, z = torch_inference.filter_step(agent.wm, self._h, self._z, a, x)
        elif agent.compiled:
            fast = agent.fast_kernel()
            h, zi = fast.filter_step(self._h, self._zi, a, x)
            z = fast.onehot(zi)
        else:
            kernel = agent.inference()
            h = kernel.sequence(self._h, a, self._z)
            z = kernel.onehot(kernel.posterior(h, x))
        self._h, self._z, self._first = h, z, False
        if zi is not None:
            self._zi = zi
        self.latent = Latent(h=torch.from_numpy(h[None]), z=torch.from_numpy(z[None]),
                             obs=torch.from_numpy(x[None]), z_index=zi)
        return self.latent


def resolve_backend(backend: Optional[str] = None) -> str:
    """The inference backend to use: ``backend`` if given (not empty), else the environment's
    ``WM_MONITOR_INFERENCE``, else ``jit_kernel.DEFAULT_BACKEND``; a compiled default that cannot
    run here falls back to the numpy reference (an explicitly named one raises instead)."""
    if backend:
        return backend
    named = jit_kernel.env_backend()
    if named:
        return named
    if jit_kernel.backend_unavailable(jit_kernel.DEFAULT_BACKEND) is not None:
        return jit_kernel.REFERENCE_BACKEND
    return jit_kernel.DEFAULT_BACKEND


def load_agent(path: str | os.PathLike, expected_layout: Optional[ObservationLayout] = None,
               threads: Optional[int] = 1, warm_up: bool = True, backend: Optional[str] = None,
               act_dim: int = ACTION_SIZE) -> Agent:
    """Load and validate a checkpoint; raises :class:`CheckpointError` naming what is wrong.

    ``expected_layout``: the layout the caller will feed (default: this code's default layout);
    a checkpoint trained on another layout is refused. ``threads``: torch intra-op and BLAS
    threads (1 by default: the nodes share a small CPU); None leaves the settings alone. ``warm_up``
    runs the inference path a few times so that the first control step is not slow. ``backend``:
    the inference backend (see :func:`resolve_backend`; None / "" = the default). ``act_dim``: the
    action size the caller will feed (the quadcopter's 4 by default; another environment's, e.g.
    ``wm_monitor.envs``, with its ``expected_layout``).
    """
    from wm_monitor.task.observation import default_layout

    if threads is not None:
        torch.set_num_threads(threads)
        # inference runs in numpy (fast_rollout): its BLAS gets the same thread budget
        threadpool_limits(threads, user_api="blas")
    path = Path(path)
    data = read_checkpoint(path)
    try:
        cfg = ModelConfig.from_dict(data["model_config"])
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: bad model_config: {exc}") from None
    try:
        layout = ObservationLayout.from_dict(data["layout"])
    except (LayoutError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: bad layout: {exc}") from None
    expected = expected_layout if expected_layout is not None else default_layout()
    if layout != expected:
        raise CheckpointError(
            f"{path}: layout mismatch: checkpoint groups {list(layout.groups)} monitored "
            f"{list(layout.monitored)}, expected groups {list(expected.groups)} monitored "
            f"{list(expected.monitored)}")
    if data["obs_dim"] != layout.size:
        raise CheckpointError(f"{path}: obs_dim {data['obs_dim']!r} does not match the layout "
                              f"size {layout.size}")
    if data["act_dim"] != act_dim:
        raise CheckpointError(f"{path}: act_dim {data['act_dim']!r}, expected {act_dim}")
    try:
        scaling = ActionScaling.from_dict(data["action_scaling"])
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: bad action_scaling: {exc}") from None
    try:
        chosen = jit_kernel.REFERENCE_BACKEND if cfg.obs_kind != OBS_VECTOR and not backend else \
            resolve_backend(backend)  # image models: the reference (torch) path unless one is named
        agent = Agent(cfg, layout, scaling, int(data["act_dim"]), backend=chosen)
    except ValueError as exc:  # e.g. anchor groups the layout lacks
        raise CheckpointError(f"{path}: bad model_config: {exc}") from None
    for name, module in agent.modules().items():
        check_state_dict(path, name, module.state_dict(), data["weights"][name])
        module.load_state_dict(data["weights"][name])
    norm = data["normalisation"]
    if not isinstance(norm, dict) or norm.get("observation") != OBS_NORMALISATION \
            or "return" not in norm:
        raise CheckpointError(f"{path}: normalisation must name observation "
                              f"{OBS_NORMALISATION!r} and carry 'return', got "
                              f"{norm.get('observation') if isinstance(norm, dict) else norm!r}")
    if not bool((agent.wm.obs_std > 0).all()):
        raise CheckpointError(f"{path}: weights.world_model.obs_std must be > 0")
    agent.ac.returns.load_state_dict(norm["return"])
    agent.ac.slow_critic.load_state_dict(agent.ac.critic.state_dict())
    agent.provenance = dict(data["provenance"])
    for module in agent.modules().values():
        module.eval()
    if warm_up:
        agent.warm_up()
    return agent
