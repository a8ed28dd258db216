"""The ``policy`` node through DDS: sim_bridge and policy each in their own process (found via the
ament index), a test-side rclpy node listening (what ``ros2 topic echo`` is)."""
import os
import time
from pathlib import Path
from typing import Any, Callable, Dict, List

import numpy as np
import pytest
import torch
from ament_index_python.packages import get_package_share_directory
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool

from sim_bridge.quadcopter import SimConfig
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.agent import Agent, load_agent, preset
from wm_monitor.tools.launching import start_node
from dds_helpers import append_unless_repeat
from wm_monitor.common.paths import default_model_path
from wm_monitor.runtime.policy import PolicyRuntime
from wm_monitor.task.observation import ActionScaling, default_layout
from wm_monitor.ros.wire_formats import TASK_STATE_NAMES

STARTUP_S = 25.0  # python + torch imports and model warm-up on a loaded 2-core machine
GRAVITY = SimConfig().gravity
FLIGHT_MODEL_ENV = "WM_MONITOR_FLIGHT_MODEL"
RELAY_ODOM, RELAY_IMU = "relay/odom", "relay/imu"
DISCOVERY_SETTLE_S = 0.5  # after we see a publisher, its side may need a moment to match us


class Listener:
    """Test-side node: records states, commands and task states; can publish the e-stop.

    Each list holds one message per stamp: a message with the stamp of the one before it (the
    lock-step bridge re-sends its first state until the first step, and the nodes answer it again)
    goes to ``repeats[<list name>]`` instead, so the lists are the flight's timeline."""

    def __init__(self, context) -> None:
        self.node = Node("policy_test_listener", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.odom: List[Odometry] = []
        self.imu: List[Imu] = []
        self.commands: List[TwistStamped] = []
        self.tasks: List[JointState] = []
        self.repeats: Dict[str, list] = {}
        n = self.node
        # Backlog queues: this Python listener may lag behind the nodes on a busy machine.
        n.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STATE_BACKLOG_QOS)
        n.create_subscription(Imu, rt.IMU_TOPIC, self._on_imu, rt.STATE_BACKLOG_QOS)
        # Relay: states forwarded to RELAY_* topics once ``open_relay`` is called, so a remapped
        # policy only starts answering (and the lock-step flight only starts) once we hear it.
        self.relay_open = False
        self._relay_odom = n.create_publisher(Odometry, RELAY_ODOM, rt.STATE_QOS)
        self._relay_imu = n.create_publisher(Imu, RELAY_IMU, rt.STATE_QOS)
        n.create_subscription(TwistStamped, rt.COMMAND_TOPIC, lambda m: self.record("commands", m),
                              rt.STREAM_BACKLOG_QOS)
        n.create_subscription(JointState, rt.TASK_STATE_TOPIC, lambda m: self.record("tasks", m),
                              rt.STREAM_BACKLOG_QOS)
        self.stop_pub = n.create_publisher(Bool, rt.EMERGENCY_STOP_TOPIC, rt.EMERGENCY_STOP_QOS)

    def record(self, name: str, msg: Any) -> None:
        """Append ``msg`` to the list ``name``, or to ``repeats[name]`` when it repeats the last stamp."""
        if append_unless_repeat(getattr(self, name), msg):
            self.repeats.setdefault(name, []).append(msg)

    def _on_odom(self, msg: Odometry) -> None:
        self.record("odom", msg)
        if self.relay_open:
            self._relay_odom.publish(msg)

    def _on_imu(self, msg: Imu) -> None:
        self.record("imu", msg)
        if self.relay_open:
            self._relay_imu.publish(msg)

    def open_relay(self) -> None:
        """Forward what arrived so far (imu before odom, as the bridge does) and all that follows."""
        self.relay_open = True
        for odom, imu in zip(self.odom, self.imu):
            self._relay_imu.publish(imu)
            self._relay_odom.publish(odom)

    def counts(self) -> dict:
        return {"odom": len(self.odom), "imu": len(self.imu), "commands": len(self.commands),
                "tasks": len(self.tasks)}

    def spin_until(self, condition: Callable[[], bool], timeout_s: float, what: Any) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for "
                                     f"{what() if callable(what) else what}")
            self.executor.spin_once(timeout_sec=0.05)

    def wait_for_publishers(self, proc, topics, timeout_s: float = STARTUP_S) -> None:
        """Until ``proc`` is ready and its publishers on ``topics`` are discovered: a lock-step
        flight can be over in a second, before a late discovery would let us hear it."""
        proc.wait_for_log("ready", timeout_s)
        self.spin_until(lambda: all(self.node.count_publishers(t) > 0 for t in topics), timeout_s,
                        f"publishers on {topics}")
        self.spin_for(DISCOVERY_SETTLE_S)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def listener(rclpy_context):
    d = Listener(rclpy_context)
    yield d
    d.close()


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """An untrained tiny agent: enough to check the plumbing (fast to load, deterministic)."""
    torch.manual_seed(0)
    agent = Agent(preset("tiny"), default_layout(), ActionScaling.from_sim_config(SimConfig()))
    return agent.save(tmp_path_factory.mktemp("policy_model") / "tiny.pt", {"seed": 0})


