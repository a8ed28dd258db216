"""``sim_vehicle``: the PyFlyt quadcopter behind a MAVLink endpoint that behaves like PX4 for the
subset the suite uses (no rclpy: a vehicle, not a ROS node).

    sim_vehicle --config config/sim_vehicle.yaml --connection udpout:127.0.0.1:14540 --faults config/faults/push_paper.yaml

What it does, PX4-like:
- HEARTBEAT at 1 Hz of wall time (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, armed, PX4 custom_mode of
  the mode: AUTO.LOITER (hold) at start, OFFBOARD, AUTO.LAND); disarmed once landed.
- Streams on the vehicle's clock (= sim time since start: time_boot_ms / time_usec), each at its
  interval, emitted at the control steps (so at most ``control_hz``): ATTITUDE_QUATERNION,
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT (flat earth around ``home_*``), EXTENDED_SYS_STATE by
  default; ODOMETRY, HIGHRES_IMU when requested (MAV_CMD_SET_MESSAGE_INTERVAL, ACKed; -1 disables,
  0 is the default rate). Frames NED / FRD (``wm_monitor.common.frames``), MAVLink's float32.
  SCALED_IMU and RAW_IMU as ArduPilot fills them (int16 milli-g and mrad/s, rounded; RAW_IMU on
  time_usec), so the bridge's ArduPilot IMU sources can be flown too.
- SET_ATTITUDE_TARGET with the attitude ignored (type mask bit 7): body rates FRD + thrust, flown
  in OFFBOARD. MAV_CMD_DO_SET_MODE to OFFBOARD is refused (DENIED) without a setpoint stream, as PX4
  does. Offboard loss (no setpoint for ``offboard_loss_timeout_s``, PX4's COM_OF_LOSS_T) -> AUTO.LAND
  (COM_OBL_RC_ACT = Land): the sim's hold-then-descend landing.
- MAV_CMD_NAV_LAND -> ACCEPTED, AUTO.LAND; MAV_CMD_DO_FLIGHTTERMINATION (param1 > 0.5) -> ACCEPTED,
  motors off. Any other command: UNSUPPORTED. ``deny_commands`` / ``ignore_commands`` /
  ``fake_accept_commands`` (MAV_CMD names) make it refuse, stay silent, or accept and do nothing
  (the e-stop ladder's tests).
- Faults: the sim bridge's fault schedule files (``--faults``); a fault onset is printed.
- ``lock_step`` (a sim option, not a PX4 behaviour; ``run_lock_step``): the flight of the lock-step
  sim bridge, through MAVLink. (1) Start gate: the vehicle's clock stands at 0 (state 0, hovering at
  the start position) until a companion takes it into OFFBOARD, which PX4 grants once setpoints
  stream: the bridge answers state 0 and asks (``request_offboard``). Meanwhile state 0 goes out
  once per control period on every enabled stream, so a bridge that connects or asks for a stream
  late still gets it. (2) Then the steps are paced on the system clock, step k due at anchor +
  k / control_hz (anchor: the first emission of state 0 after the last stream change), and each
  step waits (up to ``lock_step_timeout_s`` of wall time) for the setpoint answering the newest state
  (its time_boot_ms = that state's). A late answer delays that step; the later ones catch up, so sim
  time stays on the wall clock, as the bridge's stamps (vehicle time + the least delay) and its
  monitor watchdog need. Emissions happen a quarter period before whole periods of the system
  clock: a bridge on the same machine receives each sample within a quarter period of the grid
  point its step rounds to, whatever its receive jitter below that. In LAND the steps keep the pace
  and wait for nothing (no setpoints come after a stop).
- ``tlog_path``: every message in and out (``wm_monitor.mavlink.link.TlogWriter``).
"""
from __future__ import annotations

import argparse
import math
import select
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import yaml

