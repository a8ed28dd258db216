"""What the ``policy`` and ``world_model`` nodes do per control step (pure logic, no rclpy).

The nodes are glue: they turn messages into arrays, call these classes and publish what comes
back. Everything that decides something lives here, so it is tested without DDS.

Per state t (odometry + IMU of the same stamp, paired by :class:`StampPairer`)::

    policy:       task_t = course.step(p_t)          (reward of reaching x_t; 0 at the first state)
                  x_t = observe(a_{t-1}, course)     (THE observation function, ros_common)
                  latent_t = filter.update(x_t, a_{t-1});  a_t = actor(latent_t);  command(a_t)
    world model:  same course and filter, with a_{t-1} = the command stamped t-1 when it arrived
                  (else its own actor's action for t-1, which is the policy's up to float rounding:
                  same weights, same inputs); then, once the command stamped t is there (or the
                  wait ran out: counted, the actor's action instead), P_t = imagine(latent_t, n, a_t).

Stamps: a state whose stamp equals the last one is a duplicate (ignored, counted); an older stamp
means a new flight (the sim restarted): filter and course are reset, as at an episode's start.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Generic, Optional, Tuple, TypeVar

import numpy as np

from sim_bridge.quadcopter import SimConfig
from wm_monitor.course import CourseConfig, SquareCourse, load_course_config

PACKAGE = "wm_monitor"
SHIPPED_MODEL = "models/square_default.pt"
COURSE_FILE = "config/course.yaml"
REPO_ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------------------------ files
def package_file(relative: str) -> Path:
    """``share/wm_monitor/<relative>`` of the installed package (ament index) when it exists
    there, else the source tree's copy (running from the repo without a build)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            installed = Path(get_package_share_directory(PACKAGE)) / relative
        except (PackageNotFoundError, EnvironmentError):  # not built / AMENT_PREFIX_PATH unset
            installed = None
    except ImportError:
        installed = None
    if installed is not None and installed.is_file():
        return installed
    return REPO_ROOT / relative


def default_model_path() -> Path:
    """The shipped checkpoint (``models/square_default.pt``), installed or in the repo."""
    return package_file(SHIPPED_MODEL)


def resolve_model_path(model_path: str) -> Path:
    """Parameter ``model_path`` -> file; empty means the shipped model."""
    return Path(model_path).expanduser() if model_path else default_model_path()


def resolve_course_config(course_file: str) -> CourseConfig:
    """Parameter ``course_file`` -> ``CourseConfig`` (empty: the package's config/course.yaml,
    the file training used). Raises ValueError naming the file."""
    path = Path(course_file).expanduser() if course_file else package_file(COURSE_FILE)
    try:
        return load_course_config(path)
    except (OSError, ValueError, TypeError) as exc:
        raise ValueError(f"course file {path}: {exc}") from None


# ----------------------------------------------------------------------------- node configs
def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class PolicyNodeConfig:
    """Parameters of the ``policy`` node (config/policy.yaml); names = ROS parameter names.

    Attributes:
        model_path: checkpoint file; empty = the shipped model (share/wm_monitor/models).
        course_file: YAML with a ``course`` section; empty = the package's config/course.yaml.
        gravity: nominal g (m/s^2) to turn the IMU's specific force into world acceleration.
        pairing_depth: odometry / IMU messages kept per topic while waiting for their partner.
    """

    model_path: str = ""
    course_file: str = ""
    gravity: float = SimConfig.gravity
    pairing_depth: int = 10

    def __post_init__(self) -> None:
        _check_common(self)


@dataclass(frozen=True)
class WorldModelNodeConfig:
    """Parameters of the ``world_model`` node (config/world_model.yaml).

    Attributes:
        model_path, course_file, gravity, pairing_depth: as :class:`PolicyNodeConfig`.
        horizon: predicted steps n per base step (paper: 16).
        control_hz: control rate; the prediction's time_from_start of row i is (i + 1) / control_hz.
        command_wait_s: wall seconds to wait for the command stamped t after state t before
            predicting with the actor's own action instead (counted). The next state ends the
            wait too. Why wall time: in lock-step, sim time stands still while the command is late.
        publish_path: also publish the predicted positions as nav_msgs/Path (RViz).
    """

    model_path: str = ""
    course_file: str = ""
    gravity: float = SimConfig.gravity
    pairing_depth: int = 10
    horizon: int = 16
    control_hz: float = float(SimConfig.control_hz)
    command_wait_s: float = 0.05
    publish_path: bool = True

    def __post_init__(self) -> None:
        _check_common(self)
        if not isinstance(self.horizon, int) or isinstance(self.horizon, bool) or self.horizon < 1:
            raise ValueError(f"horizon: must be an integer >= 1, got {self.horizon!r}")
        _check_positive("control_hz", self.control_hz)
        _check_positive("command_wait_s", self.command_wait_s)
        if not isinstance(self.publish_path, bool):
            raise ValueError(f"publish_path: must be a bool, got {self.publish_path!r}")


