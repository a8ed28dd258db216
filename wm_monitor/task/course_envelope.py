"""The course envelope: the set of square courses the agent learns and is judged on.

config/course.yaml ``envelope`` (every key required, ranges [low, high], SI units / degrees):

    side: [0.5, 2.0]          edge of the square (m)
    altitude: [0.5, 2.0]      flight altitude (m)
    centre_radius: 1.0        the square's centre lies within this of the world origin (m, horizontal)
    heading_deg: [0.0, 360.0] rotation of the square about its centre
    directions: [counter_clockwise, clockwise]
    start_radius: 0.3         the vehicle starts hovering within this of the first corner (m, horizontal)

:meth:`CourseEnvelope.sample` draws one course and a start position per seed, uniformly in each
range (the centre uniform on the disc), from its own random stream (the sim's and the faults' stay
as they were). :meth:`CourseEnvelope.outside` names what puts a course outside the envelope: such a
course is unfamiliar by definition, and the monitor should say so.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, List, Mapping, Optional, Tuple

import numpy as np

from wm_monitor.common.strict_config import strict_dataclass
from wm_monitor.task.course import CourseConfig, load_course_yaml

DIRECTIONS = ("counter_clockwise", "clockwise")
# The agent issue's courses outside the envelope (unfamiliar by definition): OUTSIDE_ABOVE_M above its top
# altitude, or a side OUTSIDE_SIDE_FACTOR times its largest.
OUTSIDE_ABOVE_M = 0.5
OUTSIDE_SIDE_FACTOR = 2.0
OUTSIDE_KINDS = ("altitude", "side")
COURSE_STREAM = 0x636F75  # "cou": the envelope's draws, apart from the sim's (seed) and faults' streams
FULL_TURN_DEG = 360.0


class EnvelopeError(ValueError):
    """A bad envelope section; the message names the key."""


def _range(value: Any, name: str) -> Tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise EnvelopeError(f"course.envelope.{name}: must be [low, high], got {value!r}")
    lo, hi = (float(v) for v in value)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
        raise EnvelopeError(f"course.envelope.{name}: must be finite with 0 <= low <= high, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class CourseEnvelope:
    """Ranges of the square course; ``base`` holds everything else (reward, bounds) of the course."""

    side: Tuple[float, float] = (0.5, 2.0)
    altitude: Tuple[float, float] = (0.5, 2.0)
    centre_radius: float = 1.0
    heading_deg: Tuple[float, float] = (0.0, FULL_TURN_DEG)
    directions: Tuple[str, ...] = DIRECTIONS
    start_radius: float = 0.3
    base: CourseConfig = CourseConfig()

    def __post_init__(self) -> None:
        for name in ("side", "altitude", "heading_deg"):
            object.__setattr__(self, name, _range(getattr(self, name), name))
        for name in ("centre_radius", "start_radius"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise EnvelopeError(f"course.envelope.{name}: must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, value)
        directions = tuple(self.directions)
        if not directions or any(d not in DIRECTIONS for d in directions):
            raise EnvelopeError(f"course.envelope.directions: a non-empty list of {list(DIRECTIONS)}, got {directions!r}")
        object.__setattr__(self, "directions", directions)
        # the extreme courses must be valid courses (bounds, reach radius): checked once, here
        for side in self.side:
            for altitude in self.altitude:
                try:
                    replace(self.base, side=side, altitude=altitude, heading_deg=45.0)
                except ValueError as exc:
                    raise EnvelopeError(f"course.envelope: side {side:g} m at altitude {altitude:g} m is not a "
                                        f"valid course with the course section's bounds: {exc}") from None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base: CourseConfig) -> "CourseEnvelope":
        """From config/course.yaml's ``envelope`` mapping (unknown or missing keys name themselves)."""
        if not isinstance(data, Mapping):
            raise EnvelopeError(f"course.envelope: must be a mapping, got {type(data).__name__}")
        fields = dict(data)
        if "base" in fields:
            raise EnvelopeError("course.envelope: unknown key 'base' (the course section is the base)")
        missing = [k for k in ("side", "altitude", "centre_radius", "heading_deg", "directions", "start_radius")
                   if k not in fields]
        if missing:
            raise EnvelopeError(f"course.envelope: missing key(s) {missing}")
        return strict_dataclass(cls, {**fields, "base": base}, "course.envelope", error=EnvelopeError)

    def sample(self, seed: int) -> Tuple[CourseConfig, np.ndarray]:
        """Course and start position (world ENU, hovering at the course altitude) of episode ``seed``."""
        rng = np.random.default_rng([int(seed), COURSE_STREAM])
        side = float(rng.uniform(*self.side))
        altitude = float(rng.uniform(*self.altitude))
        radius, angle = self.centre_radius * math.sqrt(float(rng.uniform())), float(rng.uniform(0.0, 2 * math.pi))
        heading = float(rng.uniform(*self.heading_deg)) % FULL_TURN_DEG
        clockwise = self.directions[int(rng.integers(len(self.directions)))] == "clockwise"
        course = replace(self.base, side=side, altitude=altitude, heading_deg=heading, clockwise=clockwise,
                         origin=(radius * math.cos(angle), radius * math.sin(angle)))
        r, a = self.start_radius * math.sqrt(float(rng.uniform())), float(rng.uniform(0.0, 2 * math.pi))
        first = course.corners()[0]
        return course, np.array([first[0] + r * math.cos(a), first[1] + r * math.sin(a), altitude])

    def outside(self, course: CourseConfig) -> List[str]:
        """What puts ``course`` outside the envelope (empty: inside)."""
        why = []
        for name, value in (("side", course.side), ("altitude", course.altitude)):
            lo, hi = getattr(self, name)
            if not lo <= value <= hi:
                why.append(f"{name} {value:g} m outside [{lo:g}, {hi:g}]")
        centre = math.hypot(*course.origin)
        if centre > self.centre_radius:
            why.append(f"centre {centre:g} m from the origin, beyond {self.centre_radius:g}")
        lo, hi = self.heading_deg
        if hi - lo < FULL_TURN_DEG and not lo <= course.heading_deg % FULL_TURN_DEG <= hi:
            why.append(f"heading {course.heading_deg:g} deg outside [{lo:g}, {hi:g}]")
        direction = DIRECTIONS[1] if course.clockwise else DIRECTIONS[0]
        if direction not in self.directions:
            why.append(f"direction {direction} not in {list(self.directions)}")
        return why


