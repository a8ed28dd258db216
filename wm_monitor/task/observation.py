"""The agent's observation layout, defined once, and the action scaling (pure logic, no rclpy).

Observation vector (ARCHITECTURE.md, "Observation contract"), in this order:

    group             size  frame / units
    position            3   world ENU, m
    velocity            3   world, m/s
    acceleration        3   world, m/s^2 (kinematic, gravity not included)
    angular_velocity    3   body FLU, rad/s
    attitude            4   quaternion (x, y, z, w), body -> world
    last_action         4   normalised actor action in [-1, 1]
    waypoint_1          3   current corner, world, m
    waypoint_2          3   corner after it, world, m
                       --
                       26

Monitored groups (enter the observation error, paper eq. 1): position, velocity, acceleration,
angular_velocity (12 variables); the paper leaves last action and waypoints out of the error.

Another environment's vector observation (the paper's other systems, ``wm_monitor.envs``) is a
*generic* layout: ``vector_layout({"orientations": 14, "height": 1, "velocity": 9}, monitored)``,
groups of any name and size whose variables are named by index ("height.0"). It serialises with
``"generic": true``; a layout without that key is read against ``KNOWN_GROUPS`` exactly as before.

Actions: the actor outputs a in [-1, 1]^4 = (roll rate, pitch rate, yaw rate, thrust). Commands
(PyFlyt QuadX mode 0) are rates = a[:3] * max_body_rate (rad/s) and
thrust = thrust_min + (a[3] + 1) / 2 * (thrust_max - thrust_min), normalised thrust in [0, 1].
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from wm_monitor.common.strict_config import reject_unknown, strict_dataclass

SCHEMA_VERSION = 1

# Every group ``build`` knows how to fill: name -> component names (their count is the size).
KNOWN_GROUPS: Dict[str, Tuple[str, ...]] = {
    "position": ("x", "y", "z"),
    "velocity": ("x", "y", "z"),
    "acceleration": ("x", "y", "z"),
    "angular_velocity": ("x", "y", "z"),
    "attitude": ("x", "y", "z", "w"),
    "last_action": ("roll_rate", "pitch_rate", "yaw_rate", "thrust"),
    "waypoint_1": ("x", "y", "z"),
    "waypoint_2": ("x", "y", "z"),
}
DEFAULT_GROUPS: Tuple[str, ...] = tuple(KNOWN_GROUPS)
DEFAULT_MONITORED: Tuple[str, ...] = ("position", "velocity", "acceleration", "angular_velocity")
ACTION_SIZE = 4
# Observations are float32: what the networks consume; 1e-7 relative precision is ample at metre scale.
OBS_DTYPE = np.float32


class LayoutError(ValueError):
    """A serialised observation layout that is malformed or not what this code can build."""


def finite_vector(value: Any, size: int, name: str) -> np.ndarray:
    """``value`` as a float64 vector of ``size``; ``ValueError`` naming ``name`` otherwise."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    # One dot product is the fast test (this runs several times per control step): NaN and inf
    # propagate into it; a finite one that overflows falls through to the exact element test.
    if not math.isfinite(arr.dot(arr)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{name} has non-finite element(s) at index {bad.tolist()}: {arr.tolist()}")
    return arr


# Where ``ObservationLayout.build`` reads each group: (object, attribute); None: the last action.
_SOURCES: Dict[str, Tuple[Optional[str], str]] = {
    "position": ("state", "position"),
    "velocity": ("state", "linear_velocity"),
    "acceleration": ("state", "linear_acceleration"),
    "angular_velocity": ("state", "angular_velocity"),
    "attitude": ("state", "orientation"),
    "last_action": (None, ""),
    "waypoint_1": ("course", "current_waypoint"),
    "waypoint_2": ("course", "next_waypoint"),
}


@dataclass(frozen=True)
class ObservationLayout:
    """Names, groups and slices of the observation vector; builds it from sim state.

    Attributes:
        groups: group names in vector order (each one of ``KNOWN_GROUPS`` unless ``sizes`` is given).
        monitored: groups that enter the observation error (subset of ``groups``).
        sizes: the groups' sizes, for a generic layout (any names, variables named by index; see
            :func:`vector_layout`); empty: the quadcopter's groups, sized by ``KNOWN_GROUPS``.
    """

    groups: Tuple[str, ...] = DEFAULT_GROUPS
    monitored: Tuple[str, ...] = DEFAULT_MONITORED
    sizes: Tuple[int, ...] = ()

    def __post_init__(self) -> None:
        groups = tuple(self.groups)
        monitored = tuple(self.monitored)
        sizes = tuple(self.sizes)
        object.__setattr__(self, "groups", groups)
        object.__setattr__(self, "monitored", monitored)
        if sizes:
            bad = [(g, n) for g, n in zip(groups, sizes)
                   if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1]
            if len(sizes) != len(groups) or bad:
                raise LayoutError(f"generic observation layout needs one int size >= 1 per group; groups "
                                  f"{list(groups)}, sizes {list(sizes)}")
            empty = [g for g in groups if not isinstance(g, str) or not g or "." in g]
            if empty:
                raise LayoutError(f"generic observation group names must be non-empty strings without '.', "
                                  f"got {empty}")
            sizes = tuple(int(n) for n in sizes)
        else:
            unknown = [g for g in groups if g not in KNOWN_GROUPS]
            if unknown:
                raise LayoutError(f"unknown observation group(s) {unknown}; known: {list(KNOWN_GROUPS)}")
        object.__setattr__(self, "sizes", sizes)
        dup = sorted({g for g in groups if groups.count(g) > 1})
        if dup:
            raise LayoutError(f"duplicate observation group(s) {dup}")
        stray = [g for g in monitored if g not in groups]
        if stray:
            raise LayoutError(f"monitored group(s) {stray} are not in the layout's groups {list(groups)}")
        if len(set(monitored)) != len(monitored):
            raise LayoutError(f"duplicate monitored group(s) in {list(monitored)}")
        if not groups:
            raise LayoutError("observation layout needs at least one group")

    # ------------------------------------------------------------------ geometry
    @property
    def generic(self) -> bool:
        """A layout of another environment's groups (``sizes`` given), not the quadcopter's."""
        return bool(self.sizes)

    def components(self, group: str) -> Tuple[str, ...]:
        """Component names of ``group`` ("x", "y", ... for the quadcopter; "0", "1", ... generic)."""
        self._check_group(group)
        if self.sizes:
            return tuple(str(i) for i in range(self.sizes[self.groups.index(group)]))
        return KNOWN_GROUPS[group]

    def group_size(self, group: str) -> int:
        """Number of variables in ``group``."""
        return len(self.components(group))

    @cached_property
    def _slices(self) -> Dict[str, slice]:
        # computed once per layout (the layout is frozen): observations are built every step
        out, start = {}, 0
        for g in self.groups:
            stop = start + self.group_size(g)
            out[g] = slice(start, stop)
            start = stop
        return out

    @property
    def size(self) -> int:
        """Length of the observation vector (26 for the default layout)."""
        return self._slices[self.groups[-1]].stop

    def slice(self, group: str) -> slice:
        """Slice of ``group`` within the observation vector."""
        self._check_group(group)
        return self._slices[group]

    @property
    def slices(self) -> Dict[str, slice]:
        """Group name -> slice, in vector order."""
        return dict(self._slices)

    @property
    def names(self) -> Tuple[str, ...]:
        """Variable names in vector order, e.g. ``"position.x"``, ``"last_action.thrust"``."""
        return tuple(f"{g}.{c}" for g in self.groups for c in self.components(g))

    @property
    def monitored_indices(self) -> np.ndarray:
        """Indices (int64) of the monitored variables, in vector order."""
        idx = [i for g in self.groups if g in self.monitored for i in range(*self.slice(g).indices(self.size))]
        return np.asarray(idx, dtype=np.int64)

    @property
    def monitored_names(self) -> Tuple[str, ...]:
        """Names of the monitored variables, in vector order (12 for the default layout)."""
        names = self.names
        return tuple(names[i] for i in self.monitored_indices)

    @property
    def monitored_group_columns(self) -> Dict[str, List[int]]:
        """Monitored group -> its columns among the monitored variables (``monitored_names`` order):
        which errors belong to which group (the monitor's attribution, the benchmark's group errors)."""
        cols: Dict[str, List[int]] = {}
        k = 0
        for g in self.groups:
            if g in self.monitored:
                cols[g] = list(range(k, k + self.group_size(g)))
                k += self.group_size(g)
        return cols

    def index(self, name: str) -> int:
        """Index of a variable name such as ``"velocity.z"``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no observation variable {name!r}; e.g. {self.names[0]!r}") from None

    def split(self, obs: np.ndarray) -> Dict[str, np.ndarray]:
        """Group name -> view of ``obs[..., slice]``; works on batches (last axis is the vector)."""
        obs = np.asarray(obs)
        if obs.shape[-1:] != (self.size,):
            raise ValueError(f"observation must have last dimension {self.size}, got shape {obs.shape}")
        return {g: obs[..., s] for g, s in self.slices.items()}

    def _check_group(self, group: str) -> None:
        if group not in self.groups:
            raise KeyError(f"no observation group {group!r}; layout has {list(self.groups)}")

    # ------------------------------------------------------------------ building
    def build(self, state: Any, last_action: Sequence[float], course: Any) -> np.ndarray:
        """The observation vector (float32, ``size``) for one step.

        Args:
            state: a ``VehicleState`` (needs ``position``, ``linear_velocity``, ``linear_acceleration``,
                ``angular_velocity``, ``orientation``).
            last_action: the previous normalised action (4,) in [-1, 1].
            course: anything with ``current_waypoint`` and ``next_waypoint`` (3,), e.g. ``SquareCourse``.

        Raises:
            ValueError naming the field if any input is missing, mis-shaped or non-finite, or if
            this is a generic layout (its environment builds its own observations).
        """
        if self.generic:
            raise ValueError(f"a generic observation layout {list(self.groups)} is not built from "
                             "quadcopter state; its environment flattens its own observations")
        slices = self._slices
        out = np.empty(slices[self.groups[-1]].stop, dtype=OBS_DTYPE)
        for group, where in slices.items():
            source, attribute = _SOURCES[group]
            try:
                value = last_action if source is None else getattr(state if source == "state" else course, attribute)
            except AttributeError as exc:
                raise ValueError(f"cannot build observation group {group!r}: {exc}") from None
            out[where] = finite_vector(value, where.stop - where.start, group)
        return out

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict:
        """Plain-python form for checkpoints: schema version, groups with sizes and names, monitored
        (and ``"generic": True`` for a generic layout; the quadcopter's form is unchanged)."""
        out = {
            "schema_version": SCHEMA_VERSION,
            "groups": [{"name": g, "size": self.group_size(g)} for g in self.groups],
            "monitored": list(self.monitored),
            "names": list(self.names),
        }
        if self.generic:
            out["generic"] = True
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ObservationLayout":
        """Inverse of ``to_dict``; raises ``LayoutError`` naming what is wrong."""
        if not isinstance(data, Mapping):
            raise LayoutError(f"observation layout must be a mapping, got {type(data).__name__}")
        required = {"schema_version", "groups", "monitored"}
        allowed = required | {"names", "generic"}
        missing = sorted(required - set(data))
        if missing:
            raise LayoutError(f"observation layout is missing key(s) {missing}")
        reject_unknown(data, allowed, "observation layout", error=LayoutError)
        if data["schema_version"] != SCHEMA_VERSION:
            raise LayoutError(
                f"observation layout schema_version {data['schema_version']!r} is not supported "
                f"(this code reads {SCHEMA_VERSION})"
            )
        entries = data["groups"]
        if not isinstance(entries, (list, tuple)):
            raise LayoutError(f"observation layout 'groups' must be a list, got {type(entries).__name__}")
        generic = data.get("generic", False)
        if not isinstance(generic, bool):
            raise LayoutError(f"observation layout 'generic' must be true or false, got {generic!r}")
        groups, sizes = [], []
        for i, entry in enumerate(entries):
            if not isinstance(entry, Mapping) or set(entry) != {"name", "size"}:
                raise LayoutError(f"observation layout groups[{i}] must be {{name, size}}, got {entry!r}")
            name, size = entry["name"], entry["size"]
            if generic:
                sizes.append(size)
            elif name not in KNOWN_GROUPS:
                raise LayoutError(
                    f"observation layout groups[{i}]: unknown group {name!r}; known: {list(KNOWN_GROUPS)}"
                )
            elif size != len(KNOWN_GROUPS[name]):
                raise LayoutError(
                    f"observation layout groups[{i}] {name!r}: size {size!r}, expected {len(KNOWN_GROUPS[name])}"
                )
            groups.append(name)
        monitored = data["monitored"]
        if not isinstance(monitored, (list, tuple)):
            raise LayoutError(f"observation layout 'monitored' must be a list, got {type(monitored).__name__}")
        layout = cls(groups=tuple(groups), monitored=tuple(monitored), sizes=tuple(sizes))
        if "names" in data and list(data["names"]) != list(layout.names):
            raise LayoutError("observation layout 'names' do not match its groups (corrupt or hand-edited)")
        return layout


@dataclass(frozen=True)
class ActionScaling:
    """Maps actor actions in [-1, 1]^4 to sim commands (mode 0) and back.

    Attributes:
        max_body_rate: roll, pitch, yaw rate at |a| = 1 (rad/s); a scalar applies to all three.
        thrust_min: normalised thrust at a[3] = -1.
        thrust_max: normalised thrust at a[3] = +1.
        tolerance: how far outside [-1, 1] an action may stray (rounding) before it is rejected;
            such values are clipped.
    """

    max_body_rate: Tuple[float, float, float] = (3.0, 3.0, 3.0)
    thrust_min: float = 0.0
    thrust_max: float = 1.0
    tolerance: float = 1e-6

    def __post_init__(self) -> None:
        rate = np.broadcast_to(np.asarray(self.max_body_rate, dtype=np.float64), (3,))
        if not np.all(np.isfinite(rate)) or np.any(rate <= 0.0):
            raise ValueError(f"ActionScaling.max_body_rate must be finite and > 0, got {self.max_body_rate}")
        object.__setattr__(self, "max_body_rate", tuple(float(v) for v in rate))
        for name in ("thrust_min", "thrust_max", "tolerance"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"ActionScaling.{name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        if not 0.0 <= self.thrust_min < self.thrust_max <= 1.0:
            raise ValueError(
                f"ActionScaling needs 0 <= thrust_min < thrust_max <= 1, got {self.thrust_min}, {self.thrust_max}"
            )
        if self.tolerance < 0.0:
            raise ValueError(f"ActionScaling.tolerance must be >= 0, got {self.tolerance}")

    @classmethod
    def from_sim_config(cls, sim_config: Any) -> "ActionScaling":
        """Scaling for a ``SimConfig`` (uses its ``max_body_rate``; full thrust range)."""
        return cls(max_body_rate=sim_config.max_body_rate)

    @property
    def _rates(self) -> np.ndarray:
        return np.asarray(self.max_body_rate, dtype=np.float64)

    @property
    def _thrust_span(self) -> float:
        return self.thrust_max - self.thrust_min

    def to_command(self, action: Sequence[float]) -> np.ndarray:
        """Normalised action (4,) -> command (roll rate, pitch rate, yaw rate rad/s, thrust [0, 1])."""
        a = finite_vector(action, ACTION_SIZE, "action")
        magnitude = np.abs(a)
        if magnitude.max() > 1.0 + self.tolerance:
            outside = np.flatnonzero(magnitude > 1.0 + self.tolerance)
            raise ValueError(f"action element(s) {outside.tolist()} outside [-1, 1]: {a.tolist()}")
        a = np.minimum(np.maximum(a, -1.0), 1.0)  # = np.clip (a is finite), at a fraction of its call cost
        cmd = np.empty(ACTION_SIZE, dtype=np.float64)
        cmd[:3] = a[:3] * self._rates
        cmd[3] = self.thrust_min + (a[3] + 1.0) / 2.0 * self._thrust_span
        return cmd

    def to_action(self, command: Sequence[float]) -> np.ndarray:
        """Command (4,) -> normalised action; rejects commands beyond the scaling's range."""
        c = finite_vector(command, ACTION_SIZE, "command")
        a = np.empty(ACTION_SIZE, dtype=np.float64)
        a[:3] = c[:3] / self._rates
        a[3] = 2.0 * (c[3] - self.thrust_min) / self._thrust_span - 1.0
        outside = np.flatnonzero(np.abs(a) > 1.0 + self.tolerance)
        if outside.size:
            raise ValueError(f"command element(s) {outside.tolist()} beyond the action range: {c.tolist()}")
        return np.clip(a, -1.0, 1.0)

    def to_dict(self) -> dict:
        """Plain-python form for checkpoints."""
        out = dataclasses.asdict(self)
        out["max_body_rate"] = list(self.max_body_rate)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ActionScaling":
        """Inverse of ``to_dict``; unknown keys raise ``ValueError`` naming them."""
        return strict_dataclass(cls, data, "action_scaling")


def default_layout() -> ObservationLayout:
    """The layout of ARCHITECTURE.md (26 variables, 12 monitored)."""
    return ObservationLayout()


def vector_layout(group_sizes: Mapping[str, int], monitored: Sequence[str]) -> ObservationLayout:
    """A generic layout: ``group_sizes`` (name -> size, in vector order) with ``monitored`` groups;
    raises ``LayoutError`` naming a bad size, name or monitored group."""
    if not isinstance(group_sizes, Mapping) or not group_sizes:
        raise LayoutError(f"group_sizes must be a non-empty mapping of group name -> size, got {group_sizes!r}")
    if isinstance(monitored, str):
        raise LayoutError(f"monitored must be a list of group names, got the string {monitored!r}")
    return ObservationLayout(groups=tuple(group_sizes), monitored=tuple(monitored),
                             sizes=tuple(group_sizes.values()))


__all__ = [
    "ACTION_SIZE",
    "ActionScaling",
    "DEFAULT_GROUPS",
    "DEFAULT_MONITORED",
    "KNOWN_GROUPS",
    "LayoutError",
    "finite_vector",
    "OBS_DTYPE",
    "ObservationLayout",
    "SCHEMA_VERSION",
    "default_layout",
    "vector_layout",
]