def _check_common(cfg: Any) -> None:
    for name in ("model_path", "course_file"):
        if not isinstance(getattr(cfg, name), str):
            raise ValueError(f"{name}: must be a string, got {getattr(cfg, name)!r}")
    _check_positive("gravity", cfg.gravity)
    depth = cfg.pairing_depth
    if not isinstance(depth, int) or isinstance(depth, bool) or depth < 1:
        raise ValueError(f"pairing_depth: must be an integer >= 1, got {depth!r}")


# -------------------------------------------------------------------------------- pairing
A = TypeVar("A")
B = TypeVar("B")


@dataclass
class PairingCounters:
    """What :class:`StampPairer` did: pairs made, messages dropped without a partner."""

    paired: int = 0
    unmatched: int = 0


class StampPairer(Generic[A, B]):
    """Pairs two streams (odometry, IMU) by exact stamp (integer nanoseconds).

    Either may arrive first (DDS does not order messages across topics). When a pair completes,
    buffered messages older than it can no longer pair (a step is published once) and are dropped,
    counted; each buffer also keeps at most ``depth`` messages.
    """

    def __init__(self, depth: int = PolicyNodeConfig.pairing_depth) -> None:
        if depth < 1:
            raise ValueError(f"pairing depth must be >= 1, got {depth}")
        self.depth = depth
        self._first: "OrderedDict[int, A]" = OrderedDict()
        self._second: "OrderedDict[int, B]" = OrderedDict()
        self.counters = PairingCounters()

    def add_first(self, stamp: int, item: A) -> Optional[Tuple[int, A, B]]:
        """Add an odometry-side message; returns (stamp, first, second) when it completes a pair."""
        return self._add(stamp, item, self._first, self._second, first=True)

    def add_second(self, stamp: int, item: B) -> Optional[Tuple[int, A, B]]:
        """Add an IMU-side message; returns (stamp, first, second) when it completes a pair."""
        return self._add(stamp, item, self._second, self._first, first=False)

    def _add(self, stamp: int, item: Any, own: OrderedDict, other: OrderedDict,
             first: bool) -> Optional[Tuple[int, Any, Any]]:
        if stamp in other:
            partner = other.pop(stamp)
            own.pop(stamp, None)
            self._drop_older(stamp)
            self.counters.paired += 1
            return (stamp, item, partner) if first else (stamp, partner, item)
        own[stamp] = item  # a repeated stamp replaces the earlier message
        own.move_to_end(stamp)
        while len(own) > self.depth:
            own.popitem(last=False)
            self.counters.unmatched += 1
        return None

    def _drop_older(self, stamp: int) -> None:
        for buffer in (self._first, self._second):
            for old in [s for s in buffer if s < stamp]:
                del buffer[old]
                self.counters.unmatched += 1

    def clear(self) -> None:
        """Forget everything buffered (counters stay)."""
        self._first.clear()
        self._second.clear()


# ----------------------------------------------------------------------------------- course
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


# ------------------------------------------------------------------------------------ steps
Observe = Callable[[np.ndarray, SquareCourse], np.ndarray]
"""(last_action (4,) in [-1, 1], course) -> observation: the node's closure over
``ros_common.observation_from_messages`` and the step's odometry and IMU."""


class StampOrder:
    """Classifies a state's stamp against the last stepped one: new, duplicate, or older (restart)."""

    NEW, DUPLICATE, RESTART = "new", "duplicate", "restart"

    def __init__(self) -> None:
        self.last: Optional[int] = None

    def classify(self, stamp: int) -> str:
        if self.last is None or stamp > self.last:
            return self.NEW
        return self.DUPLICATE if stamp == self.last else self.RESTART


