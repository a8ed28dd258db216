"""ROS node ``monitor``: compares the world model's predictions with the states that arrive and
raises the emergency stop (glue around ``ErrorTracker`` + ``Decision``, error_tracker.py).

**Which score drives the stop, and why.** The stop is driven by the *early score*, smoothed: when
state x_s arrives it is compared at once with the stored predictions that covered s and are at most
``score.max_prediction_age`` steps old (bases s-1 .. s-k; k = 2 in the shipped config, chosen on
development flights by ``wm_monitor.evaluation.score_selection``: the freshest predictions separate faults
best), each absolute error normalised per (horizon row, variable) by nominal statistics from
the calibration, averaged per variable, combined over variables, then smoothed by an EMA. That
smoothed value is what ``/anomaly_score`` carries and what ``Decision`` compares with the calibrated
thresholds (k consecutive judged steps above ``decision.error_threshold`` trip a latched stop). The
paper's errors (eq. 1 observation, eq. 2 reward) for base t need x_{t+n}: with n = 16 at 30 Hz
they are 0.53 s late before any smoothing or persistence, already more than the 0.5 s budget from
fault to stop; they are still computed and published on ``/monitor/errors`` (n steps late).

Timeline at control step s (lock-step bridge; the stamps, not arrival order, pair messages)::

    bridge:       /clock(s), /imu(s), /odom(s)  ->  waits for /command stamped s
    monitor:      /odom(s) + /imu(s) -> x_s -> early score of x_s against P_{s-1} .. P_{s-n}
                  -> /anomaly_score, decision, /emergency_stop (once tripped)
    world model:  P_s (prediction of s+1 .. s+n, header.stamp = s) -> monitor stores it for later
    policy:       /policy/task_state(s) (reward r_s) -> reward error (eq. 2) of earlier predictions

If the world model lags, P_{s-1} may reach the monitor after x_s: x_s is then judged against
P_{s-2} .. P_{s-n} (``n_predictions`` < n), and P_{s-1} is back-filled for the horizon errors; the
judgement is still per step in sim time, never waiting for a slow node.

Step index: ``round(stamp / control period)`` from the header stamps (sim time, 0 at reset; the
bridge stamps step k with k / control_hz). A counter would pair every later prediction with the
wrong state after one lost message; the stamp stays right through losses (counted as missed steps)
and is the same rule the world model's ``header.stamp = base step`` follows. Stamps off the step grid
by more than ``stamp_tolerance`` periods are rejected and counted. A step far older than the newest
(more than the horizon) starts a new flight: the trackers are reset (a latched stop stays latched).

Topics (names relative, remappable; QoS from ros_common): in ``odom``, ``imu`` (STATE_QOS),
``world_model/prediction`` (trajectory_msgs/JointTrajectory), ``policy/task_state``
(sensor_msgs/JointState, name ``reward``); out ``anomaly_score`` (std_msgs/Float32, the smoothed
early score, published for every judged state only), ``monitor/errors`` (sensor_msgs/JointState, one
message per base step t, stamp = t, published once state t+n arrived; names ``ERRORS_*`` below),
``/diagnostics`` (diagnostic_msgs/DiagnosticArray, every ``diagnostics_period_s`` of wall time and at
once on a change of level), ``emergency_stop`` (std_msgs/Bool, latched QoS). Service
``monitor/reset`` (std_srvs/Trigger) clears a latched trip and publishes false.

``emergency_stop`` is published **false at start-up**, so a handler that subscribes late sees
"monitor alive, not tripped" rather than nothing; true once tripped (once per trip); false after a
reset. (A restarted monitor publishes false again; the bridge's stop is final regardless, and a
handler that listens to several stop sources should latch any true it gets.)

STALE: ``Decision`` says STALE when a state is not judged (warm-up, no prediction covers it) and,
polled from a timer, when no state arrived within ``decision.state_timeout_s`` of node-clock time
(sim time with ``use_sim_time``). The timer runs on the wall clock so it keeps firing when
``/clock`` stops; without any state for ``wall_state_timeout_s`` of wall time the monitor reports
STALE too (a dead bridge also stops sim time, which alone would freeze the verdict). A latched trip
stays ERROR through STALE.

Parameters: those of config/monitor.yaml (format and validation: ``calibration.load_monitor_params``;
``horizon``, ``monitored_groups``, ``score.*``, ``decision.*``, ``calibration.*``, ``normaliser.*``;
pass the file with ``--params-file``), and the node-only ``MonitorNodeConfig`` fields below. Node
names and the full topic contract: docs/ARCHITECTURE.md, "Monitor node".
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float32
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from wm_monitor.ros import conversions as rc

from wm_monitor.ros import topics as rt
from wm_monitor.monitor.calibration import CalibrationError, MonitorParams, monitor_params_from_dict
from wm_monitor.monitor.error_tracker import (DecisionConfig, Decision, ErrorTracker, HorizonError,
                                      MonitorState, StepUpdate, TrackerConfig, Verdict)
from wm_monitor.ros.node_main import run_node
from wm_monitor.task.observation import DEFAULT_GROUPS, DEFAULT_MONITORED, ObservationLayout

NODE_NAME = "monitor"
REWARD_NAME = "reward"
"""Name of the reward in ``policy/task_state`` and in the prediction's joint_names."""
STATE_GROUPS = ("position", "velocity", "acceleration", "angular_velocity", "attitude")
"""Observation groups that odometry + IMU alone determine: the only ones the monitor can check."""
WARN_THROTTLE_S = 1.0
"""At most one log line per second per kind of input problem (a broken sender floods)."""

