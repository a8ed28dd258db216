"""The suite's own data on standard messages, both ends of each format in one place (no custom .msg):

    world_model/prediction  trajectory_msgs/JointTrajectory  world model -> monitor, plot_flight
        joint_names = the agent's observation names + ``reward``; points[i] = step t+i+1 with
        positions in joint_names order (raw units) and time_from_start = (i + 1) / control_hz;
        header.stamp = base step t.
    policy/task_state       sensor_msgs/JointState           policy -> monitor
        name = ``TASK_STATE_NAMES``, position = the values; header.stamp = the state's stamp.
    monitor/errors          sensor_msgs/JointState           monitor -> plot_flight, users
        name = ``ERRORS_*`` (+ one per variable), position = values (NaN = not available);
        header.stamp = base step t; one message per base step, once state t+n arrived.

Columns are found by name, never by position, so a sender may add variables or reorder them.
"""
from __future__ import annotations

import math
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
from builtin_interfaces.msg import Duration
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from wm_monitor.common.units import NANOSECONDS_PER_SECOND
from wm_monitor.ros.conversions import stamp_from_nanoseconds
from wm_monitor.runtime.monitor import ErrorRow
from wm_monitor.runtime.task import TaskStep

REWARD_NAME = "reward"
"""Name of the reward in ``policy/task_state`` and in the prediction's joint_names."""
TASK_STATE_NAMES = (REWARD_NAME, "waypoint_1.x", "waypoint_1.y", "waypoint_1.z",
                    "waypoint_2.x", "waypoint_2.y", "waypoint_2.z", "corners_reached")

# /monitor/errors names
ERRORS_OBS = "obs_error"                # paper eq. 1 of base t (mean over monitored variables)
ERRORS_REWARD = "reward_error"          # paper eq. 2 of base t (NaN without policy/task_state)
ERRORS_STEPS_USED = "steps_used"        # states of t+1 .. t+n that entered eq. 1
ERRORS_EARLY = "early_score"            # raw early score of state t (NaN: not judged)
ERRORS_SMOOTHED = "anomaly_score"       # smoothed early score after state t (what drove the stop)
ERRORS_N_PREDICTIONS = "n_predictions"  # predictions that covered state t
ERRORS_OBS_PREFIX = "obs_error."        # + variable name: eq. 1 per variable of base t
ERRORS_EARLY_PREFIX = "early_error."    # + variable name: mean |error| of state t over its predictions


class WireFormatError(ValueError):
    """A message that does not fit its format; the message names the field."""


class PredictionError(WireFormatError):
    """A prediction message that does not fit the monitor."""


# ------------------------------------------------------------------------------ durations
def duration_from_nanoseconds(nanoseconds: int) -> Duration:
    """Integer nanoseconds -> ``builtin_interfaces/Duration``."""
    sec, nanosec = divmod(int(nanoseconds), NANOSECONDS_PER_SECOND)
    return Duration(sec=sec, nanosec=nanosec)


def duration_to_nanoseconds(duration: Duration) -> int:
    return int(duration.sec) * NANOSECONDS_PER_SECOND + int(duration.nanosec)


# ---------------------------------------------------------------------------- prediction
def prediction_message(obs: np.ndarray, reward: np.ndarray, names: Sequence[str], stamp: Any, frame_id: str,
                       dt_ns: int) -> JointTrajectory:
    """``world_model/prediction`` of one base step: ``obs`` (n, D) in ``names`` order, ``reward`` (n,)."""
    msg = JointTrajectory()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.joint_names = list(names) + [REWARD_NAME]
    values = np.concatenate([np.asarray(obs), np.asarray(reward)[:, None]], axis=1).astype(np.float64)
    msg.points = [JointTrajectoryPoint(positions=row.tolist(),
                                       time_from_start=duration_from_nanoseconds((i + 1) * dt_ns))
                  for i, row in enumerate(values)]
    return msg