def _share(relative: str) -> str:
    """A file of the installed package (as a launch file would pass it)."""
    return str(Path(get_package_share_directory("wm_monitor")) / relative)


def ns(stamp) -> int:
    return rc.stamp_to_nanoseconds(stamp)


def replay(path, odom: List[Odometry], imu: List[Imu]) -> list:
    """The same states through the pure runtime in this process: what the node must have sent."""
    agent = load_agent(path)
    runtime = PolicyRuntime(agent)
    imu_by_stamp = {ns(m.header.stamp): m for m in imu}
    out = []
    for o in odom:
        i = imu_by_stamp[ns(o.header.stamp)]
        p, q = o.pose.pose.position, o.pose.pose.orientation

        def observe(last_action, course, o=o, i=i):
            return rc.observation_from_messages(agent.layout, o, i, last_action, course, GRAVITY)

        out.append(runtime.step(ns(o.header.stamp), np.array([p.x, p.y, p.z]),
                                np.array([q.x, q.y, q.z, q.w]), observe))
    return out


def relayed_flight(ros_env, listener, policy_params, bridge_params, params_files=()):
    """Policy (on sim time, reading our relay) and a lock-step bridge, started in an order that
    loses nothing: the flight begins when the relay opens, after everyone has matched."""
    policy = start_node("policy", env=ros_env, params_files=params_files,
                        parameters={"use_sim_time": True, **policy_params},
                        remappings={rt.ODOM_TOPIC: RELAY_ODOM, rt.IMU_TOPIC: RELAY_IMU})
    bridge = start_node("sim_bridge", env=ros_env, parameters={"require_monitor": False, **bridge_params})
    try:
        listener.wait_for_publishers(policy, (rt.COMMAND_TOPIC, rt.TASK_STATE_TOPIC))
        listener.spin_until(lambda: listener.odom and listener.imu, STARTUP_S, "the bridge's first state")
        listener.open_relay()
    except BaseException:
        bridge.stop()
        policy.stop()
        raise
    return policy, bridge


