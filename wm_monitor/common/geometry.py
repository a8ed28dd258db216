"""Rotations (quaternions x, y, z, w; body -> world, as pybullet and ROS), defined once (pure numpy)."""
from __future__ import annotations

from typing import Sequence

import numpy as np


def rotation_matrix(quaternion_xyzw: Sequence[float]) -> np.ndarray:
    """3x3 matrix of a unit quaternion (x, y, z, w) that rotates body vectors into the world."""
    x, y, z, w = np.asarray(quaternion_xyzw, dtype=np.float64) / np.linalg.norm(quaternion_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
