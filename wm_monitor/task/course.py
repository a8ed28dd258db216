"""The square course task of the paper's quadcopter experiment (pure logic, no rclpy).

The vehicle flies the four corners of a horizontal square in order, at a fixed altitude, continuously
(after the fourth corner, the first again). Reward (paper, quadcopter section: "small rewards for
continuous waypoint approach and large ones for waypoint traversal"):

    r_t = approach_weight * (d_{t-1} - d_t)  +  reach_bonus * [d_t <= reach_radius]

where d is the distance to the *current* waypoint; on reaching it the current waypoint advances and
the distance reference is reset to the new one, so the switch itself carries no approach penalty.
An episode ends (termination) on a crash, on leaving the flight volume or on excessive tilt; the
step that terminates also receives ``-termination_penalty``.

Corner order, seen from above (ENU, x east, y north), counter-clockwise from the south-west corner:

    3 ---- 2
    |      |      corner i = origin + R(heading) side/2 * (sx_i, sy_i), at z = altitude
    0 ---- 1

``heading_deg`` turns the square about its centre (counter-clockwise, seen from above); ``clockwise``
flies it the other way round (0, 3, 2, 1 of the picture: the first corner stays the first).
:class:`CourseEnvelope` is the set of courses the agent is trained and evaluated on (config/course.yaml
``envelope``); a course outside it is unfamiliar by definition.
"""
from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Tuple

import numpy as np
import yaml

from wm_monitor.common.geometry import tilt_angle
from wm_monitor.common.paths import COURSE_FILE, REPO_ROOT

from wm_monitor.task.observation import finite_vector
from wm_monitor.common.strict_config import strict_dataclass

# Signs of the corners relative to the square's centre, in flight order (see module docstring).
CORNER_SIGNS: Tuple[Tuple[float, float], ...] = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))
N_CORNERS = len(CORNER_SIGNS)


class TerminationReason(str, enum.Enum):
    """Why an episode ended early. A ``str`` enum so it logs and serialises as its value."""

    CRASH = "crash"                    # sim reported a collision, or below the minimum altitude
    OUT_OF_BOUNDS = "out_of_bounds"    # left the flight volume around the square
    EXCESSIVE_TILT = "excessive_tilt"  # body z axis tilted beyond max_tilt from world up


