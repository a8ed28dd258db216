"""ROS node ``sim_bridge``: the simulated quadcopter on ROS topics (glue only).

Publishes every step, in this order: ``/clock`` (the bridge owns sim time), ``imu``,
``sim/fault_state``, ``odom`` (last: it is the step's trigger). Takes commands on ``command``
(geometry_msgs/TwistStamped, mapping in ``wm_monitor.ros.conversions``), the emergency stop on
``emergency_stop`` (std_msgs/Bool, latched) and the monitor's ``monitor/heartbeat`` (std_msgs/Header)
and reports ``sim/landed`` (std_msgs/Bool, latched) and its command counters on ``/diagnostics``.
Stepping rules (lock-step / real time, timeouts, fallback): ``sim_bridge.stepping``; fail-safes
(arming check, monitor watchdog, command loss: each lands like an e-stop, reason in
``stop_reason``): ``sim_bridge.failsafe``. Topics, QoS and parameters: docs/ARCHITECTURE.md, "ROS interface".
"""
from __future__ import annotations

import dataclasses
from typing import Any, Dict, Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu
from rclpy.event_handler import SubscriptionEventCallbacks
from std_msgs.msg import Bool, Header
from trajectory_msgs.msg import JointTrajectory

from sim_bridge.failsafe import CommandLossGuard, MonitorWatchdog
from sim_bridge.faults import FaultConfigError, FaultSchedule
from sim_bridge.quadcopter import QuadcopterSim, SimConfig, VehicleState
from sim_bridge.stepping import BridgeConfig, CommandArbiter, CommandOutcome
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.ros.node_main import run_node
from wm_monitor.ros.node_params import declare_config, declare_parameter

NODE_NAME = "sim_bridge"
COVARIANCE_PREFIX = "covariance."
WARN_THROTTLE_S = 1.0
"""At most one log line per second per kind of command problem (a broken sender floods)."""
ESTOP_REASON = "emergency_stop received"
"""``stop_reason`` when the stop came from the ``emergency_stop`` topic (the fail-safes name their rule)."""
GATE_PERIOD_S = 0.05
"""How often the start gate counts subscribers."""
GATE_LOG_PERIOD_S = 2.0
"""How often the start gate logs that it is still waiting."""

DESCRIPTIONS: Dict[str, str] = {
    # SimConfig
    "physics_hz": "pybullet steps per sim second",
    "control_hz": "control steps (odom/imu/command) per sim second",
    "inner_control_hz": "PyFlyt onboard rate-controller frequency",
    "seed": "sim RNG seed (motor noise, sensor-fault noise)",
    "start_position": "start position x, y, z in odom (m)",
    "start_rpy": "start roll, pitch, yaw (rad)",
    "drone_model": "PyFlyt built-in drone model, flown when vehicle_file is empty",
    "vehicle_file": "airframe file (README 'Your airframe'): a path, or a shipped name in config/vehicles "
    "(cf2x, quad_600g); empty: PyFlyt's built-in drone_model",
    "gravity": "nominal gravitational acceleration (m/s^2); a gravity fault scales it",
    "max_body_rate": "limit on each commanded body rate (rad/s); larger commands are rejected",
    "landing_hold_s": "emergency landing: hold position this long before descending (s)",
    "landing_descent_rate": "emergency landing: descent speed (m/s)",
    "landing_max_touchdown_speed": "touchdown faster than this counts as a crash (m/s)",
    # BridgeConfig
    "lock_step": "true: one step per answered state, publishing /clock; false: real time",
    "real_time_factor": "sim s per wall s when stepping on a timer (real time, or after an e-stop)",
    "command_timeout_s": "wall s without a command before the fallback is flown (counted); <= 0: wait forever",
    "timeout_fallback": "hover (zero rates, hover thrust) or hold_last",
    "max_steps": "stop stepping after this many steps; 0: no limit",
    "fault_schedule_file": "YAML fault schedule (top-level key 'faults'); empty: no faults",
    "diagnostics_period_s": "wall s between the bridge's /diagnostics messages",
    "first_state_resend_s": "lock-step: wall s between re-sends of the first state while the first step waits "
    "(an answer sent before its writer matched reaches nobody); 0: never",
    "min_subscribers": "publish the first state only once this many subscribers are matched on odom "
    "(a suite started together; 0: start at once)",
    "sync_prediction_topic": "lock-step: also wait for a JointTrajectory stamped with the step on this topic "
    "(the world model's prediction) before stepping; empty: wait for the command only",
    "require_monitor": "arming check (no first state before the monitor's heartbeat) and monitor watchdog; "
    "false: neither (flying without a monitor)",
    "monitor_timeout_s": "largest monitor heartbeat lag (sim s: step time - newest heartbeat stamp) while "
    "airborne before the bridge lands",
    "command_loss_land_s": "sim s of consecutive fallback steps (no command) while airborne before the bridge lands",
    # StateCovariance
    "covariance.pose": "Odometry pose covariance diagonal (x, y, z, roll, pitch, yaw)",
    "covariance.twist": "Odometry twist covariance diagonal (vx, vy, vz, wx, wy, wz), base_link",
    "covariance.imu_orientation": "Imu orientation covariance diagonal",
    "covariance.imu_angular_velocity": "Imu angular velocity covariance diagonal",
    "covariance.imu_linear_acceleration": "Imu linear acceleration covariance diagonal",
    # frames
    "odom_frame_id": "world frame of the odometry pose",
    "base_frame_id": "body frame: odometry child frame, imu and command frame",
}


