"""Every conversion between ROS messages and the arrays of the pure code (both ends of each
wire format in one place).

Command mapping (geometry_msgs/TwistStamped on ``command``, as the Crazyflie ROS stack sends
attitude-rate setpoints): ``twist.angular.{x,y,z}`` = roll, pitch, yaw rate in rad/s, body FLU;
``twist.linear.z`` = normalised collective thrust in [0, 1] (PyFlyt QuadX mode 0);
``twist.linear.x`` and ``twist.linear.y`` are unused and must be 0 (a sender using another
convention, e.g. roll/pitch angles in linear.y/x, is rejected rather than misread);
``header.stamp`` = the stamp of the state the command answers; ``header.frame_id`` = base_link.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Optional, Sequence, Tuple

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from wm_monitor.task.sensed_state import (ImuReading, OdometryReading, SensedState, readings_from_vehicle,
                                         sensed_state)
from wm_monitor.common.units import NANOSECONDS_PER_SECOND
from wm_monitor.ros.topics import BASE_FRAME, ODOM_FRAME

COMMAND_SIZE = 4


class CommandError(ValueError):
    """A command message that must not reach the physics; the message names the field."""


# ----------------------------------------------------------------------------------------- stamps
def stamp_from_seconds(seconds: float) -> TimeMsg:
    """Time since reset (s) -> ``builtin_interfaces/Time``, rounded to the nanosecond."""
    if not math.isfinite(seconds) or seconds < 0.0:
        raise ValueError(f"stamp seconds must be finite and >= 0, got {seconds}")
    return stamp_from_nanoseconds(int(round(seconds * NANOSECONDS_PER_SECOND)))


def stamp_from_nanoseconds(nanoseconds: int) -> TimeMsg:
    """Integer nanoseconds -> ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(nanoseconds), NANOSECONDS_PER_SECOND)
    return TimeMsg(sec=sec, nanosec=nanosec)