from sim_bridge.faults import FaultConfigError, FaultSchedule
from sim_bridge.quadcopter import QuadcopterSim, SimConfig, VehicleState
from wm_monitor.common import frames
from wm_monitor.common.geometry import rotation_matrix
from wm_monitor.common.strict_config import strict_dataclass
from wm_monitor.mavlink import link as ml
from wm_monitor.mavlink.telemetry import MILLI, STANDARD_GRAVITY

mavlink = ml.mavlink
EARTH_RADIUS_M = 6_378_137.0
"""WGS-84 equatorial radius: GLOBAL_POSITION_INT around the home point (flat earth, a few m)."""
MM_PER_M, CM_PER_M, CDEG_PER_DEG = 1000.0, 100.0, 100.0
DEG_E7 = 1e7
US_PER_S, MS_PER_S = 1_000_000, 1000
FULL_CIRCLE_DEG = 360.0
IMU_FIELDS_ACC_GYRO = 0b111111
"""HIGHRES_IMU fields_updated: x/y/z acceleration and x/y/z gyro."""
TERMINATE_THRESHOLD = 0.5
HOLD_THRUST_PER_M = 0.1
"""AUTO.LOITER stand-in: normalised thrust added per m below the hold altitude (zero body rates keep
it level; PyFlyt's open-loop hover thrust alone sinks by ~0.1 m/s)."""
HOLD_THRUST_PER_M_S = 0.05
"""... and per m/s of climb rate taken off (damping)."""
LOCK_STEP_PHASE = 0.25
"""Lock-step: emissions this fraction of a control period before a whole period of the system clock."""
IDLE_WAIT_S = 0.002
"""Longest wait for input between two due events (keeps latency below a control period)."""
DEFAULT_STREAMS = ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE")
PRODUCIBLE = DEFAULT_STREAMS + ("ODOMETRY", "HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")



class Mode:
    HOLD = ml.px4_custom_mode(ml.PX4_MAIN_MODE_AUTO, ml.PX4_SUB_MODE_AUTO_LOITER)
    OFFBOARD = ml.px4_custom_mode(ml.PX4_MAIN_MODE_OFFBOARD)
    LAND = ml.px4_custom_mode(ml.PX4_MAIN_MODE_AUTO, ml.PX4_SUB_MODE_AUTO_LAND)
    NAMES = {HOLD: "AUTO.LOITER", OFFBOARD: "OFFBOARD", LAND: "AUTO.LAND"}


@dataclass(frozen=True)
class SimVehicleConfig:
    """The vehicle's settings (``vehicle:`` of config/sim_vehicle.yaml; the physics: ``sim:``).

    Attributes:
        connection: MAVLink URL (``udpout:`` to the companion's port, as PX4 SITL sends to 14540).
        system_id, component_id: the vehicle's ids.
        real_time_factor: sim s per wall s.
        lock_step, lock_step_timeout_s: see the module docstring.
        offboard_loss_timeout_s: PX4's COM_OF_LOSS_T.
        default_stream_hz: rate of the default streams; heartbeat_period_s: HEARTBEAT (wall s).
        home_lat_deg, home_lon_deg, home_alt_m: GLOBAL_POSITION_INT origin (PX4 SITL's default).
        fault_schedule_file: fault YAML (as the sim bridge); empty: none.
        max_duration_s: stop after this much sim time; 0: run until interrupted.
        tlog_path: tlog of the link; empty: none.
        deny_commands, ignore_commands, fake_accept_commands: MAV_CMD names (see the docstring).
    """

    connection: str = "udpout:127.0.0.1:14540"
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    real_time_factor: float = 1.0
    lock_step: bool = False
    lock_step_timeout_s: float = 0.5
    offboard_loss_timeout_s: float = 1.0
    default_stream_hz: float = 10.0
    heartbeat_period_s: float = 1.0
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    fault_schedule_file: str = ""
    max_duration_s: float = 0.0
    tlog_path: str = ""
    deny_commands: List[str] = field(default_factory=list)
    ignore_commands: List[str] = field(default_factory=list)
    fake_accept_commands: List[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        ml.check_url(self.connection)
        for name in ("real_time_factor", "lock_step_timeout_s", "offboard_loss_timeout_s", "default_stream_hz",
                     "heartbeat_period_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise ValueError(f"vehicle.{name}: must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.max_duration_s) and self.max_duration_s >= 0):
            raise ValueError(f"vehicle.max_duration_s: must be >= 0, got {self.max_duration_s!r}")
        for name in ("deny_commands", "ignore_commands", "fake_accept_commands"):
            for command in getattr(self, name):
                if not hasattr(mavlink, str(command)):
                    raise ValueError(f"vehicle.{name}: {command!r} is not a MAV_CMD name")

    def command_ids(self, name: str) -> frozenset:
        return frozenset(getattr(mavlink, c) for c in getattr(self, name))


