"""ROS node ``mavlink_bridge``: a PX4 / ArduPilot autopilot (or ``sim_vehicle``) on the suite's
topics, through MAVLink (glue only; the logic is ``wm_monitor.mavlink.bridge.MavlinkBridgeCore``).

Publishes ``imu`` then ``odom`` (same messages, QoS and frames as ``sim_bridge``, from
``conversions.imu_message`` / ``odometry_message``) for every control step the autopilot's telemetry
fills, stamped on the step grid (how: ``wm_monitor.mavlink.telemetry``); ``/diagnostics`` (the link,
STALE upstream when the autopilot is silent, and the e-stop ladder). Takes ``command`` (-> a
SET_ATTITUDE_TARGET), ``emergency_stop`` (latched QoS: -> the ladder, latched) and
``monitor/heartbeat`` (the arming check and watchdog). Runs on the node clock (the system clock on
a companion computer; the monitor, policy and world model then run with ``use_sim_time: false``).
Parameters: ``config/mavlink_bridge.yaml``, described below; the README's "A real vehicle".

``clock: vehicle`` (a simulated vehicle, e.g. ``sim_vehicle --lock-step``; PX4 SITL in lockstep
would be the same): states are stamped with the vehicle's own time, ``/clock`` is published from it
(before each state), the bridge's own periods run on it, and the other nodes run with
``use_sim_time: true``. ``sync_prediction``: each setpoint waits for the world model's prediction
of its state (``world_model/prediction``), as the lock-step sim bridge's ``sync_prediction_topic``.
"""
from __future__ import annotations

import select
import threading
import time
from typing import Any, Callable, Dict, Optional

from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from trajectory_msgs.msg import JointTrajectory
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, Header

from wm_monitor.mavlink.bridge import MavlinkBridgeConfig, MavlinkBridgeCore
from wm_monitor.mavlink.ladder import LadderConfig
from wm_monitor.mavlink.link import LinkError
from wm_monitor.mavlink.telemetry import CLOCK_VEHICLE, AssembledState
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.ros.node_main import EventLogger, run_node
from wm_monitor.ros.node_params import declare_config, declare_parameter

NODE_NAME = "mavlink_bridge"
LADDER_PREFIX = "ladder."
COVARIANCE_PREFIX = "covariance."

DESCRIPTIONS: Dict[str, str] = {
    "connection": "MAVLink URL: udpin:<ip>:<port>, udpout:<ip>:<port>, tcp:<host>:<port>, serial:<device>:<baud>",
    "source_system": "our MAVLink system id",
    "source_component": "our MAVLink component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)",
    "target_system": "the autopilot's system id (messages of other systems are counted and ignored)",
    "target_component": "the autopilot's component id",
    "autopilot": "px4 or ardupilot: which modes OFFBOARD / GUIDED are",
    "control_hz": "the control-step grid states are stamped on (the monitor's control_hz)",
    "pose_source": "odometry (ODOMETRY) or attitude_position (ATTITUDE_QUATERNION + LOCAL_POSITION_NED)",
    "imu_source": "highres_imu, scaled_imu or raw_imu (ArduPilot's scaled RAW_IMU)",
    "stream_rate_hz": "rate requested (MAV_CMD_SET_MESSAGE_INTERVAL) for each telemetry message",
    "interval_request_period_s": "a needed message not seen for this long is requested again (s)",
    "heartbeat_period_s": "our HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) period (s)",
    "autopilot_timeout_s": "no autopilot HEARTBEAT for this long: link lost, STALE upstream (s)",
    "clock_resync_s": "a jump of the vehicle clock beyond this re-syncs the time offset (s)",
    "clock_drift_ppm": "how fast the vehicle-to-local time offset may grow (ppm)",
    "max_pending_steps": "steps kept waiting for a missing telemetry part",
    "max_body_rate": "largest |body rate| forwarded (rad/s); larger commands are rejected",
    "command_history": "how many recent states a command may answer",
    "request_offboard": "ask for OFFBOARD (PX4) / GUIDED (ArduPilot) once setpoints stream; false: the operator does",
    "offboard_after_setpoints": "setpoints sent before the mode is requested",
    "require_monitor": "arming check (no setpoint before the monitor's heartbeat) and monitor watchdog",
    "monitor_timeout_s": "largest monitor heartbeat lag (node-clock s) while the policy flies, then the e-stop",
    "tlog_path": "tlog of every MAVLink message in and out; empty: none",
    "clock": "system (a real vehicle: stamps on this node's clock) or vehicle (a simulated vehicle: stamps = "
             "its time, /clock published from it, the other nodes with use_sim_time)",
    "sync_prediction": "hold each setpoint until the world model's prediction of its state (lock-step sim only)",
    "first_state_resend_s": "until the first setpoint goes out, publish the newest state again after this many "
                            "wall s without a new one (a lock-step vehicle's start gate; a lost answer would "
                            "hold it there); 0: never",
    "ladder.ack_timeout_s": "e-stop ladder: wait this long for COMMAND_ACK before re-sending (s)",
    "ladder.max_attempts": "e-stop ladder: sends of a command before it counts as unanswered",
    "ladder.descent_timeout_s": "e-stop ladder: after LAND was accepted the vehicle must descend within (s)",
    "ladder.descent_min_drop_m": "e-stop ladder: altitude drop that counts as descending (m)",
    "ladder.allow_termination": "e-stop ladder: may escalate to flight termination (motors off) if LAND fails",
    "ladder.retry_period_s": "e-stop ladder: unconfirmed stop re-sends its command this often (s)",
    "poll_period_s": "period of the link's timers (our heartbeat, stream requests, watchdog, e-stop ladder) and "
                     "of reading a link with no file descriptor to wait on; input is read as it arrives (wall s)",
    "diagnostics_period_s": "wall s between /diagnostics messages",
    "odom_frame_id": "world frame of the odometry pose",
    "base_frame_id": "body frame: odometry child frame, imu",
}
DEFAULT_POLL_PERIOD_S = 0.01
"""Timers every 10 ms (the shortest of them, the monitor watchdog, is 0.5 s). Input does not wait for
it: :class:`InputWaker` wakes the executor when bytes arrive. (A 2 ms read timer cost ~0.25 of a
core here in rclpy's executor alone and starved the real-time flight.)"""
WAKER_SELECT_TIMEOUT_S = 0.1
"""The waker's longest select(): how soon it notices a shutdown or a new file descriptor."""


