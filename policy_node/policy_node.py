"""ROS node ``policy``: the learned controller on ROS topics (glue; logic in ``wm_monitor.runtime``).

Per state (``odom`` + ``imu`` of the same stamp, paired by exact stamp whichever arrives first):
course update, THE observation function (``ros_common.observation_from_messages``), agent filter
and actor, then publishes ``command`` (TwistStamped, stamp = the state's stamp, so the lock-step
bridge steps on it) and ``policy/task_state`` (JointState: ``reward``, ``waypoint_1.x`` ..
``waypoint_2.z``, ``corners_reached``; stamp = the state's). On ``emergency_stop`` true (latched) it
stops commanding for good (logged once) and leaves the vehicle to the e-stop handler (the bridge);
the task state keeps coming. Topics and QoS: docs/ARCHITECTURE.md, "Node suite topics".
"""
from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool

from wm_monitor.ros import conversions as rc

from wm_monitor.ros import topics as rt
from wm_monitor.ros.node_main import run_node
from wm_monitor.ros.node_params import declare_config, declare_state_frames
from wm_monitor.ros.state_input import StateInput
from wm_monitor.ros.wire_formats import task_state_message
from wm_monitor.common.paths import SHIPPED_MODEL, resolve_model_path
from wm_monitor.runtime.node_configs import INFERENCE_BACKEND_DESCRIPTION, PolicyNodeConfig
from wm_monitor.runtime.policy import PolicyRuntime
from wm_monitor.runtime.task import resolve_course_config

NODE_NAME = "policy"
WARN_THROTTLE_S = 1.0
DESCRIPTIONS: Dict[str, str] = {
    "model_path": f"agent checkpoint (.pt); empty: the shipped share/wm_monitor/{SHIPPED_MODEL}",
    "course_file": "YAML with the 'course' section (same as training); empty: share/wm_monitor/config/course.yaml",
    "gravity": "nominal g (m/s^2): world acceleration = R * imu specific force - g",
    "pairing_depth": "odometry / imu messages buffered per topic while waiting for the same-stamp partner",
    "inference_backend": INFERENCE_BACKEND_DESCRIPTION,
}


def pose_arrays(odom: Odometry) -> tuple:
    """Position (3,) and orientation (4, xyzw) of an odometry message."""
    p = odom.pose.pose.position
    o = odom.pose.pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w])


class PolicyNode(Node):
    """Glue between ``PolicyRuntime`` and the topics."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        from wm_monitor.agent import load_agent  # torch: imported once the parameters are read

        self._cfg: PolicyNodeConfig = declare_config(self, PolicyNodeConfig, DESCRIPTIONS)
        course = resolve_course_config(self._cfg.course_file)
        model = resolve_model_path(self._cfg.model_path)
        agent = load_agent(model, backend=self._cfg.inference_backend)  # CheckpointError (a ValueError) names the file and the problem
        self.inference_backend = agent.backend  # the backend in use (tests read it)
        self._runtime = PolicyRuntime(agent, course)
        self._layout = agent.layout
        self._input = StateInput(declare_state_frames(self), self._cfg.pairing_depth, self._runtime.counters,
                                 self.get_logger(), WARN_THROTTLE_S)
        self._commands_sent = 0

        self._command_pub = self.create_publisher(TwistStamped, rt.COMMAND_TOPIC, rt.STREAM_QOS)
        self._task_pub = self.create_publisher(JointState, rt.TASK_STATE_TOPIC, rt.STREAM_QOS)
        self.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STATE_QOS)
        self.create_subscription(Imu, rt.IMU_TOPIC, self._on_imu, rt.STATE_QOS)
        self.create_subscription(Bool, rt.EMERGENCY_STOP_TOPIC, self._on_emergency_stop,
                                 rt.EMERGENCY_STOP_QOS)
        self.get_logger().info(
            f"policy ready: model {model} ({agent.provenance.get('env_steps', '?')} env steps), "
            f"obs {agent.obs_dim}, inference {agent.backend}, commanding on '{self.resolve_topic_name(rt.COMMAND_TOPIC)}'")

    # ------------------------------------------------------------------ inputs
    def _on_odom(self, msg: Odometry) -> None:
        pair = self._input.odometry(msg)
        if pair is not None:
            self._step(*pair)

    def _on_imu(self, msg: Imu) -> None:
        pair = self._input.imu(msg)
        if pair is not None:
            self._step(*pair)

    def _on_emergency_stop(self, msg: Bool) -> None:
        if msg.data:
            if self._runtime.emergency_stop():
                self.get_logger().warning(
                    "EMERGENCY STOP: no more commands; the vehicle is left to the e-stop handler")
        elif self._runtime.stopped:
            self.get_logger().warning("emergency stop released on the topic: ignored, the stop is final",
                                      throttle_duration_sec=WARN_THROTTLE_S)

    # ------------------------------------------------------------------ step
    def _step(self, stamp_ns: int, odom: Odometry, imu: Imu) -> None:
        position, orientation = pose_arrays(odom)
        gravity = self._cfg.gravity

        def observe(last_action: np.ndarray, course: Any) -> np.ndarray:
            return rc.observation_from_messages(self._layout, odom, imu, last_action, course, gravity)

        result = self._runtime.step(stamp_ns, position, orientation, observe)
        counters = self._runtime.counters
        if counters.states == 1 and result.skipped is None:
            self.get_logger().info(f"first state at {stamp_ns / 1e9:.3f} s")
        if result.restarted:
            self.get_logger().warning(
                f"state stamp {stamp_ns / 1e9:.3f} s restarts the stream: new flight, "
                f"filter and course reset (restart #{counters.restarts})")
        if result.command is not None:
            # First: the lock-step bridge waits for it.
            self._command_pub.publish(rc.command_to_twist(result.command, odom.header.stamp))
            self._commands_sent += 1
        if result.task is not None:
            self._task_pub.publish(task_state_message(odom.header.stamp, result.task))
        if result.skipped == "duplicate":
            self.get_logger().debug(f"duplicate state stamp {stamp_ns} ns: "
                                    + ("answered again" if result.command is not None else "ignored"))
        elif result.skipped is not None:
            self.get_logger().warning(f"skipped state at {stamp_ns / 1e9:.3f} s: {result.skipped}",
                                      throttle_duration_sec=WARN_THROTTLE_S)

    def summary(self) -> str:
        """Counters, for the log at exit."""
        c = self._runtime.counters
        return (f"states {c.states}, commands {self._commands_sent}, non-finite {c.non_finite}, "
                f"duplicates {c.duplicates}, restarts {c.restarts}, out of order {c.out_of_order}, "
                f"suspect stamps {c.suspect_stamps}, wrong frames {c.wrong_frames}, "
                f"unpaired {self._input.pairer.counters.unmatched}, stopped {self._runtime.stopped}")

    def destroy_node(self) -> None:
        self.get_logger().info(f"policy done: {self.summary()}")
        super().destroy_node()


def main(args: Optional[list] = None) -> None:
    """Entry point ``policy``."""
    run_node(PolicyNode, NODE_NAME, (ValueError, OSError), args)


if __name__ == "__main__":
    main()