def test_commands_answer_each_state_with_its_stamp_and_the_stop_ends_them(ros_env, listener, tiny_checkpoint):
    steps = 45
    # The policy reads the states through our relay (topic remapping): the lock-step bridge waits
    # for its first command, so nothing happens until all three of us have discovered each other.
    policy, bridge = relayed_flight(ros_env, listener, {"model_path": str(tiny_checkpoint)},
                                    {"command_timeout_s": 0.0, "max_steps": steps})
    try:
        listener.spin_until(lambda: len(listener.odom) > steps and len(listener.commands) >= steps
                            and len(listener.tasks) > steps, STARTUP_S + 10,
                            lambda: f"{steps + 1} states, got {listener.counts()}:\n"
                                    f"{policy.read_log()[-2000:]}\n{bridge.read_log()[-2000:]}")
        # Lock-step without timeouts: the bridge only stepped on commands stamped with its states.
        state_stamps = [ns(m.header.stamp) for m in listener.odom]
        assert state_stamps == [round(k * 1e9 / 30) for k in range(steps + 1)]
        assert [ns(c.header.stamp) for c in listener.commands[:steps]] == state_stamps[:steps]
        assert [ns(t.header.stamp) for t in listener.tasks[:steps + 1]] == state_stamps
        # Values: exactly what the pure runtime computes from the same messages.
        expected = replay(tiny_checkpoint, listener.odom, listener.imu)
        for k, (cmd, task, exp) in enumerate(zip(listener.commands, listener.tasks, expected)):
            np.testing.assert_allclose(rc.twist_to_command(cmd), exp.command, atol=1e-9, err_msg=f"step {k}")
            assert list(task.name) == list(TASK_STATE_NAMES)
            values = [exp.task.reward, *exp.task.waypoint_1, *exp.task.waypoint_2, exp.task.corners_reached]
            np.testing.assert_allclose(task.position, values, atol=1e-9, err_msg=f"task step {k}")
        assert listener.tasks[0].position[0] == 0.0  # the first state's reward
        np.testing.assert_allclose(listener.tasks[0].position[1:4], [-0.5, -0.5, 1.0])  # corner 0
    finally:
        bridge.stop()

    # The emergency stop (latched): logged once, and no command after it.
    listener.stop_pub.publish(Bool(data=True))
    policy.wait_for_log("EMERGENCY STOP", 10.0)
    n_before = len(listener.commands)
    bridge = start_node("sim_bridge", env=ros_env, parameters={"command_timeout_s": 0.0, "max_steps": 20,
                                                              "real_time_factor": 10.0, "require_monitor": False})
    try:
        # The new bridge (stamps from 0: the policy sees a new flight) gets the stop too and
        # lands on its own; the policy keeps publishing task states but no commands.
        listener.spin_until(lambda: len(listener.tasks) > steps + 10, STARTUP_S, "task states after the stop")
        listener.spin_for(0.3)
        assert len(listener.commands) == n_before
        log = policy.read_log()
        assert log.count("EMERGENCY STOP") == 1 and "new flight" in log
    finally:
        bridge.stop()
        policy.stop()
    assert policy.returncode == 0, policy.read_log()[-3000:]


def flight_model() -> Path:
    """The trained model the flight tests use: the shipped one, or $WM_MONITOR_FLIGHT_MODEL
    (e.g. a checkpoint of a training run in progress)."""
    override = os.environ.get(FLIGHT_MODEL_ENV)
    return Path(override) if override else default_model_path()


@pytest.mark.skipif(not flight_model().is_file(), reason="the shipped model is not trained yet")
def test_shipped_model_flies_with_the_default_params_file(ros_env, listener):
    seconds = 6.0
    steps = int(seconds * 30)
    override = {"model_path": str(flight_model())} if os.environ.get(FLIGHT_MODEL_ENV) else {}
    policy, bridge = relayed_flight(ros_env, listener, override, {"max_steps": steps},
                                    params_files=[_share("config/policy.yaml")])
    try:
        listener.spin_until(lambda: len(listener.odom) > steps, STARTUP_S + seconds * 3, f"{steps} states")
        z = np.array([m.pose.pose.position.z for m in listener.odom])
        assert z.min() > 0.6 and z.max() < 1.4, f"altitude kept near 1 m: min {z.min():.2f}, max {z.max():.2f}"
        assert "timeout" not in bridge.read_log()
        assert f"model {flight_model()}" in policy.read_log()
    finally:
        bridge.stop()
        policy.stop()


@pytest.mark.parametrize("problem", ["missing", "corrupt"])
def test_bad_model_path_exits_non_zero_naming_the_file(ros_env, tmp_path, problem):
    path = tmp_path / "model.pt"
    if problem == "corrupt":
        path.write_bytes(b"PK\x03\x04 this is not a checkpoint")
    policy = start_node("policy", env=ros_env, parameters={"model_path": str(path)})
    code = policy.wait(STARTUP_S)
    log = policy.read_log()
    assert code == 2, log
    lines = [line for line in log.splitlines() if "cannot start" in line]
    assert len(lines) == 1 and str(path) in lines[0], log
    assert ("no such file" if problem == "missing" else "corrupt") in lines[0], log
    assert "Traceback" not in log
