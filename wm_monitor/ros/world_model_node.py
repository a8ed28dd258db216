"""ROS node ``world_model``: the agent's n-step predictions in flight (glue; logic in
``wm_monitor.runtime.world_model.WorldModelRuntime``).

Subscribes ``odom``, ``imu`` (paired by exact stamp) and ``command``; keeps its own filter and
``SquareCourse`` (it does not depend on the policy node staying alive). At state t it updates the
filter with a_{t-1} = the command stamped t-1 (else its actor's action for t-1), then imagines
n = ``horizon`` steps from a_t = the command stamped t. That command is normally published a few
milliseconds after state t; the node waits for it up to ``command_wait_s`` (wall clock) or until
state t+1 arrives, then uses its own actor's action instead and counts it (``commands_missing``).

Publishes per base step t:
  ``world_model/prediction`` (trajectory_msgs/JointTrajectory): header.stamp = stamp of t,
      frame_id = the odometry's frame, joint_names = the observation's variable names + ``reward``,
      points[i] = step t+i+1 (positions = predicted values, raw units), time_from_start = (i+1)*dt.
  ``world_model/predicted_path`` (nav_msgs/Path, frame of the odometry): the predicted positions,
      pose i stamped t + (i+1)*dt, orientation = the predicted attitude (normalised).
Non-finite input or output: the step is skipped with a counted, throttled warning; never a NaN.
"""
from __future__ import annotations

import time
from typing import Any, Dict, Optional

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from wm_monitor.ros import conversions as rc

from wm_monitor.ros import topics as rt
from wm_monitor.ros.node_main import run_node
from wm_monitor.ros.node_params import declare_config, declare_state_frames
from wm_monitor.ros.state_input import StateInput
from wm_monitor.ros.wire_formats import prediction_message
from wm_monitor.common.paths import SHIPPED_MODEL, resolve_model_path
from wm_monitor.runtime.node_configs import INFERENCE_BACKEND_DESCRIPTION, WorldModelNodeConfig
from wm_monitor.runtime.task import resolve_course_config
from wm_monitor.runtime.world_model import Prediction, WorldModelRuntime

NODE_NAME = "world_model"
WARN_THROTTLE_S = 1.0
SUMMARY_PERIOD_S = 10.0
"""Wall seconds between the counter summaries in the log (debugging a flight from its log)."""

DESCRIPTIONS: Dict[str, str] = {
    "model_path": f"agent checkpoint (.pt); empty: the shipped share/wm_monitor/{SHIPPED_MODEL}",
    "course_file": "YAML with the 'course' section (same as training); empty: share/wm_monitor/config/course.yaml",
    "gravity": "nominal g (m/s^2): world acceleration = R * imu specific force - g",
    "pairing_depth": "odometry / imu / command messages buffered per topic while waiting for a partner",
    "horizon": "predicted steps n per base step",
    "control_hz": "control rate; prediction row i has time_from_start (i + 1) / control_hz",
    "command_wait_s": "wall s to wait for the command stamped t before predicting with the actor's action (counted)",
    "publish_path": "also publish world_model/predicted_path (nav_msgs/Path) for RViz",
    "inference_backend": INFERENCE_BACKEND_DESCRIPTION,
}


def path_message(prediction: Prediction, position_slice: slice, attitude_slice: Optional[slice],
                 stamp_ns: int, frame_id: str, dt_ns: int) -> Path:
    """``world_model/predicted_path``: predicted positions (and attitudes) of steps t+1..t+n."""
    msg = Path()
    msg.header.stamp = rc.stamp_from_nanoseconds(stamp_ns)
    msg.header.frame_id = frame_id
    for i, row in enumerate(prediction.obs):
        pose = PoseStamped()
        pose.header.stamp = rc.stamp_from_nanoseconds(stamp_ns + (i + 1) * dt_ns)
        pose.header.frame_id = frame_id
        p = row[position_slice]
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in p)
        q = row[attitude_slice] if attitude_slice is not None else np.array([0.0, 0.0, 0.0, 1.0])
        norm = float(np.linalg.norm(q))
        q = q / norm if norm > 0.0 else np.array([0.0, 0.0, 0.0, 1.0])
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        msg.poses.append(pose)
    return msg


