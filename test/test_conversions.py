"""ros_common: QoS choices, stamps, and message <-> array conversions (no DDS)."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import TwistStamped
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from wm_monitor.common.geometry import rotation_matrix
from wm_monitor.ros import conversions as rc

from wm_monitor.ros import topics as rt
from wm_monitor.task.observation import default_layout

G = 9.81


class FakeState:
    """A VehicleState stand-in with a 90 deg yaw and a tilt, so frame mix-ups show."""

    def __init__(self) -> None:
        half = math.radians(90) / 2
        yaw = np.array([0, 0, math.sin(half), math.cos(half)])
        self.position = np.array([1.0, 2.0, 3.0])
        self.orientation = yaw
        self.linear_velocity = np.array([1.0, 0.0, 0.5])  # world: east
        self.angular_velocity = np.array([0.1, -0.2, 0.3])
        self.linear_acceleration = np.array([0.2, -0.1, 0.4])
        rot = rotation_matrix(yaw)
        self.specific_force = rot.T @ (self.linear_acceleration - np.array([0, 0, -G]))
        self.time = 1.0 / 30 * 7


def test_latched_profiles_are_reliable_transient_local_depth_1():
    for qos in (rt.EMERGENCY_STOP_QOS, rt.LATCHED_QOS):
        assert qos.reliability == ReliabilityPolicy.RELIABLE
        assert qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert qos.depth == 1
    assert rt.STATE_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert rt.STREAM_QOS.durability == DurabilityPolicy.VOLATILE


def test_stamps_are_exact_nanoseconds():
    for step in (0, 1, 7, 29, 30, 12345):
        stamp = rc.stamp_from_seconds(step / 30)
        assert rc.stamp_to_nanoseconds(stamp) == round(step * 1e9 / 30)
        assert 0 <= stamp.nanosec < 1_000_000_000
    with pytest.raises(ValueError, match="stamp seconds"):
        rc.stamp_from_seconds(float("nan"))


def test_odometry_twist_is_in_the_body_frame():
    state = FakeState()
    odom = rc.state_to_odometry(state, rc.stamp_from_seconds(state.time))
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    # Yawed 90 deg left: moving east is moving to the body's right (-y).
    lin = odom.twist.twist.linear
    assert (lin.x, lin.y, lin.z) == pytest.approx((0.0, -1.0, 0.5), abs=1e-12)
    assert odom.pose.pose.position.z == 3.0
    cov = np.array(odom.pose.covariance).reshape(6, 6)
    assert np.all(np.diag(cov) > 0) and np.count_nonzero(cov) == 6


def test_messages_round_trip_to_the_state():
    state = FakeState()
    stamp = rc.stamp_from_seconds(state.time)
    back = rc.state_from_messages(rc.state_to_odometry(state, stamp), rc.state_to_imu(state, stamp), G)
    for name in ("position", "orientation", "linear_velocity", "angular_velocity", "linear_acceleration",
                 "specific_force"):
        np.testing.assert_allclose(getattr(back, name), getattr(state, name), atol=1e-12, err_msg=name)
    assert back.time == pytest.approx(state.time, abs=1e-9)


def test_imu_reads_plus_g_at_rest():
    state = FakeState()
    state.orientation = np.array([0.0, 0.0, 0.0, 1.0])
    state.specific_force = np.array([0.0, 0.0, G])
    imu = rc.state_to_imu(state, rc.stamp_from_seconds(0.0))
    assert imu.linear_acceleration.z == G and imu.header.frame_id == "base_link"


def test_mismatched_stamps_are_refused():
    state = FakeState()
    odom = rc.state_to_odometry(state, rc.stamp_from_seconds(1.0))
    imu = rc.state_to_imu(state, rc.stamp_from_seconds(2.0))
    with pytest.raises(ValueError, match="same step"):
        rc.state_from_messages(odom, imu, G)


def test_observation_from_messages_matches_layout_build():
    class Course:
        current_waypoint = np.array([1.0, 0.0, 1.0])
        next_waypoint = np.array([1.0, 1.0, 1.0])

    state = FakeState()
    stamp = rc.stamp_from_seconds(state.time)
    layout = default_layout()
    action = np.array([0.1, -0.2, 0.0, 0.3])
    obs = rc.observation_from_messages(layout, rc.state_to_odometry(state, stamp), rc.state_to_imu(state, stamp),
                                       action, Course(), G)
    np.testing.assert_allclose(obs, layout.build(state, action, Course()), atol=1e-6)


def test_command_round_trip_and_mapping():
    cmd = np.array([0.1, -0.2, 0.3, 0.45])
    msg = rc.command_to_twist(cmd, rc.stamp_from_seconds(0.5))
    assert (msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z, msg.twist.linear.z) == tuple(cmd)
    assert msg.header.frame_id == "base_link"
    np.testing.assert_array_equal(rc.twist_to_command(msg), cmd)


@pytest.mark.parametrize("field,value,match", [
    ("angular.x", float("nan"), "twist.angular.x is not finite"),
    ("linear.z", float("inf"), "twist.linear.z is not finite"),
    ("linear.x", 0.2, "twist.linear.x = 0.2 but is unused"),
    ("linear.y", float("nan"), "twist.linear.y is not finite"),
])
def test_bad_commands_name_the_field(field, value, match):
    msg = TwistStamped()
    part, axis = field.split(".")
    setattr(getattr(msg.twist, part), axis, value)
    with pytest.raises(rc.CommandError, match=match):
        rc.twist_to_command(msg)
