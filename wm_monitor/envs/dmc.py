"""``DmcEnv``: a DeepMind Control Suite task as a gym-like vector environment with a change hook.

The paper's other systems (Domberg & Schildbach, sec. V): DMC walker-walk whose gravity is scaled
by 1.5 during an episode, and manipulator-bring_ball whose elbow actuator's gear is tripled. State
observations only (no rendering, so no GL is needed).

Step timeline (one control step = ``action_repeat`` physics control steps of DMC)::

    obs_0 = reset(seed)                          # nominal physics restored, task RNG reseeded
    obs_{k+1}, r_k, term, trunc, info = step(a_k)
        if k + 1 == change.at_step: apply the change      (x_{at_step} is the first changed state)
        r_k  = sum of DMC's rewards over the repeats (each in [0, 1])
        term = False (DMC tasks have no terminal states), trunc at ``episode_steps`` or DMC's limit
        obs_{k+1} = the time step's observation dict flattened in ``groups`` order

``last_action`` is the action of the last step (zeros after reset), as ``FlightEnv``'s.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.common.strict_config import require_positive_ints, strict_dataclass
from wm_monitor.envs.episode import ChangedEpisodes
from wm_monitor.task.observation import OBS_DTYPE, ObservationLayout, finite_vector, vector_layout

# MuJoCo's renderer for dm_control when the caller chose none: state observations need no GL (and
# dm_control otherwise tries GLFW, which warns without a display).
STATE_ONLY_GL = "disable"
# Physics quantities a change may scale (documented in DmcChange).
GRAVITY, ACTUATOR_GEAR = "gravity", "actuator_gear"
CHANGE_KINDS = (GRAVITY, ACTUATOR_GEAR)


@dataclass(frozen=True)
class DmcChange:
    """A change of the system from control step ``at_step`` of an episode on (the paper's anomaly).

    kind "gravity": ``physics.model.opt.gravity *= factor`` (walker-walk: 1.5);
    kind "actuator_gear": ``physics.named.model.actuator_gear[actuator] *= factor`` (manipulator-
    bring_ball: "elbow", 3), the actuator found by name (``DmcEnv`` refuses a name the model lacks).
    """

    at_step: int
    kind: str = GRAVITY
    factor: float = 1.5
    actuator: str = ""  # kind "actuator_gear" only

    def __post_init__(self) -> None:
        if isinstance(self.at_step, bool) or not isinstance(self.at_step, int) or self.at_step < 1:
            raise ValueError(f"change.at_step must be an int >= 1 (a step after reset), got {self.at_step!r}")
        if self.kind not in CHANGE_KINDS:
            raise ValueError(f"change.kind must be one of {list(CHANGE_KINDS)}, got {self.kind!r}")
        if isinstance(self.factor, bool) or not isinstance(self.factor, (int, float)) \
                or not math.isfinite(self.factor) or self.factor <= 0:
            raise ValueError(f"change.factor must be a finite number > 0, got {self.factor!r}")
        if not isinstance(self.actuator, str) or (self.kind == ACTUATOR_GEAR) != bool(self.actuator):
            raise ValueError(f"change.actuator names the actuator of kind {ACTUATOR_GEAR!r} (and only of it); "
                             f"got kind {self.kind!r} with actuator {self.actuator!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "DmcChange":
        """Strict constructor (unknown keys raise ValueError naming them)."""
        return strict_dataclass(cls, data, "change")

    def to_dict(self) -> Dict[str, Any]:
        """The change as results.json states it (``actuator`` only where it applies)."""
        out: Dict[str, Any] = {"at_step": self.at_step, "kind": self.kind, "factor": self.factor}
        if self.actuator:
            out["actuator"] = self.actuator
        return out

    def describe(self) -> str:
        """One line for a figure title, e.g. "elbow actuator_gear x3 from step 240"."""
        what = f"{self.actuator} {self.kind}" if self.actuator else self.kind
        return f"{what} x{self.factor:g} from step {self.at_step}"


@dataclass(frozen=True)
class DmcEnvConfig:
    """Which DMC task, how its observation is flattened and monitored (YAML: ``env``)."""

    domain: str = "walker"
    task: str = "walk"
    # observation keys of the task in vector order, and those that enter the error (paper eq. 1)
    groups: Tuple[str, ...] = ("orientations", "height", "velocity")
    monitored: Tuple[str, ...] = ("orientations", "height", "velocity")
    action_repeat: int = 2  # DreamerV3's DMC setting: one agent step = 2 DMC control steps
    episode_steps: int = 500  # agent steps per episode (DMC's 1000-step limit / action_repeat)
    extra: Dict[str, Any] = field(default_factory=dict)  # environment_kwargs of suite.load

    def __post_init__(self) -> None:
        for name in ("groups", "monitored"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(v, str) and v for v in value):
                raise ValueError(f"env.{name} must be a list of observation keys, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        require_positive_ints(self, ("action_repeat", "episode_steps"), "env")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "DmcEnvConfig":
        """Strict constructor (unknown keys raise ValueError naming them)."""
        return strict_dataclass(cls, data, "env")

    @property
    def name(self) -> str:
        """``domain-task``, e.g. "walker-walk"."""
        return f"{self.domain}-{self.task}"


class DmcEnv(ChangedEpisodes):
    """A DMC task, gym-like: ``reset(seed) -> obs``, ``step(action) -> 5-tuple`` (see module doc).

    Args:
        config: the task and its observation layout.
        change: applied at ``change.at_step`` of every episode (None: nominal).
    """

    def __init__(self, config: DmcEnvConfig = DmcEnvConfig(), change: Optional[DmcChange] = None) -> None:
        os.environ.setdefault("MUJOCO_GL", STATE_ONLY_GL)
        from dm_control import suite  # heavy import, only where a DMC env is made

        self.config = config
        self.change = change
        self._env = suite.load(config.domain, config.task, task_kwargs={"random": 0},
                               environment_kwargs=dict(config.extra) or None)
        spec = self._env.observation_spec()
        missing = [g for g in config.groups if g not in spec]
        if missing:
            raise ValueError(f"env.groups {missing} are not observations of {config.name}; it has {list(spec)}")
        sizes = {g: int(np.prod(spec[g].shape)) for g in config.groups}
        unlisted = sorted(set(spec) - set(config.groups))
        if unlisted:
            raise ValueError(f"env.groups leaves out observation(s) {unlisted} of {config.name}")
        self.layout: ObservationLayout = vector_layout(sizes, config.monitored)
        action_spec = self._env.action_spec()
        if not (np.all(action_spec.minimum == -1.0) and np.all(action_spec.maximum == 1.0)):
            raise ValueError(f"{config.name}: actions must lie in [-1, 1] (the actor's range), got "
                             f"[{action_spec.minimum}, {action_spec.maximum}]")
        self.act_dim = int(np.prod(action_spec.shape))
        self._nominal_gravity = np.array(self._env.physics.model.opt.gravity, dtype=np.float64)
        self._nominal_gear = np.array(self._env.physics.model.actuator_gear, dtype=np.float64)
        self._actuator = None if change is None or change.kind != ACTUATOR_GEAR else \
            actuator_index(self._env.physics, change.actuator, config.name)
        self._start_episode()

    @property
    def dt(self) -> float:
        """Seconds per agent step (DMC's control timestep times the action repeat)."""
        return float(self._env.control_timestep()) * self.config.action_repeat

    @property
    def physics(self) -> Any:
        """The MuJoCo physics (read it, e.g. gravity; change it only through ``change``)."""
        return self._env.physics

    def _flatten(self, observation: Mapping[str, np.ndarray]) -> np.ndarray:
        out = np.empty(self.obs_dim, dtype=OBS_DTYPE)
        for group, cut in self.layout.slices.items():
            out[cut] = finite_vector(np.asarray(observation[group]).reshape(-1), cut.stop - cut.start, group)
        return out

    def reset(self, seed: Optional[int] = None) -> np.ndarray:
        """Start an episode (nominal physics; ``seed`` reseeds the task's initial-state RNG)."""
        if seed is not None:
            self._env.task.random.seed(seed)
        self._env.physics.model.opt.gravity[:] = self._nominal_gravity
        self._env.physics.model.actuator_gear[:] = self._nominal_gear
        self._start_episode()
        return self._flatten(self._env.reset().observation)

    def _apply_change(self) -> None:
        change = self.change
        model = self._env.physics.model
        if change.kind == GRAVITY:
            model.opt.gravity[:] = self._nominal_gravity * change.factor
        elif change.kind == ACTUATOR_GEAR:
            model.actuator_gear[self._actuator] = self._nominal_gear[self._actuator] * change.factor
        self.changed = True

    def step(self, action: Sequence[float]) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        """One agent step (``action_repeat`` DMC steps) with ``action`` (act_dim,) in [-1, 1]."""
        a = self._action(action)
        if self._change_due():
            self._apply_change()
        reward = 0.0
        for _ in range(self.config.action_repeat):
            ts = self._env.step(a)
            reward += float(ts.reward or 0.0)
            if ts.last():
                break
        truncated = self._end_step(a, ts.last())
        return self._flatten(ts.observation), reward, False, truncated, {"changed": self.changed}

    def close(self) -> None:
        """Release the simulation."""
        self._env.close()


def actuator_index(physics: Any, name: str, env_name: str) -> int:
    """Row of actuator ``name`` in ``physics.model.actuator_gear`` (dm_control's named indexing);
    a name the model lacks raises ValueError listing those it has."""
    names = list(physics.named.model.actuator_gear.axes.row.names)
    if name not in names:
        raise ValueError(f"change.actuator {name!r} is not an actuator of {env_name}; it has {names}")
    return int(physics.named.model.actuator_gear.axes.row.convert_key_item(name))
