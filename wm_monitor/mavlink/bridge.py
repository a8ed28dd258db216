"""The MAVLink bridge's logic (no rclpy): the ``mavlink_bridge`` node is glue around this class.

Per call of the node's timers (time always passed in, integer ns of the node clock):

    poll(now)     received messages -> autopilot HEARTBEAT (link, armed, mode), COMMAND_ACK (ladder,
                  interval requests), EXTENDED_SYS_STATE (landed state), telemetry -> the states to
                  publish (``telemetry.StepAssembler``: one per control step, on the grid)
    tick(now)     our HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) every heartbeat_period_s;
                  MAV_CMD_SET_MESSAGE_INTERVAL for each needed message not seen lately; the
                  monitor watchdog (``sim_bridge.failsafe.MonitorWatchdog``, on the node clock);
                  the e-stop ladder's re-sends and timeouts (``ladder.EstopLadder``); autopilot
                  heartbeat lost -> STALE upstream (said once on the log, and on /diagnostics)
    command(stamp, c, now)  a /command answering one of our states -> SET_ATTITUDE_TARGET (body
                  rates FRD = (p, -q, -r) of the FLU command, normalised thrust, attitude ignored by
                  the type mask; time_boot_ms = the vehicle time of the state it answers). Streamed
                  as the policy answers (every control step, above PX4's 2 Hz offboard minimum);
                  never before the monitor's first heartbeat (the arming check) and never after a stop.
    emergency_stop(reason, now)   the ladder (latched): LAND, ACK, retry, escalate.
    first_state_resend(wall)      before the first setpoint: the newest state again when no new one
                  came for ``first_state_resend_s`` (a lock-step vehicle's start gate)

Safety: once stopped no setpoint is forwarded again (the policy is the suspect); PX4's own offboard
loss fail-safe (COM_OF_LOSS_T, COM_OBL_RC_ACT) is the backstop if LAND never gets through.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from sim_bridge.failsafe import MonitorWatchdog
from wm_monitor.common import frames
from wm_monitor.common.units import NANOSECONDS_PER_SECOND
from wm_monitor.mavlink import link as ml
from wm_monitor.mavlink.ladder import EstopLadder, LadderConfig, LadderEvent, Rung
from wm_monitor.mavlink.telemetry import CLOCK_VEHICLE, CLOCKS, NS_PER_MS, AssembledState, StepAssembler
from wm_monitor.runtime.monitor import LogEvent

mavlink = ml.mavlink
AUTOPILOTS = ("px4", "ardupilot")
COMMAND_SIZE = 4
IGNORE_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
IDENTITY_WXYZ = (1.0, 0.0, 0.0, 0.0)
MICROSECONDS_PER_SECOND = 1_000_000
OK, WARN, ERROR, STALE = 0, 1, 2, 3
"""Diagnostic levels (= MonitorState / DiagnosticStatus values)."""


@dataclass(frozen=True)
class MavlinkBridgeConfig:
    """The bridge's settings (ROS parameters of the same names; descriptions in the node).

    Attributes:
        connection: MAVLink URL (``link`` module docstring).
        source_system, source_component: our ids (1 / 191 = MAV_COMP_ID_ONBOARD_COMPUTER).
        target_system, target_component: the autopilot's ids.
        autopilot: ``px4`` or ``ardupilot`` (which modes offboard / GUIDED and LAND are).
        control_hz: the step grid (the monitor's ``control_hz``).
        pose_source, imu_source: ``telemetry.POSE_SOURCES`` / ``IMU_SOURCES``.
        stream_rate_hz: rate requested for each telemetry message (> control_hz: fresh samples).
        interval_request_period_s: a needed message not seen for this long is requested again.
        heartbeat_period_s: our HEARTBEAT period.
        autopilot_timeout_s: no autopilot HEARTBEAT for this long = link lost (STALE upstream).
        clock_resync_s, clock_drift_ppm, max_pending_steps: ``telemetry.StepAssembler``.
        max_body_rate: largest |rate| forwarded (rad/s); larger commands are rejected, counted.
        command_history: how many recent states a command may answer (older stamps: stale).
        request_offboard: ask for OFFBOARD (PX4) / GUIDED (ArduPilot) once setpoints stream; false:
            the operator switches the mode (the safer default on a real vehicle).
        offboard_after_setpoints: setpoints sent before the mode is requested (PX4 refuses
            OFFBOARD without a setpoint stream).
        require_monitor: arming check + watchdog of the monitor's heartbeat (as the sim bridge).
        monitor_timeout_s: largest heartbeat lag (node-clock s) while armed before the stop.
        tlog_path: write every message in and out to this tlog; empty: none.
        clock: ``system`` or ``vehicle`` (``telemetry.CLOCKS``); with ``vehicle`` the node's time
            (``vehicle_now_ns``) is the newest state's stamp: the ladder, watchdog and heartbeat
            periods run on the simulator's time, which stands still while it waits.
        sync_prediction: hold each setpoint until the world model's prediction of its state was
            seen (``prediction``): a lock-step vehicle then waits for the world model too, as the
            lock-step sim bridge does with ``sync_prediction_topic`` (sim only: it adds latency).
        first_state_resend_s: until the first setpoint goes out, the newest state is published
            again after this many wall s without a new one (``first_state_resend``); 0: never.
            A lock-step vehicle's clock stands at state 0 until a setpoint answers it, and the
            assembler releases each step once: one lost answer to it (a subscriber matched late)
            would hold the vehicle in its start gate for good. A vehicle whose clock runs
            publishes a new state every step, so this never fires there.
    """

    connection: str = "udpin:0.0.0.0:14540"
    source_system: int = 1
    source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 1
    target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    autopilot: str = "px4"
    control_hz: int = 30
    pose_source: str = "odometry"
    imu_source: str = "highres_imu"
    stream_rate_hz: float = 60.0
    interval_request_period_s: float = 2.0
    heartbeat_period_s: float = 1.0
    autopilot_timeout_s: float = 3.0
    clock_resync_s: float = 0.5
    clock_drift_ppm: float = 100.0
    max_pending_steps: int = 4
    max_body_rate: float = math.pi
    command_history: int = 32
    request_offboard: bool = False
    offboard_after_setpoints: int = 10
    require_monitor: bool = True
    monitor_timeout_s: float = 0.5
    tlog_path: str = ""
    clock: str = "system"
    sync_prediction: bool = False
    first_state_resend_s: float = 1.0

    def __post_init__(self) -> None:
        ml.check_url(self.connection)
        if self.clock not in CLOCKS:
            raise ValueError(f"clock: must be one of {', '.join(CLOCKS)}, got {self.clock!r}")
        if self.autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot: must be one of {', '.join(AUTOPILOTS)}, got {self.autopilot!r}")
        for name in ("source_system", "source_component", "target_system", "target_component"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 < value < 256:
                raise ValueError(f"{name}: must be an integer in 1..255, got {value!r}")
        for name in ("control_hz", "max_pending_steps", "command_history", "offboard_after_setpoints"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {value!r}")
        for name in ("stream_rate_hz", "interval_request_period_s", "heartbeat_period_s", "autopilot_timeout_s",
                     "clock_resync_s", "clock_drift_ppm", "max_body_rate", "monitor_timeout_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        for name in ("request_offboard", "require_monitor", "sync_prediction"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: must be a bool, got {getattr(self, name)!r}")
        value = self.first_state_resend_s
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
            raise ValueError(f"first_state_resend_s: must be a finite number >= 0 (0: never), got {value!r}")


@dataclass
class BridgeCounters:
    """Counted for /diagnostics (bad input never raises)."""

    messages: int = 0
    foreign_messages: int = 0
    autopilot_heartbeats: int = 0
    interval_requests: int = 0
    interval_refused: int = 0
    commands_received: int = 0
    setpoints_sent: int = 0
    commands_rejected: int = 0
    commands_stale: int = 0
    commands_duplicate: int = 0
    commands_before_monitor: int = 0
    commands_after_stop: int = 0
    setpoints_held: int = 0
    mode_requests: int = 0
    link_lost: int = 0
    first_state_resends: int = 0


@dataclass
class AutopilotStatus:
    """What the autopilot's HEARTBEAT and EXTENDED_SYS_STATE said last."""

    last_heartbeat_ns: Optional[int] = None
    armed: Optional[bool] = None
    custom_mode: Optional[int] = None
    system_status: Optional[int] = None
    landed_state: Optional[int] = None
    lost: bool = False


@dataclass(frozen=True)
class DiagnosticReport:
    name: str
    level: int
    message: str
    values: List[Tuple[str, Any]] = field(default_factory=list)


class MavlinkBridgeCore:
    """See the module docstring. ``link``: a ``ml.Link`` (opened from ``config.connection`` if None)."""

    def __init__(self, config: MavlinkBridgeConfig, ladder: LadderConfig, link: Optional[ml.Link] = None) -> None:
        self.config = config
        self.link = link if link is not None else ml.Link(config.connection, config.source_system,
                                                          config.source_component, config.tlog_path or None)
        self.assembler = StepAssembler(config.control_hz, config.pose_source, config.imu_source,
                                       config.clock_resync_s, config.clock_drift_ppm, config.max_pending_steps)
        self.ladder = EstopLadder(ladder)
        self.watchdog = MonitorWatchdog(config.monitor_timeout_s)
        self.counters = BridgeCounters()
        self.autopilot = AutopilotStatus()
        self._interval_ids = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
                              for name in self.assembler.messages + ("EXTENDED_SYS_STATE",)}
        self._last_seen_ns: Dict[str, int] = {}
        self._last_request_ns: Dict[str, int] = {}
        self._next_heartbeat_ns: Optional[int] = None
        self._recent: Dict[int, int] = {}  # published stamp -> vehicle time (ns) of its pose sample
        self._newest_command_stamp: Optional[int] = None
        self._newest_command: Optional[np.ndarray] = None
        self._resend_mark: Optional[Tuple[int, int]] = None  # (stamp, wall ns it was published or re-sent)
        self._last_state: Optional[AssembledState] = None
        self._last_mode_request_ns: Optional[int] = None
        self._held: Optional[Tuple[int, int, np.ndarray]] = None  # sync_prediction: stamp, vehicle ns, command
        self._newest_prediction: Optional[int] = None
        self.stop_reason = ""

    # ------------------------------------------------------------------ receive
    def poll(self, now_ns: int) -> Tuple[List[AssembledState], List[LogEvent]]:
        """Every message waiting -> the states to publish (in step order) and what to log."""
        states: List[AssembledState] = []
        events: List[LogEvent] = []
        for msg in self.link.receive():
            self.counters.messages += 1
            if msg.get_srcSystem() != self.config.target_system:
                self.counters.foreign_messages += 1
                continue
            kind = msg.get_type()
            self._last_seen_ns[kind] = now_ns
            if kind == "HEARTBEAT":
                if msg.get_srcComponent() == self.config.target_component:
                    events += self._on_heartbeat(msg, now_ns)
            elif kind == "COMMAND_ACK":
                events += self._on_ack(msg, now_ns)
            elif kind == "EXTENDED_SYS_STATE":
                self.autopilot.landed_state = int(msg.landed_state)
            else:
                vehicle_clock = self.config.clock == CLOCK_VEHICLE
                state = self.assembler.add_message(msg, None if vehicle_clock else now_ns)
                if state is not None:
                    states.append(state)
                    self._remember(state)
        if states:
            events += self._ladder_events(self.ladder.observe(
                float(states[-1].odometry.position[2]), self.autopilot.landed_state, self.autopilot.armed,
                now_ns / NANOSECONDS_PER_SECOND).events)
        return states, events

    @property
    def vehicle_now_ns(self) -> int:
        """``clock: vehicle``: the node's time, the newest state's stamp (0 before the first)."""
        return 0 if self._last_state is None else self._last_state.stamp_ns

    def _remember(self, state: AssembledState) -> None:
        self._last_state = state
        self._recent[state.stamp_ns] = state.vehicle_pose_ns
        while len(self._recent) > self.config.command_history:
            del self._recent[min(self._recent)]

    def _on_heartbeat(self, msg: Any, now_ns: int) -> List[LogEvent]:
        a = self.autopilot
        self.counters.autopilot_heartbeats += 1
        events = []
        if a.lost or a.last_heartbeat_ns is None:
            self._last_request_ns.clear()  # (re)connected: ask for the streams at once
        if a.lost:
            events.append(LogEvent("warning", "link", "autopilot heartbeat back: link restored"))
        a.lost = False
        a.last_heartbeat_ns = now_ns
        a.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        a.custom_mode = int(msg.custom_mode)
        a.system_status = int(msg.system_status)
        return events

    def _on_ack(self, msg: Any, now_ns: int) -> List[LogEvent]:
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if msg.result != mavlink.MAV_RESULT_ACCEPTED:
                self.counters.interval_refused += 1
            return []
        return self._ladder_events(self.ladder.on_ack(int(msg.command), int(msg.result),
                                                      now_ns / NANOSECONDS_PER_SECOND).events)

    # ------------------------------------------------------------------ periodic
    def tick(self, now_ns: int) -> List[LogEvent]:
        """Heartbeat, stream requests, watchdog, ladder, link-loss check."""
        cfg, events = self.config, []
        now_s = now_ns / NANOSECONDS_PER_SECOND
        if self._next_heartbeat_ns is None or now_ns >= self._next_heartbeat_ns:
            self.link.send(self.link.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_EMERGENCY if self.ladder.triggered else mavlink.MAV_STATE_ACTIVE))
            self._next_heartbeat_ns = now_ns + int(cfg.heartbeat_period_s * NANOSECONDS_PER_SECOND)
        period_ns = int(cfg.interval_request_period_s * NANOSECONDS_PER_SECOND)
        interval_us = int(round(MICROSECONDS_PER_SECOND / cfg.stream_rate_hz))
        link_up = self.autopilot.last_heartbeat_ns is not None and not self.autopilot.lost
        for name, msg_id in self._interval_ids.items():
            if not link_up:
                break  # nobody to ask yet (a udpin link cannot even send before the vehicle spoke)
            seen, asked = self._last_seen_ns.get(name), self._last_request_ns.get(name)
            stale = seen is None or now_ns - seen > period_ns
            if asked is None or (stale and now_ns - asked >= period_ns):  # once per connection, then when silent
                self._command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(msg_id), float(interval_us))
                self._last_request_ns[name] = now_ns
                self.counters.interval_requests += 1
        a = self.autopilot
        if (a.last_heartbeat_ns is not None and not a.lost
                and now_ns - a.last_heartbeat_ns > cfg.autopilot_timeout_s * NANOSECONDS_PER_SECOND):
            a.lost = True
            self.counters.link_lost += 1
            events.append(LogEvent("error", "link", f"autopilot heartbeat lost: none for {cfg.autopilot_timeout_s:g} s "
                                                    "(STALE upstream: no vehicle state)"))
        if cfg.require_monitor and not self.ladder.triggered:
            reason = self.watchdog.check(now_s, self._airborne())
            if reason is not None:
                events.append(LogEvent("error", "failsafe", f"fail-safe: {reason}"))
                events += self.emergency_stop(reason, now_ns)
        out = self.ladder.poll(now_s)
        events += self._ladder_events(out.events)
        if out.send is not None:
            self._command_long(out.send.command, out.send.confirmation, out.send.param1)
        return events

    def _airborne(self) -> bool:
        """What the watchdog guards: the policy has flown (setpoints went out; before that the arming
        check holds them back and the vehicle is the pilot's), armed and not known to be on the ground."""
        a = self.autopilot
        return (self.counters.setpoints_sent > 0 and bool(a.armed)
                and a.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND)

    def first_state_resend(self, wall_ns: int) -> Optional[AssembledState]:
        """The newest state, to publish again, when no setpoint has gone out yet, the link is up and
        no new state came for ``first_state_resend_s`` of wall time (``wall_ns``: a monotonic wall
        clock, since a lock-step vehicle's own clock stands still here); else None. Call it often
        (every tick): a new stamp starts the wait when this first sees it."""
        cfg, state = self.config, self._last_state
        if (not cfg.first_state_resend_s or state is None or self.counters.setpoints_sent
                or self.ladder.triggered or self.autopilot.lost):
            return None
        if self._resend_mark is None or self._resend_mark[0] != state.stamp_ns:
            self._resend_mark = (state.stamp_ns, int(wall_ns))
            return None
        if wall_ns - self._resend_mark[1] < cfg.first_state_resend_s * NANOSECONDS_PER_SECOND:
            return None
        self._resend_mark = (state.stamp_ns, int(wall_ns))
        self.counters.first_state_resends += 1
        return state

    # ------------------------------------------------------------------ inputs from ROS
    def monitor_heartbeat(self, stamp_ns: int, now_ns: int) -> None:
        """The monitor judged the state stamped ``stamp_ns`` (``/monitor/heartbeat``)."""
        self.watchdog.heartbeat(stamp_ns / NANOSECONDS_PER_SECOND, now_ns / NANOSECONDS_PER_SECOND)

    def command(self, stamp_ns: int, command: np.ndarray, now_ns: int) -> str:
        """A /command answering our state ``stamp_ns``: forwarded as SET_ATTITUDE_TARGET, or why not
        (``rejected: ...``, ``stale``, ``duplicate``, ``stopped``, ``no monitor yet``, ``held for the
        prediction``); counted either way. ``duplicate``: the same command again for the state
        answered last (the answer to a re-sent state); a different one for it is ``stale``."""
        c = self.counters
        c.commands_received += 1
        if self.ladder.triggered:
            c.commands_after_stop += 1
            return "stopped"
        if self.config.require_monitor and not self.watchdog.ready:
            c.commands_before_monitor += 1
            return "no monitor yet"
        problem = self._command_problem(command)
        if problem:
            c.commands_rejected += 1
            return f"rejected: {problem}"
        vehicle_ns = self._recent.get(int(stamp_ns))
        if (vehicle_ns is not None and stamp_ns == self._newest_command_stamp
                and np.array_equal(np.asarray(command, dtype=np.float64), self._newest_command)):
            c.commands_duplicate += 1  # the answer to a re-sent state (first_state_resend): already taken
            return "duplicate"
        if vehicle_ns is None or (self._newest_command_stamp is not None and stamp_ns <= self._newest_command_stamp):
            c.commands_stale += 1
            return "stale"
        self._newest_command_stamp = int(stamp_ns)
        self._newest_command = np.asarray(command, dtype=np.float64).copy()
        if self.config.sync_prediction and (self._newest_prediction is None or self._newest_prediction < stamp_ns):
            self._held = (int(stamp_ns), int(vehicle_ns), np.asarray(command, dtype=np.float64))
            c.setpoints_held += 1
            return "held for the prediction"
        self._send_setpoint(vehicle_ns, command, now_ns)
        return "sent"

    def prediction(self, stamp_ns: int, now_ns: int) -> str:
        """``sync_prediction``: the world model predicted from the state ``stamp_ns``; a held
        setpoint answering it (or an older state) goes out now. Returns "sent" or ""."""
        if self._newest_prediction is None or stamp_ns > self._newest_prediction:
            self._newest_prediction = int(stamp_ns)
        held = self._held
        if held is None or held[0] > self._newest_prediction:
            return ""
        self._held = None
        if self.ladder.triggered:
            self.counters.commands_after_stop += 1
            return ""
        self._send_setpoint(held[1], held[2], now_ns)
        return "sent"

    def _send_setpoint(self, vehicle_ns: int, command: np.ndarray, now_ns: int) -> None:
        c = self.counters
        rates_frd = frames.flu_to_frd(command[:3])
        self.link.send(self.link.mav.set_attitude_target_encode(
            int(vehicle_ns // NS_PER_MS) & 0xFFFFFFFF, self.config.target_system, self.config.target_component,
            IGNORE_ATTITUDE, IDENTITY_WXYZ, float(rates_frd[0]), float(rates_frd[1]), float(rates_frd[2]),
            float(command[3])))
        if c.setpoints_sent == 0:  # the policy takes over: unwatched time counts from here
            self.watchdog.flight_started(now_ns / NANOSECONDS_PER_SECOND)
        c.setpoints_sent += 1
        self._maybe_request_offboard(now_ns)

    def _command_problem(self, command: np.ndarray) -> str:
        arr = np.asarray(command, dtype=np.float64)
        if arr.shape != (COMMAND_SIZE,):
            return f"must have 4 elements, got shape {arr.shape}"
        if not np.all(np.isfinite(arr)):
            return f"non-finite element in {arr.tolist()}"
        if np.any(np.abs(arr[:3]) > self.config.max_body_rate):
            return f"body rate beyond +-{self.config.max_body_rate:g} rad/s: {arr[:3].tolist()}"
        if not 0.0 <= arr[3] <= 1.0:
            return f"thrust {arr[3]} outside [0, 1]"
        return ""

    def _maybe_request_offboard(self, now_ns: int) -> None:
        cfg = self.config
        if not cfg.request_offboard or self.counters.setpoints_sent < cfg.offboard_after_setpoints or self.in_offboard:
            return
        period_ns = int(cfg.interval_request_period_s * NANOSECONDS_PER_SECOND)
        if self._last_mode_request_ns is not None and now_ns - self._last_mode_request_ns < period_ns:
            return
        self._last_mode_request_ns = now_ns
        self.counters.mode_requests += 1
        base = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if cfg.autopilot == "px4":
            self._command_long(mavlink.MAV_CMD_DO_SET_MODE, 0, base, float(ml.PX4_MAIN_MODE_OFFBOARD))
        else:
            self._command_long(mavlink.MAV_CMD_DO_SET_MODE, 0, base, float(ml.ARDUPILOT_COPTER_GUIDED))

    @property
    def in_offboard(self) -> bool:
        """The autopilot's heartbeat says OFFBOARD (PX4) / GUIDED (ArduPilot copter)."""
        mode = self.autopilot.custom_mode
        if mode is None:
            return False
        if self.config.autopilot == "px4":
            return ml.px4_main_mode(mode) == ml.PX4_MAIN_MODE_OFFBOARD
        return mode == ml.ARDUPILOT_COPTER_GUIDED

    def emergency_stop(self, reason: str, now_ns: int) -> List[LogEvent]:
        """Start the ladder (latched); later calls do nothing."""
        if self.ladder.triggered:
            return []
        self.stop_reason = reason
        out = self.ladder.trigger(reason, now_ns / NANOSECONDS_PER_SECOND)
        if out.send is not None:
            self._command_long(out.send.command, out.send.confirmation, out.send.param1)
        return self._ladder_events(out.events)

    # ------------------------------------------------------------------ helpers
    def _command_long(self, command: int, confirmation: int, p1: float = 0.0, p2: float = 0.0) -> None:
        cfg = self.config
        self.link.send(self.link.mav.command_long_encode(cfg.target_system, cfg.target_component, command,
                                                         confirmation, p1, p2, 0.0, 0.0, 0.0, 0.0, 0.0))

    @staticmethod
    def _ladder_events(events: List[LadderEvent]) -> List[LogEvent]:
        return [LogEvent("error" if e.error else "warning", f"ladder.{e.rung.value}", f"e-stop ladder: {e.text}")
                for e in events]

    def diagnostics(self, now_ns: int) -> List[DiagnosticReport]:
        """Two statuses: the link (STALE when the autopilot is lost or silent) and the e-stop ladder."""
        a, cfg = self.autopilot, self.config
        if a.last_heartbeat_ns is None:
            level, message = STALE, "no autopilot heartbeat yet (STALE upstream)"
        elif a.lost:
            level, message = STALE, f"autopilot heartbeat lost for > {cfg.autopilot_timeout_s:g} s (STALE upstream)"
        elif self._last_state is None:
            level, message = STALE, "autopilot alive, no vehicle state yet (telemetry streams requested)"
        else:
            level, message = OK, "ok"
        age = None if a.last_heartbeat_ns is None else (now_ns - a.last_heartbeat_ns) / NANOSECONDS_PER_SECOND
        lag = self.watchdog.lag(now_ns / NANOSECONDS_PER_SECOND)
        values: List[Tuple[str, Any]] = [
            ("connection", cfg.connection), ("autopilot", cfg.autopilot),
            ("autopilot_heartbeat_age_s", age), ("armed", a.armed), ("custom_mode", a.custom_mode),
            ("in_offboard", self.in_offboard), ("landed_state", a.landed_state),
            ("last_step", self.assembler.last_step), ("link_received", self.link.received),
            ("link_sent", self.link.sent), ("bad_packets", self.link.bad_packets),
            ("require_monitor", cfg.require_monitor), ("monitor_heartbeats", self.watchdog.heartbeats),
            ("monitor_lag_s", lag),
            # the newest state's stamp and the vehicle time of its pose sample: how a stamp maps
            # to the autopilot's clock (its logs, its fault or event times), in exact integers
            ("last_state_stamp_ns", None if self._last_state is None else self._last_state.stamp_ns),
            ("last_state_vehicle_ns", None if self._last_state is None else self._last_state.vehicle_pose_ns)]
        values += [(f.name, getattr(self.counters, f.name)) for f in fields(self.counters)]
        values += [(f"telemetry.{f.name}", getattr(self.assembler.counters, f.name))
                   for f in fields(self.assembler.counters)]
        if self.assembler.last_problem:
            values.append(("telemetry.last_problem", self.assembler.last_problem))
        link = DiagnosticReport("mavlink_bridge: link", level, message, values)
        ladder = self.ladder
        if not ladder.triggered:
            stop_level, stop_message = OK, "armed for an emergency stop" if not cfg.require_monitor or \
                self.watchdog.ready else "waiting for the monitor's heartbeat (no setpoints forwarded)"
        else:
            stop_level = ERROR if ladder.failed or ladder.rung is Rung.TERMINATED else WARN
            stop_message = f"emergency stop ({self.stop_reason}): {ladder.rung.value}"
        last = ladder.history[-1].text if ladder.history else ""
        stop = DiagnosticReport("mavlink_bridge: emergency stop", stop_level, stop_message, [
            ("rung", ladder.rung.value), ("stop_reason", self.stop_reason), ("last_event", last),
            ("commands_sent", ladder.sends), ("acks", ladder.acks),
            ("allow_termination", ladder.config.allow_termination), ("events", len(ladder.history))])
        return [link, stop]

    def close(self) -> None:
        self.link.close()


__all__ = ["AUTOPILOTS", "AutopilotStatus", "BridgeCounters", "DiagnosticReport", "MavlinkBridgeConfig",
           "MavlinkBridgeCore"]