def stamp_to_nanoseconds(stamp: TimeMsg) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds (exact, for stamp matching)."""
    return int(stamp.sec) * NANOSECONDS_PER_SECOND + int(stamp.nanosec)


def stamp_to_seconds(stamp: TimeMsg) -> float:
    """``builtin_interfaces/Time`` -> float seconds."""
    return stamp_to_nanoseconds(stamp) / NANOSECONDS_PER_SECOND


# ------------------------------------------------------------------------------------ covariance
@dataclass(frozen=True)
class StateCovariance:
    """Diagonal covariances published with the state (the sim reports ground truth, so they are
    small but not zero: zero reads as "unknown" to some consumers, e.g. robot_localization).

    Attributes:
        pose: x, y, z (m^2), roll, pitch, yaw (rad^2) of the Odometry pose.
        twist: vx, vy, vz ((m/s)^2), wx, wy, wz ((rad/s)^2) of the Odometry twist.
        imu_orientation, imu_angular_velocity, imu_linear_acceleration: 3 diagonal entries each.
    """

    pose: Tuple[float, ...] = (1e-6,) * 6
    twist: Tuple[float, ...] = (1e-6,) * 6
    imu_orientation: Tuple[float, ...] = (1e-6,) * 3
    imu_angular_velocity: Tuple[float, ...] = (1e-6,) * 3
    imu_linear_acceleration: Tuple[float, ...] = (1e-4,) * 3

    def __post_init__(self) -> None:
        sizes = {"pose": 6, "twist": 6, "imu_orientation": 3, "imu_angular_velocity": 3,
                 "imu_linear_acceleration": 3}
        for name, size in sizes.items():
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != size:
                raise ValueError(f"StateCovariance.{name} needs {size} values, got {len(values)}")
            if not all(math.isfinite(v) and v >= 0.0 for v in values):
                raise ValueError(f"StateCovariance.{name} must be finite and >= 0, got {values}")
            object.__setattr__(self, name, values)


def _diagonal(values: Sequence[float]) -> list:
    n = len(values)
    out = [0.0] * (n * n)
    for i, v in enumerate(values):
        out[i * n + i] = float(v)
    return out


# ------------------------------------------------------------------------- state <-> messages
def _xyz(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def _xyzw(q: Any) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], dtype=np.float64)


def _set_xyz(dst: Any, values: np.ndarray) -> None:
    dst.x, dst.y, dst.z = (float(v) for v in values)


def _set_xyzw(dst: Any, values: np.ndarray) -> None:
    dst.x, dst.y, dst.z, dst.w = (float(v) for v in values)


def odometry_message(reading: OdometryReading, stamp: TimeMsg, covariance: StateCovariance = StateCovariance(),
                     frame_id: str = ODOM_FRAME, child_frame_id: str = BASE_FRAME) -> Odometry:
    """``OdometryReading`` -> Odometry: pose in ``frame_id`` (world), twist in ``child_frame_id``
    (body), as REP-105 has it for nav_msgs/Odometry."""
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    _set_xyz(msg.pose.pose.position, reading.position)
    _set_xyzw(msg.pose.pose.orientation, reading.orientation)
    _set_xyz(msg.twist.twist.linear, reading.body_velocity)
    _set_xyz(msg.twist.twist.angular, reading.angular_velocity)
    msg.pose.covariance = _diagonal(covariance.pose)
    msg.twist.covariance = _diagonal(covariance.twist)
    return msg


def imu_message(reading: ImuReading, stamp: TimeMsg, covariance: StateCovariance = StateCovariance(),
                frame_id: str = BASE_FRAME) -> Imu:
    """``ImuReading`` -> Imu in the body frame; ``linear_acceleration`` is the specific force
    (what an accelerometer reads, +g up at rest, REP-145)."""
    msg = Imu()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    _set_xyzw(msg.orientation, reading.orientation)
    _set_xyz(msg.angular_velocity, reading.angular_velocity)
    _set_xyz(msg.linear_acceleration, reading.specific_force)
    msg.orientation_covariance = _diagonal(covariance.imu_orientation)
    msg.angular_velocity_covariance = _diagonal(covariance.imu_angular_velocity)
    msg.linear_acceleration_covariance = _diagonal(covariance.imu_linear_acceleration)
    return msg


def odometry_reading(msg: Odometry) -> OdometryReading:
    """Odometry -> ``OdometryReading`` (an exact copy of the fields; no check of their values)."""
    return OdometryReading(position=_xyz(msg.pose.pose.position), orientation=_xyzw(msg.pose.pose.orientation),
                           body_velocity=_xyz(msg.twist.twist.linear), angular_velocity=_xyz(msg.twist.twist.angular))


def imu_reading(msg: Imu) -> ImuReading:
    """Imu -> ``ImuReading`` (an exact copy of the fields)."""
    return ImuReading(orientation=_xyzw(msg.orientation), angular_velocity=_xyz(msg.angular_velocity),
                      specific_force=_xyz(msg.linear_acceleration))


def state_to_odometry(state: Any, stamp: TimeMsg, covariance: StateCovariance = StateCovariance(),
                      frame_id: str = ODOM_FRAME, child_frame_id: str = BASE_FRAME) -> Odometry:
    """``VehicleState`` -> Odometry (through ``readings_from_vehicle``, as every path does)."""
    return odometry_message(readings_from_vehicle(state)[0], stamp, covariance, frame_id, child_frame_id)


def state_to_imu(state: Any, stamp: TimeMsg, covariance: StateCovariance = StateCovariance(),
                 frame_id: str = BASE_FRAME) -> Imu:
    """``VehicleState`` -> Imu (through ``readings_from_vehicle``)."""
    return imu_message(readings_from_vehicle(state)[1], stamp, covariance, frame_id)


def state_from_messages(odom: Odometry, imu: Imu, gravity: float) -> SensedState:
    """Odometry + Imu of the same step -> ``SensedState`` (``task.sensed_state.sensed_state``;
    ``gravity``: the nominal g that rebuilds acceleration from the specific force).

    Raises:
        ValueError if the two stamps differ (they must describe the same step).
    """
    if stamp_to_nanoseconds(odom.header.stamp) != stamp_to_nanoseconds(imu.header.stamp):
        raise ValueError(
            f"odometry stamp {stamp_to_seconds(odom.header.stamp)} and imu stamp "
            f"{stamp_to_seconds(imu.header.stamp)} differ; pair messages of the same step"
        )
    return sensed_state(odometry_reading(odom), imu_reading(imu), gravity, stamp_to_seconds(odom.header.stamp))


def observation_from_messages(
    layout: Any, odom: Odometry, imu: Imu, last_action: Sequence[float], course: Any,
    gravity: float,
) -> np.ndarray:
    """THE observation vector from messages (one function for policy, world model, monitor):
    ``layout.build`` of ``state_from_messages(odom, imu, gravity)``, ``last_action`` ((4,) in
    [-1, 1]) and ``course`` (``current_waypoint``, ``next_waypoint``)."""
    return layout.build(state_from_messages(odom, imu, gravity), last_action, course)


# -------------------------------------------------------------------- command <-> messages
def command_to_twist(command: Sequence[float], stamp: TimeMsg, frame_id: str = BASE_FRAME) -> TwistStamped:
    """Command (roll rate, pitch rate, yaw rate rad/s, thrust [0, 1]) -> TwistStamped."""
    c = np.asarray(command, dtype=np.float64)
    if c.shape != (COMMAND_SIZE,):
        raise ValueError(f"command must have shape ({COMMAND_SIZE},), got {c.shape}")
    msg = TwistStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = (float(v) for v in c[:3])
    msg.twist.linear.z = float(c[3])
    return msg


def twist_to_command(msg: TwistStamped) -> np.ndarray:
    """TwistStamped -> command (4,) float64 in the order of ``command_to_twist``.

    Raises:
        CommandError naming the field if any used field is non-finite or linear.x/.y is not 0.
        (Range limits are the sim's: ``SimConfig``.)
    """
    t = msg.twist
    fields = (
        ("twist.angular.x", t.angular.x),
        ("twist.angular.y", t.angular.y),
        ("twist.angular.z", t.angular.z),
        ("twist.linear.z", t.linear.z),
    )
    for name, value in fields + (("twist.linear.x", t.linear.x), ("twist.linear.y", t.linear.y)):
        if not math.isfinite(value):
            raise CommandError(f"command {name} is not finite: {value}")
    for name, value in (("twist.linear.x", t.linear.x), ("twist.linear.y", t.linear.y)):
        if value != 0.0:
            raise CommandError(
                f"command {name} = {value} but is unused and must be 0 "
                "(rates go in twist.angular, normalised thrust in twist.linear.z)"
            )
    return np.array([v for _, v in fields], dtype=np.float64)


# --------------------------------------------------------------------------------- frames
@dataclass(frozen=True)
class StateFrames:
    """The frame ids a state's messages must carry (REP-105: odometry pose in ``odom``, twist, IMU
    and commands in ``base_link``). A message in another frame means something else: its values
    are not used (dropped, counted by the node)."""

    odom: str = ODOM_FRAME
    base: str = BASE_FRAME

    def odometry_problem(self, msg: Odometry) -> Optional[str]:
        """Why ``msg`` is not in these frames, or None."""
        if msg.header.frame_id != self.odom:
            return f"odometry header.frame_id is {msg.header.frame_id!r}, expected {self.odom!r}"
        if msg.child_frame_id != self.base:
            return f"odometry child_frame_id is {msg.child_frame_id!r}, expected {self.base!r}"
        return None

    def imu_problem(self, msg: Imu) -> Optional[str]:
        """Why ``msg`` is not in the body frame, or None."""
        if msg.header.frame_id != self.base:
            return f"imu header.frame_id is {msg.header.frame_id!r}, expected {self.base!r}"
        return None


# ---------------------------------------------------------------------------- diagnostics
def diagnostic_value(v: Any) -> str:
    """A diagnostics value as text: ``none``, ``true``/``false``, floats exact (repr: trip_time is
    compared with stamps), else ``str``."""
    if v is None:
        return "none"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return repr(v)
    return str(v)


def diagnostics_message(name: str, level: int, message: str, values: Iterable[Tuple[str, Any]],
                        stamp: TimeMsg) -> DiagnosticArray:
    """One ``DiagnosticStatus`` (``level``: OK=0 .. STALE=3, as ``MonitorState``'s values) in an array;
    ``hardware_id`` is the name up to its first ':' (the node)."""
    levels = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE)
    status = DiagnosticStatus(level=levels[int(level)], name=name, message=message,
                              hardware_id=name.split(":")[0],
                              values=[KeyValue(key=k, value=diagnostic_value(v)) for k, v in values])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp
    return msg