class InputWaker:
    """Runs ``on_input`` in the executor as soon as ``fileno()`` has input to read.

    A thread waits in select() on the link's file descriptor and triggers a guard condition; it
    waits for ``on_input`` to finish (it must read everything waiting) before it selects again, so
    it never spins, and the link is only ever read by the executor's thread. With no file
    descriptor (``fileno()`` None) it triggers every ``fallback_period_s``.
    """

    def __init__(self, node: Node, fileno: Callable[[], Optional[int]], on_input: Callable[[], None],
                 fallback_period_s: float) -> None:
        self._fileno, self._on_input, self._fallback_s = fileno, on_input, float(fallback_period_s)
        self._done = threading.Event()
        self._done.set()
        self._stop = threading.Event()
        self._guard = node.create_guard_condition(self._run_input)
        self._thread = threading.Thread(target=self._wait_loop, name="mavlink-input", daemon=True)
        self._thread.start()

    def _run_input(self) -> None:
        try:
            self._on_input()
        finally:
            self._done.set()

    def _wait_loop(self) -> None:
        while not self._stop.is_set():
            if not self._done.wait(WAKER_SELECT_TIMEOUT_S):
                continue
            fd = self._fileno()
            if fd is None:
                ready = not self._stop.wait(self._fallback_s)
            else:
                try:
                    ready = bool(select.select([fd], [], [], WAKER_SELECT_TIMEOUT_S)[0])
                except (OSError, ValueError):  # closed under us (shutdown, a TCP reconnect): ask again
                    ready = not self._stop.wait(self._fallback_s)
            if ready and not self._stop.is_set():
                self._done.clear()
                self._guard.trigger()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2 * WAKER_SELECT_TIMEOUT_S + self._fallback_s)
DEFAULT_DIAGNOSTICS_PERIOD_S = 1.0