class PredictionDecoder:
    """JointTrajectory -> (obs_pred (n, m), reward_pred (n,) or None), columns by variable name.

    The columns are found by name in ``joint_names`` (cached per distinct name list); every wanted
    name must be there. Extra points beyond the horizon are ignored (a longer prediction has the
    same first n rows). ``period_ns`` / ``tolerance``: the step grid ``time_from_start`` must be on.
    """

    def __init__(self, names: Sequence[str], horizon: int, period_ns: float, tolerance: float) -> None:
        self.names = tuple(names)
        self.horizon = horizon
        self.period_ns = period_ns
        self.tolerance = tolerance
        self._cache: Dict[Tuple[str, ...], Tuple[np.ndarray, Optional[int]]] = {}

    def _columns(self, joint_names: Tuple[str, ...]) -> Tuple[np.ndarray, Optional[int]]:
        cols = self._cache.get(joint_names)
        if cols is None:
            if len(set(joint_names)) != len(joint_names):
                dup = sorted({n for n in joint_names if joint_names.count(n) > 1})
                raise PredictionError(f"joint_names has duplicates {dup}")
            missing = [n for n in self.names if n not in joint_names]
            if missing:
                raise PredictionError(
                    f"joint_names lacks monitored variable(s) {missing} (got {list(joint_names)[:6]}...)")
            index = {n: i for i, n in enumerate(joint_names)}
            cols = (np.array([index[n] for n in self.names], dtype=np.int64), index.get(REWARD_NAME))
            self._cache[joint_names] = cols
        return cols

    def decode(self, msg: JointTrajectory) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """Raises PredictionError naming the field that does not fit (too few points, a missing or
        duplicated joint name, a row of the wrong width, a time_from_start off the grid, a
        non-finite value in a used column)."""
        n = self.horizon
        if len(msg.points) < n:
            raise PredictionError(f"points has {len(msg.points)} entries; the monitor's horizon is {n}")
        joint_names = tuple(msg.joint_names)
        cols, reward_col = self._columns(joint_names)
        width = len(joint_names)
        rows = []
        for i, point in enumerate(msg.points[:n]):
            if len(point.positions) != width:
                raise PredictionError(
                    f"points[{i}].positions has {len(point.positions)} values for {width} joint_names")
            t_ns = duration_to_nanoseconds(point.time_from_start)
            expected = (i + 1) * self.period_ns
            if abs(t_ns - expected) > self.tolerance * self.period_ns:
                raise PredictionError(f"points[{i}].time_from_start is {t_ns / 1e9:.4f} s, expected "
                                      f"{expected / 1e9:.4f} s (control period {self.period_ns / 1e9:.4f} s)")
            rows.append(point.positions)
        table = np.asarray(rows, dtype=np.float64)  # (n, width)
        obs = table[:, cols]
        reward = table[:, reward_col].copy() if reward_col is not None else None
        # A world model never publishes a non-finite prediction (it drops them, counted): one on
        # the wire comes from a broken sender, so the whole message is refused, not half used.
        for what, values, names in (("obs", obs, self.names), (REWARD_NAME, reward, (REWARD_NAME,))):
            if values is None:
                continue
            bad = np.argwhere(~np.isfinite(values.reshape(n, -1)))
            if bad.size:
                row, col = (int(v) for v in bad[0])
                raise PredictionError(f"points[{row}] {names[col]!r} is not finite ({values.reshape(n, -1)[row, col]}); "
                                      f"{len(bad)} non-finite value(s) in the {what} columns")
        return obs, reward


# ---------------------------------------------------------------------------- task state
def task_state_message(stamp: Any, task: TaskStep) -> JointState:
    """``policy/task_state`` of one step (names ``TASK_STATE_NAMES``)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(TASK_STATE_NAMES)
    values = [task.reward, *task.waypoint_1, *task.waypoint_2, task.corners_reached]
    msg.position = [float(v) for v in values]
    return msg


def reward_from_task_state(msg: JointState) -> float:
    """The reward of a ``policy/task_state`` message; WireFormatError if it has none."""
    names = list(msg.name)
    if REWARD_NAME not in names or len(msg.position) != len(names):
        raise WireFormatError(f"no '{REWARD_NAME}' in name[] with a matching position[]")
    reward = float(msg.position[names.index(REWARD_NAME)])
    if not math.isfinite(reward):
        raise WireFormatError(f"'{REWARD_NAME}' is not finite: {reward}")
    return reward


# -------------------------------------------------------------------------------- errors
def errors_message(row: ErrorRow, variables: Sequence[str]) -> JointState:
    """``monitor/errors`` of one base step."""
    names = [ERRORS_OBS, ERRORS_REWARD, ERRORS_STEPS_USED, ERRORS_EARLY, ERRORS_SMOOTHED, ERRORS_N_PREDICTIONS]
    values: List[float] = [row.obs_error, row.reward_error, float(row.steps_used), row.early_score, row.smoothed,
                           row.n_predictions]
    names += [ERRORS_OBS_PREFIX + n for n in variables]
    values += [float(v) for v in row.obs_per_variable]
    names += [ERRORS_EARLY_PREFIX + n for n in variables]
    values += [float(v) for v in row.early_per_variable]
    msg = JointState(name=names, position=[float(v) for v in values])
    msg.header.stamp = stamp_from_nanoseconds(row.stamp_ns)
    return msg


def errors_from_message(msg: JointState) -> Dict[str, float]:
    """``monitor/errors`` -> name -> value (NaN where the monitor had none)."""
    if len(msg.name) != len(msg.position):
        raise WireFormatError(f"name[] has {len(msg.name)} entries, position[] {len(msg.position)}")
    return {n: float(v) for n, v in zip(msg.name, msg.position)}