class SimBridgeNode(Node):
    """Glue between ``QuadcopterSim`` + ``CommandArbiter`` and ROS topics."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        if self.get_parameter("use_sim_time").value:
            raise ValueError("use_sim_time: must be false for sim_bridge, which publishes /clock itself")
        sim_cfg = declare_config(self, SimConfig, DESCRIPTIONS)
        self._cfg = declare_config(self, BridgeConfig, DESCRIPTIONS)
        self._covariance = declare_config(self, rc.StateCovariance, DESCRIPTIONS, COVARIANCE_PREFIX)
        self._odom_frame = self._declare("odom_frame_id", rt.ODOM_FRAME)
        self._base_frame = self._declare("base_frame_id", rt.BASE_FRAME)

        faults = FaultSchedule()
        if self._cfg.fault_schedule_file:
            faults = FaultSchedule.from_yaml(self._cfg.fault_schedule_file)
        self._sim = QuadcopterSim(sim_cfg, faults)
        self._control_period = sim_cfg.control_period
        hover = np.array([0.0, 0.0, 0.0, self._sim.hover_thrust])
        # PyFlyt JIT-compiles (numba) its motor model on the first step: seconds of CPU. Pay that
        # now, before the first state goes out, not inside the first command's step (which would
        # look like a dead bridge to lock-step peers, or a hiccup in real time). reset() restores
        # the seeded start exactly (same trajectory as a fresh sim; test_bridge_node checks it).
        self._sim.step(hover)
        self._sim.reset()
        self._arbiter = CommandArbiter(self._sim.validate_command, hover, self._cfg)
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)  # timeouts are wall time, not sim time
        self._stopped = False
        self._stop_reason = ""
        self._stop_time: Optional[float] = None
        self._watch = self._cfg.require_monitor
        self._watchdog = MonitorWatchdog(self._cfg.monitor_timeout_s)
        self._loss = CommandLossGuard(self._cfg.command_loss_land_s, self._control_period)
        self._liveliness_lost = 0
        self._started = False
        self._finished = False
        self._landed_reported = False
        self._collisions = 0

        self._clock_pub = self.create_publisher(ClockMsg, rt.CLOCK_TOPIC, rt.CLOCK_QOS)
        self._odom_pub = self.create_publisher(Odometry, rt.ODOM_TOPIC, rt.STATE_QOS)
        self._imu_pub = self.create_publisher(Imu, rt.IMU_TOPIC, rt.STATE_QOS)
        self._fault_pub = self.create_publisher(DiagnosticArray, rt.FAULT_STATE_TOPIC, rt.STATE_QOS)
        self._landed_pub = self.create_publisher(Bool, rt.LANDED_TOPIC, rt.LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, rt.DIAGNOSTICS_QOS)
        self.create_subscription(TwistStamped, rt.COMMAND_TOPIC, self._on_command, rt.STREAM_QOS)
        self.create_subscription(Bool, rt.EMERGENCY_STOP_TOPIC, self._on_emergency_stop, rt.EMERGENCY_STOP_QOS)
        self._sync = self._cfg.lock_step and bool(self._cfg.sync_prediction_topic)
        self._latest_prediction_ns = -1
        self._sync_timeouts = 0
        self._first_state_resends = 0
        if self._sync:
            self.create_subscription(
                JointTrajectory, self._cfg.sync_prediction_topic, self._on_prediction, rt.STREAM_QOS)
        if self._watch:
            self.create_subscription(Header, rt.MONITOR_HEARTBEAT_TOPIC, self._on_heartbeat, rt.HEARTBEAT_QOS,
                                     event_callbacks=SubscriptionEventCallbacks(liveliness=self._on_liveliness))

        self._step_timer = None
        self._timeout_timer = None
        self._resend_timer = None
        self.create_timer(self._cfg.diagnostics_period_s, self._publish_diagnostics)
        self._landed_pub.publish(Bool(data=False))
        self._start_info = (
            f"{'lock-step' if self._cfg.lock_step else 'real-time'} sim at {sim_cfg.control_hz} Hz, "
            f"seed {sim_cfg.seed}, airframe {self._sim.airframe}, faults {faults.names or 'none'}, "
            f"hover thrust {self._sim.hover_thrust:.4f}"
        )
        self._gate_timer = None
        self._gate_checks = 0
        if self._cfg.min_subscribers > 0 or self._watch:
            self._gate_timer = self.create_timer(GATE_PERIOD_S, self._on_gate)
            self.get_logger().info(f"waiting for {self._cfg.min_subscribers} subscribers on {self._odom_pub.topic_name}"
                                   + (" and the monitor's heartbeat (arming check, require_monitor)"
                                      if self._watch else "") + " before the first state")
        else:
            self._begin()

    def _on_gate(self) -> None:
        # Start gate: nodes of a suite discover each other in about a second; a monitor or recorder
        # that matches late would miss the first steps of a lock-step flight that runs ahead.
        # Arming check: no flight before the monitor said it is ready (PX4's pre-flight checks).
        count = self._odom_pub.get_subscription_count()
        self._gate_checks += 1
        armed = not self._watch or self._watchdog.ready
        if count >= self._cfg.min_subscribers and armed:
            self._gate_timer.cancel()
            self._begin()
        elif self._gate_checks % int(GATE_LOG_PERIOD_S / GATE_PERIOD_S) == 0:
            self.get_logger().info(f"{count} of {self._cfg.min_subscribers} subscribers on {self._odom_pub.topic_name}"
                                   + ("" if armed else "; no heartbeat from the monitor yet: not arming"))

    def _begin(self) -> None:
        """Publish the first state and start stepping."""
        self._started = True
        if self._cfg.lock_step:
            if self._cfg.timeout_enabled:
                self._timeout_timer = self.create_timer(self._cfg.command_timeout_s, self._on_timeout)
                self._timeout_timer.cancel()  # runs once a first command was accepted
        else:
            self._start_stepping_on_timer()
        self._publish_state(self._sim.state)
        if self._cfg.lock_step:
            self._arbiter.expect(rc.stamp_to_nanoseconds(rc.stamp_from_seconds(self._sim.state.time)))
            if self._cfg.first_state_resend_s > 0:
                self._resend_timer = self.create_timer(self._cfg.first_state_resend_s, self._on_resend,
                                                       clock=self._wall)
        self.get_logger().info(self._start_info)

    def _on_resend(self) -> None:
        # Lock-step, before the first step: an answer may have been sent before its writer matched
        # our reader (sim_bridge.stepping); ask again. The answerers repeat what they sent.
        if self._sim.state.step > 0 or self._stopped or self._finished:
            self._resend_timer.cancel()
            return
        self._first_state_resends += 1
        self.get_logger().info(
            f"no step after {self._cfg.first_state_resend_s:g} s: sending the first state again "
            f"(#{self._first_state_resends}; waiting for {self._waiting_for()})",
            throttle_duration_sec=GATE_LOG_PERIOD_S)
        self._publish_state(self._sim.state)

    def _waiting_for(self) -> str:
        """What the first step still waits for (the re-send's log line)."""
        missing = []
        if self._arbiter.pending is None:
            missing.append(f"the command on {self.resolve_topic_name(rt.COMMAND_TOPIC)}")
        if self._sync and self._latest_prediction_ns < (self._arbiter.expected_stamp or 0):
            missing.append(f"the prediction on {self.resolve_topic_name(self._cfg.sync_prediction_topic)}")
        if self._watch and not self._watchdog.may_advance(self._sim.state.time + self._control_period):
            missing.append("the monitor's heartbeat")
        return ", ".join(missing) or "nothing (stepping)"

    # ------------------------------------------------------------------ parameters
    def _declare(self, name: str, default: Any) -> Any:
        return declare_parameter(self, name, default, DESCRIPTIONS.get(name, name))

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg: TwistStamped) -> None:
        stamp = rc.stamp_to_nanoseconds(msg.header.stamp)
        try:
            command, error = rc.twist_to_command(msg), ""
        except rc.CommandError as exc:
            command, error = None, str(exc)
        verdict = self._arbiter.submit(stamp, command, self._wall_s(), error)
        self.get_logger().debug(f"command stamp {stamp} ns: {verdict.value}")
        counters = self._arbiter.counters
        if verdict is CommandOutcome.REJECTED:
            self.get_logger().warning(
                f"rejected command #{counters.rejected} (stamp {stamp / 1e9:.3f} s): {self._arbiter.last_error}",
                throttle_duration_sec=WARN_THROTTLE_S,
            )
        elif verdict is CommandOutcome.STALE:
            expected = self._arbiter.expected_stamp
            self.get_logger().warning(
                f"dropped stale command #{counters.stale}: stamp {stamp / 1e9:.3f} s, waiting for "
                f"{'none' if expected is None else f'{expected / 1e9:.3f} s'}",
                throttle_duration_sec=WARN_THROTTLE_S,
            )
        elif verdict is CommandOutcome.IGNORED:
            self.get_logger().info(
                f"ignoring commands after the emergency stop ({counters.ignored_after_stop} so far)",
                throttle_duration_sec=WARN_THROTTLE_S,
            )
        elif verdict is CommandOutcome.ACCEPTED and self._cfg.lock_step and not self._stopped:
            if (self._sync or self._watch) and self._timeout_timer is not None and self._timeout_timer.is_canceled():
                self._timeout_timer.reset()  # the wait for the prediction is bounded from the first command on
            self._advance_when_synced()

    def _on_prediction(self, msg: JointTrajectory) -> None:
        self._latest_prediction_ns = max(self._latest_prediction_ns, rc.stamp_to_nanoseconds(msg.header.stamp))
        if not self._stopped:
            self._advance_when_synced()

    def _on_heartbeat(self, msg: Header) -> None:
        self._watchdog.heartbeat(rc.stamp_to_seconds(msg.stamp), self._sim.state.time)
        if self._started and self._cfg.lock_step and not self._stopped:
            self._advance_when_synced()  # the step may have waited for the monitor to catch up

    def _on_liveliness(self, event: Any) -> None:
        # Informational: DDS liveliness says when the monitor's process is gone (wall time); the
        # decision is the watchdog's stamp rule, which also sees a stalled judging path.
        if event.not_alive_count_change > 0:
            self._liveliness_lost += 1
            self.get_logger().warning(f"monitor heartbeat writer lost liveliness (#{self._liveliness_lost})")

    def _advance_when_synced(self) -> None:
        """Lock-step: step once the command (and, when syncing, the prediction) for this step is in,
        and the monitor is close enough behind (watchdog gate, ``sim_bridge.failsafe``)."""
        expected = self._arbiter.expected_stamp
        if self._arbiter.pending is None or expected is None:
            return
        if self._sync and self._latest_prediction_ns < expected:
            return
        if self._watch and not self._watchdog.may_advance(self._sim.state.time + self._control_period):
            return
        self._advance(self._arbiter.consume())

    def _on_timeout(self) -> None:
        # Lock-step only: no acceptable command within command_timeout_s of the last state.
        if self._stopped or self._finished:
            return
        if self._arbiter.pending is not None:
            # The command is in but the prediction (or the monitor's heartbeat) is not: a slow or
            # dead world model must not freeze the flight either; fly the policy's command and count
            # it. A monitor still too far behind then trips the watchdog in _advance.
            self._sync_timeouts += 1
            self.get_logger().warning(
                f"no prediction or monitor heartbeat for the step within {self._cfg.command_timeout_s} s "
                f"(sync timeout #{self._sync_timeouts}); stepping without it",
                throttle_duration_sec=WARN_THROTTLE_S,
            )
            self._advance(self._arbiter.consume())
            return
        command = self._arbiter.fallback()
        self.get_logger().warning(
            f"no command for {self._cfg.command_timeout_s} s (timeout #{self._arbiter.counters.timeouts}); "
            f"stepping with {self._cfg.timeout_fallback}",
            throttle_duration_sec=WARN_THROTTLE_S,
        )
        self._advance(command)

    def _on_emergency_stop(self, msg: Bool) -> None:
        if not msg.data:
            if self._stopped:
                self.get_logger().warning("emergency stop released on the topic: ignored, the stop is final")
            return
        self._emergency(ESTOP_REASON)

    def _emergency(self, reason: str) -> None:
        """Ignore commands, hold, then land: the e-stop and every fail-safe of the bridge."""
        if self._stopped:
            return
        self._stopped = True
        self._stop_reason, self._stop_time = reason, self._sim.state.time
        self._arbiter.emergency_stop()
        self._sim.begin_emergency_landing()
        what = "received" if reason == ESTOP_REASON else f"({reason})"
        self.get_logger().warning(
            f"EMERGENCY STOP {what} at sim time {self._sim.state.time:.3f} s: ignoring commands, "
            f"holding position for {self._sim.config.landing_hold_s} s, then landing"
        )
        if self._timeout_timer is not None:
            self._timeout_timer.cancel()
        if self._step_timer is None:
            self._start_stepping_on_timer()  # lock-step: nobody answers for the landing
        self._publish_diagnostics()

    # ------------------------------------------------------------------ stepping
    def _start_stepping_on_timer(self) -> None:
        period = self._control_period / self._cfg.real_time_factor
        self._step_timer = self.create_timer(period, self._on_step_timer)

    def _on_step_timer(self) -> None:
        if self._finished:
            return
        self._advance(self._arbiter.command_at(self._wall_s()))

    def _advance(self, command: np.ndarray) -> None:
        if self._finished:
            return
        state = self._sim.step(command)
        if state.collided:
            self._collisions += 1
            self.get_logger().error(
                f"collision at sim time {state.time:.3f} s, z = {state.position[2]:.3f} m",
                throttle_duration_sec=WARN_THROTTLE_S,
            )
        if self._sim.landed and not self._landed_reported:
            self._landed_reported = True
            self._landed_pub.publish(Bool(data=True))
            how = "after a crash" if self._collisions else "safely"
            self.get_logger().warning(f"landed {how} at sim time {state.time:.3f} s, z = {state.position[2]:.3f} m")
        self._publish_state(state)
        if not self._stopped:
            self._check_failsafes(state)
        if self._stopped and self._sim.landed:
            self._finish("vehicle landed after the emergency stop")
        elif self._cfg.max_steps and state.step >= self._cfg.max_steps:
            self._finish(f"max_steps {self._cfg.max_steps} reached")
        elif self._cfg.lock_step and not self._stopped:
            self._arbiter.expect(rc.stamp_to_nanoseconds(rc.stamp_from_seconds(state.time)))
            if self._timeout_timer is not None and self._arbiter.has_command:
                self._timeout_timer.reset()

    def _check_failsafes(self, state: VehicleState) -> None:
        """After each step: land on command loss or a lapsed monitor heartbeat (while airborne)."""
        airborne = self._sim.airborne
        reason = self._loss.step(self._arbiter.last_was_fallback, airborne)
        if reason is None and self._watch:
            reason = self._watchdog.check(state.time, airborne)
        if reason is not None:
            self.get_logger().error(f"fail-safe: {reason}")
            self._emergency(reason)

    def _finish(self, why: str) -> None:
        self._finished = True
        for timer in (self._step_timer, self._timeout_timer, self._resend_timer):
            if timer is not None:
                timer.cancel()
        self.get_logger().info(f"stopped stepping at step {self._sim.state.step}: {why}")
        self._publish_diagnostics()

    def _wall_s(self) -> float:
        return self._wall.now().nanoseconds / 1e9

    # ------------------------------------------------------------------ publishing
    def _publish_state(self, state: VehicleState) -> None:
        stamp = rc.stamp_from_seconds(state.time)
        self._clock_pub.publish(ClockMsg(clock=stamp))
        self._imu_pub.publish(rc.state_to_imu(state, stamp, self._covariance, self._base_frame))
        self._fault_pub.publish(self._fault_state(state, stamp))
        self._odom_pub.publish(
            rc.state_to_odometry(state, stamp, self._covariance, self._odom_frame, self._base_frame)
        )

    def _fault_state(self, state: VehicleState, stamp: Any) -> DiagnosticArray:
        """Ground truth: a summary status, then one status per scheduled fault."""
        active = self._sim.active_faults
        summary = DiagnosticStatus(
            level=DiagnosticStatus.WARN if active else DiagnosticStatus.OK,
            name="sim/faults",
            message=", ".join(active) if active else "none",
            hardware_id=NODE_NAME,
            values=[
                KeyValue(key="active", value=",".join(active)),
                KeyValue(key="step", value=str(state.step)),
                KeyValue(key="collided", value=str(bool(state.collided)).lower()),
                KeyValue(key="landing_phase", value=self._sim.landing_phase.value),
            ],
        )
        statuses = [summary]
        for fault in self._sim.faults.faults:
            on = fault.name in active
            statuses.append(DiagnosticStatus(
                level=DiagnosticStatus.WARN if on else DiagnosticStatus.OK,
                name=f"sim/fault/{fault.name}",
                message="active" if on else "inactive",
                hardware_id=NODE_NAME,
                values=[
                    KeyValue(key="type", value=fault.type_name),
                    KeyValue(key="start", value=repr(float(fault.start))),
                    KeyValue(key="end", value=repr(float(fault.end))),
                ],
            ))
        msg = DiagnosticArray(status=statuses)
        msg.header.stamp = stamp
        return msg

    def _publish_diagnostics(self) -> None:
        c = self._arbiter.counters
        problems = c.rejected + c.stale + c.timeouts
        level = DiagnosticStatus.WARN if problems or self._stopped or self._collisions else DiagnosticStatus.OK
        values = {f.name: getattr(c, f.name) for f in dataclasses.fields(c)}
        lag = self._watchdog.lag(self._sim.state.time)
        values.update(step=self._sim.state.step, emergency_stop=self._stopped, stop_reason=self._stop_reason,
                      stop_time="" if self._stop_time is None else repr(float(self._stop_time)),  # exact: compared with stamps
                      landing_phase=self._sim.landing_phase.value, require_monitor=self._watch,
                      monitor_heartbeats=self._watchdog.heartbeats,
                      monitor_lag_s="" if lag is None else f"{lag:.6f}", monitor_liveliness_lost=self._liveliness_lost,
                      consecutive_fallback_steps=self._loss.fallback_steps, landed=self._sim.landed,
                      collisions=self._collisions, finished=self._finished,
                      prediction_sync_timeouts=self._sync_timeouts, first_state_resends=self._first_state_resends,
                      mode="lock_step" if self._cfg.lock_step else "real_time")
        status = DiagnosticStatus(
            level=level,
            name=f"{NODE_NAME}: commands",
            message=f"emergency stop: {self._stop_reason}" if self._stopped else (
                "command problems" if problems else "ok"),
            hardware_id=NODE_NAME,
            values=[KeyValue(key=k, value=str(v).lower() if isinstance(v, bool) else str(v))
                    for k, v in values.items()],
        )
        msg = DiagnosticArray(status=[status])
        # Sim time, like every other node of the suite (they run on /clock).
        msg.header.stamp = rc.stamp_from_seconds(self._sim.state.time)
        self._diag_pub.publish(msg)

    def destroy_node(self) -> None:
        self._sim.close()
        super().destroy_node()


def main(args: Optional[list] = None) -> None:
    """Entry point ``sim_bridge``."""
    run_node(SimBridgeNode, NODE_NAME, (ValueError, FaultConfigError, OSError), args)


if __name__ == "__main__":
    from sim_bridge.entry_points import sim_bridge as _entry  # (without the JIT, as the console script)

    _entry()
