"""NED/FRD <-> ENU/FLU on known cases (REP-103 / REP-147, as mavros and px4_ros_com convert)."""
import math

import numpy as np
import pytest

from wm_monitor.common import frames
from wm_monitor.common.geometry import roll_pitch, rotation_matrix

G = 9.81


def test_ned_yaw_30_deg_is_enu_yaw_60_deg():
    q_ned = frames.quaternion_from_euler(0.0, 0.0, math.radians(30.0))
    q_enu = frames.attitude_ned_frd_to_enu_flu(q_ned)
    assert math.degrees(frames.yaw_of(q_enu)) == pytest.approx(60.0)
    # the nose (body x) points 30 deg east of north: in ENU (east, north) = (sin 30, cos 30)
    nose = rotation_matrix(q_enu)[:, 0]
    np.testing.assert_allclose(nose, [0.5, math.sqrt(3) / 2, 0.0], atol=1e-12)


def test_level_north_facing_vehicle_is_enu_yaw_90_deg_and_level():
    q_enu = frames.attitude_ned_frd_to_enu_flu([0.0, 0.0, 0.0, 1.0])
    assert math.degrees(frames.yaw_of(q_enu)) == pytest.approx(90.0)
    np.testing.assert_allclose(rotation_matrix(q_enu)[:, 2], [0.0, 0.0, 1.0], atol=1e-12)  # body up = world up


def test_nose_up_pitch_is_positive_in_frd_and_negative_in_flu():
    pitch = math.radians(10.0)
    q_enu = frames.attitude_ned_frd_to_enu_flu(frames.quaternion_from_euler(0.0, pitch, 0.0))
    nose = rotation_matrix(q_enu)[:, 0]
    assert nose[2] == pytest.approx(math.sin(pitch))  # nose up: body x has a positive world z
    # about FLU's y axis (pointing left) nose up is a negative rotation, whatever the yaw
    _, flu_pitch = roll_pitch(q_enu)
    assert flu_pitch == pytest.approx(-pitch)


def test_roll_right_wing_down_keeps_its_sign():
    roll = math.radians(20.0)
    q_enu = frames.attitude_ned_frd_to_enu_flu(frames.quaternion_from_euler(roll, 0.0, 0.0))
    left = rotation_matrix(q_enu)[:, 1]  # FLU y = the left wing
    assert left[2] == pytest.approx(math.sin(roll))  # right wing down = left wing up
    assert roll_pitch(q_enu)[0] == pytest.approx(roll)


def test_body_rates_p_q_r_become_p_minus_q_minus_r():
    np.testing.assert_array_equal(frames.frd_to_flu([0.1, 0.2, 0.3]), [0.1, -0.2, -0.3])
    np.testing.assert_array_equal(frames.flu_to_frd(frames.frd_to_flu([0.1, 0.2, 0.3])), [0.1, 0.2, 0.3])


def test_imu_at_rest_reads_plus_g_up_in_flu():
    at_rest_frd = [0.0, 0.0, -G]  # an accelerometer at rest reads the reaction to gravity: up = -z in FRD
    np.testing.assert_array_equal(frames.frd_to_flu(at_rest_frd), [0.0, 0.0, G])


def test_world_vectors_swap_x_y_and_flip_z():
    north_east_down = [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(frames.ned_to_enu(north_east_down), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(frames.enu_to_ned(frames.ned_to_enu(north_east_down)), north_east_down)


def test_attitude_conversion_agrees_with_the_vector_conversions():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v_frd = rng.normal(size=3)
        q_enu = frames.attitude_ned_frd_to_enu_flu(q)
        # rotate in NED then convert == convert then rotate in ENU
        np.testing.assert_allclose(frames.ned_to_enu(rotation_matrix(q) @ v_frd),
                                   rotation_matrix(q_enu) @ frames.frd_to_flu(v_frd), atol=1e-12)
        back = frames.attitude_enu_flu_to_ned_frd(q_enu)
        assert abs(abs(float(np.dot(back, q))) - 1.0) < 1e-12  # the same rotation (q or -q)


def test_mavlink_and_ros_quaternion_orders():
    np.testing.assert_array_equal(frames.wxyz_to_xyzw([1.0, 0.1, 0.2, 0.3]), [0.1, 0.2, 0.3, 1.0])
    np.testing.assert_array_equal(frames.xyzw_to_wxyz([0.1, 0.2, 0.3, 1.0]), [1.0, 0.1, 0.2, 0.3])


def test_a_vector_of_the_wrong_size_is_refused():
    with pytest.raises(ValueError, match="3-vector"):
        frames.ned_to_enu([1.0, 2.0])