@dataclass
class StepCounters:
    """Per-node counters, logged and reported (``/diagnostics`` of the monitor does not own them)."""

    states: int = 0
    duplicates: int = 0
    restarts: int = 0
    non_finite: int = 0
    commands_used: int = 0
    commands_missing: int = 0
    commands_late: int = 0
    commands_bad: int = 0
    predictions: int = 0
    predictions_non_finite: int = 0


@dataclass(frozen=True)
class PolicyStep:
    """Outcome of :meth:`PolicyRuntime.step`.

    ``skipped`` is None when the step ran; else why it was not (``duplicate``, or the ValueError
    message of a non-finite input). ``task`` is set whenever the course could be updated;
    ``action`` / ``command`` when an action was chosen (not after an emergency stop).
    """

    stamp: int
    skipped: Optional[str] = None
    restarted: bool = False
    task: Optional[TaskStep] = None
    action: Optional[np.ndarray] = None
    command: Optional[np.ndarray] = None


class PolicyRuntime:
    """Filter + actor + course of the policy node."""

    def __init__(self, agent: Any, course_config: Optional[CourseConfig] = None) -> None:
        self.agent = agent
        self.filter = agent.new_filter()
        self.tracker = CourseTracker(course_config)
        self.order = StampOrder()
        self.counters = StepCounters()
        self.stopped = False
        self.last_action = np.zeros(agent.act_dim, np.float64)

    def reset(self) -> None:
        """New flight: zero filter state, zero last action, course from its start."""
        self.filter.reset()
        self.tracker.reset()
        self.last_action = np.zeros(self.agent.act_dim, np.float64)

    def emergency_stop(self) -> bool:
        """Stop commanding (final). True the first time (the caller logs it once)."""
        first = not self.stopped
        self.stopped = True
        return first

    def step(self, stamp: int, position: np.ndarray, orientation: np.ndarray,
             observe: Observe) -> PolicyStep:
        """One state: course update, observation, filter, actor. Never raises on bad data."""
        order = self.order.classify(stamp)
        if order == StampOrder.DUPLICATE:
            self.counters.duplicates += 1
            return PolicyStep(stamp, skipped="duplicate")
        restarted = order == StampOrder.RESTART
        if restarted:
            self.counters.restarts += 1
            self.reset()
        self.order.last = stamp
        self.counters.states += 1
        try:
            task = self.tracker.step(position, orientation)
        except ValueError as exc:
            self.counters.non_finite += 1
            return PolicyStep(stamp, skipped=str(exc), restarted=restarted)
        if self.stopped:
            return PolicyStep(stamp, restarted=restarted, task=task)
        try:
            obs = observe(self.last_action, self.tracker.course)
        except ValueError as exc:
            self.counters.non_finite += 1
            return PolicyStep(stamp, skipped=str(exc), restarted=restarted, task=task)
        latent = self.filter.update(obs, self.last_action)
        action = np.asarray(self.agent.act(latent), np.float64)
        command = self.agent.action_scaling.to_command(action)
        self.last_action = action
        return PolicyStep(stamp, restarted=restarted, task=task, action=action, command=command)


@dataclass(frozen=True)
class Prediction:
    """One n-step prediction of base step ``stamp`` (raw units).

    Attributes:
        obs: (n, obs_dim) predicted observations of steps t+1..t+n.
        reward: (n,) predicted rewards of those steps.
        first_action: the action a_t the rollout started from.
        used_command: a_t was the received command (else the actor's own action).
    """

    stamp: int
    obs: np.ndarray
    reward: np.ndarray
    first_action: np.ndarray
    used_command: bool


@dataclass
class _Pending:
    stamp: int
    latent: Any


