"""The autopilot's telemetry as the suite's states: one state per control step, on the step grid.

**How states are stamped (and why they pair and land on the grid).** The monitor pairs odometry and
IMU by *exact* stamp and judges stamps within ``stamp_tolerance`` (0.01) control periods of the
grid k / control_hz; the policy and world model answer each stamp once. An autopilot samples on
its own clock, at its own rates. So the bridge stamps by *when the vehicle sampled*, on the
bridge's clock (the node clock: the system clock on a companion computer), snapped to the grid::

    vehicle sample time t_v (time_usec / time_boot_ms)
      -> local time t_l = t_v + offset        offset = leaky minimum of (receive time - t_v):
                                               the least-delayed sample, allowed to creep up by
                                               clock_drift_ppm, re-synced on a jump (a reboot)
      -> step k = round(t_l * control_hz)      (integer arithmetic: exact)
      -> stamp = round(k * 1e9 / control_hz) ns, the SAME stamp on /odom and /imu

Step k's state is made of the *first* sample of each part (pose: ODOMETRY, or ATTITUDE_QUATERNION
+ LOCAL_POSITION_NED; IMU: HIGHRES_IMU, or SCALED_IMU / RAW_IMU) whose local time falls in step k's
window (within half a period of k / control_hz); it is released as soon as all its parts are in.
Each step is released at most once, in increasing order: a sample for a step already released or
passed is counted ``late`` and dropped, an incomplete step overtaken by a complete later one is
counted ``incomplete``. A vehicle sampling on the control grid (the sim vehicle: every sample at
its step time) gives one state per sample and step, with no loss; a real one streaming faster
than ``control_hz`` (request ~2x) gives one state per step from samples at most half a period old.
This is the mavros approach (FCU time + an offset) with the monitor's grid on top.

Frames: :mod:`wm_monitor.common.frames`; the readings are those of ``task.sensed_state``, so the
node publishes them with the same ``conversions.odometry_message`` / ``imu_message`` as the sim
bridge. Bad input (non-finite values, wrong frames, a non-unit quaternion) is dropped and counted.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, FrozenSet, Optional, Tuple

import numpy as np

from wm_monitor.common import frames
from wm_monitor.common.geometry import rotation_matrix
from wm_monitor.common.units import NANOSECONDS_PER_SECOND
from wm_monitor.mavlink.link import mavlink
from wm_monitor.task.sensed_state import QUATERNION_NORM_TOLERANCE, ImuReading, OdometryReading

STANDARD_GRAVITY = 9.80665
"""m/s^2 per g: SCALED_IMU / RAW_IMU accelerations are in milli-g."""
MILLI = 1e-3
NS_PER_US = 1_000
NS_PER_MS = 1_000_000

POSE_ODOMETRY = "odometry"
POSE_ATTITUDE_POSITION = "attitude_position"
POSE_SOURCES = (POSE_ODOMETRY, POSE_ATTITUDE_POSITION)
IMU_SOURCES = ("highres_imu", "scaled_imu", "raw_imu")
"""raw_imu: ArduPilot fills RAW_IMU with the same scaled units as SCALED_IMU (milli-g, mrad/s);
PX4's RAW_IMU would be raw sensor counts: do not select it there."""

CLOCK_SYSTEM, CLOCK_VEHICLE = "system", "vehicle"
CLOCKS = (CLOCK_SYSTEM, CLOCK_VEHICLE)
"""The bridge's ``clock``: ``system`` (a real vehicle: stamps on the bridge's clock, as above) or
``vehicle`` (a simulated vehicle whose clock is the suite's, as PX4 SITL in lockstep: every sample
is taken as received at its own vehicle time, so the offset is 0 and the stamps are vehicle time on
the grid; the bridge publishes ``/clock`` from it and the other nodes run with use_sim_time)."""

PART_ODOMETRY, PART_ATTITUDE, PART_POSITION, PART_IMU = "odometry", "attitude", "position", "imu"
MESSAGE_PART = {"ODOMETRY": PART_ODOMETRY, "ATTITUDE_QUATERNION": PART_ATTITUDE,
                "LOCAL_POSITION_NED": PART_POSITION, "HIGHRES_IMU": PART_IMU, "SCALED_IMU": PART_IMU,
                "RAW_IMU": PART_IMU}