def load_config(path: Optional[str]) -> Tuple[SimVehicleConfig, SimConfig]:
    """``vehicle:`` and ``sim:`` sections of a YAML file (both optional; unknown keys rejected)."""
    data: Dict[str, Any] = {}
    if path:
        with open(path) as handle:
            data = yaml.safe_load(handle) or {}
    unknown = set(data) - {"vehicle", "sim"}
    if unknown:
        raise ValueError(f"{path}: unknown section(s) {sorted(unknown)} (expected vehicle, sim)")
    vehicle = strict_dataclass(SimVehicleConfig, data.get("vehicle") or {}, "vehicle")
    sim_data = {k: tuple(v) if isinstance(v, list) else v for k, v in (data.get("sim") or {}).items()}
    return vehicle, strict_dataclass(SimConfig, sim_data, "sim")


@dataclass
class VehicleCounters:
    steps: int = 0
    setpoints: int = 0
    setpoints_rejected: int = 0
    lock_step_timeouts: int = 0
    commands: int = 0
    offboard_losses: int = 0
    gate_emissions: int = 0


class SimVehicle:
    """The sim behind a MAVLink link. ``run()`` loops in real time; ``service(now)`` and ``step()``
    are its parts (tests drive them directly)."""

    def __init__(self, config: SimVehicleConfig, sim_config: SimConfig, faults: Optional[FaultSchedule] = None,
                 log=print) -> None:
        self.config = config
        if faults is None and config.fault_schedule_file:
            faults = FaultSchedule.from_yaml(config.fault_schedule_file)
        self.sim = QuadcopterSim(sim_config, faults)
        self.link = ml.Link(config.connection, config.system_id, config.component_id, config.tlog_path or None)
        self.log = log
        self.counters = VehicleCounters()
        self.mode = Mode.HOLD
        self.armed = True
        self.terminated = False
        self._hover = np.array([0.0, 0.0, 0.0, self.sim.hover_thrust])
        self._setpoint: Optional[np.ndarray] = None
        self._setpoint_sim_s: Optional[float] = None
        self._setpoint_ms: Optional[int] = None
        default = 1.0 / config.default_stream_hz
        self.intervals: Dict[str, Optional[float]] = {name: (default if name in DEFAULT_STREAMS else None)
                                                      for name in PRODUCIBLE}
        self._next_due: Dict[str, float] = {}
        self.stream_changes = 0
        """Accepted MAV_CMD_SET_MESSAGE_INTERVAL requests (the lock-step anchor follows them)."""
        self._next_heartbeat_wall: Optional[float] = None
        self._deny = config.command_ids("deny_commands")
        self._ignore = config.command_ids("ignore_commands")
        self._fake = config.command_ids("fake_accept_commands")
        self._faults_seen: set = set()
        self._hold_altitude = float(self.sim.state.position[2])
        self._emit_telemetry(self.sim.state)

    # ------------------------------------------------------------------ time
    @property
    def sim_time(self) -> float:
        return self.sim.state.time

    @staticmethod
    def pose_ms(t: float) -> int:
        """time_boot_ms a setpoint answering the state of sim time ``t`` carries (the bridge sends the
        ODOMETRY sample's time_usec // 1000)."""
        return int(round(t * US_PER_S)) // MS_PER_S

    # ------------------------------------------------------------------ input
    def service(self, wall_s: float) -> None:
        """Handle what arrived; heartbeat when due."""
        for msg in self.link.receive():
            kind = msg.get_type()
            if kind == "SET_ATTITUDE_TARGET":
                self._on_setpoint(msg)
            elif kind in ("COMMAND_LONG", "COMMAND_INT"):  # the same fields for what is handled here
                self._on_command(msg)
        if self._next_heartbeat_wall is None or wall_s >= self._next_heartbeat_wall:
            self._heartbeat()
            self._next_heartbeat_wall = wall_s + self.config.heartbeat_period_s

    def _for_us(self, msg: Any) -> bool:
        return msg.target_system in (0, self.config.system_id) and msg.target_component in (0, self.config.component_id)

    def _on_setpoint(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        if not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            self.counters.setpoints_rejected += 1  # only rate setpoints are flown here
            return
        rates = frames.frd_to_flu([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
        try:
            command = self.sim.validate_command([*rates, msg.thrust])
        except ValueError:
            self.counters.setpoints_rejected += 1
            return
        self.counters.setpoints += 1
        self._setpoint, self._setpoint_sim_s, self._setpoint_ms = command, self.sim_time, int(msg.time_boot_ms)

    def _ack(self, command: int, result: int) -> None:
        self.link.send(self.link.mav.command_ack_encode(command, result, 0, 0, 0, 0))

    def _on_command(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        self.counters.commands += 1
        cmd = int(msg.command)
        if cmd in self._ignore:
            return
        if cmd in self._deny:
            self._ack(cmd, mavlink.MAV_RESULT_DENIED)
            return
        if cmd in self._fake:
            self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED)
            return
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(cmd, self._set_interval(int(msg.param1), float(msg.param2)))
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            self._land("MAV_CMD_NAV_LAND")
            self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED)
        elif cmd == mavlink.MAV_CMD_DO_FLIGHTTERMINATION and msg.param1 > TERMINATE_THRESHOLD:
            self.terminated = True
            self.sim.terminate()
            self.log(f"[{self.sim_time:7.3f} s] FLIGHT TERMINATION: motors off")
            self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            self._ack(cmd, self._set_mode(int(msg.param2), int(msg.param3)))
        else:
            self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED)

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        entry = mavlink.mavlink_map.get(msg_id)
        name = None if entry is None else entry.msgname
        if name not in self.intervals:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if interval_us < 0:
            self.intervals[name] = None
        elif interval_us == 0:
            self.intervals[name] = 1.0 / self.config.default_stream_hz
        else:
            self.intervals[name] = interval_us / US_PER_S
        self._next_due.pop(name, None)
        self.stream_changes += 1
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode(self, main_mode: int, sub_mode: int) -> int:
        wanted = ml.px4_custom_mode(main_mode, sub_mode)
        if wanted == Mode.OFFBOARD:
            if self.mode == Mode.LAND or self.terminated or not self._setpoint_fresh():
                return mavlink.MAV_RESULT_DENIED  # PX4: no offboard without a setpoint stream
            self._set(Mode.OFFBOARD)
            return mavlink.MAV_RESULT_ACCEPTED
        if wanted == Mode.LAND:
            self._land("MAV_CMD_DO_SET_MODE AUTO.LAND")
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _set(self, mode: int) -> None:
        if mode != self.mode:
            self.mode = mode
            self.log(f"[{self.sim_time:7.3f} s] mode {Mode.NAMES[mode]}")

    def _land(self, why: str) -> None:
        if self.mode != Mode.LAND:
            self.log(f"[{self.sim_time:7.3f} s] landing ({why})")
        self._set(Mode.LAND)
        self.sim.begin_emergency_landing()

    def _setpoint_fresh(self) -> bool:
        return self._setpoint_sim_s is not None and \
            self.sim_time - self._setpoint_sim_s <= self.config.offboard_loss_timeout_s

    # ------------------------------------------------------------------ stepping
    def ready_to_step(self) -> bool:
        """Lock-step in OFFBOARD: the setpoint answering the newest state has arrived."""
        if not (self.config.lock_step and self.mode == Mode.OFFBOARD):
            return True
        return self._setpoint_ms == self.pose_ms(self.sim_time)

    def step(self) -> VehicleState:
        """One control step with the command the mode says."""
        if self.mode == Mode.OFFBOARD and not self._setpoint_fresh():
            self.counters.offboard_losses += 1
            self.log(f"[{self.sim_time:7.3f} s] offboard setpoint stream lost for > "
                     f"{self.config.offboard_loss_timeout_s:g} s (COM_OF_LOSS_T): landing")
            self._land("offboard loss")
        if self.terminated:
            command = np.zeros(4)
        elif self.mode == Mode.OFFBOARD:
            command = self._setpoint
        elif self.mode == Mode.HOLD:
            command = self._hold_command()
        else:
            command = self._hover  # the landing ignores it
        state = self.sim.step(command)
        self.counters.steps += 1
        if self.sim.landed and self.armed:
            self.armed = False
            self.log(f"[{state.time:7.3f} s] landed, disarmed")
        for name in self.sim.active_faults:
            if name not in self._faults_seen:
                self._faults_seen.add(name)
                self.log(f"[{state.time:7.3f} s] fault {name} began (step {state.step})")
        self._emit_telemetry(state)
        return state

    def _hold_command(self) -> np.ndarray:
        """Hold altitude (the start height) with zero body rates: a P-D on height around hover thrust."""
        s = self.sim.state
        thrust = self.sim.hover_thrust + HOLD_THRUST_PER_M * (self._hold_altitude - s.position[2]) \
            - HOLD_THRUST_PER_M_S * s.linear_velocity[2]
        return np.array([0.0, 0.0, 0.0, float(np.clip(thrust, 0.0, 1.0))])

    # ------------------------------------------------------------------ output
    def _heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        self.link.send(self.link.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                      base, self.mode, status))

    def landed_state(self) -> int:
        if not self.armed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        return mavlink.MAV_LANDED_STATE_LANDING if self.mode == Mode.LAND else mavlink.MAV_LANDED_STATE_IN_AIR

    def _emit_telemetry(self, state: VehicleState) -> None:
        t = state.time
        for name, interval in self.intervals.items():
            if interval is None:
                continue
            due = self._next_due.get(name, t)
            if t + 1e-9 < due:
                continue
            self._next_due[name] = max(due + interval, t)
            self.link.send(self._message(name, state))

    def _message(self, name: str, s: VehicleState) -> Any:
        mav = self.link.mav
        usec, boot_ms = int(round(s.time * US_PER_S)), self.pose_ms(s.time)
        q_wxyz = frames.xyzw_to_wxyz(frames.attitude_enu_flu_to_ned_frd(s.orientation))
        pos_ned = frames.enu_to_ned(s.position)
        vel_ned = frames.enu_to_ned(s.linear_velocity)
        rates_frd = frames.flu_to_frd(s.angular_velocity)
        if name == "ODOMETRY":
            vel_body = frames.flu_to_frd(rotation_matrix(s.orientation).T @ s.linear_velocity)
            unknown = [math.nan] + [0.0] * 20
            return mav.odometry_encode(usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                       *pos_ned, q_wxyz, *vel_body, *rates_frd, unknown, unknown, 0,
                                       mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, 0)
        if name == "HIGHRES_IMU":
            acc = frames.flu_to_frd(s.specific_force)
            return mav.highres_imu_encode(usec, *acc, *rates_frd, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                          IMU_FIELDS_ACC_GYRO, 0)
        if name in ("SCALED_IMU", "RAW_IMU"):
            # ArduPilot's GCS_MAVLINK::send_scaled_imu / send_raw_imu: acc * 1000 / g, gyro * 1000,
            # as int16 (RAW_IMU carries the same scaled units there, on micros())
            acc_mg = [int(round(v / (MILLI * STANDARD_GRAVITY))) for v in frames.flu_to_frd(s.specific_force)]
            gyro_mrad = [int(round(v / MILLI)) for v in rates_frd]
            if name == "SCALED_IMU":
                return mav.scaled_imu_encode(boot_ms, *acc_mg, *gyro_mrad, 0, 0, 0)
            return mav.raw_imu_encode(usec, *acc_mg, *gyro_mrad, 0, 0, 0)
        if name == "ATTITUDE_QUATERNION":
            return mav.attitude_quaternion_encode(boot_ms, *q_wxyz, *rates_frd, (0.0, 0.0, 0.0, 0.0))
        if name == "LOCAL_POSITION_NED":
            return mav.local_position_ned_encode(boot_ms, *pos_ned, *vel_ned)
        if name == "GLOBAL_POSITION_INT":
            c = self.config
            lat = c.home_lat_deg + math.degrees(pos_ned[0] / EARTH_RADIUS_M)
            lon = c.home_lon_deg + math.degrees(pos_ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(c.home_lat_deg))))
            heading = math.degrees(frames.yaw_of(frames.attitude_enu_flu_to_ned_frd(s.orientation))) % FULL_CIRCLE_DEG
            return mav.global_position_int_encode(
                boot_ms, int(lat * DEG_E7), int(lon * DEG_E7), int((c.home_alt_m - pos_ned[2]) * MM_PER_M),
                int(-pos_ned[2] * MM_PER_M), *(int(v * CM_PER_M) for v in vel_ned), int(heading * CDEG_PER_DEG))
        if name == "EXTENDED_SYS_STATE":
            return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state())
        raise KeyError(name)

    # ------------------------------------------------------------------ loop
    def _emit_all(self, state: VehicleState) -> None:
        """Every enabled stream of ``state`` now, whatever is due (the start gate's re-sends)."""
        for name, interval in self.intervals.items():
            if interval is not None:
                self.link.send(self._message(name, state))
        self.counters.gate_emissions += 1

    def _done(self) -> bool:
        return bool(self.config.max_duration_s and self.sim_time >= self.config.max_duration_s)

    def run_lock_step(self, clock=time.time) -> None:
        """Lock-step (module docstring): the start gate, then steps paced on ``clock`` (the system
        clock: the bridge's node clock on this machine), each waiting for its setpoint."""
        cfg = self.config
        period = self.sim.config.control_period / cfg.real_time_factor
        phase = LOCK_STEP_PHASE * period

        def grid_after(t: float) -> float:  # the next emission time (a quarter period before a whole period)
            return (math.floor((t + phase) / period) + 1) * period - phase

        fd = getattr(self.link.conn, "fd", None)
        next_emit = grid_after(clock())
        anchor: Optional[float] = None
        steps = 0
        waiting_since: Optional[float] = None
        gate = True
        while not self._done():
            now = clock()
            changes = self.stream_changes
            self.service(now)
            if gate:
                if self.stream_changes != changes:
                    anchor = None  # a new stream: its first sample is on the next emission
                if self.mode != Mode.HOLD:  # OFFBOARD (the companion took over) or LAND
                    gate = False
                    if anchor is None:
                        anchor = grid_after(now) - period
                    self.log(f"[{self.sim_time:7.3f} s] lock-step flight starts ({Mode.NAMES[self.mode]})")
                elif now >= next_emit:
                    self._emit_all(self.sim.state)
                    if anchor is None:
                        anchor = next_emit
                    next_emit = grid_after(now)
            if not gate and now >= anchor + (steps + 1) * period:
                ready = self.ready_to_step()
                if not ready and waiting_since is None:
                    waiting_since = now
                if ready or now - waiting_since >= cfg.lock_step_timeout_s:
                    if not ready:
                        self.counters.lock_step_timeouts += 1
                    waiting_since = None
                    self.step()
                    steps += 1
            due = next_emit if gate else anchor + (steps + 1) * period
            wait = min(IDLE_WAIT_S, max(0.0, due - clock()))
            if fd is not None:
                select.select([fd], [], [], wait)
            else:
                time.sleep(wait)

    def run(self, clock=time.monotonic) -> None:
        """Real time (x ``real_time_factor``) until ``max_duration_s`` or Ctrl-C; lock-step:
        :meth:`run_lock_step`."""
        cfg = self.config
        if cfg.lock_step:
            self.run_lock_step()
            return
        period = self.sim.config.control_period / cfg.real_time_factor
        next_step = clock() + period
        fd = getattr(self.link.conn, "fd", None)
        while not self._done():
            now = clock()
            self.service(now)
            if now >= next_step:
                self.step()
                next_step = max(next_step + period, clock())
            wait = min(IDLE_WAIT_S, max(0.0, next_step - clock()))
            if fd is not None:
                select.select([fd], [], [], wait)
            else:
                time.sleep(wait)

    def close(self) -> None:
        self.link.close()
        self.sim.close()


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point ``sim_vehicle``."""
    parser = argparse.ArgumentParser(prog="sim_vehicle", description=__doc__.split("\n")[0])
    parser.add_argument("--config", default=None, help="YAML with vehicle: and sim: sections (config/sim_vehicle.yaml)")
    parser.add_argument("--connection", default=None, help="MAVLink URL (overrides vehicle.connection)")
    parser.add_argument("--faults", default=None, help="fault schedule YAML (overrides vehicle.fault_schedule_file)")
    parser.add_argument("--seed", type=int, default=None, help="sim seed (overrides sim.seed)")
    parser.add_argument("--tlog", default=None, help="tlog path (overrides vehicle.tlog_path)")
    parser.add_argument("--lock-step", action="store_true", help="wait for the setpoint of each state (sim only)")
    parser.add_argument("--real-time-factor", type=float, default=None)
    parser.add_argument("--duration", type=float, default=None, help="sim seconds, then exit (0: until Ctrl-C)")
    parser.add_argument("--vehicle-file", default=None,
                        help="airframe file or shipped name, e.g. quad_600g (overrides sim.vehicle_file)")
    args = parser.parse_args(argv)
    try:
        vehicle, sim = load_config(args.config)
        overrides = {k: v for k, v in (("connection", args.connection), ("fault_schedule_file", args.faults),
                                       ("tlog_path", args.tlog), ("real_time_factor", args.real_time_factor),
                                       ("max_duration_s", args.duration)) if v is not None}
        if args.lock_step:
            overrides["lock_step"] = True
        vehicle = replace(vehicle, **overrides)
        if args.seed is not None:
            sim = replace(sim, seed=args.seed)
        if args.vehicle_file is not None:
            sim = replace(sim, vehicle_file=args.vehicle_file)
        sv = SimVehicle(vehicle, sim, log=lambda text: print(text, flush=True))
    except (ValueError, OSError, FaultConfigError) as exc:
        print(f"sim_vehicle: cannot start: {exc}", file=sys.stderr)
        return 2
    print(f"sim_vehicle: {vehicle.connection}, seed {sim.seed}, airframe {sv.sim.airframe}, faults {sv.sim.faults.names or 'none'}, "
          f"{'lock-step' if vehicle.lock_step else 'real time'} x{vehicle.real_time_factor:g}", flush=True)
    try:
        sv.run()
    except KeyboardInterrupt:
        pass
    finally:
        print(f"sim_vehicle: stopped at sim time {sv.sim_time:.3f} s ({sv.counters})", flush=True)
        sv.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
