"""MAVLink frames <-> ROS frames, defined once (pure numpy): NED/FRD <-> ENU/FLU.

MAVLink autopilots (PX4, ArduPilot) give world quantities in a local NED frame (x north, y east,
z down) and body quantities in FRD (x forward, y right, z down). ROS (REP-103, REP-147) wants ENU
world (x east, y north, z up) and FLU body (x forward, y left, z up), which is what the suite's
``odom`` / ``base_link`` are. mavros and px4_ros_com convert the same way:

    world vector   v_enu = (v_ned.y, v_ned.x, -v_ned.z)        (swap x/y, flip z; its own inverse)
    body vector    v_flu = (v_frd.x, -v_frd.y, -v_frd.z)       (flip y and z; its own inverse)
    body rates     (p, q, r)_FRD -> (p, -q, -r)_FLU             (a body vector)
    attitude       R_enu<-flu = M R_ned<-frd F, M = the NED->ENU swap above, F = the FRD<->FLU flip

Both M and F are rotations by pi (M about (1, 1, 0)/sqrt 2, F about body x), so the attitude is
two quaternion products: q_enu_flu = q_M * q_ned_frd * q_F. Yaw: NED yaw psi (heading, clockwise
from north) is ENU yaw pi/2 - psi (counter-clockwise from east); pitch flips sign (nose up is
positive in FRD, negative about FLU's y axis pointing left); roll is unchanged.

Quaternions here are ROS's (x, y, z, w) unless the name says ``wxyz`` (MAVLink's order, q[0] = w).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

_HALF_SQRT2 = math.sqrt(0.5)
Q_NED_TO_ENU = np.array([_HALF_SQRT2, _HALF_SQRT2, 0.0, 0.0])
"""(x, y, z, w) of M: rotation by pi about (1, 1, 0)/sqrt 2, i.e. (x, y, z) -> (y, x, -z)."""
Q_FRD_TO_FLU = np.array([1.0, 0.0, 0.0, 0.0])
"""(x, y, z, w) of F: rotation by pi about body x, i.e. (x, y, z) -> (x, -y, -z)."""


def _vector3(v: Sequence[float]) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"expected a 3-vector, got shape {a.shape}")
    return a


def ned_to_enu(v_ned: Sequence[float]) -> np.ndarray:
    """A world vector (position, velocity, acceleration) NED -> ENU."""
    x, y, z = _vector3(v_ned)
    return np.array([y, x, -z])


enu_to_ned = ned_to_enu
"""ENU -> NED is the same swap (the map is its own inverse)."""


def frd_to_flu(v_frd: Sequence[float]) -> np.ndarray:
    """A body vector (rates, specific force, body velocity) FRD -> FLU."""
    x, y, z = _vector3(v_frd)
    return np.array([x, -y, -z])


flu_to_frd = frd_to_flu
"""FLU -> FRD is the same flip (its own inverse)."""


def quaternion_multiply(a_xyzw: Sequence[float], b_xyzw: Sequence[float]) -> np.ndarray:
    """Hamilton product a * b of (x, y, z, w) quaternions (rotate by b, then by a)."""
    ax, ay, az, aw = (float(v) for v in a_xyzw)
    bx, by, bz, bw = (float(v) for v in b_xyzw)
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def wxyz_to_xyzw(q_wxyz: Sequence[float]) -> np.ndarray:
    """MAVLink's quaternion order (w, x, y, z) -> ROS's (x, y, z, w)."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return np.array([x, y, z, w])


def xyzw_to_wxyz(q_xyzw: Sequence[float]) -> np.ndarray:
    """ROS's (x, y, z, w) -> MAVLink's (w, x, y, z)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return np.array([w, x, y, z])


def _canonical(q: np.ndarray) -> np.ndarray:
    """q and -q are the same rotation: return the one with w >= 0 (stable output for tests and logs)."""
    return -q if q[3] < 0.0 else q


def attitude_ned_frd_to_enu_flu(q_ned_frd_xyzw: Sequence[float]) -> np.ndarray:
    """Attitude body FRD -> world NED (x, y, z, w) into body FLU -> world ENU (x, y, z, w)."""
    q = quaternion_multiply(quaternion_multiply(Q_NED_TO_ENU, q_ned_frd_xyzw), Q_FRD_TO_FLU)
    return _canonical(q)


def attitude_enu_flu_to_ned_frd(q_enu_flu_xyzw: Sequence[float]) -> np.ndarray:
    """The inverse of :func:`attitude_ned_frd_to_enu_flu` (M and F are their own inverses)."""
    q = quaternion_multiply(quaternion_multiply(Q_NED_TO_ENU, q_enu_flu_xyzw), Q_FRD_TO_FLU)
    return _canonical(q)


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(x, y, z, w) of ZYX Euler angles (yaw, then pitch, then roll), in whichever frame pair the
    angles are given (NED/FRD for MAVLink, ENU/FLU for ROS)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ])


def yaw_of(q_xyzw: Sequence[float]) -> float:
    """ZYX yaw (rad, (-pi, pi]) of a quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


__all__ = ["Q_FRD_TO_FLU", "Q_NED_TO_ENU", "attitude_enu_flu_to_ned_frd", "attitude_ned_frd_to_enu_flu",
           "enu_to_ned", "flu_to_frd", "frd_to_flu", "ned_to_enu", "quaternion_from_euler",
           "quaternion_multiply", "wxyz_to_xyzw", "xyzw_to_wxyz", "yaw_of"]