def required_messages(pose_source: str, imu_source: str) -> Tuple[str, ...]:
    """The MAVLink message names a configuration needs (their rates are requested)."""
    if pose_source not in POSE_SOURCES:
        raise ValueError(f"pose_source: must be one of {', '.join(POSE_SOURCES)}, got {pose_source!r}")
    if imu_source not in IMU_SOURCES:
        raise ValueError(f"imu_source: must be one of {', '.join(IMU_SOURCES)}, got {imu_source!r}")
    pose = ("ODOMETRY",) if pose_source == POSE_ODOMETRY else ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED")
    return pose + (imu_source.upper(),)


def required_parts(pose_source: str) -> FrozenSet[str]:
    pose = {PART_ODOMETRY} if pose_source == POSE_ODOMETRY else {PART_ATTITUDE, PART_POSITION}
    return frozenset(pose | {PART_IMU})


# ------------------------------------------------------------------------------ clock
class VehicleClock:
    """Vehicle sample times (ns on the vehicle's clock) -> local ns (the bridge's clock).

    Args:
        resync_s: |receive delay - offset| beyond this is a clock jump (a reboot, a GPS time
            switch): the offset is taken anew (counted in ``resyncs``).
        drift_ppm: how fast the offset may grow (the vehicle's clock running slow); it only ever
            falls otherwise (a less delayed sample is a better estimate).
    """

    def __init__(self, resync_s: float, drift_ppm: float) -> None:
        self.resync_ns = int(resync_s * NANOSECONDS_PER_SECOND)
        self.drift = drift_ppm * 1e-6
        self.offset_ns: Optional[int] = None
        self._last_rx_ns: Optional[int] = None
        self.resyncs = 0

    def to_local(self, vehicle_ns: int, rx_ns: int) -> int:
        delay = rx_ns - vehicle_ns
        if self.offset_ns is None or abs(delay - self.offset_ns) > self.resync_ns:
            if self.offset_ns is not None:
                self.resyncs += 1
            self.offset_ns = delay
        else:
            creep = int(self.drift * max(0, rx_ns - self._last_rx_ns))
            self.offset_ns = min(self.offset_ns + creep, delay)
        self._last_rx_ns = rx_ns
        return vehicle_ns + self.offset_ns

    def to_vehicle(self, local_ns: int) -> Optional[int]:
        """The vehicle time of a local time (None before the first sample)."""
        return None if self.offset_ns is None else local_ns - self.offset_ns