# /monitor/errors: JointState names (position[] holds the values; NaN = not available).
ERRORS_OBS = "obs_error"                # paper eq. 1 of base t (mean over monitored variables)
ERRORS_REWARD = "reward_error"          # paper eq. 2 of base t (NaN without /policy/task_state)
ERRORS_STEPS_USED = "steps_used"        # states of t+1 .. t+n that entered eq. 1
ERRORS_EARLY = "early_score"            # raw early score of state t (NaN: not judged)
ERRORS_SMOOTHED = "anomaly_score"       # smoothed early score after state t (what drove the stop)
ERRORS_N_PREDICTIONS = "n_predictions"  # predictions that covered state t
ERRORS_OBS_PREFIX = "obs_error."        # + variable name: eq. 1 per variable of base t
ERRORS_EARLY_PREFIX = "early_error."    # + variable name: mean |error| of state t over its predictions

# /diagnostics
DIAG_NAME_SUFFIX = ": world-model prediction error"
DIAG_LEVELS = {
    MonitorState.OK: DiagnosticStatus.OK,
    MonitorState.WARN: DiagnosticStatus.WARN,
    MonitorState.ERROR: DiagnosticStatus.ERROR,
    MonitorState.STALE: DiagnosticStatus.STALE,
}


@dataclass(frozen=True)
class MonitorNodeConfig:
    """Node-only parameters (not in config/monitor.yaml; ROS parameters of the same names).

    control_hz: control steps per sim second; step = round(stamp * control_hz). Default =
        ``SimConfig.control_hz`` (not imported: that pulls in pybullet; a test checks they agree).
        Must equal ``calibration.control_hz`` when the file is calibrated.
    gravity: nominal g (m/s^2) to turn the IMU's specific force into acceleration, as
        ``ros_common.state_from_messages`` wants. Default = ``SimConfig.gravity`` (test-checked).
    poll_period_s: wall seconds between polls of the decision (STALE); a change of level is
        published at once.
    diagnostics_period_s: wall seconds between /diagnostics heartbeats (a full status costs the
        publisher and every subscriber ~0.2 ms and more; at 10 Hz it measurably hurt latency).
    wall_state_timeout_s: wall seconds without a state after which the monitor says STALE even when
        sim time stands still (a dead bridge stops /clock); <= 0 disables.
    stamp_tolerance: largest distance of a stamp from the step grid, in control periods.
    reward_grace_steps: steps a /monitor/errors row waits after state t+n for eq. 2 of base t (the
        reward of t+n comes from the policy, after the state) before it goes out with NaN.
    clock_mismatch_warn_s: warn once if state stamps and the node clock differ by more than this
        (sim stamps on a wall-clock node: use_sim_time is off).
    """

    control_hz: float = 30.0
    gravity: float = 9.81
    poll_period_s: float = 0.1
    diagnostics_period_s: float = 1.0
    wall_state_timeout_s: float = 1.0
    stamp_tolerance: float = 0.25
    reward_grace_steps: int = 1
    clock_mismatch_warn_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("control_hz", "gravity", "poll_period_s", "diagnostics_period_s", "stamp_tolerance",
                     "clock_mismatch_warn_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        v = self.wall_state_timeout_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"wall_state_timeout_s must be a finite number, got {v!r}")
        object.__setattr__(self, "wall_state_timeout_s", float(v))
        if self.stamp_tolerance >= 0.5:
            raise ValueError(f"stamp_tolerance must be < 0.5 control periods, got {self.stamp_tolerance!r}")
        r = self.reward_grace_steps
        if isinstance(r, bool) or not isinstance(r, int) or r < 0:
            raise ValueError(f"reward_grace_steps must be an int >= 0, got {r!r}")

    @property
    def period_ns(self) -> float:
        return rc.NANOSECONDS_PER_SECOND / self.control_hz


NODE_DESCRIPTIONS: Dict[str, str] = {
    "control_hz": "control steps per sim second; step index = round(stamp * control_hz)",
    "gravity": "nominal g (m/s^2): world acceleration = R * imu specific force - g",
    "poll_period_s": "wall s between decision polls (STALE); a change of level is published at once",
    "diagnostics_period_s": "wall s between /diagnostics heartbeats",
    "wall_state_timeout_s": "wall s without a state before STALE even if sim time stands still; <= 0: off",
    "stamp_tolerance": "largest distance of a stamp from the step grid (control periods)",
    "reward_grace_steps": "steps a /monitor/errors row waits for the reward error after state t+n",
    "clock_mismatch_warn_s": "warn once when state stamps and node clock differ by more (use_sim_time off?)",
}

# config/monitor.yaml parameters: name -> (default or None when the file must give it, description).
# Defaults are the dataclass defaults; thresholds, calibration and normaliser come from the file.
_TRACKER = TrackerConfig()
_DECISION_DEFAULTS = {f.name: f.default for f in dataclasses.fields(DecisionConfig)}
FILE_PARAMETERS: Dict[str, Tuple[Any, str]] = {
    "horizon": (_TRACKER.horizon, "prediction steps n compared per base step (points used per prediction)"),
    "monitored_groups": (list(DEFAULT_MONITORED), "observation groups that enter the error (from odom + imu)"),
    "score.ema_alpha": (_TRACKER.ema_alpha, "EMA weight of the newest early score"),
    "score.combine": (_TRACKER.combine, "combine per-variable scores: mean or max"),
    "score.min_predictions": (_TRACKER.min_predictions, "fewest covering predictions to judge a state"),
    "score.warmup_steps": (_TRACKER.warmup_steps, "states after the first of a flight that are not judged"),
    "score.max_prediction_age": (_TRACKER.max_prediction_age,
                                 "early score uses predictions made at most this many steps before (0 = all n)"),
    "decision.warn_threshold": (None, "WARN when the smoothed score exceeds this (calibrated)"),
    "decision.error_threshold": (None, "steps above this count towards the trip (calibrated)"),
    "decision.persistence_steps": (_DECISION_DEFAULTS["persistence_steps"],
                                   "consecutive judged steps above error_threshold that trip the stop"),
    "decision.state_timeout_s": (_DECISION_DEFAULTS["state_timeout_s"],
                                 "node-clock s without a state before STALE"),
    "decision.latch": (_DECISION_DEFAULTS["latch"], "a trip stays until monitor/reset"),
    "calibration.calibrated": (False, "true when the thresholds and normaliser come from calibrate"),
}
for _key in ("schema_version", "score", "control_hz", "false_alarm_target_per_hour", "warn_exceedance",
             "error_exceedance", "n_flights", "flight_hours", "seeds", "false_trips",
             "false_trip_rate_per_hour", "false_trip_rate_upper_per_hour", "confidence", "target_verified"):
    FILE_PARAMETERS["calibration." + _key] = (None, f"calibration record: {_key} (written by calibrate)")
for _key, _what in (("variables", "variable names"), ("rows", "horizon rows (0: per variable only)"),
                    ("center", "nominal |error| centre, (rows, m) row-major"),
                    ("scale", "nominal |error| scale, (rows, m) row-major")):
    FILE_PARAMETERS["normaliser." + _key] = (None, f"early-score normaliser: {_what} (written by calibrate)")


def monitor_layout(monitored_groups: Sequence[str]) -> ObservationLayout:
    """The monitor's own observation layout: only the monitored groups, in the standard vector
    order, so its ``monitored_names`` equal the agent layout's (and the calibrated normaliser's)."""
    stray = [g for g in monitored_groups if g not in STATE_GROUPS]
    if stray:
        raise ValueError(
            f"monitored_groups: {stray} cannot be checked from odom + imu; choose from {list(STATE_GROUPS)}")
    groups = tuple(g for g in DEFAULT_GROUPS if g in monitored_groups)
    return ObservationLayout(groups=groups, monitored=groups)


def step_from_stamp(stamp_ns: int, config: MonitorNodeConfig) -> Optional[int]:
    """Step index of a stamp (ns since reset); None if it is off the step grid or negative."""
    step = int(round(stamp_ns / config.period_ns))
    if step < 0 or abs(stamp_ns - step * config.period_ns) > config.stamp_tolerance * config.period_ns:
        return None
    return step


class PredictionError(ValueError):
    """A prediction message that does not fit the monitor; the message says which field."""


class PredictionDecoder:
    """JointTrajectory -> (obs_pred (n, m), reward_pred (n,) or None) by variable name.

    The columns are found by name in ``joint_names`` (cached per distinct name list), so the world
    model may send more variables or another order; every monitored name must be there.
    Extra points beyond the horizon are ignored (a longer prediction has the same first n rows).
    """

    def __init__(self, names: Sequence[str], horizon: int, config: MonitorNodeConfig) -> None:
        self.names = tuple(names)
        self.horizon = horizon
        self.config = config
        self._cache: Dict[Tuple[str, ...], Tuple[np.ndarray, Optional[int]]] = {}

    def _columns(self, joint_names: Tuple[str, ...]) -> Tuple[np.ndarray, Optional[int]]:
        cols = self._cache.get(joint_names)
        if cols is None:
            if len(set(joint_names)) != len(joint_names):
                dup = sorted({n for n in joint_names if joint_names.count(n) > 1})
                raise PredictionError(f"joint_names has duplicates {dup}")
            missing = [n for n in self.names if n not in joint_names]
            if missing:
                raise PredictionError(
                    f"joint_names lacks monitored variable(s) {missing} (got {list(joint_names)[:6]}...)")
            index = {n: i for i, n in enumerate(joint_names)}
            cols = (np.array([index[n] for n in self.names], dtype=np.int64), index.get(REWARD_NAME))
            self._cache[joint_names] = cols
        return cols

    def decode(self, msg: JointTrajectory) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """Raises PredictionError naming the field that does not fit."""
        n = self.horizon
        if len(msg.points) < n:
            raise PredictionError(f"points has {len(msg.points)} entries; the monitor's horizon is {n}")
        joint_names = tuple(msg.joint_names)
        cols, reward_col = self._columns(joint_names)
        width = len(joint_names)
        period_ns = self.config.period_ns
        rows = []
        for i, point in enumerate(msg.points[:n]):
            if len(point.positions) != width:
                raise PredictionError(
                    f"points[{i}].positions has {len(point.positions)} values for {width} joint_names")
            t_ns = point.time_from_start.sec * rc.NANOSECONDS_PER_SECOND + point.time_from_start.nanosec
            if abs(t_ns - (i + 1) * period_ns) > self.config.stamp_tolerance * period_ns:
                raise PredictionError(
                    f"points[{i}].time_from_start is {t_ns / 1e9:.4f} s, "
                    f"expected {(i + 1) * period_ns / 1e9:.4f} s "
                    f"(control_hz {self.config.control_hz:g})")
            rows.append(point.positions)
        table = np.asarray(rows, dtype=np.float64)  # (n, width)
        reward = table[:, reward_col].copy() if reward_col is not None else None
        return table[:, cols], reward


@dataclass
class NodeCounters:
    """Input problems the node itself counts (the trackers count the rest)."""

    states: int = 0
    scores_published: int = 0
    invalid_states: int = 0
    off_grid_stamps: int = 0
    unpaired_dropped: int = 0
    predictions: int = 0
    rejected_predictions: int = 0
    held_predictions_dropped: int = 0
    task_states: int = 0
    rejected_task_states: int = 0
    new_flights: int = 0
    error_rows_published: int = 0
    error_rows_dropped: int = 0
    trips: int = 0
    resets: int = 0


@dataclass
class _ErrorRow:
    """What /monitor/errors will say about base step t, filled as its parts become known."""

    horizon: Optional[HorizonError] = None
    reward_error: Optional[float] = None
    reward_done: bool = False


class MonitorNode(Node):
    """Glue between odometry / IMU / predictions / task state and ``ErrorTracker`` + ``Decision``."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._cfg = self._declare_node_config()
        self.params = self._declare_file_parameters()
        p = self.params
        if p.calibration is not None and not math.isclose(p.calibration.control_hz, self._cfg.control_hz):
            raise ValueError(
                f"parameter control_hz: {self._cfg.control_hz:g} differs from calibration.control_hz "
                f"{p.calibration.control_hz:g} the thresholds were calibrated at")
        self.layout = monitor_layout(p.monitored_groups)
        names = self.layout.monitored_names
        try:
            self.tracker = ErrorTracker(self.layout.monitored_indices, names, p.tracker, p.normaliser)
        except ValueError as exc:
            raise ValueError(f"parameter normaliser: {exc}") from None
        # Rewards arrive on their own topic, after the state (the policy computes them): a second
        # tracker over the 1-variable "observation" reward gives eq. 2 without delaying the state.
        self.reward_tracker = ErrorTracker(
            [0], (REWARD_NAME,), TrackerConfig(horizon=p.tracker.horizon, warmup_steps=0))
        self.decision = Decision(p.decision)
        self.decoder = PredictionDecoder(names, p.tracker.horizon, self._cfg)
        self.counters = NodeCounters()
        self._horizon = p.tracker.horizon

        # Predictions of a base step whose state has not been added yet wait here: the tracker
        # expects state t before prediction t (else it evicts P_{t-n} one state too early).
        self._held: Dict[int, np.ndarray] = {}
        self._held_rewards: Dict[int, np.ndarray] = {}
        self._odom: Dict[int, Odometry] = {}
        self._imu: Dict[int, Imu] = {}
        self._stamps: Dict[int, Any] = {}
        self._early: Dict[int, StepUpdate] = {}
        self._rows: Dict[int, _ErrorRow] = {}
        self._newest_step: Optional[int] = None
        self._last_prediction_step: Optional[int] = None
        self._last_reward_step: Optional[int] = None
        self._last_update: Optional[StepUpdate] = None
        self._last_level: Optional[MonitorState] = None
        self._stop_published = False
        self._trip_reason = ""
        self._clock_warned = False
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_state_wall: Optional[float] = None
        self._busy_s = 0.0  # CPU-side time in the state callback (profiling, for diagnostics)
        self._busy_max_s = 0.0

        self._score_pub = self.create_publisher(Float32, rt.ANOMALY_SCORE_TOPIC, rt.STREAM_QOS)
        self._errors_pub = self.create_publisher(JointState, rt.MONITOR_ERRORS_TOPIC, rt.STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, rt.DIAGNOSTICS_QOS)
        self._stop_pub = self.create_publisher(Bool, rt.EMERGENCY_STOP_TOPIC, rt.EMERGENCY_STOP_QOS)
        # Order matters: when several messages wait at once, the executor serves subscriptions in
        # creation order. A prediction of base t that is ready with state t+1 is stored first, so
        # t+1 is judged against all n predictions (else P_t only back-fills the horizon errors).
        # Deep reader queues (BACKLOG): nobody waits for the monitor, so after a stall it must find
        # the missed messages queued, not overwritten.
        self.create_subscription(JointTrajectory, rt.PREDICTION_TOPIC, self._on_prediction, rt.STREAM_BACKLOG_QOS)
        self.create_subscription(JointState, rt.TASK_STATE_TOPIC, self._on_task_state, rt.STREAM_BACKLOG_QOS)
        self.create_subscription(Imu, rt.IMU_TOPIC, self._on_imu, rt.STATE_BACKLOG_QOS)
        self.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STATE_BACKLOG_QOS)
        self.create_service(Trigger, rt.MONITOR_RESET_SERVICE, self._on_reset)
        # Wall-clock timers: keep polling (STALE) and publishing diagnostics when /clock stops.
        self.create_timer(self._cfg.poll_period_s, self._on_poll, clock=self._wall)
        self.create_timer(self._cfg.diagnostics_period_s, self._on_heartbeat, clock=self._wall)

        self._stop_pub.publish(Bool(data=False))  # "alive, not tripped" for late handlers
        d = p.decision
        calibrated = p.calibration is not None
        self.get_logger().info(
            f"monitoring {len(names)} variables ({', '.join(self.layout.groups)}), horizon {self._horizon}, "
            f"thresholds warn {d.warn_threshold:g} / error {d.error_threshold:g} x {d.persistence_steps} steps, "
            f"{'calibrated' if calibrated else 'UNCALIBRATED (raw-unit placeholders)'}, "
            f"{self._cfg.control_hz:g} Hz")
        if not calibrated:
            self.get_logger().warning(
                "config/monitor.yaml is not calibrated: thresholds are placeholders in raw units; run `calibrate`")

    # ------------------------------------------------------------------ parameters
    def _declare(self, name: str, default: Any, description: str) -> Any:
        # read_only: the trackers are built once. dynamic_typing: "1" for a float is fine, and
        # parameters without a default take the file's type; the loaders check types by field.
        descriptor = ParameterDescriptor(description=description, read_only=True, dynamic_typing=True)
        return self.declare_parameter(name, default, descriptor).value

    def _declare_node_config(self) -> MonitorNodeConfig:
        values = {}
        for f in dataclasses.fields(MonitorNodeConfig):
            value = self._declare(f.name, f.default, NODE_DESCRIPTIONS[f.name])
            if isinstance(f.default, float) and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            values[f.name] = value
        try:
            return MonitorNodeConfig(**values)
        except ValueError as exc:
            raise ValueError(f"parameter {exc}") from None

    def _declare_file_parameters(self) -> MonitorParams:
        given = {}
        for name, (default, description) in FILE_PARAMETERS.items():
            value = self._declare(name, default, description)
            if value is not None:
                given[name] = value
        try:
            return monitor_params_from_dict(given, strict=True)
        except CalibrationError as exc:
            raise ValueError(f"parameters: {exc} (pass config/monitor.yaml with --params-file)") from None

    # ------------------------------------------------------------------ inputs
    def _step_of(self, stamp: Any, what: str) -> Optional[int]:
        stamp_ns = rc.stamp_to_nanoseconds(stamp)
        step = step_from_stamp(stamp_ns, self._cfg)
        if step is None:
            self.counters.off_grid_stamps += 1
            self.get_logger().warning(
                f"{what} stamp {stamp_ns / 1e9:.6f} s is off the {self._cfg.control_hz:g} Hz step grid "
                f"(#{self.counters.off_grid_stamps}); dropped", throttle_duration_sec=WARN_THROTTLE_S)
        return step

    def _on_odom(self, msg: Odometry) -> None:
        key = rc.stamp_to_nanoseconds(msg.header.stamp)
        imu = self._imu.pop(key, None)
        if imu is None:
            self._keep(self._odom, key, msg)
        else:
            self._on_state(msg, imu)

    def _on_imu(self, msg: Imu) -> None:
        key = rc.stamp_to_nanoseconds(msg.header.stamp)
        odom = self._odom.pop(key, None)
        if odom is None:
            self._keep(self._imu, key, msg)
        else:
            self._on_state(odom, msg)

    def _keep(self, store: Dict[int, Any], key: int, msg: Any) -> None:
        """Hold one half of a state until the other half (same stamp) arrives; bounded by the
        reader backlog (after a stall one topic's queue may be served well ahead of the other's)."""
        store[key] = msg
        while len(store) > rt.BACKLOG_DEPTH:
            del store[min(store)]
            self.counters.unpaired_dropped += 1

    def _on_state(self, odom: Odometry, imu: Imu) -> None:
        started = time.perf_counter()  # profiling only (diagnostics), never a stamp
        try:
            self._judge_state(odom, imu)
        finally:
            busy = time.perf_counter() - started
            self._busy_s += busy
            self._busy_max_s = max(self._busy_max_s, busy)

    def _judge_state(self, odom: Odometry, imu: Imu) -> None:
        self.counters.states += 1
        step = self._step_of(odom.header.stamp, "state")
        if step is None:
            return
        try:
            obs = rc.observation_from_messages(self.layout, odom, imu, None, None, self._cfg.gravity)
        except ValueError as exc:
            self.counters.invalid_states += 1
            self.get_logger().warning(f"invalid state at step {step} (#{self.counters.invalid_states}): {exc}",
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        self._last_state_wall = self._wall_s()
        stamp_s = rc.stamp_to_seconds(odom.header.stamp)
        newest = self._newest_step
        if newest is not None and step < newest - self._horizon:
            self._new_flight(step)
        if self._newest_step is None:
            self.get_logger().info(f"first state of the flight: step {step} (stamp {stamp_s:.3f} s)")
        elif step > self._newest_step + 1:
            self.get_logger().warning(
                f"states {self._newest_step + 1} .. {step - 1} never arrived (now step {step})",
                throttle_duration_sec=WARN_THROTTLE_S)
        upd = self.tracker.add_observation(step, obs)
        self._release(self.tracker, self._held)
        if not upd.accepted:
            return
        verdict = self.decision.update(upd.smoothed, stamp_s, step)
        # Latency matters here: the stop first, then the score, bookkeeping afterwards.
        self._publish_stop_state(verdict)
        if upd.score is not None and upd.smoothed is not None:
            self._score_pub.publish(Float32(data=float(upd.smoothed)))
            self.counters.scores_published += 1
        self._newest_step = step
        self._last_update = upd
        self._stamps[step] = odom.header.stamp
        self._early[step] = upd
        for old in [s for s in self._early if s < step - 2 * self._horizon]:
            del self._early[old]
            self._stamps.pop(old, None)
        for h in upd.horizon:
            self._rows.setdefault(h.base_step, _ErrorRow()).horizon = h
        self._flush_rows()
        self._check_clock(stamp_s)
        if verdict.state != self._last_level:
            self._publish_diagnostics(verdict)

    def _new_flight(self, step: int) -> None:
        """Stamps jumped back by more than the horizon: a new flight (the bridge restarted)."""
        self.counters.new_flights += 1
        self.get_logger().warning(
            f"state step {step} is far older than step {self._newest_step}: new flight, trackers reset"
            + (" (the latched stop stays until monitor/reset)" if self.decision.tripped else ""))
        self.tracker.reset()
        self.reward_tracker.reset()
        if not self.decision.tripped:
            self.decision.reset()
        self._early.clear()
        self._stamps.clear()
        self._rows.clear()
        self._held.clear()
        self._held_rewards.clear()
        self._newest_step = None
        self._last_prediction_step = None
        self._last_reward_step = None

    def _on_prediction(self, msg: JointTrajectory) -> None:
        self.counters.predictions += 1
        step = self._step_of(msg.header.stamp, "prediction")
        if step is None:
            return
        try:
            obs_pred, reward_pred = self.decoder.decode(msg)
        except PredictionError as exc:
            self._reject_prediction(step, exc)
            return
        self._last_prediction_step = step
        self._add_prediction(self.tracker, self._held, step, obs_pred)
        if reward_pred is not None:
            self._add_prediction(self.reward_tracker, self._held_rewards, step, reward_pred[:, None])

    def _reject_prediction(self, step: int, exc: Exception) -> None:
        self.counters.rejected_predictions += 1
        self.get_logger().warning(
            f"rejected prediction for base step {step} (#{self.counters.rejected_predictions}): {exc}",
            throttle_duration_sec=WARN_THROTTLE_S)

    def _add_prediction(self, tracker: ErrorTracker, held: Dict[int, np.ndarray], step: int,
                        pred: np.ndarray) -> None:
        """Prediction of base ``step`` into ``tracker`` now, or once state ``step`` is in."""
        last = tracker.last_step
        if last is None or step > last:
            held[step] = pred
            while len(held) > self._horizon:
                del held[min(held)]
                self.counters.held_predictions_dropped += 1
            return
        try:
            tracker.add_prediction(step, pred)
        except ValueError as exc:  # a shape the tracker refuses
            self._reject_prediction(step, exc)

    def _release(self, tracker: ErrorTracker, held: Dict[int, np.ndarray]) -> None:
        """Hand the held predictions whose base state has now been added to ``tracker``."""
        last = tracker.last_step
        if last is None:
            return
        for base in sorted(b for b in held if b <= last):
            self._add_prediction(tracker, held, base, held.pop(base))

    def _on_task_state(self, msg: JointState) -> None:
        self.counters.task_states += 1
        step = self._step_of(msg.header.stamp, "task state")
        if step is None:
            return
        names = list(msg.name)
        if REWARD_NAME not in names or len(msg.position) != len(names):
            self.counters.rejected_task_states += 1
            self.get_logger().warning(
                f"task state at step {step} has no '{REWARD_NAME}' in name[] with a matching position[] "
                f"(#{self.counters.rejected_task_states})", throttle_duration_sec=WARN_THROTTLE_S)
            return
        reward = float(msg.position[names.index(REWARD_NAME)])
        upd = self.reward_tracker.add_observation(step, np.array([reward]))
        self._release(self.reward_tracker, self._held_rewards)
        self._last_reward_step = step
        for h in upd.horizon:
            row = self._rows.setdefault(h.base_step, _ErrorRow())
            row.reward_error, row.reward_done = h.obs_error, True
        self._flush_rows()

    # ------------------------------------------------------------------ reset service
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        was = self.decision.tripped
        trip_step = self.decision.poll(self._now_s()).trip_step
        self.decision.reset()
        self.counters.resets += 1
        self._stop_published = False
        self._trip_reason = ""
        self._stop_pub.publish(Bool(data=False))
        response.success = True
        response.message = (f"cleared the stop latched at step {trip_step}" if was else "was not tripped")
        self.get_logger().warning(f"reset: {response.message}; emergency_stop false")
        self._publish_diagnostics(self.decision.poll(self._now_s()))
        return response

    # ------------------------------------------------------------------ outputs
    def _publish_stop_state(self, verdict: Verdict) -> None:
        if verdict.tripped and not self._stop_published:
            self._stop_published = True
            self._stop_pub.publish(Bool(data=True))
            self.counters.trips += 1
            d = self.params.decision
            self._trip_reason = (
                f"smoothed early score {verdict.score:.3g} above {d.error_threshold:g} for "
                f"{d.persistence_steps} steps; tripped at step {verdict.trip_step} "
                f"(stamp {verdict.trip_time:.3f} s)")
            self.get_logger().error(f"EMERGENCY STOP: {self._trip_reason}")
        elif not verdict.tripped and self._stop_published:
            # Only without latch: the decision cleared itself.
            self._stop_published = False
            self._trip_reason = ""
            self._stop_pub.publish(Bool(data=False))

    def _flush_rows(self) -> None:
        newest = self._newest_step
        for base in sorted(self._rows):
            row = self._rows[base]
            if row.horizon is None:
                continue
            waited = newest is not None and newest >= base + self._horizon + self._cfg.reward_grace_steps
            if row.reward_done or waited:
                self._publish_row(base, row)
                del self._rows[base]
        while len(self._rows) > 2 * self._horizon:  # e.g. rewards for states never seen
            del self._rows[min(self._rows)]
            self.counters.error_rows_dropped += 1

    def _publish_row(self, base: int, row: _ErrorRow) -> None:
        h = row.horizon
        early = self._early.get(base)
        nan = math.nan
        names = [ERRORS_OBS, ERRORS_REWARD, ERRORS_STEPS_USED, ERRORS_EARLY, ERRORS_SMOOTHED, ERRORS_N_PREDICTIONS]
        values = [h.obs_error, nan if row.reward_error is None else row.reward_error, float(h.steps_used)]
        if early is not None:
            values += [nan if early.score is None else early.score,
                       nan if early.smoothed is None else early.smoothed, float(early.n_predictions)]
            early_err = early.per_variable_error
        else:
            values += [nan, nan, nan]
            early_err = np.full(len(self.tracker.names), nan)
        names += [ERRORS_OBS_PREFIX + n for n in self.tracker.names]
        values += [float(v) for v in h.per_variable]
        names += [ERRORS_EARLY_PREFIX + n for n in self.tracker.names]
        values += [float(v) for v in early_err]
        msg = JointState(name=names, position=[float(v) for v in values])
        stamp = self._stamps.get(base)
        msg.header.stamp = stamp if stamp is not None else rc.stamp_from_nanoseconds(
            int(round(base * self._cfg.period_ns)))
        self._errors_pub.publish(msg)
        self.counters.error_rows_published += 1

    def _on_poll(self) -> None:
        verdict = self._polled()
        if verdict.state != self._last_level:
            self._publish_diagnostics(verdict)

    def _on_heartbeat(self) -> None:
        self._publish_diagnostics(self._polled())

    def _polled(self) -> Verdict:
        """The decision at node-clock now, STALE also when no state came for too long (wall)."""
        verdict = self.decision.poll(self._now_s())
        wall_limit = self._cfg.wall_state_timeout_s
        if (wall_limit > 0 and not verdict.tripped and self._last_state_wall is not None
                and verdict.state is not MonitorState.STALE):
            age = self._wall_s() - self._last_state_wall
            if age > wall_limit:
                verdict = dataclasses.replace(
                    verdict, state=MonitorState.STALE,
                    reason=f"no state for {age:.3g} s of wall time (limit {wall_limit:g} s)")
        return verdict

    def _publish_diagnostics(self, verdict: Verdict) -> None:
        self._last_level = verdict.state
        d = self.params.decision
        upd = self._last_update

        def fmt(v: Any) -> str:
            if v is None:
                return "none"
            if isinstance(v, bool):
                return str(v).lower()
            if isinstance(v, float):
                return repr(v)  # exact: trip_time is compared with stamps
            return str(v)

        values: List[Tuple[str, Any]] = [
            ("state", verdict.state.name), ("score", verdict.score),
            ("raw_score", None if upd is None else upd.score),
            ("consecutive_over", verdict.consecutive_over), ("tripped", verdict.tripped),
            ("trip_step", verdict.trip_step), ("trip_time", verdict.trip_time), ("trip_reason", self._trip_reason),
            ("warn_threshold", d.warn_threshold), ("error_threshold", d.error_threshold),
            ("persistence_steps", d.persistence_steps), ("calibrated", self.params.calibration is not None),
            ("last_state_step", self._newest_step), ("last_prediction_step", self._last_prediction_step),
            ("last_reward_step", self._last_reward_step),
            ("n_predictions", None if upd is None else upd.n_predictions),
            ("state_callback_ms_mean", 1e3 * self._busy_s / max(self.counters.states, 1)),
            ("state_callback_ms_max", 1e3 * self._busy_max_s),
        ]
        if upd is not None:
            values += [(f"score.{n}", float(v)) for n, v in zip(self.tracker.names, upd.per_variable_score)]
            values += [(f"error.{n}", float(v)) for n, v in zip(self.tracker.names, upd.per_variable_error)]
        values += list(dataclasses.asdict(self.counters).items())
        values += [(f"tracker.{k}", v) for k, v in self.tracker.counters.as_dict().items()]
        values += [(f"reward_tracker.{k}", v) for k, v in self.reward_tracker.counters.as_dict().items()]
        status = DiagnosticStatus(
            level=DIAG_LEVELS[verdict.state], name=self.get_name() + DIAG_NAME_SUFFIX,
            message=verdict.reason, hardware_id=self.get_name(),
            values=[KeyValue(key=k, value=fmt(v)) for k, v in values])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    # ------------------------------------------------------------------ clocks
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds / rc.NANOSECONDS_PER_SECOND

    def _wall_s(self) -> float:
        return self._wall.now().nanoseconds / rc.NANOSECONDS_PER_SECOND

    def _check_clock(self, stamp_s: float) -> None:
        if self._clock_warned:
            return
        gap = abs(self._now_s() - stamp_s)
        if gap > self._cfg.clock_mismatch_warn_s:
            self._clock_warned = True
            self.get_logger().warning(
                f"state stamps are {gap:.3g} s from this node's clock: STALE timing needs them on one "
                "clock (run with use_sim_time:=true when the bridge publishes /clock)")


def main(args: Optional[list] = None) -> None:
    """Entry point ``monitor`` (a bad parameter: one fatal line naming it, exit status 2)."""
    run_node(MonitorNode, NODE_NAME, (ValueError,), args)


if __name__ == "__main__":
    main()
