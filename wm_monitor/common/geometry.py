"""Rotations and attitude angles of quaternions, defined once (pure numpy).

Quaternions are (x, y, z, w) and rotate body vectors into the world frame (body FLU -> world ENU),
as pybullet and ROS give them. Every function normalises its quaternion first.
"""
from __future__ import annotations

import math
from typing import Sequence, Tuple

import numpy as np


def rotation_matrix(quaternion_xyzw: Sequence[float]) -> np.ndarray:
    """3x3 matrix R of a quaternion (x, y, z, w) that rotates body vectors into the world: v_w = R v_b.

    Float64 whatever the input's dtype. Its columns are the body x, y, z axes in world coordinates.
    """
    # Python floats: the same IEEE double arithmetic as numpy's scalars, without their per-operation cost
    x, y, z, w = (np.asarray(quaternion_xyzw, dtype=np.float64) / np.linalg.norm(quaternion_xyzw)).tolist()
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def roll_pitch(quaternion_xyzw: Sequence[float]) -> Tuple[float, float]:
    """Roll and pitch (rad) of a quaternion (x, y, z, w), ZYX Euler angles (yaw, then pitch, then roll).

    Roll in (-pi, pi], pitch in [-pi/2, pi/2]. A zero or non-finite quaternion gives (nan, nan): the
    attitude baseline treats it as "not judged".
    """
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm == 0.0:
        return math.nan, math.nan
    x, y, z, w = q / norm
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    return roll, pitch


def tilt_angle(quaternion_xyzw: Sequence[float]) -> float:
    """Angle (rad, in [0, pi]) between the body z axis and world z (up), whatever the yaw.

    The world-z component of the rotated body z axis is R[2, 2] = 1 - 2 (x^2 + y^2) (unit q).

    Raises:
        ValueError: the quaternion is zero or not finite.
    """
    x, y, z, w = (float(v) for v in quaternion_xyzw)
    norm_sq = x * x + y * y + z * z + w * w
    if not math.isfinite(norm_sq) or norm_sq <= 0.0:
        raise ValueError(f"orientation must be a finite non-zero quaternion, got {quaternion_xyzw}")
    cos_tilt = 1.0 - 2.0 * (x * x + y * y) / norm_sq
    return math.acos(max(-1.0, min(1.0, cos_tilt)))


__all__ = ["roll_pitch", "rotation_matrix", "tilt_angle"]