def step_of(local_ns: int, control_hz: int) -> int:
    """round(local_ns * control_hz / 1e9), in integers."""
    return (local_ns * control_hz + NANOSECONDS_PER_SECOND // 2) // NANOSECONDS_PER_SECOND


def step_stamp_ns(step: int, control_hz: int) -> int:
    """round(step * 1e9 / control_hz): the grid stamp of a step (within 0.5 ns of the grid)."""
    return (step * NANOSECONDS_PER_SECOND + control_hz // 2) // control_hz


# ------------------------------------------------------------------------------ samples
@dataclass(frozen=True)
class Sample:
    """One decoded part of a state, ENU/FLU, with its vehicle time (ns) and the clock it is on."""

    part: str
    vehicle_ns: int
    clock: str
    """"usec" (time_usec fields) or "boot_ms" (time_boot_ms): each kind has its own offset (a
    vehicle may send UNIX time in one and boot time in the other)."""
    values: Dict[str, np.ndarray]


class BadSample(ValueError):
    """A message that cannot be a sample; ``kind`` is the counter it goes to."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(text)
        self.kind = kind


def _finite(name: str, *values: float) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise BadSample("non_finite", f"{name}: non-finite value in {arr.tolist()}")
    return arr


def _attitude(q_wxyz: Any, name: str) -> np.ndarray:
    q = _finite(name, *q_wxyz)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise BadSample("bad_quaternion", f"{name}: not a unit quaternion (norm {norm:.6g})")
    return frames.attitude_ned_frd_to_enu_flu(frames.wxyz_to_xyzw(q / norm))


def decode(msg: Any) -> Sample:
    """A telemetry message -> its sample in ROS frames (raises BadSample, never anything else for
    a message of a known type)."""
    kind = msg.get_type()
    if kind == "ODOMETRY":
        if msg.frame_id != mavlink.MAV_FRAME_LOCAL_NED:
            raise BadSample("wrong_frame", f"ODOMETRY frame_id {msg.frame_id}, expected MAV_FRAME_LOCAL_NED")
        if msg.child_frame_id not in (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_LOCAL_NED):
            raise BadSample("wrong_frame", f"ODOMETRY child_frame_id {msg.child_frame_id}, expected "
                                           "MAV_FRAME_BODY_FRD or MAV_FRAME_LOCAL_NED")
        q = _attitude(msg.q, "ODOMETRY.q")
        position = frames.ned_to_enu(_finite("ODOMETRY.x/y/z", msg.x, msg.y, msg.z))
        velocity = _finite("ODOMETRY.vx/vy/vz", msg.vx, msg.vy, msg.vz)
        if msg.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:
            body_velocity = frames.frd_to_flu(velocity)
        else:
            body_velocity = rotation_matrix(q).T @ frames.ned_to_enu(velocity)
        rates = frames.frd_to_flu(_finite("ODOMETRY rates", msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        return Sample(PART_ODOMETRY, int(msg.time_usec) * NS_PER_US, "usec",
                      {"position": position, "orientation": q, "body_velocity": body_velocity,
                       "angular_velocity": rates})
    if kind == "ATTITUDE_QUATERNION":
        q = _attitude((msg.q1, msg.q2, msg.q3, msg.q4), "ATTITUDE_QUATERNION.q")
        rates = frames.frd_to_flu(_finite("ATTITUDE_QUATERNION rates", msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        return Sample(PART_ATTITUDE, int(msg.time_boot_ms) * NS_PER_MS, "boot_ms",
                      {"orientation": q, "angular_velocity": rates})
    if kind == "LOCAL_POSITION_NED":
        return Sample(PART_POSITION, int(msg.time_boot_ms) * NS_PER_MS, "boot_ms",
                      {"position": frames.ned_to_enu(_finite("LOCAL_POSITION_NED.x/y/z", msg.x, msg.y, msg.z)),
                       "world_velocity": frames.ned_to_enu(_finite("LOCAL_POSITION_NED.vx/vy/vz",
                                                                   msg.vx, msg.vy, msg.vz))})
    if kind == "HIGHRES_IMU":
        return Sample(PART_IMU, int(msg.time_usec) * NS_PER_US, "usec",
                      {"specific_force": frames.frd_to_flu(_finite("HIGHRES_IMU acc", msg.xacc, msg.yacc, msg.zacc)),
                       "angular_velocity": frames.frd_to_flu(_finite("HIGHRES_IMU gyro", msg.xgyro, msg.ygyro,
                                                                     msg.zgyro))})
    if kind in ("SCALED_IMU", "RAW_IMU"):
        acc = _finite(f"{kind} acc", msg.xacc, msg.yacc, msg.zacc) * (MILLI * STANDARD_GRAVITY)
        gyro = _finite(f"{kind} gyro", msg.xgyro, msg.ygyro, msg.zgyro) * MILLI
        if kind == "SCALED_IMU":
            vehicle_ns, clock = int(msg.time_boot_ms) * NS_PER_MS, "boot_ms"
        else:
            vehicle_ns, clock = int(msg.time_usec) * NS_PER_US, "usec"
        return Sample(PART_IMU, vehicle_ns, clock, {"specific_force": frames.frd_to_flu(acc),
                                                    "angular_velocity": frames.frd_to_flu(gyro)})
    raise BadSample("unknown", f"{kind} is not telemetry")


# ------------------------------------------------------------------------------ assembly
@dataclass(frozen=True)
class AssembledState:
    """One state for step ``step``: the readings to publish with ``stamp_ns`` on both topics."""

    step: int
    stamp_ns: int
    odometry: OdometryReading
    imu: ImuReading
    vehicle_pose_ns: int
    """The vehicle time of the pose sample (setpoints answering this state carry it back)."""


@dataclass
class TelemetryCounters:
    """What happened to telemetry samples (the bridge's /diagnostics)."""

    samples: int = 0
    states: int = 0
    late: int = 0
    extra: int = 0
    incomplete: int = 0
    non_finite: int = 0
    wrong_frame: int = 0
    bad_quaternion: int = 0
    other_sources: int = 0
    clock_resyncs: int = 0


@dataclass
class _Pending:
    parts: Dict[str, Sample] = field(default_factory=dict)


class StepAssembler:
    """Samples -> :class:`AssembledState` s on the control grid (see the module docstring).

    Args:
        control_hz: the grid (the monitor's ``control_hz``).
        pose_source, imu_source: which messages make a state (``POSE_SOURCES``, ``IMU_SOURCES``).
        resync_s, drift_ppm: :class:`VehicleClock`.
        max_pending: steps kept waiting for a missing part (older ones are given up, counted).
    """

    def __init__(self, control_hz: int, pose_source: str, imu_source: str, resync_s: float,
                 drift_ppm: float, max_pending: int) -> None:
        self.control_hz = int(control_hz)
        self.messages = required_messages(pose_source, imu_source)
        self.parts = required_parts(pose_source)
        self._resync_s, self._drift_ppm = resync_s, drift_ppm
        self.clocks: Dict[str, VehicleClock] = {}
        self.max_pending = int(max_pending)
        self._pending: Dict[int, _Pending] = {}
        self.last_step: Optional[int] = None
        self.counters = TelemetryCounters()
        self.last_problem = ""

    def _clock(self, name: str) -> VehicleClock:
        if name not in self.clocks:
            self.clocks[name] = VehicleClock(self._resync_s, self._drift_ppm)
        return self.clocks[name]

    def add_message(self, msg: Any, rx_ns: Optional[int]) -> Optional[AssembledState]:
        """One received message (any type; non-telemetry and unselected sources are ignored).
        ``rx_ns`` None: on the vehicle's clock (the sample's own time: offset 0, see ``CLOCKS``)."""
        kind = msg.get_type()
        if kind not in MESSAGE_PART:
            return None
        if kind not in self.messages:
            self.counters.other_sources += 1
            return None
        try:
            sample = decode(msg)
        except BadSample as exc:
            setattr(self.counters, exc.kind, getattr(self.counters, exc.kind) + 1)
            self.last_problem = str(exc)
            return None
        return self.add_sample(sample, sample.vehicle_ns if rx_ns is None else rx_ns)

    def add_sample(self, sample: Sample, rx_ns: int) -> Optional[AssembledState]:
        c = self.counters
        c.samples += 1
        clock = self._clock(sample.clock)
        before = clock.resyncs
        step = step_of(clock.to_local(sample.vehicle_ns, rx_ns), self.control_hz)
        if clock.resyncs != before:
            c.clock_resyncs += 1
            self._pending.clear()
            self.last_step = None  # a vehicle reboot: its steps start again
        if self.last_step is not None and step <= self.last_step:
            c.late += 1
            return None
        pending = self._pending.setdefault(step, _Pending())
        if sample.part in pending.parts:
            c.extra += 1
            return None
        pending.parts[sample.part] = sample
        while len(self._pending) > self.max_pending:
            oldest = min(self._pending)
            del self._pending[oldest]
            c.incomplete += 1
        if step in self._pending and self.parts <= set(pending.parts):
            return self._release(step, pending)
        return None

    def _release(self, step: int, pending: _Pending) -> AssembledState:
        for older in [k for k in self._pending if k <= step]:
            if older < step:
                self.counters.incomplete += 1
            del self._pending[older]
        self.last_step = step
        self.counters.states += 1
        p = pending.parts
        imu = p[PART_IMU].values
        if PART_ODOMETRY in p:
            pose = p[PART_ODOMETRY]
            values = pose.values
            odometry = OdometryReading(position=values["position"], orientation=values["orientation"],
                                       body_velocity=values["body_velocity"],
                                       angular_velocity=values["angular_velocity"])
        else:
            pose = p[PART_ATTITUDE]
            att, pos = pose.values, p[PART_POSITION].values
            odometry = OdometryReading(position=pos["position"], orientation=att["orientation"],
                                       body_velocity=rotation_matrix(att["orientation"]).T @ pos["world_velocity"],
                                       angular_velocity=att["angular_velocity"])
        reading = ImuReading(orientation=odometry.orientation.copy(), angular_velocity=imu["angular_velocity"],
                             specific_force=imu["specific_force"])
        return AssembledState(step=step, stamp_ns=step_stamp_ns(step, self.control_hz), odometry=odometry,
                              imu=reading, vehicle_pose_ns=pose.vehicle_ns)

    def vehicle_ns_of(self, clock: str, local_ns: int) -> Optional[int]:
        """Vehicle time (ns) of a local time on one of the vehicle's clocks (None if not seen)."""
        c = self.clocks.get(clock)
        return None if c is None else c.to_vehicle(local_ns)


__all__ = ["AssembledState", "BadSample", "CLOCKS", "CLOCK_SYSTEM", "CLOCK_VEHICLE", "IMU_SOURCES", "POSE_SOURCES", "Sample", "StepAssembler",
           "TelemetryCounters", "VehicleClock", "decode", "required_messages", "step_of", "step_stamp_ns"]