class WorldModelNode(Node):
    """Glue between ``WorldModelRuntime`` and the topics."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        from wm_monitor.agent import load_agent  # torch: imported once the parameters are read
        from wm_monitor.agent.checkpoint import model_id

        self._cfg: WorldModelNodeConfig = declare_config(self, WorldModelNodeConfig, DESCRIPTIONS)
        course = resolve_course_config(self._cfg.course_file)
        model = resolve_model_path(self._cfg.model_path)
        agent = load_agent(model, backend=self._cfg.inference_backend)  # CheckpointError (a ValueError) names the file and the problem
        agent.warm_up(self._cfg.horizon)  # the first calls build the kernel and BLAS buffers
        self._layout = agent.layout
        self._names = tuple(agent.layout.names)
        self._position = agent.layout.slice("position")
        self._attitude = agent.layout.slice("attitude") if "attitude" in agent.layout.groups else None
        self._dt_ns = int(round(rc.NANOSECONDS_PER_SECOND / self._cfg.control_hz))
        self.inference_backend = agent.backend  # the backend in use (tests read it)
        self._runtime = WorldModelRuntime(agent, course, self._cfg.horizon, self._cfg.pairing_depth,
                                          control_hz=self._cfg.control_hz)
        self._input = StateInput(declare_state_frames(self), self._cfg.pairing_depth, self._runtime.counters,
                                 self.get_logger(), WARN_THROTTLE_S)
        self._busy_s = 0.0  # CPU-side time in the step callbacks (profiling only, not a stamp)
        self._busy_max_s = 0.0

        self.model_id = model_id(agent.provenance)
        # latched: the monitor (started before or after) checks it against its calibration's model
        self._model_pub = self.create_publisher(String, rt.WORLD_MODEL_ID_TOPIC, rt.LATCHED_QOS)
        self._model_pub.publish(String(data=self.model_id))
        self._prediction_pub = self.create_publisher(JointTrajectory, rt.PREDICTION_TOPIC, rt.STREAM_QOS)
        self._path_pub = (self.create_publisher(Path, rt.PREDICTED_PATH_TOPIC, rt.STREAM_QOS)
                          if self._cfg.publish_path else None)
        # Backlog queues: in lock-step the sim runs at the *policy's* pace, so a world model slowed
        # down for a while (a busy CPU) works through queued states instead of losing them.
        # Commands first: with a backlog, rclpy's executor serves ready subscriptions in creation
        # order, so the command stamped t is taken before state t+1 completes base t without it.
        self.create_subscription(TwistStamped, rt.COMMAND_TOPIC, self._on_command, rt.STREAM_BACKLOG_QOS)
        self.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STATE_BACKLOG_QOS)
        self.create_subscription(Imu, rt.IMU_TOPIC, self._on_imu, rt.STATE_BACKLOG_QOS)
        # Wall clock: in lock-step, sim time does not move while the command is late.
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._wait_timer = self.create_timer(self._cfg.command_wait_s, self._on_wait_over,
                                             clock=wall, autostart=False)
        self.create_timer(SUMMARY_PERIOD_S, self._log_summary, clock=wall)
        self.get_logger().info(
            f"world model ready: model {model} ({self.model_id}), inference {agent.backend}, horizon {self._cfg.horizon}, dt {self._dt_ns / 1e9:.4f} s, "
            f"{len(self._names)} observation variables + reward")

    # ------------------------------------------------------------------ inputs
    def _on_odom(self, msg: Odometry) -> None:
        pair = self._input.odometry(msg)
        if pair is not None:
            self._on_state(*pair)

    def _on_imu(self, msg: Imu) -> None:
        pair = self._input.imu(msg)
        if pair is not None:
            self._on_state(*pair)

    def _on_command(self, msg: TwistStamped) -> None:
        stamp = rc.stamp_to_nanoseconds(msg.header.stamp)
        try:
            problem = self._runtime.add_command(stamp, rc.twist_to_command(msg))
        except rc.CommandError as exc:
            self._runtime.counters.commands_bad += 1
            problem = str(exc)
        if problem is not None:
            self.get_logger().warning(
                f"ignored command stamped {stamp / 1e9:.3f} s (#{self._runtime.counters.commands_bad}): "
                f"{problem}", throttle_duration_sec=WARN_THROTTLE_S)
        elif self._runtime.command_ready():
            self._wait_timer.cancel()
            started = time.perf_counter()
            self._publish(self._runtime.predict())
            self._account(time.perf_counter() - started)

    def _on_wait_over(self) -> None:
        self._wait_timer.cancel()
        if self._runtime.pending is not None:
            self._publish(self._runtime.predict())
            self.get_logger().warning(
                f"no command within {self._cfg.command_wait_s} s of its state: predicted with the "
                f"actor's action ({self._runtime.counters.commands_missing} so far)",
                throttle_duration_sec=WARN_THROTTLE_S)

    # ------------------------------------------------------------------ step
    def _on_state(self, stamp_ns: int, odom: Odometry, imu: Imu) -> None:
        started = time.perf_counter()
        try:
            self._state_step(stamp_ns, odom, imu)
        finally:
            self._account(time.perf_counter() - started)

    def _account(self, seconds: float) -> None:
        self._busy_s += seconds
        self._busy_max_s = max(self._busy_max_s, seconds)

    def _state_step(self, stamp_ns: int, odom: Odometry, imu: Imu) -> None:
        p = odom.pose.pose.position
        o = odom.pose.pose.orientation
        position = np.array([p.x, p.y, p.z])
        orientation = np.array([o.x, o.y, o.z, o.w])
        layout, gravity = self._layout, self._cfg.gravity

        def observe(last_action: np.ndarray, course: Any) -> np.ndarray:
            return rc.observation_from_messages(layout, odom, imu, last_action, course, gravity)

        restarts = self._runtime.counters.restarts
        skipped, completed = self._runtime.observe(stamp_ns, position, orientation, observe)
        if skipped is None or completed is not None:
            self._wait_timer.cancel()  # (a skipped state leaves the pending base's wait running)
        if completed is not None:  # the previous base's command never came before this state
            self._publish(completed)
            self.get_logger().warning(
                f"no command stamped {completed.stamp / 1e9:.3f} s before the next state: predicted "
                f"with the actor's action ({self._runtime.counters.commands_missing} so far)",
                throttle_duration_sec=WARN_THROTTLE_S)
        if self._runtime.counters.states == 1 and skipped is None:
            self.get_logger().info(f"first state at {stamp_ns / 1e9:.3f} s")
        if self._runtime.counters.restarts != restarts:
            self.get_logger().warning(
                f"state stamp {stamp_ns / 1e9:.3f} s restarts the stream: new flight, filter "
                f"and course reset (restart #{self._runtime.counters.restarts})")
        if skipped == "duplicate":
            self._publish(self._runtime.repeat(stamp_ns))  # a re-sent state: the same answer again
            return
        if skipped is not None:
            self.get_logger().warning(f"skipped state at {stamp_ns / 1e9:.3f} s: {skipped}",
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        if self._runtime.command_ready():
            self._publish(self._runtime.predict())
        else:
            self._wait_timer.reset()

    def _publish(self, prediction: Optional[Prediction]) -> None:
        if prediction is None:
            return
        frame = self._input.frames.odom  # the frame of the odometry it was predicted from (checked)
        stamp = rc.stamp_from_nanoseconds(prediction.stamp)
        self._prediction_pub.publish(prediction_message(prediction.obs, prediction.reward, self._names, stamp, frame, self._dt_ns))
        if self._path_pub is not None:
            self._path_pub.publish(path_message(prediction, self._position, self._attitude,
                                                prediction.stamp, frame, self._dt_ns))

    def _log_summary(self) -> None:
        c = self._runtime.counters
        if c.predictions_non_finite:
            self.get_logger().warning(f"{c.predictions_non_finite} predictions were not finite (not published)",
                                      throttle_duration_sec=WARN_THROTTLE_S)
        self.get_logger().info(
            f"states {c.states}, predictions {c.predictions}, commands used {c.commands_used} / "
            f"missing {c.commands_missing} / late {c.commands_late} / bad {c.commands_bad}, "
            f"non-finite states {c.non_finite}, duplicates {c.duplicates}, out of order {c.out_of_order}, "
            f"suspect stamps {c.suspect_stamps}, wrong frames {c.wrong_frames}, "
            f"unpaired {self._input.pairer.counters.unmatched}; callbacks busy "
            f"{1e3 * self._busy_s / max(c.states, 1):.2f} ms per state, max {1e3 * self._busy_max_s:.2f} ms")

    def destroy_node(self) -> None:
        self._log_summary()
        super().destroy_node()


def main(args: Optional[list] = None) -> None:
    """Entry point ``world_model``."""
    run_node(WorldModelNode, NODE_NAME, (ValueError, OSError), args)


if __name__ == "__main__":
    main()