def outside_envelope(envelope: CourseEnvelope, kind: str) -> CourseEnvelope:
    """The same draws per seed (centre, heading, direction, start) on courses just outside ``envelope``:
    ``kind`` "altitude" flies OUTSIDE_ABOVE_M above its top altitude; "side" a side OUTSIDE_SIDE_FACTOR times
    its largest, with the horizontal bound scaled alike (so that the corners stay inside it)."""
    if kind == "altitude":
        top = envelope.altitude[1] + OUTSIDE_ABOVE_M
        return replace(envelope, altitude=(top, top))
    if kind == "side":
        side = envelope.side[1] * OUTSIDE_SIDE_FACTOR
        base = replace(envelope.base, bound_horizontal=envelope.base.bound_horizontal * OUTSIDE_SIDE_FACTOR)
        return replace(envelope, side=(side, side), base=base)
    raise ValueError(f"outside kind must be one of {list(OUTSIDE_KINDS)}, got {kind!r}")


def load_course_envelope(path: Optional[str] = None) -> CourseEnvelope:
    """The ``envelope`` section of config/course.yaml (or ``path``), on that file's ``course``."""
    data = load_course_yaml(path)
    if "envelope" not in data:
        raise EnvelopeError(f"{path or 'config/course.yaml'}: no 'envelope' section")
    return CourseEnvelope.from_dict(data["envelope"], CourseConfig.from_dict(data.get("course", {})))


def describe(course: CourseConfig) -> str:
    """One line: side, altitude, centre, heading, direction."""
    return (f"side {course.side:.3f} m, altitude {course.altitude:.3f} m, centre ({course.origin[0]:+.3f}, "
            f"{course.origin[1]:+.3f}) m, heading {course.heading_deg:.1f} deg, "
            f"{'clockwise' if course.clockwise else 'counter-clockwise'}")


__all__ = ["COURSE_STREAM", "CourseEnvelope", "DIRECTIONS", "EnvelopeError", "OUTSIDE_ABOVE_M", "OUTSIDE_KINDS",
           "OUTSIDE_SIDE_FACTOR", "describe", "load_course_envelope", "outside_envelope"]

