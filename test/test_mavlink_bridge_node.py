"""mavlink_bridge and sim_vehicle as processes (real UDP on loopback, DDS to this test's node):
states on /odom + /imu pair by stamp on the step grid and read as the sim bridge's do; a latched
/emergency_stop lands the vehicle through the ladder, each step on /diagnostics."""
import socket
import subprocess
import time
from typing import Dict, List

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool

from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.runtime.stamps import step_from_stamp
from wm_monitor.tools.launching import find_executable, start_node

STARTUP_S = 25.0
HZ = 30
MONITOR_STAMP_TOLERANCE = 0.01


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Listener:
    def __init__(self, context) -> None:
        self.node = Node("mavlink_test_listener", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.odom: List[Odometry] = []
        self.imu: List[Imu] = []
        self.diag: Dict[str, List[dict]] = {}
        self.messages: Dict[str, List[str]] = {}
        self.node.create_subscription(Odometry, rt.ODOM_TOPIC, self.odom.append, rt.STATE_BACKLOG_QOS)
        self.node.create_subscription(Imu, rt.IMU_TOPIC, self.imu.append, rt.STATE_BACKLOG_QOS)
        self.node.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diag, rt.DIAGNOSTICS_QOS)
        self.stop_pub = self.node.create_publisher(Bool, rt.EMERGENCY_STOP_TOPIC, rt.EMERGENCY_STOP_QOS)

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            self.diag.setdefault(status.name, []).append({kv.key: kv.value for kv in status.values})
            self.messages.setdefault(status.name, []).append(status.message)

    def spin_until(self, condition, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def listener(rclpy_context):
    listen = Listener(rclpy_context)
    yield listen
    listen.close()


def test_states_pair_on_the_grid_and_the_latched_stop_lands_the_sim_vehicle(ros_env, listener, tmp_path):
    port = free_udp_port()
    tlog = tmp_path / "vehicle.tlog"
    vehicle_log = open(tmp_path / "sim_vehicle.log", "w")
    vehicle = subprocess.Popen([find_executable("sim_vehicle"), "--connection", f"udpout:127.0.0.1:{port}",
                                "--tlog", str(tlog)], stdout=vehicle_log, stderr=subprocess.STDOUT)
    try:
        with start_node("mavlink_bridge", env=ros_env, parameters={
                "connection": f"udpin:127.0.0.1:{port}", "require_monitor": False,
                "diagnostics_period_s": 0.2}) as bridge:
            listener.spin_until(lambda: len(listener.odom) >= 30 and len(listener.imu) >= 30, STARTUP_S,
                                "30 states from the bridge")
            odom_stamps = [rc.stamp_to_nanoseconds(m.header.stamp) for m in listener.odom]
            imu_stamps = {rc.stamp_to_nanoseconds(m.header.stamp) for m in listener.imu}
            assert set(odom_stamps[:-1]) <= imu_stamps  # every odometry has its IMU, same stamp
            steps = [step_from_stamp(s, 1e9 / HZ, MONITOR_STAMP_TOLERANCE) for s in odom_stamps]
            assert None not in steps and steps == sorted(set(steps))
            gaps = np.diff(steps)
            assert np.mean(gaps == 1) > 0.9, f"steps lost: {gaps.tolist()}"
            last = listener.odom[-1]
            assert last.header.frame_id == "odom" and last.child_frame_id == "base_link"
            assert abs(last.pose.pose.position.z - 1.0) < 0.3  # hovering at the sim's start height (ENU up)
            imu = listener.imu[-1]
            assert abs(imu.linear_acceleration.z - 9.81) < 1.0  # +g up in FLU
            listener.stop_pub.publish(Bool(data=True))
            stop = "mavlink_bridge: emergency stop"
            listener.spin_until(lambda: any(d.get("rung") == "landed" for d in listener.diag.get(stop, [])),
                                30.0, "the ladder to report landed")
            rungs = [d["rung"] for d in listener.diag[stop]]
            assert "landing" in rungs
            assert any("emergency stop (emergency_stop received)" in m for m in listener.messages[stop])
            listener.spin_until(lambda: listener.diag["mavlink_bridge: link"][-1]["armed"] == "false", 5.0,
                                "the autopilot's heartbeat to say disarmed (touchdown)")
            assert bridge.running
    finally:
        vehicle.terminate()
        vehicle.wait(10)
        vehicle_log.close()
    out = (tmp_path / "sim_vehicle.log").read_text()
    assert "landing (MAV_CMD_NAV_LAND)" in out and "landed, disarmed" in out, out[-2000:]
    from wm_monitor.mavlink.link import read_tlog

    kinds = {m.get_type() for m in read_tlog(tlog)}
    assert {"HEARTBEAT", "ODOMETRY", "HIGHRES_IMU", "COMMAND_LONG", "COMMAND_ACK"} <= kinds


def test_a_bad_connection_url_stops_the_node_at_start_up_naming_it(ros_env):
    with start_node("mavlink_bridge", env=ros_env, parameters={"connection": "bogus:1234"}) as bridge:
        assert bridge.wait(STARTUP_S) == 2
        assert "connection" in bridge.read_log() and "cannot start" in bridge.read_log()


def test_lock_step_vehicle_leaves_its_gate_when_the_answer_to_state_0_was_lost(ros_env, listener, tmp_path):
    """The lock-step sim vehicle's clock stands at state 0 until a setpoint answers it. The first
    answer to state 0 is lost (a command writer not yet matched): the bridge publishes state 0
    again, the answer to the copy goes out, and the vehicle starts stepping."""
    port = free_udp_port()
    hover = np.array([0.0, 0.0, 0.0, 0.5])
    command_pub = listener.node.create_publisher(rc.TwistStamped, rt.COMMAND_TOPIC, rt.STREAM_QOS)
    seen = {"state_0": 0}

    def answer(msg: Odometry) -> None:
        stamp = rc.stamp_to_nanoseconds(msg.header.stamp)
        if stamp == 0:
            seen["state_0"] += 1
            if seen["state_0"] == 1:
                return  # the lost answer
        command_pub.publish(rc.command_to_twist(hover, msg.header.stamp))

    listener.node.create_subscription(Odometry, rt.ODOM_TOPIC, answer, rt.STATE_QOS)
    vehicle_log = open(tmp_path / "sim_vehicle.log", "w")
    vehicle = subprocess.Popen([find_executable("sim_vehicle"), "--connection", f"udpout:127.0.0.1:{port}",
                                "--lock-step"], stdout=vehicle_log, stderr=subprocess.STDOUT)
    try:
        with start_node("mavlink_bridge", env=ros_env, parameters={
                "connection": f"udpin:127.0.0.1:{port}", "require_monitor": False, "clock": "vehicle",
                "request_offboard": True, "offboard_after_setpoints": 1, "first_state_resend_s": 0.3,
                "diagnostics_period_s": 0.2}) as bridge:
            listener.spin_until(lambda: any(rc.stamp_to_nanoseconds(m.header.stamp) > 0 for m in listener.odom),
                                STARTUP_S, "a state after state 0 (the vehicle out of its gate)")
            assert seen["state_0"] >= 2, "state 0 was not sent again"
            listener.spin_until(lambda: int(listener.diag.get("mavlink_bridge: link", [{}])[-1]
                                            .get("first_state_resends", 0)) >= 1, 5.0, "first_state_resends counted")
            assert "no setpoint yet: sending state 0 ns again (#1" in bridge.read_log()
            assert bridge.running
    finally:
        vehicle.terminate()
        vehicle.wait(10)
        vehicle_log.close()
    assert "lock-step flight starts (OFFBOARD)" in (tmp_path / "sim_vehicle.log").read_text()
