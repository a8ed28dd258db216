"""``LanderEnv``: gymnasium's LunarLander-v3 (continuous actions) seen through 64x64 RGB images,
with a push as the change (the paper's visual experiment, sec. V, fig. "LunarLander").

Observation: the env's ``rgb_array`` render (600 x 400 pixels) resized to ``image_size`` x
``image_size`` with PIL's box filter (each output pixel the mean of the input pixels it covers; the
whole frame, so the aspect ratio is not kept), as float32 in [0, 1], flattened in (row, column,
channel) order: the layout has one group "pixels" of image_size * image_size * 3 values, and the
monitor's eq. 1 over it is the mean absolute pixel error.

Step timeline (one agent step = ``action_repeat`` env steps at the env's 50 frames/s)::

    obs_0 = reset(seed)                      # terrain, start and initial force from ``seed``
    obs_{k+1}, r_k, term, trunc, info = step(a_k)
        if k + 1 == change.at_step: lander.ApplyLinearImpulse(change.impulse)   (changed episodes)
        r_k = sum of the env's rewards over the repeats
        term: landed at rest or crashed / left the screen; trunc at ``episode_steps``

Rendering needs no display: ``SDL_VIDEODRIVER`` defaults to "dummy" here.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.common.strict_config import require_positive_ints, strict_dataclass
from wm_monitor.envs.episode import ChangedEpisodes
from wm_monitor.task.observation import OBS_DTYPE, ObservationLayout, vector_layout

ENV_ID = "LunarLander-v3"
HEADLESS_SDL = "dummy"  # SDL's video driver when the caller chose none: rendering without a display
PIXELS = "pixels"  # the layout's one group
CHANNELS = 3  # RGB
ACT_DIM = 2  # continuous LunarLander: main engine, lateral engines, each in [-1, 1]
PIXEL_MAX = 255.0  # uint8 render -> [0, 1]


@dataclass(frozen=True)
class LanderPush:
    """A push of the lander in changed episodes: ``ApplyLinearImpulse(impulse)`` at its centre of
    mass just before the step that produces x_{at_step} (Box2D units: kg m/s; +x right, +y up)."""

    at_step: int
    impulse: Tuple[float, float] = (8.0, 8.0)

    def __post_init__(self) -> None:
        if isinstance(self.at_step, bool) or not isinstance(self.at_step, int) or self.at_step < 1:
            raise ValueError(f"change.at_step must be an int >= 1 (a step after reset), got {self.at_step!r}")
        impulse = self.impulse
        if isinstance(impulse, str) or not isinstance(impulse, Sequence) or len(impulse) != 2 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in impulse):
            raise ValueError(f"change.impulse must be two finite numbers (x, y), got {impulse!r}")
        object.__setattr__(self, "impulse", (float(impulse[0]), float(impulse[1])))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "LanderPush":
        """Strict constructor (unknown keys raise ValueError naming them)."""
        return strict_dataclass(cls, data, "change")

    @property
    def kind(self) -> str:
        """The change's kind, as results.json names it."""
        return "push"

    def to_dict(self) -> Dict[str, Any]:
        """The change as results.json states it."""
        return {"at_step": self.at_step, "kind": self.kind, "impulse": list(self.impulse)}

    def describe(self) -> str:
        """One line for a figure title."""
        return f"push ({self.impulse[0]:g}, {self.impulse[1]:g}) kg m/s at step {self.at_step}"


@dataclass(frozen=True)
class LanderConfig:
    """The image size and episode length (YAML: ``env``)."""

    image_size: int = 64
    action_repeat: int = 2
    episode_steps: int = 300  # agent steps (the env's own limit is 1000 env steps)

    def __post_init__(self) -> None:
        require_positive_ints(self, ("image_size", "action_repeat", "episode_steps"), "env")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "LanderConfig":
        """Strict constructor (unknown keys raise ValueError naming them)."""
        return strict_dataclass(cls, data, "env")

    @property
    def name(self) -> str:
        """The gymnasium id, "LunarLander-v3"."""
        return ENV_ID

    @property
    def image_shape(self) -> Tuple[int, int, int]:
        """(height, width, channels) of one observation."""
        return (self.image_size, self.image_size, CHANNELS)


def resize_frame(frame: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 render -> (size, size, 3) float32 in [0, 1] (PIL box filter, whole frame)."""
    from PIL import Image

    if frame.ndim != 3 or frame.shape[2] != CHANNELS or frame.dtype != np.uint8:
        raise ValueError(f"frame must be (H, W, {CHANNELS}) uint8, got {frame.shape} {frame.dtype}")
    small = Image.fromarray(frame).resize((size, size), Image.BOX)
    return np.asarray(small, dtype=np.float32) / PIXEL_MAX


class LanderEnv(ChangedEpisodes):
    """LunarLander-v3 from pixels, gym-like: ``reset(seed) -> obs``, ``step(action) -> 5-tuple``."""

    def __init__(self, config: LanderConfig = LanderConfig(), change: Optional[LanderPush] = None) -> None:
        os.environ.setdefault("SDL_VIDEODRIVER", HEADLESS_SDL)
        import gymnasium  # heavy import (Box2D, pygame), only where a lander is made

        self.config = config
        self.change = change
        self._env = gymnasium.make(ENV_ID, continuous=True, render_mode="rgb_array")
        self.layout: ObservationLayout = vector_layout({PIXELS: int(np.prod(config.image_shape))}, (PIXELS,))
        self.act_dim = ACT_DIM
        self._fps = float(self._env.metadata["render_fps"])
        self._start_episode()

    @property
    def dt(self) -> float:
        """Seconds per agent step (the env's frame time times the action repeat)."""
        return self.config.action_repeat / self._fps

    @property
    def lander(self) -> Any:
        """The lander's Box2D body (read it, e.g. position; push it only through ``change``)."""
        return self._env.unwrapped.lander

    def _observe(self) -> np.ndarray:
        return resize_frame(self._env.render(), self.config.image_size).reshape(-1).astype(OBS_DTYPE)

    def reset(self, seed: Optional[int] = None) -> np.ndarray:
        """Start an episode (``seed``: terrain, start and initial force)."""
        self._env.reset(seed=seed)
        self._start_episode()
        return self._observe()

    def step(self, action: Sequence[float]) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        """One agent step (``action_repeat`` env steps) with ``action`` (2,) in [-1, 1]."""
        a = self._action(action)
        if self._change_due():
            body = self.lander
            body.ApplyLinearImpulse(self.change.impulse, body.worldCenter, True)
            self.changed = True
        reward, terminated, truncated = 0.0, False, False
        for _ in range(self.config.action_repeat):
            _, r, terminated, truncated, _ = self._env.step(a.astype(np.float32))
            reward += float(r)
            if terminated or truncated:
                break
        truncated = self._end_step(a, truncated)
        return self._observe(), reward, bool(terminated), truncated, {"changed": self.changed}

    def close(self) -> None:
        """Release the simulation and its renderer."""
        self._env.close()
