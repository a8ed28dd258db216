"""The course task as the nodes step it from received states (reward, waypoints, termination)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from wm_monitor.common.paths import COURSE_FILE, package_file
from wm_monitor.task.course import CourseConfig, SquareCourse, load_course_config


def resolve_course_config(course_file: str) -> CourseConfig:
    """Parameter ``course_file`` -> ``CourseConfig`` (empty: the package's config/course.yaml,
    the file training used). Raises ValueError naming the file."""
    path = Path(course_file).expanduser() if course_file else package_file(COURSE_FILE)
    try:
        return load_course_config(path)
    except (OSError, ValueError, TypeError) as exc:
        raise ValueError(f"course file {path}: {exc}") from None


@dataclass(frozen=True)
class TaskStep:
    """The task state at one control step (what ``/policy/task_state`` carries).

    Attributes:
        reward: reward of reaching this state (course progress, reach bonus, minus the termination
            penalty while a termination condition holds); 0 at a flight's first state, as training
            stores it.
        waypoint_1, waypoint_2: current and next corner (3,), after this step's update.
        corners_reached: corners reached in order since the flight started.
        termination: ``TerminationReason`` value if the state would end a training episode, else None.
        first: this is the flight's first state (course reset).
    """

    reward: float
    waypoint_1: np.ndarray
    waypoint_2: np.ndarray
    corners_reached: int
    termination: Optional[str]
    first: bool


class CourseTracker:
    """``SquareCourse`` stepped as ``FlightEnv`` steps it, from received states."""

    def __init__(self, config: Optional[CourseConfig] = None) -> None:
        self.course = SquareCourse(config)
        self._started = False

    def reset(self) -> None:
        """The next state starts a new flight."""
        self._started = False

    def step(self, position: np.ndarray, orientation: np.ndarray) -> TaskStep:
        """Update with state t's position (collisions are not on the topics: the course's
        minimum altitude stands in for them). ValueError if position / orientation are not finite."""
        first = not self._started
        if first:
            self.course.reset(position)
            reward = 0.0
            self._started = True
        else:
            reward = self.course.update(position)
        reason = self.course.termination(position, orientation, False)
        if reason is not None and not first:
            reward -= self.course.config.termination_penalty
        return TaskStep(
            reward=float(reward),
            waypoint_1=self.course.current_waypoint,
            waypoint_2=self.course.next_waypoint,
            corners_reached=self.course.corners_reached,
            termination=None if reason is None else reason.value,
            first=first,
        )
