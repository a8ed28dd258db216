"""ROS node ``monitor``: glue (parameters, QoS, conversions, timers) around
``runtime.monitor.MonitorRuntime``, which holds every decision (its docstring: timeline, score, STALE).

In: ``odom`` + ``imu`` (STATE_BACKLOG_QOS), ``world_model/prediction``, ``policy/task_state``. Out:
``anomaly_score`` (one per judged state), ``monitor/errors`` (``ros.wire_formats``), ``/diagnostics``
(wall-clock heartbeat, and at once on a change of level), the latched ``emergency_stop`` (false at
start-up, true when ``latch_file`` restores a trip), ``monitor/heartbeat`` (one per processed state
and one when ready: the bridge's watchdog). Service ``monitor/reset`` clears a trip (and the latch
file). Parameters: config/monitor.yaml (``--params-file``) and ``MonitorNodeConfig``. Contract:
docs/ARCHITECTURE.md, "Monitor node".
"""
from __future__ import annotations

import functools
import time
from typing import Any, Iterable, Optional

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float32, Header, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from wm_monitor.monitor.error_tracker import MonitorState, Verdict
from wm_monitor.monitor.params import declare_monitor_params
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.ros.node_main import EventLogger, run_node
from wm_monitor.ros.node_params import declare_config, declare_parameter, declare_state_frames
from wm_monitor.ros.wire_formats import (PredictionDecoder, PredictionError, WireFormatError, errors_message,
                                         reward_from_task_state)
from wm_monitor.runtime.monitor import NODE_DESCRIPTIONS, LogEvent, MonitorNodeConfig, MonitorRuntime, StateResult

NODE_NAME = "monitor"
DIAG_NAME_SUFFIX = ": world-model prediction error"

