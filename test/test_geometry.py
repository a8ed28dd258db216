"""Quaternion maths (wm_monitor.common.geometry) against values worked out by hand.

A rotation by angle a about unit axis u is q = (u sin(a/2), cos(a/2)) in (x, y, z, w) order.
"""
import math

import numpy as np
import pytest

from wm_monitor.common.geometry import roll_pitch, rotation_matrix, tilt_angle

LEVEL = (0.0, 0.0, 0.0, 1.0)
S45 = math.sqrt(0.5)  # sin(45 deg) = cos(45 deg): the half angle of a 90 deg turn


def about(axis: int, angle: float) -> np.ndarray:
    q = np.zeros(4)
    q[axis] = math.sin(angle / 2)
    q[3] = math.cos(angle / 2)
    return q


def test_identity_quaternion_is_the_identity_matrix():
    np.testing.assert_array_equal(rotation_matrix(LEVEL), np.eye(3))


def test_90_deg_about_z_maps_x_to_y_and_y_to_minus_x():
    r = rotation_matrix((0.0, 0.0, S45, S45))
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(r @ [0, 1, 0], [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, 1], atol=1e-15)


def test_90_deg_about_x_maps_y_to_z_and_body_z_to_minus_y():
    # FLU body rolled right side down by +90 deg: body up points to world -y (south).
    r = rotation_matrix((S45, 0.0, 0.0, S45))
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(r @ [0, 0, 1], [0, -1, 0], atol=1e-15)


def test_90_deg_about_y_maps_z_to_x():
    r = rotation_matrix((0.0, S45, 0.0, S45))
    np.testing.assert_allclose(r @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 0, -1], atol=1e-15)


def test_180_deg_about_x_turns_upside_down():
    np.testing.assert_allclose(rotation_matrix((1.0, 0.0, 0.0, 0.0)), np.diag([1.0, -1.0, -1.0]), atol=1e-15)


def test_rotation_matrix_normalises_and_is_orthonormal():
    q = np.array([0.1, -0.4, 0.7, 0.3])
    r = rotation_matrix(3.0 * q)
    np.testing.assert_allclose(r, rotation_matrix(q), atol=1e-15)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    # float32 input (an observation vector) still gives a float64 matrix.
    assert rotation_matrix(q.astype(np.float32)).dtype == np.float64


def test_roll_and_pitch_of_known_quaternions():
    r, p = roll_pitch(about(0, math.radians(30)))
    assert r == pytest.approx(math.radians(30)) and p == pytest.approx(0.0, abs=1e-12)
    r, p = roll_pitch(2.0 * about(1, math.radians(-45)))  # not unit: normalised first
    assert p == pytest.approx(math.radians(-45)) and r == pytest.approx(0.0, abs=1e-12)
    # Yaw does not change roll or pitch: q = q_yaw(90) * q_roll(20) has roll 20 deg, pitch 0.
    # (0,0,s,c) * (sx,0,0,cx) = (c sx, s sx, s cx, c cx) with s = c = sqrt(1/2).
    sx, cx = math.sin(math.radians(10)), math.cos(math.radians(10))
    r, p = roll_pitch((S45 * sx, S45 * sx, S45 * cx, S45 * cx))
    assert r == pytest.approx(math.radians(20)) and p == pytest.approx(0.0, abs=1e-12)


def test_roll_pitch_of_an_invalid_quaternion_is_nan():
    assert all(math.isnan(v) for v in roll_pitch(np.zeros(4)))
    assert all(math.isnan(v) for v in roll_pitch((math.nan, 0.0, 0.0, 1.0)))


def test_tilt_angle_by_hand():
    assert tilt_angle(LEVEL) == pytest.approx(0.0)
    assert tilt_angle(about(2, 0.7)) == pytest.approx(0.0, abs=1e-12)  # pure yaw does not tilt
    assert tilt_angle(about(0, 0.6)) == pytest.approx(0.6)
    assert tilt_angle(about(1, -0.6)) == pytest.approx(0.6)
    assert tilt_angle((1.0, 0.0, 0.0, 0.0)) == pytest.approx(math.pi)  # upside down
    # Roll 20 deg then yaw 90 deg (as above): tilt 20 deg; equals acos(R[2, 2]).
    sx, cx = math.sin(math.radians(10)), math.cos(math.radians(10))
    q = (S45 * sx, S45 * sx, S45 * cx, S45 * cx)
    assert tilt_angle(q) == pytest.approx(math.radians(20))
    assert tilt_angle(q) == pytest.approx(math.acos(rotation_matrix(q)[2, 2]))


def test_tilt_angle_rejects_an_invalid_quaternion():
    with pytest.raises(ValueError, match="quaternion"):
        tilt_angle((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="quaternion"):
        tilt_angle((math.inf, 0.0, 0.0, 1.0))
