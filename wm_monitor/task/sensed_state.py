"""What a vehicle's odometry and IMU carry, and the state rebuilt from them (pure, no rclpy).

This is the one place where a vehicle state becomes an observation's input, for every consumer:
the ROS nodes (``ros.conversions`` copies message fields into these readings, exactly: both are
float64), the training / headless env (``FlightEnv``), the benchmark and calibration. So a sensor
fault on any reported field reaches the monitor the same way in every path::

    VehicleState --readings_from_vehicle--> OdometryReading + ImuReading   (what the topics carry)
        --sensed_state--> SensedState --ObservationLayout.build--> observation

Odometry (REP-105): position and orientation in the world frame, twist in the body frame. IMU
(REP-145): orientation, angular velocity and the specific force (what an accelerometer reads, +g up
at rest) in the body frame. The kinematic acceleration the agent observes is rebuilt from the
specific force with the *nominal* gravity (a = R f + g_nominal), as a flight computer must: under a
gravity fault the true g differs and so does the rebuilt acceleration.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Tuple

import numpy as np

from wm_monitor.common.geometry import rotation_matrix


@dataclass(frozen=True)
class OdometryReading:
    """The fields of ``nav_msgs/Odometry`` the suite uses (float64).

    Attributes:
        position: (3,) world; orientation: (4,) quaternion xyzw, body -> world;
        body_velocity: (3,) linear velocity in the body frame; angular_velocity: (3,) body frame.
    """

    position: np.ndarray
    orientation: np.ndarray
    body_velocity: np.ndarray
    angular_velocity: np.ndarray


@dataclass(frozen=True)
class ImuReading:
    """The fields of ``sensor_msgs/Imu`` the suite uses (float64, body frame).

    Attributes:
        orientation: (4,) xyzw; angular_velocity: (3,); specific_force: (3,) the accelerometer.
    """

    orientation: np.ndarray
    angular_velocity: np.ndarray
    specific_force: np.ndarray


@dataclass(frozen=True)
class SensedState:
    """The vehicle state as odometry + IMU tell it, in the units and frames of ``VehicleState``;
    duck-types it for ``ObservationLayout.build``.

    Attributes:
        time: s; position, linear_velocity (world), linear_acceleration (world, kinematic:
        a = R f + g), angular_velocity (body), specific_force (body): (3,); orientation: (4,) xyzw.
    """

    time: float
    position: np.ndarray
    orientation: np.ndarray
    linear_velocity: np.ndarray
    linear_acceleration: np.ndarray
    angular_velocity: np.ndarray
    specific_force: np.ndarray


QUATERNION_NORM_TOLERANCE = 0.01
"""Largest |norm - 1| of the odometry quaternion taken as a rotation: a message carries a unit
quaternion (rounding in float32 links is ~1e-7); anything further off is corrupt, not noise."""


_ODOMETRY_FIELDS = ("position", "orientation", "body_velocity", "angular_velocity")
_IMU_FIELDS = ("orientation", "angular_velocity", "specific_force")


def check_readings(odom: OdometryReading, imu: ImuReading) -> None:
    """Raise ValueError naming the field if a reading cannot be a state: a non-finite value anywhere
    (the IMU's orientation included, though unused: NaN is never a valid message value) or an
    odometry orientation that is not a unit quaternion. (An IMU orientation of zeros is allowed:
    REP-145's "no orientation estimate".)"""
    values = [np.asarray(getattr(odom, f), dtype=np.float64) for f in _ODOMETRY_FIELDS]
    values += [np.asarray(getattr(imu, f), dtype=np.float64) for f in _IMU_FIELDS]
    # the fast test first (this runs every control step): NaN / inf propagate into the dot products
    if not math.isfinite(sum(float(v.ravel().dot(v.ravel())) for v in values)):
        names = [f"odometry.{f}" for f in _ODOMETRY_FIELDS] + [f"imu.{f}" for f in _IMU_FIELDS]
        for name, arr in zip(names, values):
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise ValueError(f"{name} has non-finite element(s) at index {bad.tolist()}: {arr.tolist()}")
    q = values[_ODOMETRY_FIELDS.index("orientation")]
    norm = math.sqrt(float(q.ravel().dot(q.ravel())))  # = np.linalg.norm (its 1-D form), bit for bit
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise ValueError(f"odometry.orientation is not a unit quaternion (norm {norm:.6g}): "
                         f"{np.asarray(odom.orientation).tolist()}")


def _vector(value: Any) -> np.ndarray:
    return np.array(value, dtype=np.float64)


def readings_from_vehicle(state: Any) -> Tuple[OdometryReading, ImuReading]:
    """A ``VehicleState`` (reported fields, sensor faults included) -> what the topics carry."""
    q = _vector(state.orientation)
    v_body = rotation_matrix(q).T @ _vector(state.linear_velocity)
    w = _vector(state.angular_velocity)
    odom = OdometryReading(position=_vector(state.position), orientation=q, body_velocity=v_body,
                           angular_velocity=w)
    imu = ImuReading(orientation=q.copy(), angular_velocity=w.copy(), specific_force=_vector(state.specific_force))
    return odom, imu


def sensed_state(odom: OdometryReading, imu: ImuReading, gravity: float, time: float) -> SensedState:
    """Odometry + IMU of one step -> ``SensedState``.

    Args:
        gravity: nominal gravitational acceleration magnitude (m/s^2, ``SimConfig.gravity``), to
            turn the specific force back into kinematic acceleration: a = R f + (0, 0, -g).
        time: the step's stamp, s.

    Raises:
        ValueError naming the field (``check_readings``): non-finite values, a non-unit quaternion.
    """
    check_readings(odom, imu)
    r = rotation_matrix(odom.orientation)
    return SensedState(
        time=float(time),
        position=odom.position,
        orientation=odom.orientation,
        linear_velocity=r @ odom.body_velocity,
        linear_acceleration=r @ imu.specific_force + np.array([0.0, 0.0, -float(gravity)]),
        angular_velocity=odom.angular_velocity,
        specific_force=imu.specific_force,
    )


def sensed_from_vehicle(state: Any, gravity: float) -> SensedState:
    """``VehicleState`` -> what the nodes rebuild from its odometry + IMU messages (bit for bit)."""
    odom, imu = readings_from_vehicle(state)
    return sensed_state(odom, imu, gravity, float(state.time))


__all__ = ["ImuReading", "OdometryReading", "SensedState", "readings_from_vehicle", "sensed_from_vehicle",
           "sensed_state"]