class WorldModelRuntime:
    """Filter + course + imagination of the world-model node (independent of the policy node).

    Call order per state: :meth:`observe` (state t), then :meth:`predict` once the command stamped t
    is known (:meth:`add_command`) or the wait ran out; :meth:`observe` of the next state first
    completes a still-pending prediction with the actor's action.
    """

    def __init__(self, agent: Any, course_config: Optional[CourseConfig] = None,
                 horizon: int = WorldModelNodeConfig.horizon,
                 command_depth: int = WorldModelNodeConfig.pairing_depth) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.agent = agent
        self.horizon = horizon
        self.filter = agent.new_filter()
        self.tracker = CourseTracker(course_config)
        self.order = StampOrder()
        self.counters = StepCounters()
        self._depth = command_depth
        self._commands: "OrderedDict[int, np.ndarray]" = OrderedDict()  # stamp -> action
        # (stamp, action, from the command?) of the last predicted base: a_{t-1} for the next update
        self._taken: Optional[Tuple[int, np.ndarray, bool]] = None
        self.pending: Optional[_Pending] = None
        self.last_task: Optional[TaskStep] = None

    def reset(self) -> None:
        """New flight: zero filter state, course from its start, no pending step or commands."""
        self.filter.reset()
        self.tracker.reset()
        self._commands.clear()
        self._taken = None
        self.pending = None

    # ---------------------------------------------------------------- commands
    def add_command(self, stamp: int, command: np.ndarray) -> Optional[str]:
        """Record the command stamped ``stamp`` (rad/s, thrust). Returns None, or why it was not
        usable (out of the action range): then it is counted and ignored."""
        try:
            action = self.agent.action_scaling.to_action(command)
        except ValueError as exc:
            self.counters.commands_bad += 1
            return str(exc)
        if self._taken is not None and stamp == self._taken[0] and not self._taken[2]:
            # Arrived after its base was predicted with the actor's action: still used as a_t
            # in the next filter update (``_previous_action`` prefers a received command).
            self.counters.commands_late += 1
        self._commands[stamp] = action
        self._commands.move_to_end(stamp)
        while len(self._commands) > self._depth:
            self._commands.popitem(last=False)
        return None

    def command_ready(self) -> bool:
        """A pending base step whose command has arrived."""
        return self.pending is not None and self.pending.stamp in self._commands

    # ---------------------------------------------------------------- states
    def observe(self, stamp: int, position: np.ndarray, orientation: np.ndarray,
                observe: Observe) -> Tuple[Optional[str], Optional[Prediction]]:
        """Fold in state t. Returns (skipped, completed): ``skipped`` None when the state was
        taken (then it is pending), else why not; ``completed``: the previous base's prediction
        if it was still waiting for its command (made now with the actor's action)."""
        order = self.order.classify(stamp)
        if order == StampOrder.DUPLICATE:
            self.counters.duplicates += 1
            return "duplicate", None
        completed = self.predict() if self.pending is not None else None
        if order == StampOrder.RESTART:
            self.counters.restarts += 1
            self.reset()
        self.order.last = stamp
        self.counters.states += 1
        prev_action = self._previous_action()
        try:
            self.last_task = self.tracker.step(position, orientation)
            obs = observe(prev_action, self.tracker.course)
        except ValueError as exc:
            self.counters.non_finite += 1
            return str(exc), completed
        latent = self.filter.update(obs, prev_action)
        self.pending = _Pending(stamp, latent)
        return None, completed

    def _previous_action(self) -> np.ndarray:
        if self._taken is None:
            return np.zeros(self.agent.act_dim, np.float64)
        stamp, action, _ = self._taken
        return self._commands.get(stamp, action)

    def predict(self) -> Optional[Prediction]:
        """Imagine from the pending base step: with its command when it has arrived, else with
        the actor's action (counted). None (counted) if the output is not finite."""
        pending, self.pending = self.pending, None
        if pending is None:
            return None
        command = self._commands.get(pending.stamp)
        if command is None:
            self.counters.commands_missing += 1
        else:
            self.counters.commands_used += 1
        imag = self.agent.imagine(pending.latent, self.horizon, first_action=command)
        first = np.asarray(imag.action[0], np.float64)
        self._taken = (pending.stamp, first if command is None else np.asarray(command, np.float64),
                       command is not None)
        if not (np.all(np.isfinite(imag.obs)) and np.all(np.isfinite(imag.reward))):
            self.counters.predictions_non_finite += 1
            return None
        self.counters.predictions += 1
        return Prediction(stamp=pending.stamp, obs=imag.obs, reward=imag.reward,
                          first_action=first, used_command=command is not None)


__all__ = [
    "COURSE_FILE", "CourseTracker", "PairingCounters", "PolicyNodeConfig", "PolicyRuntime",
    "PolicyStep", "Prediction", "SHIPPED_MODEL", "StampOrder", "StampPairer", "StepCounters",
    "TaskStep", "WorldModelNodeConfig", "WorldModelRuntime",
    "default_model_path", "package_file", "resolve_course_config", "resolve_model_path",
]