@dataclass(frozen=True)
class CourseConfig:
    """Parameters of the square course; defaults mirror config/course.yaml.

    Attributes:
        side: edge length of the square (m). The paper's task is a 1 m x 1 m square.
        altitude: flight altitude of all corners (m, world z).
        origin: (x, y) of the square's centre in the world frame (m).
        reach_radius: a corner counts as reached within this 3-D distance (m).
        approach_weight: reward per metre of decrease in distance to the current corner.
        reach_bonus: reward for reaching the current corner.
        termination_penalty: subtracted from the reward of the step that terminates the episode.
        bound_horizontal: out of bounds when |x - origin_x| or |y - origin_y| exceeds this (m).
        max_altitude: out of bounds above this altitude (m).
        min_altitude: treated as a crash below this altitude (m): the vehicle hit or skims the ground.
        max_tilt: excessive tilt beyond this angle between body z and world z (rad).
        heading_deg: rotation of the square about its centre, counter-clockwise from above (deg).
        clockwise: fly the corners clockwise (seen from above) instead of counter-clockwise.
    """

    side: float = 1.0
    altitude: float = 1.0
    origin: Tuple[float, float] = (0.0, 0.0)
    reach_radius: float = 0.2
    approach_weight: float = 10.0
    reach_bonus: float = 10.0
    termination_penalty: float = 10.0
    bound_horizontal: float = 2.0
    max_altitude: float = 3.0
    min_altitude: float = 0.15
    max_tilt: float = 1.0
    heading_deg: float = 0.0
    clockwise: bool = False

    def __post_init__(self) -> None:
        origin = tuple(float(v) for v in self.origin)
        if len(origin) != 2:
            raise ValueError(f"CourseConfig.origin must have 2 elements (x, y), got {len(origin)}")
        object.__setattr__(self, "origin", origin)
        if not isinstance(self.clockwise, bool):
            raise ValueError(f"CourseConfig.clockwise must be true or false, got {self.clockwise!r}")
        for f in dataclasses.fields(self):
            if f.name == "clockwise":
                continue
            if f.name == "origin":
                values = origin
            else:
                value = float(getattr(self, f.name))
                object.__setattr__(self, f.name, value)
                values = (value,)
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"CourseConfig.{f.name} must be finite, got {getattr(self, f.name)}")
        for name in ("side", "reach_radius", "bound_horizontal", "max_tilt"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"CourseConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("approach_weight", "reach_bonus", "termination_penalty"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"CourseConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not self.min_altitude < self.altitude < self.max_altitude:
            raise ValueError(
                "CourseConfig needs min_altitude < altitude < max_altitude, got "
                f"{self.min_altitude} / {self.altitude} / {self.max_altitude}"
            )
        reach = float(np.max(np.abs(self.corners()[:, :2] - np.asarray(origin)))) + self.reach_radius
        if self.bound_horizontal <= reach:
            raise ValueError(
                f"CourseConfig.bound_horizontal ({self.bound_horizontal}) must exceed the corners' offset from "
                f"the origin + reach_radius ({reach:.6g}): corners would be out of bounds"
            )
        if self.reach_radius >= self.side / 2.0:
            raise ValueError(
                f"CourseConfig.reach_radius ({self.reach_radius}) must be < side/2 ({self.side / 2.0}): "
                "neighbouring corners' reach spheres would overlap"
            )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "CourseConfig":
        """Build from a mapping; unknown keys raise ``ValueError`` naming them (catches typos)."""
        return strict_dataclass(cls, data, "course")

    def to_dict(self) -> dict:
        """Plain-python form (YAML / checkpoint friendly)."""
        out = dataclasses.asdict(self)
        out["origin"] = list(self.origin)
        return out

    def corners(self) -> np.ndarray:
        """The four corners (4, 3) in flight order, world frame."""
        half = self.side / 2.0
        signs = CORNER_SIGNS if not self.clockwise else (CORNER_SIGNS[0],) + CORNER_SIGNS[:0:-1]
        c, s = math.cos(math.radians(self.heading_deg)), math.sin(math.radians(self.heading_deg))
        return np.array(
            [[self.origin[0] + half * (c * sx - s * sy), self.origin[1] + half * (s * sx + c * sy), self.altitude]
             for sx, sy in signs],
            dtype=np.float64,
        )


def default_config_path() -> Path:
    """config/course.yaml of the source tree (symlink-installed builds resolve to the same file)."""
    return REPO_ROOT / COURSE_FILE


def load_course_yaml(path: Optional[Path] = None) -> dict:
    """Read config/course.yaml (or ``path``) and return its top-level mapping."""
    path = Path(path) if path is not None else default_config_path()
    with open(path, "r", encoding="utf-8") as stream:
        data = yaml.safe_load(stream)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping at top level, got {type(data).__name__}")
    return data


def load_course_config(path: Optional[Path] = None) -> CourseConfig:
    """The ``course`` section of config/course.yaml (or ``path``) as a ``CourseConfig``."""
    data = load_course_yaml(path)
    if "course" not in data:
        raise ValueError(f"{path or default_config_path()}: missing section 'course'")
    return CourseConfig.from_dict(data["course"])


class SquareCourse:
    """Stateful progress along the square: current / next waypoint, reward, completion.

    ``reset(position)`` starts at corner 0; ``update(position)`` is called once per control step with
    the vehicle position and returns that step's reward.
    """

    def __init__(self, config: Optional[CourseConfig] = None) -> None:
        self.config = config if config is not None else CourseConfig()
        self._corners = self.config.corners()
        self._target = 0          # index into the corners of the current waypoint
        self._reached = 0         # corners reached in order since reset
        self._distance = math.nan  # distance to the current waypoint at the last update/reset

    # ------------------------------------------------------------------ progress
    @property
    def corners(self) -> np.ndarray:
        """The four corners (4, 3), flight order (a copy)."""
        return self._corners.copy()

    @property
    def target_index(self) -> int:
        """Index (0..3) of the current waypoint."""
        return self._target

    @property
    def current_waypoint(self) -> np.ndarray:
        """The corner being flown to (3,)."""
        return self._corners[self._target].copy()

    @property
    def next_waypoint(self) -> np.ndarray:
        """The corner after the current one (3,)."""
        return self._corners[(self._target + 1) % N_CORNERS].copy()

    @property
    def corners_reached(self) -> int:
        """Corners reached in order since reset (keeps counting over laps)."""
        return self._reached

    @property
    def laps(self) -> int:
        """Completed laps (every four corners reached in order)."""
        return self._reached // N_CORNERS

    @property
    def completed_square(self) -> bool:
        """All four corners reached, each within ``reach_radius``, in order."""
        return self._reached >= N_CORNERS

    @property
    def distance(self) -> float:
        """Distance to the current waypoint at the last ``update`` / ``reset`` (m)."""
        return self._distance

    def progress(self) -> dict:
        """Snapshot for ``info`` dicts and logs."""
        return {
            "target_index": self._target,
            "corners_reached": self._reached,
            "laps": self.laps,
            "completed_square": self.completed_square,
            "distance": self._distance,
        }

    # ------------------------------------------------------------------ stepping
    def reset(self, position: Sequence[float]) -> None:
        """Start over at corner 0 with the vehicle at ``position``."""
        pos = finite_vector(position, 3, "position")
        self._target = 0
        self._reached = 0
        self._distance = float(np.linalg.norm(pos - self._corners[0]))

    def update(self, position: Sequence[float]) -> float:
        """Advance by one step with the new ``position``; return the step's reward.

        At most one corner is reached per step: the next corner is >= side - reach_radius away.
        """
        if not math.isfinite(self._distance):
            raise RuntimeError("SquareCourse.update called before reset")
        pos = finite_vector(position, 3, "position")
        cfg = self.config
        distance = float(np.linalg.norm(pos - self._corners[self._target]))
        reward = cfg.approach_weight * (self._distance - distance)
        if distance <= cfg.reach_radius:
            reward += cfg.reach_bonus
            self._reached += 1
            self._target = (self._target + 1) % N_CORNERS
            distance = float(np.linalg.norm(pos - self._corners[self._target]))
        self._distance = distance
        return float(reward)

    def termination(
        self, position: Sequence[float], orientation: Sequence[float], collided: bool = False,
        landing: bool = False,
    ) -> Optional[TerminationReason]:
        """The reason the episode must end in this state, or ``None`` to go on.

        Checked in order crash, out of bounds, tilt: a crash is the most specific explanation.
        ``landing``: an emergency landing is under way, so being below ``min_altitude`` is the way
        down, not a crash; only ``collided`` (the sim's hard touchdown or any other contact) is.
        """
        cfg = self.config
        pos = finite_vector(position, 3, "position")
        if collided or (pos[2] < cfg.min_altitude and not landing):
            return TerminationReason.CRASH
        offset = np.abs(pos[:2] - np.asarray(cfg.origin))
        if np.any(offset > cfg.bound_horizontal) or pos[2] > cfg.max_altitude:
            return TerminationReason.OUT_OF_BOUNDS
        if tilt_angle(finite_vector(orientation, 4, "orientation")) > cfg.max_tilt:
            return TerminationReason.EXCESSIVE_TILT
        return None