class MavlinkBridgeNode(Node):
    """Glue between ``MavlinkBridgeCore`` and ROS topics."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        config = declare_config(self, MavlinkBridgeConfig, DESCRIPTIONS)
        ladder = declare_config(self, LadderConfig, DESCRIPTIONS, LADDER_PREFIX)
        self._covariance = declare_config(self, rc.StateCovariance, DESCRIPTIONS, COVARIANCE_PREFIX)
        poll = self._declare("poll_period_s", DEFAULT_POLL_PERIOD_S)
        diag = self._declare("diagnostics_period_s", DEFAULT_DIAGNOSTICS_PERIOD_S)
        self._odom_frame = self._declare("odom_frame_id", rt.ODOM_FRAME)
        self._base_frame = self._declare("base_frame_id", rt.BASE_FRAME)
        for name, value in (("poll_period_s", poll), ("diagnostics_period_s", diag)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ValueError(f"parameter {name}: must be a number > 0, got {value!r}")
        self._core = MavlinkBridgeCore(config, ladder)
        self._log = EventLogger(self.get_logger())
        self._odom_pub = self.create_publisher(Odometry, rt.ODOM_TOPIC, rt.STATE_QOS)
        self._imu_pub = self.create_publisher(Imu, rt.IMU_TOPIC, rt.STATE_QOS)
        self._diag_pub = self.create_publisher(rc.DiagnosticArray, rt.DIAGNOSTICS_TOPIC, rt.DIAGNOSTICS_QOS)
        self._vehicle_clock = config.clock == CLOCK_VEHICLE
        self._clock_pub = (self.create_publisher(ClockMsg, rt.CLOCK_TOPIC, rt.CLOCK_QOS)
                           if self._vehicle_clock else None)
        if config.sync_prediction:
            self.create_subscription(JointTrajectory, rt.PREDICTION_TOPIC, self._on_prediction, rt.STREAM_QOS)
        self.create_subscription(TwistStamped, rt.COMMAND_TOPIC, self._on_command, rt.STREAM_QOS)
        self.create_subscription(Bool, rt.EMERGENCY_STOP_TOPIC, self._on_stop, rt.EMERGENCY_STOP_QOS)
        self.create_subscription(Header, rt.MONITOR_HEARTBEAT_TOPIC, self._on_heartbeat, rt.HEARTBEAT_QOS)
        self.create_timer(float(poll), self._on_tick)
        self._waker = InputWaker(self, self._core.link.fileno, self._on_input, float(poll))
        self.create_timer(float(diag), self._publish_diagnostics)
        self._last_level: Optional[int] = None
        self.get_logger().info(f"MAVLink {config.connection} -> {config.autopilot} {config.target_system}/"
                               f"{config.target_component}; states on a {config.control_hz} Hz grid from "
                               f"{config.pose_source} + {config.imu_source}"
                               + (f"; tlog {config.tlog_path}" if config.tlog_path else ""))

    def _declare(self, name: str, default: Any) -> Any:
        return declare_parameter(self, name, default, DESCRIPTIONS[name])

    def _now_ns(self) -> int:
        if self._vehicle_clock:
            return self._core.vehicle_now_ns
        return self.get_clock().now().nanoseconds

    def _on_tick(self) -> None:
        now = self._now_ns()
        events = self._core.tick(now)
        resent = self._core.first_state_resend(time.monotonic_ns())
        if resent is not None:
            self._publish_state(resent)
            self.get_logger().info(f"no setpoint yet: sending state {resent.stamp_ns} ns again "
                                   f"(#{self._core.counters.first_state_resends}; waiting for the command on /command)")
        if events:
            self._log.log(events, now / 1e9)
            self._publish_diagnostics()

    def _on_input(self) -> None:
        now = self._now_ns()
        states, events = self._core.poll(now)
        for state in states:
            self._publish_state(state)
        if events:
            self._log.log(events, now / 1e9)
            self._publish_diagnostics()

    def _publish_state(self, state: AssembledState) -> None:
        stamp = rc.stamp_from_nanoseconds(state.stamp_ns)
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=stamp))
        self._imu_pub.publish(rc.imu_message(state.imu, stamp, self._covariance, self._base_frame))
        self._odom_pub.publish(rc.odometry_message(state.odometry, stamp, self._covariance, self._odom_frame,
                                                   self._base_frame))

    def _on_command(self, msg: TwistStamped) -> None:
        now = self._now_ns()
        try:
            command = rc.twist_to_command(msg)
        except rc.CommandError as exc:
            self._core.counters.commands_received += 1
            self._core.counters.commands_rejected += 1
            self.get_logger().warning(f"rejected command: {exc}", throttle_duration_sec=1.0)
            return
        outcome = self._core.command(rc.stamp_to_nanoseconds(msg.header.stamp), command, now)
        if outcome.startswith("rejected"):
            self.get_logger().warning(f"command {outcome}", throttle_duration_sec=1.0)

    def _on_stop(self, msg: Bool) -> None:
        if not msg.data:
            if self._core.ladder.triggered:
                self.get_logger().warning("emergency stop released on the topic: ignored, the stop is latched")
            return
        now = self._now_ns()
        self._log.log(self._core.emergency_stop("emergency_stop received", now), now / 1e9)
        self._publish_diagnostics()

    def _on_prediction(self, msg: JointTrajectory) -> None:
        self._core.prediction(rc.stamp_to_nanoseconds(msg.header.stamp), self._now_ns())

    def _on_heartbeat(self, msg: Header) -> None:
        self._core.monitor_heartbeat(rc.stamp_to_nanoseconds(msg.stamp), self._now_ns())

    def _publish_diagnostics(self) -> None:
        now = self._now_ns()
        stamp = rc.stamp_from_nanoseconds(now)
        for report in self._core.diagnostics(now):
            self._diag_pub.publish(rc.diagnostics_message(report.name, report.level, report.message,
                                                          report.values, stamp))

    def destroy_node(self) -> None:
        self._waker.close()
        self._core.close()
        super().destroy_node()


def main(args: Optional[list] = None) -> None:
    """Entry point ``mavlink_bridge``."""
    run_node(MavlinkBridgeNode, NODE_NAME, (ValueError, OSError, LinkError), args)


if __name__ == "__main__":
    main()