class MonitorNode(Node):
    """Parameters, QoS, message conversions and timers around ``MonitorRuntime``."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._cfg: MonitorNodeConfig = declare_config(self, MonitorNodeConfig, NODE_DESCRIPTIONS)
        self.params = declare_monitor_params(functools.partial(declare_parameter, self))  # CalibrationError names the key
        self.runtime = MonitorRuntime(self.params, self._cfg)  # ValueError names the parameter
        self._frames = declare_state_frames(self)
        rtm = self.runtime
        self.decoder = PredictionDecoder(rtm.names, rtm.horizon, self._cfg.period_ns, self._cfg.stamp_tolerance)
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_level: Optional[MonitorState] = None
        self._events = EventLogger(self.get_logger())
        self._busy_s = 0.0  # CPU-side time in the state callback (profiling, for diagnostics)
        self._busy_max_s = 0.0

        self._score_pub = self.create_publisher(Float32, rt.ANOMALY_SCORE_TOPIC, rt.STREAM_QOS)
        self._errors_pub = self.create_publisher(JointState, rt.MONITOR_ERRORS_TOPIC, rt.STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, rt.DIAGNOSTICS_QOS)
        self._stop_pub = self.create_publisher(Bool, rt.EMERGENCY_STOP_TOPIC, rt.EMERGENCY_STOP_QOS)
        self._beat_pub = self.create_publisher(Header, rt.MONITOR_HEARTBEAT_TOPIC, rt.HEARTBEAT_QOS)
        # Order matters: when several messages wait at once, the executor serves subscriptions in
        # creation order. A prediction of base t that is ready with state t+1 is stored first, so
        # t+1 is judged against all n predictions (else P_t only back-fills the horizon errors).
        # Deep reader queues (BACKLOG): nobody waits for the monitor, so after a stall it must find
        # the missed messages queued, not overwritten.
        self.create_subscription(JointTrajectory, rt.PREDICTION_TOPIC, self._on_prediction, rt.STREAM_BACKLOG_QOS)
        self.create_subscription(JointState, rt.TASK_STATE_TOPIC, self._on_task_state, rt.STREAM_BACKLOG_QOS)
        self.create_subscription(Imu, rt.IMU_TOPIC, self._on_imu, rt.STATE_BACKLOG_QOS)
        self.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STATE_BACKLOG_QOS)
        # the model the world model runs (latched): checked against the calibration's
        self.create_subscription(String, rt.WORLD_MODEL_ID_TOPIC, self._on_model, rt.LATCHED_QOS)
        self.create_service(Trigger, rt.MONITOR_RESET_SERVICE, self._on_reset)
        # Wall-clock timers: keep polling (STALE) and publishing diagnostics when /clock stops.
        self.create_timer(self._cfg.poll_period_s, self._on_poll, clock=self._wall)
        self.create_timer(self._cfg.diagnostics_period_s, lambda: self._publish_diagnostics(self._polled()), clock=self._wall)

        self._stop_pub.publish(Bool(data=rtm.tripped))  # "alive, not tripped" for late handlers (or restored)
        self._log(rtm.startup_events)
        self.get_logger().info(rtm.describe())
        if not rtm.calibrated:
            self.get_logger().warning(
                "config/monitor.yaml is not calibrated: thresholds are placeholders in raw units; run `calibrate`")
        self._beat(self.get_clock().now().to_msg())  # ready: the bridge's arming check waits for it

    # ------------------------------------------------------------------ inputs
    def _on_odom(self, msg: Odometry) -> None:
        stamp = rc.stamp_to_nanoseconds(msg.header.stamp)
        problem = self._frames.odometry_problem(msg)
        self._on_half(lambda wall: self.runtime.reject_state(stamp, problem) if problem else
                      self.runtime.add_odometry(stamp, rc.odometry_reading(msg), wall, self._now_s()))

    def _on_imu(self, msg: Imu) -> None:
        stamp = rc.stamp_to_nanoseconds(msg.header.stamp)
        problem = self._frames.imu_problem(msg)
        self._on_half(lambda wall: self.runtime.reject_state(stamp, problem) if problem else
                      self.runtime.add_imu(stamp, rc.imu_reading(msg), wall, self._now_s()))

    def _on_half(self, add: Any) -> None:
        started = time.perf_counter()  # profiling only (diagnostics), never a stamp
        result = add(self._wall_s())
        self._publish_released()  # a state deferred before this one is judged first
        if result is not None:
            self._publish_state(result)
            self._busy_s += time.perf_counter() - started
            self._busy_max_s = max(self._busy_max_s, time.perf_counter() - started)

    def _publish_released(self) -> None:
        for result in self.runtime.take_released():
            self._publish_state(result)

    def _publish_state(self, result: StateResult) -> None:
        # Latency matters here: the stop first, then the score, bookkeeping afterwards.
        if result.stop is not None:
            self._stop_pub.publish(Bool(data=result.stop))
        if result.step is not None:  # the judging path is alive: the bridge's watchdog hears it
            self._beat(rc.stamp_from_nanoseconds(result.stamp_ns))
        if result.score is not None:
            self._score_pub.publish(Float32(data=float(result.score)))
        self._log(result.logs)
        self._publish_rows()
        if result.verdict is not None:
            self._log(self.runtime.check_clock(self._now_s(), result.stamp_ns))
            if result.verdict.state != self._last_level:
                self._publish_diagnostics(result.verdict)

    def _on_model(self, msg: String) -> None:
        self._log(self.runtime.check_model(msg.data, self._now_s()))
        self._on_poll()  # a mismatch stops now, not at the next poll

    def _on_prediction(self, msg: JointTrajectory) -> None:
        stamp_ns = rc.stamp_to_nanoseconds(msg.header.stamp)
        try:
            obs_pred, reward_pred = self.decoder.decode(msg)
        except PredictionError as exc:
            self._log(self.runtime.reject_prediction(stamp_ns, exc))
            return
        self._log(self.runtime.add_prediction(stamp_ns, obs_pred, reward_pred))
        self._publish_released()  # the state that waited for this prediction

    def _on_task_state(self, msg: JointState) -> None:
        stamp_ns = rc.stamp_to_nanoseconds(msg.header.stamp)
        try:
            reward = reward_from_task_state(msg)
        except WireFormatError as exc:
            self._log(self.runtime.reject_task_state(stamp_ns, str(exc)))
            return
        self._log(self.runtime.add_reward(stamp_ns, reward))
        self._publish_rows()

    # ------------------------------------------------------------------ reset service
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        _, response.message = self.runtime.reset(self._now_s())
        response.success = True
        self._stop_pub.publish(Bool(data=False))
        self.get_logger().warning(f"reset: {response.message}; emergency_stop false")
        self._publish_diagnostics(self._polled())
        return response

    # ------------------------------------------------------------------ outputs
    def _publish_rows(self) -> None:
        for row in self.runtime.flush_rows():
            self._errors_pub.publish(errors_message(row, self.runtime.names))

    def _log(self, events: Iterable[LogEvent]) -> None:
        self._events.log(events, self._wall_s())

    def _beat(self, stamp: Any) -> None:
        self._beat_pub.publish(Header(stamp=stamp, frame_id=self.get_name()))

    def _on_poll(self) -> None:
        verdict = self._polled()
        if verdict.state != self._last_level:
            self._publish_diagnostics(verdict)

    def _polled(self) -> Verdict:
        verdict, stop, events = self.runtime.poll_stop(self._now_s(), self._wall_s())
        self._publish_released()  # a deferred state whose wait ran out
        if stop is not None:  # the poll path tripped (no state at all)
            self._stop_pub.publish(Bool(data=stop))
        self._log(events)
        return verdict

    def _publish_diagnostics(self, verdict: Verdict) -> None:
        self._last_level = verdict.state
        states = max(self.runtime.counters.states, 1)
        values = self.runtime.report(verdict) + [("state_callback_ms_mean", 1e3 * self._busy_s / states),
                                                 ("state_callback_ms_max", 1e3 * self._busy_max_s)]
        self._diag_pub.publish(rc.diagnostics_message(
            self.get_name() + DIAG_NAME_SUFFIX, verdict.state, verdict.reason, values, self.get_clock().now().to_msg()))

    # ------------------------------------------------------------------ clocks
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds / rc.NANOSECONDS_PER_SECOND

    def _wall_s(self) -> float:
        return self._wall.now().nanoseconds / rc.NANOSECONDS_PER_SECOND


def main(args: Optional[list] = None) -> None:
    """Entry point ``monitor`` (a bad parameter: one fatal line naming it, exit status 2)."""
    run_node(MonitorNode, NODE_NAME, (ValueError,), args)


if __name__ == "__main__":
    main()
