"""sim_bridge through DDS: the node runs as its own process (found via the ament index after the
colcon build) and a separate rclpy node in this test process drives it."""
import time
from typing import Callable, List, Optional

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool

from sim_bridge.quadcopter import QuadcopterSim, SimConfig
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.tools.launching import find_executable, start_node
from dds_helpers import append_unless_repeat

STARTUP_S = 20.0  # node start (python imports, pybullet) on a loaded 2-core machine
STEPS = 30
GRAVITY = SimConfig().gravity


class Driver:
    """Test-side node: records what the bridge publishes and answers odometry with commands.

    ``odom`` and ``imu`` hold one message per stamp, the flight's timeline: a copy of the state
    before (the lock-step bridge re-sends its first state until the first step) only counts in
    ``copies``; ``policy`` is asked on every odometry message, copies too, as a policy node is."""

    def __init__(self, context) -> None:
        self.node = Node("bridge_test_driver", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        # A second node on sim time, as the policy / world model / monitor run.
        self.sim_time_node = Node("bridge_test_sim_time", context=context,
                                  parameter_overrides=[Parameter("use_sim_time", value=True)])
        self.executor.add_node(self.sim_time_node)
        self.sim_clock = self.sim_time_node.get_clock()
        self.odom: List[Odometry] = []
        self.imu: List[Imu] = []
        self.copies = {"odom": 0, "imu": 0}
        self.faults: List[DiagnosticArray] = []
        self.landed: List[bool] = []
        self.bridge_diag: List[dict] = []
        self.policy: Optional[Callable[[Odometry], Optional[np.ndarray]]] = None
        n = self.node
        self.command_pub = n.create_publisher(rc.TwistStamped, rt.COMMAND_TOPIC, rt.STREAM_QOS)
        self.stop_pub = n.create_publisher(Bool, rt.EMERGENCY_STOP_TOPIC, rt.EMERGENCY_STOP_QOS)
        n.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STATE_QOS)
        n.create_subscription(Imu, rt.IMU_TOPIC, lambda m: self._record("imu", m), rt.STATE_QOS)
        n.create_subscription(DiagnosticArray, rt.FAULT_STATE_TOPIC, self.faults.append, rt.STATE_QOS)
        n.create_subscription(Bool, rt.LANDED_TOPIC, lambda m: self.landed.append(m.data), rt.LATCHED_QOS)
        n.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diag, rt.DIAGNOSTICS_QOS)

    def _record(self, name: str, msg) -> None:
        self.copies[name] += append_unless_repeat(getattr(self, name), msg)

    def _on_odom(self, msg: Odometry) -> None:
        self._record("odom", msg)
        if self.policy is not None:
            command = self.policy(msg)
            if command is not None:
                self.send(command, msg.header.stamp)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == "sim_bridge: commands":
                self.bridge_diag.append({kv.key: kv.value for kv in status.values})

    def send(self, command, stamp) -> None:
        self.command_pub.publish(rc.command_to_twist(command, stamp))

    def send_raw(self, msg) -> None:
        self.command_pub.publish(msg)

    def spin_until(self, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def counter(self, key: str) -> int:
        return int(self.bridge_diag[-1][key]) if self.bridge_diag else 0

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.sim_time_node.destroy_node()


@pytest.fixture
def driver(rclpy_context):
    d = Driver(rclpy_context)
    yield d
    d.close()


def bridge(ros_env, **parameters):
    params = {"diagnostics_period_s": 0.2, "require_monitor": False, **parameters}  # no monitor here
    return start_node("sim_bridge", env=ros_env, parameters=params)


def local_trajectory(commands) -> List:
    """The same flight in the pure sim, for a bit-exact comparison through DDS."""
    with QuadcopterSim(SimConfig(seed=0)) as sim:
        return [sim.state] + [sim.step(c) for c in commands]


def test_lock_step_flight_matches_the_pure_sim_and_bad_commands_are_rejected(ros_env, driver):
    with QuadcopterSim(SimConfig(seed=0)) as sim:
        hover = sim.hover_thrust
    rng = np.random.default_rng(1)
    commands = [np.array([*rng.uniform(-0.3, 0.3, 3), hover + rng.uniform(-0.02, 0.02)]) for _ in range(STEPS)]
    driver.policy = lambda msg: commands[len(driver.odom) - 1] if len(driver.odom) <= STEPS else None

    proc = bridge(ros_env, seed=0, command_timeout_s=0.0)  # pure lock-step: no timeouts
    try:
        driver.spin_until(lambda: len(driver.odom) > STEPS and len(driver.imu) > STEPS,
                          STARTUP_S, f"{STEPS + 1} states")

        # Deterministic through DDS: the node's trajectory is the pure sim's, step for step.
        expected = local_trajectory(commands)
        for k, (odom, imu, state) in enumerate(zip(driver.odom, driver.imu, expected)):
            assert rc.stamp_to_nanoseconds(odom.header.stamp) == round(k * 1e9 / 30)
            frames = (odom.header.frame_id, odom.child_frame_id, imu.header.frame_id)
            assert frames == ("odom", "base_link", "base_link")
            got = rc.state_from_messages(odom, imu, GRAVITY)
            for name in ("position", "orientation", "linear_velocity", "angular_velocity", "specific_force"):
                np.testing.assert_allclose(getattr(got, name), getattr(state, name), atol=1e-9,
                                           err_msg=f"{name} step {k}")
            np.testing.assert_allclose(got.linear_acceleration, state.linear_acceleration, atol=1e-6)
        assert not driver.odom[-1].pose.pose.position.z < 0.5, "hover-ish commands should keep it up"
        assert driver.faults[-1].status[0].message == "none"
        assert driver.landed == [False]

        # A non-finite and an out-of-range command for the awaited step: rejected, counted, no step.
        last = driver.odom[-1].header.stamp
        bad = rc.command_to_twist([0.0, 0.0, 0.0, hover], last)
        bad.twist.angular.x = float("nan")
        driver.send_raw(bad)
        driver.send([0.0, 0.0, 0.0, 1.5], last)
        driver.spin_until(lambda: driver.counter("rejected") == 2, 5.0, "2 rejected commands in diagnostics")
        assert len(driver.odom) == STEPS + 1, "a rejected command must not step the sim"
        log = proc.read_log()
        assert "rejected command #1" in log and "twist.angular.x is not finite" in log

        # A valid answer still steps; then silence: the timeout is off, so the sim waits.
        driver.send([0.0, 0.0, 0.0, hover], last)
        driver.spin_until(lambda: len(driver.odom) == STEPS + 2, 5.0, "the step after the rejections")
        driver.spin_for(0.5)
        assert len(driver.odom) == STEPS + 2
        assert driver.counter("accepted") == STEPS + 1 and driver.counter("timeouts") == 0
        # /clock drives use_sim_time nodes: their clock is the last state's stamp, to the ns.
        assert driver.sim_clock.now().nanoseconds == rc.stamp_to_nanoseconds(driver.odom[-1].header.stamp)
    finally:
        proc.stop()
    assert proc.returncode == 0, proc.read_log()[-3000:]


def test_lock_step_sends_the_first_state_again_when_its_answer_was_lost(ros_env, driver):
    """The answer to the first state is lost (as a VOLATILE answer is when the answerer's writer has
    not matched the bridge's reader yet): the bridge sends the first state again until a step, and
    steps on the answer to the re-send. The same command again is a duplicate, another command for a
    step already taken is stale; with re-sends off the sim waits for ever."""
    with QuadcopterSim(SimConfig(seed=0)) as sim:
        hover = [0.0, 0.0, 0.0, sim.hover_thrust]
    def policy(msg):  # the answer to the first copy of the first state never arrives
        stamp = rc.stamp_to_nanoseconds(msg.header.stamp)
        return hover if (stamp == 0 and driver.copies["odom"] >= 1) or stamp == round(1e9 / 30) else None

    driver.policy = policy
    proc = bridge(ros_env, command_timeout_s=0.0, first_state_resend_s=0.3, max_steps=2)
    try:
        driver.spin_until(lambda: len(driver.odom) == 3, STARTUP_S, "the first state again, then two steps")
        stamps = [rc.stamp_to_nanoseconds(m.header.stamp) for m in driver.odom]
        assert stamps == [0, round(1e9 / 30), round(2e9 / 30)], stamps
        copies = driver.copies["odom"]  # >= 1: answers may be lost until the driver's writer matched the bridge
        assert copies >= 1
        driver.spin_for(0.5)
        before = (driver.counter("duplicates"), driver.counter("stale"))
        driver.send(hover, rc.stamp_from_seconds(1 / 30))               # a re-answer of a step taken
        driver.send([0.0, 0.0, 0.0, 0.3], rc.stamp_from_seconds(1 / 30))  # another command for it
        driver.spin_until(lambda: (driver.counter("duplicates"), driver.counter("stale")) == (before[0] + 1, before[1] + 1),
                          5.0, "the re-answer counted as a duplicate, the other command as stale")
        assert driver.counter("first_state_resends") == copies and driver.counter("accepted") == 2
        assert "sending the first state again (#1; waiting for the command on /command)" in proc.read_log()
    finally:
        proc.stop()
    assert proc.returncode == 0, proc.read_log()[-3000:]

    driver.odom.clear()
    driver.copies["odom"] = 0
    driver.policy = None
    proc = bridge(ros_env, command_timeout_s=0.0, first_state_resend_s=0.0)
    try:
        driver.spin_until(lambda: len(driver.odom) >= 1, STARTUP_S, "the first state")
        driver.spin_for(1.0)
        assert len(driver.odom) == 1 and driver.copies["odom"] == 0, "first_state_resend_s 0: sent once"
    finally:
        proc.stop()


def test_dead_policy_times_out_to_hover_and_fault_truth_is_published(ros_env, driver, tmp_path):
    schedule = tmp_path / "faults.yaml"
    schedule.write_text("faults:\n  - {type: push, name: kick, start: 0.1, duration: 0.1, force: [0.1, 0, 0]}\n")
    driver.policy = lambda msg: [0.0, 0.0, 0.0, 0.3] if len(driver.odom) == 1 else None  # answers once
    proc = bridge(ros_env, command_timeout_s=0.05, fault_schedule_file=str(schedule))
    try:
        driver.spin_until(lambda: driver.counter("timeouts") >= 10 and len(driver.faults) >= 11,
                          STARTUP_S, "10 timeouts")
        assert "no command for 0.05 s" in proc.read_log()
        # Ground truth per step: the push acts over [0.1, 0.2) s = the steps reported at 4/30 .. 6/30 s.
        active = {round(rc.stamp_to_seconds(f.header.stamp) * 30): f.status[0].message for f in driver.faults}
        assert [k for k, v in sorted(active.items()) if v == "kick"] == [4, 5, 6]
        assert active[0] == active[3] == active[7] == "none"
        per_fault = next(f for f in driver.faults if round(rc.stamp_to_seconds(f.header.stamp) * 30) == 5).status[1]
        assert (per_fault.name, per_fault.message, per_fault.level) == ("sim/fault/kick", "active", DiagnosticStatus.WARN)
    finally:
        proc.stop()


def test_emergency_stop_published_before_the_bridge_starts_lands_it(ros_env, driver):
    # Latched stop first; nobody is listening yet.
    driver.stop_pub.publish(Bool(data=True))
    driver.spin_for(0.2)
    # A hostile policy: full thrust. It stays silent on the first state, so in lock-step the sim
    # only moves on if the stop arrived; every later state it answers comes after the stop, and the
    # vehicle would climb if those commands were not ignored.
    driver.policy = lambda msg: [0.0, 0.0, 0.0, 1.0] if rc.stamp_to_nanoseconds(msg.header.stamp) > 0 else None
    proc = bridge(ros_env, real_time_factor=20.0)
    try:
        driver.spin_until(lambda: True in driver.landed, STARTUP_S + 10, "/sim/landed true")
        driver.spin_for(0.3)
        z = [o.pose.pose.position.z for o in driver.odom]
        assert max(z) < 1.05 and z[-1] < 0.1, f"start 1.0 m, max {max(z):.3f}, final {z[-1]:.3f}"
        summary = {kv.key: kv.value for kv in driver.faults[-1].status[0].values}
        assert summary["landing_phase"] == "landed"
        assert not any(kv.value == "true" for f in driver.faults for kv in f.status[0].values
                       if kv.key == "collided")
        log = proc.read_log()
        assert "EMERGENCY STOP received at sim time 0.000 s" in log
        assert "landed safely" in log
        driver.spin_until(lambda: driver.counter("ignored_after_stop") > 0, 3.0, "ignored commands counted")
        assert driver.counter("accepted") == 0
    finally:
        proc.stop()
    assert proc.returncode == 0, proc.read_log()[-3000:]


def test_real_time_mode_with_the_shipped_params_file(ros_env, driver):
    params = find_executable("sim_bridge").parents[2] / "share" / "wm_monitor" / "config" / "sim_bridge.yaml"
    proc = start_node("sim_bridge", env=ros_env, params_files=[params],
                      parameters={"lock_step": False, "diagnostics_period_s": 0.2, "require_monitor": False})
    try:
        # Nobody commands: the sim still runs on the wall clock, flying the counted fallback.
        driver.spin_until(lambda: len(driver.odom) >= 1, STARTUP_S, "first state")
        t0 = time.monotonic()
        driver.spin_for(1.0)
        rate = (len(driver.odom) - 1) / (time.monotonic() - t0)
        assert 20 < rate < 40, f"real time at 30 Hz, got {rate:.1f} Hz"
        driver.spin_until(lambda: driver.counter("timeouts") > 10, 3.0, "fallback steps counted")
        assert "real-time sim at 30 Hz" in proc.read_log()
    finally:
        proc.stop()
    assert proc.returncode == 0, proc.read_log()[-3000:]


def test_lock_step_waits_for_the_prediction_when_syncing(ros_env, driver):
    """With sync_prediction_topic set, a command alone does not step the sim; the prediction of
    the same stamp does; a missing prediction ends in a counted sync timeout, not a frozen sim.
    Meanwhile the first state goes out again (the prediction may have been lost), and the same
    command answering it again is a counted duplicate."""
    from trajectory_msgs.msg import JointTrajectory

    prediction_pub = driver.node.create_publisher(JointTrajectory, rt.PREDICTION_TOPIC, rt.STREAM_QOS)
    with QuadcopterSim(SimConfig(seed=0)) as sim:
        hover = np.array([0.0, 0.0, 0.0, sim.hover_thrust])
    predict = {"on": False}

    def policy(msg):
        driver.send(hover, msg.header.stamp)
        if predict["on"]:
            prediction = JointTrajectory()
            prediction.header.stamp = msg.header.stamp
            prediction_pub.publish(prediction)
        return None

    driver.policy = policy
    proc = bridge(ros_env, command_timeout_s=2.0, sync_prediction_topic=rt.PREDICTION_TOPIC,
                  first_state_resend_s=0.4)
    try:
        driver.spin_until(lambda: driver.counter("accepted") >= 1, STARTUP_S, "the first command accepted")
        driver.spin_for(1.0)  # commands answered, no prediction: still the first state, sent again
        assert len(driver.odom) == 1 and driver.copies["odom"] >= 1
        driver.spin_until(lambda: driver.counter("duplicates") >= 1, 5.0, "the re-answer counted")
        predict["on"] = True
        driver.spin_until(lambda: len(driver.odom) >= 20, 20.0, "20 synced steps")
        stamps = [rc.stamp_to_nanoseconds(m.header.stamp) for m in driver.odom]
        assert stamps == [round(k * 1e9 / 30) for k in range(len(stamps))]
        assert driver.counter("prediction_sync_timeouts") == 0
        predict["on"] = False  # the world model dies mid-flight: no re-sends then, a sync timeout
        steps = len(driver.odom)
        driver.spin_until(lambda: driver.counter("prediction_sync_timeouts") >= 1, 10.0, "a counted sync timeout")
        driver.spin_until(lambda: len(driver.odom) > steps + 1, 10.0, "steps after the sync timeout")
    finally:
        proc.stop()


def test_start_gate_holds_the_first_state_until_enough_subscribers(ros_env, driver, rclpy_context):
    """min_subscribers=2: with only the driver subscribed nothing is published; a second
    subscriber on odom opens the gate."""
    proc = bridge(ros_env, min_subscribers=2)
    try:
        proc.wait_for_log(r"waiting for 2 subscribers", STARTUP_S)
        driver.spin_for(1.5)
        assert driver.odom == []
        late = Node("late_listener", context=rclpy_context)
        late.create_subscription(Odometry, rt.ODOM_TOPIC, lambda m: None, rt.STATE_QOS)
        driver.executor.add_node(late)
        driver.spin_until(lambda: len(driver.odom) >= 1, 10.0, "the first state after the gate opened")
        late.destroy_node()
    finally:
        proc.stop()
