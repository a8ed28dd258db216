"""What the ``monitor`` node does per message (pure logic, no rclpy): fed readings, predictions and
rewards with their stamps, it judges each state, decides the stop and assembles the error rows.

The node (``ros/monitor_node.py``) only converts messages, calls this and publishes; the headless
flights of the benchmark and calibration call the very same methods in the same order, so what the
benchmark scores is what the node runs.

**Which score drives the stop, and why.** The *early score*, smoothed: when state x_s arrives it is
compared at once with the stored predictions that covered s and are at most
``score.max_prediction_age`` steps old (bases s-1 .. s-k; k = 1 in the shipped config, chosen on
development flights by ``evaluation.score_selection``), each absolute error normalised per (horizon
row, variable) by nominal statistics from the calibration, averaged per variable, combined over
variables, then smoothed by an EMA (``monitor.error_tracker``); with a ``consistency`` section, the
larger of that and the kinematic consistency score (``monitor.consistency``). ``Decision`` compares it with the
calibrated thresholds (k consecutive judged steps above ``decision.error_threshold`` trip a latched
stop). The paper's errors (eq. 1 observation, eq. 2 reward) of base t need x_{t+n}: n steps late,
they are assembled into :class:`ErrorRow` s for ``/monitor/errors``.

Timeline at control step s (lock-step bridge; the stamps, not arrival order, pair messages)::

    bridge:       odometry(s), imu(s)  ->  waits for the command stamped s
    monitor:      add_odometry / add_imu -> paired -> x_s -> early score of x_s against
                  P_{s-1} .. P_{s-n} -> verdict (stop first), then flush_rows()
    world model:  P_s (prediction of s+1 .. s+n, stamp s) -> add_prediction: stored for later states
    policy:       task state(s) (reward r_s) -> add_reward: eq. 2 of earlier predictions

If the world model lags, P_{s-1} may arrive after x_s: x_s is then judged against P_{s-2} .. P_{s-n}
(``n_predictions`` < n), and P_{s-1} is back-filled for the horizon errors; the judgement is still
per step in sim time, never waiting for a slow node. A prediction whose base state has not arrived
yet is held until it has (the tracker expects state t before prediction t).

Step index: ``round(stamp / control period)`` (sim time, 0 at reset). A counter would pair every
later prediction with the wrong state after one lost message; the stamp stays right through losses
(counted as missed steps). Stamps off the step grid by more than ``stamp_tolerance`` periods are
rejected and counted. Stamp order (``runtime.stamps.StampOrder``): a stamp back at the start of
time, or a backward jump that ``stamp_confirm_states`` consecutive states confirm, starts a new
flight: the trackers are reset (a latched stop stays latched). One stamp far from the stream (a
future or wildly old one) is dropped and counted, never adopted.

Bad input never crashes and never lies: a state with a non-finite value, a non-unit quaternion or
a wrong frame id is dropped and counted, and the verdict turns STALE at once; predictions and task
states with non-finite values, a wrong layout or stamps far from the stream are dropped and
counted (``MonitorCounters``, on ``/diagnostics``). The score is never NaN.

STALE: ``Decision`` says STALE when a state is not judged (warm-up, no prediction covers it) and,
from :meth:`MonitorRuntime.poll`, when no state arrived within ``decision.state_timeout_s`` of
node-clock time, or within ``wall_state_timeout_s`` of wall time (a dead bridge also stops sim
time, which alone would freeze the verdict). A latched trip stays ERROR through STALE.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.common.units import NANOSECONDS_PER_SECOND
from wm_monitor.monitor.latch_file import LatchRecord, clear_latch, read_latch, write_latch
from wm_monitor.monitor.params import MonitorParams
from wm_monitor.monitor.attribution import Blame, blame
from wm_monitor.monitor.consistency import (CHANNELS, KinematicConsistency, blamed_group, combined_statistic,
                                            consistency_score)
from wm_monitor.monitor.error_tracker import (Decision, ErrorTracker, HorizonError, MonitorState, StepUpdate,
                                              TrackerConfig, Verdict)
from wm_monitor.runtime.monitor_config import NODE_DESCRIPTIONS, MonitorNodeConfig
from wm_monitor.runtime.stamps import StampOrder, StampPairer, step_from_stamp
from wm_monitor.task.observation import DEFAULT_GROUPS, ObservationLayout
from wm_monitor.task.sensed_state import ImuReading, OdometryReading, sensed_state

STATE_GROUPS = ("position", "velocity", "acceleration", "angular_velocity", "attitude")
"""Observation groups that odometry + IMU alone determine: the only ones the monitor can check."""
REWARD_VARIABLE = "reward"
"""The reward tracker's one variable (eq. 2 uses a tracker over a 1-variable "observation")."""


def monitor_layout(monitored_groups: Sequence[str]) -> ObservationLayout:
    """The monitor's own observation layout: only the monitored groups, in the standard vector
    order, so its ``monitored_names`` equal the agent layout's (and the calibrated normaliser's)."""
    stray = [g for g in monitored_groups if g not in STATE_GROUPS]
    if stray:
        raise ValueError(
            f"monitored_groups: {stray} cannot be checked from odom + imu; choose from {list(STATE_GROUPS)}")
    groups = tuple(g for g in DEFAULT_GROUPS if g in monitored_groups)
    return ObservationLayout(groups=groups, monitored=groups)


@dataclass
class MonitorCounters:
    """Input problems and outputs the runtime counts (the trackers count the rest)."""

    states: int = 0
    scores_published: int = 0  # judged states: the node publishes each one's score
    invalid_states: int = 0  # non-finite values, a bad quaternion, a wrong frame id: dropped
    off_grid_stamps: int = 0
    suspect_stamps: int = 0  # jumps not (yet) confirmed by the states after them: dropped
    stamp_jumps: int = 0     # confirmed forward jumps (states lost for longer than max_stamp_jump_s)
    implausible_stamps: int = 0  # predictions / task states stamped far from the state stream: dropped
    deferred_states: int = 0  # states that waited for the prediction of the step before (prediction_wait_s)
    deferred_unmet: int = 0   # ... and were judged without it (the wait ran out or the next state came)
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


@dataclass(frozen=True)
class LogEvent:
    """Something the node should log. ``kind`` groups events for throttling (a broken sender floods)."""

    level: str  # "info" | "warning" | "error"
    kind: str
    text: str


@dataclass(frozen=True)
class ErrorRow:
    """What ``/monitor/errors`` says about base step t (NaN = not available).

    obs_error / reward_error / steps_used: paper eq. 1 / eq. 2 of base t and the states that entered
    eq. 1; early_score / smoothed / n_predictions: the early score of state t, the statistic the
    decision judged after t (its EMA, or the consistency score when larger: what drove the stop) and
    how many predictions covered t; obs_per_variable: eq. 1 per variable;
    early_per_variable: mean |error| of state t per variable over its predictions.
    """

    base_step: int
    stamp_ns: int
    obs_error: float
    reward_error: float
    steps_used: int
    early_score: float
    smoothed: float
    n_predictions: float
    obs_per_variable: np.ndarray
    early_per_variable: np.ndarray


@dataclass(frozen=True)
class StateResult:
    """Outcome of one state.

    step: its step index (None: the stamp was off the grid, or the state invalid); stamp_ns: its
    stamp. update: the
    tracker's ``StepUpdate`` (None when not added). verdict: the decision after it (None when the
    state was not judged at all: duplicate, too old, invalid). score: the smoothed early score to
    publish (None: not judged). stop: True when the stop must be published now (first judged state
    of a trip), False when an unlatched trip cleared, None otherwise. logs: for the node's log.
    """

    step: Optional[int]
    stamp_ns: int = 0
    update: Optional[StepUpdate] = None
    verdict: Optional[Verdict] = None
    score: Optional[float] = None
    stop: Optional[bool] = None
    logs: Tuple[LogEvent, ...] = ()


@dataclass
class _Deferred:
    """A state waiting for the prediction of the step before it (``prediction_wait_s``)."""

    stamp_ns: int
    step: int
    obs: np.ndarray
    wall_s: float
    events: List[LogEvent]


@dataclass
class _RowParts:
    """A row of ``/monitor/errors`` being filled as its parts become known."""

    horizon: Optional[HorizonError] = None
    reward_error: Optional[float] = None
    reward_done: bool = False


class MonitorRuntime:
    """The monitor's per-step logic: pairing, observation, trackers, decision, error rows.

    Args:
        params: config/monitor.yaml, validated (``monitor.calibration.load_monitor_params``).
        config: the node-only settings (control rate, gravity, stamp tolerance, ...).
    """

    def __init__(self, params: MonitorParams, config: MonitorNodeConfig = MonitorNodeConfig()) -> None:
        if params.calibration is not None and not math.isclose(params.calibration.control_hz, config.control_hz):
            raise ValueError(
                f"parameter control_hz: {config.control_hz:g} differs from calibration.control_hz "
                f"{params.calibration.control_hz:g} the thresholds were calibrated at")
        self.params = params
        self.config = config
        self.layout = monitor_layout(params.monitored_groups)
        self._group_columns = self.layout.monitored_group_columns
        self.blamed: Optional[Blame] = None  # the group the latched score trip blames (attribution)
        self.names: Tuple[str, ...] = self.layout.monitored_names
        self.horizon = params.tracker.horizon
        try:
            self.tracker = ErrorTracker(self.layout.monitored_indices, self.names, params.tracker, params.normaliser)
        except ValueError as exc:
            raise ValueError(f"parameter normaliser: {exc}") from None
        # Rewards arrive on their own topic, after the state (the policy computes them): a second
        # tracker over the 1-variable "observation" reward gives eq. 2 without delaying the state.
        self.reward_tracker = ErrorTracker([0], (REWARD_VARIABLE,), TrackerConfig(horizon=self.horizon, warmup_steps=0))
        # The kinematic consistency term (monitor.consistency), when the calibration has one: the
        # decision judges max(world-model statistic, consistency score).
        self.consistency: Optional[KinematicConsistency] = None
        if params.consistency is not None:
            try:
                self.consistency = KinematicConsistency(self.layout.names, 1.0 / config.control_hz,
                                                        params.consistency.window_steps)
            except ValueError as exc:
                raise ValueError(f"parameter consistency: {exc}") from None
        self.last_residual: Optional[np.ndarray] = None  # |R| per channel of the newest judged state
        self._by_consistency = False  # the newest judged statistic was the consistency score
        self._last_statistic = math.nan
        self.decision = Decision(params.decision)
        self.counters = MonitorCounters()
        self.pairer: StampPairer[OdometryReading, ImuReading] = StampPairer(config.pairing_depth)
        self.order = StampOrder(int(round(config.max_stamp_jump_s * NANOSECONDS_PER_SECOND)),
                                config.stamp_confirm_states)
        self.trip_reason = ""
        self._stop_published = False
        self._held: Dict[int, np.ndarray] = {}
        self._held_rewards: Dict[int, np.ndarray] = {}
        self._stamps: Dict[int, int] = {}
        self._early: Dict[int, StepUpdate] = {}
        self._judged: Dict[int, float] = {}  # step -> the statistic the decision judged (with consistency)
        self._rows: Dict[int, _RowParts] = {}
        self.newest_step: Optional[int] = None
        self.last_prediction_step: Optional[int] = None
        self.last_reward_step: Optional[int] = None
        self.last_update: Optional[StepUpdate] = None
        self._last_state_wall: Optional[float] = None
        self._last_state_clock: Optional[float] = None  # node clock when the last valid state arrived
        self._invalid_ns: Optional[int] = None  # stale-clock time of the invalid states since the last valid one
        self._deferred: Optional[_Deferred] = None
        self._trip_by_clock = False  # the stop was tripped by the poll path (trip_time: node clock)
        self._released: List[StateResult] = []  # judged outside add_state (deferred): take_released()
        self._clock_warned = False
        self.world_model_id: Optional[str] = None  # the model the world model announced (check_model)
        self.startup_events: Tuple[LogEvent, ...] = self._restore_latch()

    # ------------------------------------------------------------------ properties
    @property
    def tripped(self) -> bool:
        return self.decision.tripped

    @property
    def calibrated(self) -> bool:
        return self.params.calibration is not None

    def step_of(self, stamp_ns: int, what: str) -> Tuple[Optional[int], Tuple[LogEvent, ...]]:
        """Step index of a stamp, or None (counted) with the event to log."""
        step = step_from_stamp(stamp_ns, self.config.period_ns, self.config.stamp_tolerance)
        if step is not None:
            return step, ()
        self.counters.off_grid_stamps += 1
        return None, (LogEvent("warning", "off_grid", (
            f"{what} stamp {stamp_ns / 1e9:.6f} s is off the {self.config.control_hz:g} Hz step grid "
            f"(#{self.counters.off_grid_stamps}); dropped")),)

    # ------------------------------------------------------------------ states
    def add_odometry(self, stamp_ns: int, reading: OdometryReading, wall_s: float,
                     now_s: Optional[float] = None) -> Optional[StateResult]:
        """One half of a state; judges the state when its IMU half is already here."""
        return self._paired(self.pairer.add_first(stamp_ns, reading), wall_s, now_s)

    def add_imu(self, stamp_ns: int, reading: ImuReading, wall_s: float,
                now_s: Optional[float] = None) -> Optional[StateResult]:
        """The other half of a state (either may come first: DDS does not order across topics)."""
        return self._paired(self.pairer.add_second(stamp_ns, reading), wall_s, now_s)

    def _paired(self, pair: Optional[Tuple[int, OdometryReading, ImuReading]], wall_s: float,
                now_s: Optional[float]) -> Optional[StateResult]:
        self.counters.unpaired_dropped = self.pairer.counters.unmatched
        if pair is None:
            return None
        return self.add_state(pair[0], pair[1], pair[2], wall_s, now_s)

    def reject_state(self, stamp_ns: int, reason: str, count_state: bool = True) -> StateResult:
        """A state (or one half of it) that cannot be judged: non-finite values, a bad quaternion, a
        wrong frame id. Dropped and counted; the verdict turns STALE at once (the monitor cannot
        judge), and stays so until ``decision.stale_trip_s`` trips the stop. The stamp of such a
        message is not trusted beyond the stream's plausible range."""
        self.counters.states += count_state
        self.counters.invalid_states += 1
        return self._cannot_judge(stamp_ns, f"invalid states ({reason})", (LogEvent("warning", "invalid_state", (
            f"invalid state stamped {stamp_ns / 1e9:.3f} s (#{self.counters.invalid_states}): {reason}")),))

    def _cannot_judge(self, stamp_ns: int, why: str, logs: Tuple[LogEvent, ...]) -> StateResult:
        """A state arrived that cannot be judged: STALE now, the stale trip when it lasts."""
        verdict = self.decision.update(None, self._invalid_time_ns(stamp_ns) / 1e9, self.newest_step, stale_why=why)
        stop = self._stop_change(verdict)
        if stop:
            logs += (LogEvent("error", "trip", f"EMERGENCY STOP: {self.trip_reason}"), *self._persist_trip(verdict))
        return StateResult(None, stamp_ns, verdict=verdict, stop=stop, logs=logs)

    def _invalid_time_ns(self, stamp_ns: int) -> int:
        """The time an invalid state stands for on the stale clock: its stamp, but never before the
        newest time known and at most one control period after it (the stamp of garbage is garbage
        too: one glitch must not jump the clock and trip; a sensor sending only invalid states at its
        rate still advances it, one period per message, and trips after ``stale_trip_s``)."""
        base = max(self.order.last or 0, self._invalid_ns or 0)
        now = min(max(stamp_ns, base), base + int(round(self.config.period_ns)))
        self._invalid_ns = now
        return now

    def _newest_stamp_s(self) -> str:
        return "none" if self.order.last is None else f"{self.order.last / 1e9:.3f} s"

    def add_state(self, stamp_ns: int, odom: OdometryReading, imu: ImuReading, wall_s: float,
                  now_s: Optional[float] = None) -> StateResult:
        """Judge one state (odometry + IMU of the same stamp). ``wall_s``: wall-clock now, for the
        wall-time STALE check only; ``now_s``: node-clock now, for the poll path's stale trip (no
        state at all; None: that check stays off, as in headless flights, which never poll).
        Call :meth:`flush_rows` after publishing the outcome."""
        self.counters.states += 1
        step, logs = self.step_of(stamp_ns, "state")
        if step is None:
            return self._cannot_judge(stamp_ns, "states off the step grid", logs)
        try:
            sensed = sensed_state(odom, imu, self.config.gravity, stamp_ns / 1e9)
            obs = self.layout.build(sensed, None, None)
        except ValueError as exc:
            return self.reject_state(stamp_ns, str(exc), count_state=False)
        order = self.order.classify(stamp_ns)
        if order == StampOrder.SUSPECT:
            self.counters.suspect_stamps += 1
            return StateResult(None, stamp_ns, logs=(LogEvent("warning", "suspect_stamp", (
                f"state stamp {stamp_ns / 1e9:.6f} s jumps from the newest ({self._newest_stamp_s()}) by more "
                f"than {self.config.max_stamp_jump_s:g} s; dropped until {self.config.stamp_confirm_states} "
                f"consecutive states confirm it (#{self.counters.suspect_stamps})")),))
        self._judge_deferred()  # a later state ends the wait: the deferred one is judged first
        events: List[LogEvent] = []
        if order in StampOrder.ACCEPTED:  # only new states keep the stale clocks at bay (not re-sends)
            self._last_state_wall = wall_s
            if now_s is not None:
                self._last_state_clock = now_s
            self._invalid_ns = None
        if order == StampOrder.RESTART and self.newest_step is not None:
            events.append(self._new_flight(step))
        self.counters.stamp_jumps += order == StampOrder.JUMP
        if self.newest_step is None:
            events.append(LogEvent("info", "first_state", f"first state of the flight: step {step} "
                                   f"(stamp {stamp_ns / 1e9:.3f} s)"))
        elif step > self.newest_step + 1:
            events.append(LogEvent("warning", "missed_states",
                                   f"states {self.newest_step + 1} .. {step - 1} never arrived (now step {step})"))
        if order == StampOrder.NEW and self._should_wait(step):
            self._deferred = _Deferred(stamp_ns, step, obs, wall_s, events)
            self.counters.deferred_states += 1
            return StateResult(None, stamp_ns)
        return self._judge(stamp_ns, step, obs, events)

    def _should_wait(self, step: int) -> bool:
        """State ``step`` overtook the prediction of ``step - 1`` (the world model sent ``step - 2``
        and nothing since): wait for it, briefly."""
        return (self.config.prediction_wait_s > 0 and self.last_prediction_step == step - 2
                and self.newest_step == step - 1)

    def _judge_deferred(self, met: bool = False) -> None:
        deferred, self._deferred = self._deferred, None
        if deferred is not None:
            self.counters.deferred_unmet += not met
            self._released.append(self._judge(deferred.stamp_ns, deferred.step, deferred.obs, deferred.events))

    def take_released(self) -> List[StateResult]:
        """States judged since the last call outside :meth:`add_state`'s own result (a deferred
        state, judged when its prediction came, the next state came, or the wait ran out at a
        poll): the node publishes them as it publishes add_state's result, in order."""
        released, self._released = self._released, []
        return released

    def _judge(self, stamp_ns: int, step: int, obs: np.ndarray, events: List[LogEvent]) -> StateResult:
        upd = self.tracker.add_observation(step, obs)
        self._release(self.tracker, self._held)
        if not upd.accepted:
            return StateResult(step, stamp_ns, update=upd, logs=tuple(events))
        why = (f"no prediction covers the state (newest prediction: step {self.last_prediction_step})"
               if upd.score is None else "")
        statistic = upd.smoothed if upd.score is not None else None
        if self.consistency is not None:
            residual = self.consistency.update(step, obs)
            statistic, by_consistency = combined_statistic(statistic, residual, self.params.consistency)
            if statistic is not None:
                self.last_residual, self._by_consistency = residual, by_consistency
                self._last_statistic = statistic
        verdict = self.decision.update(statistic, stamp_ns / 1e9, step, stale_why=why)
        stop = self._stop_change(verdict, upd)
        if stop:
            events.append(LogEvent("error", "trip", f"EMERGENCY STOP: {self.trip_reason}"))
            events += self._persist_trip(verdict)
        self.counters.scores_published += upd.score is not None
        self.newest_step = step
        self.last_update = upd
        self._stamps[step] = stamp_ns
        self._early[step] = upd
        if statistic is not None:
            self._judged[step] = statistic
        for h in upd.horizon:
            self._rows.setdefault(h.base_step, _RowParts()).horizon = h
        return StateResult(step, stamp_ns, update=upd, verdict=verdict, score=statistic, stop=stop,
                           logs=tuple(events))

    @property
    def evidence(self) -> np.ndarray:
        """Per monitored variable, the evidence behind the newest judged statistic, what a trip
        blames: the world model's (``ErrorTracker.evidence``), or, when the consistency score was
        the larger, that score on the blamed reading's variables (``consistency.blamed_group``)."""
        if not (self._by_consistency and self.last_residual is not None):
            return self.tracker.evidence
        out = np.full(len(self.names), np.nan)
        group = blamed_group(self.last_residual, self.params.consistency.normaliser)
        cols = list(self._group_columns.get(group, ()))
        out[cols] = self._last_statistic
        return out

    def _stop_change(self, verdict: Verdict, update: Optional[StepUpdate] = None) -> Optional[bool]:
        """The stop to publish now (True: tripped, False: an unlatched trip cleared), and the trip's
        reason; ``update``: the state that tripped it (None: not a state, no blame)."""
        if verdict.tripped and not self._stop_published:
            self._stop_published = True
            self.counters.trips += 1
            d = self.params.decision
            clock = "node clock" if self._trip_by_clock else "stamp"  # the poll path trips on the node clock
            where = (f"tripped at step {verdict.trip_step} "
                     f"({clock} {'?' if verdict.trip_time is None else f'{verdict.trip_time:.3f}'} s)")
            if self.decision.trip_reason.startswith("score"):
                # the evidence behind the statistic that tripped (the per-variable CUSUMs, or the
                # tripping state's normalised scores: TrackerConfig.accumulate)
                self.blamed = None if update is None else blame(self.evidence, self._group_columns)
                blamed = ("" if self.blamed is None else f"; largest error: {self.blamed.group} (mean normalised "
                          f"score {self.blamed.score:.3g})")
                what = ("kinematic consistency score (position / velocity against the integrated rates)"
                        if self._by_consistency else "smoothed early score")
                self.trip_reason = (
                    f"{what} {verdict.score:.3g} above {d.error_threshold:g} for "
                    f"{d.persistence_steps} steps; {where}{blamed}")
            else:
                self.trip_reason = f"{self.decision.trip_reason}; {where}"
            return True
        if not verdict.tripped and self._stop_published:  # only without latch: the decision cleared
            self._stop_published = False
            self.trip_reason = ""
            return False
        return None

    def _new_flight(self, step: int) -> LogEvent:
        """Stamps jumped back by more than the horizon: a new flight (the bridge restarted)."""
        self.counters.new_flights += 1
        event = LogEvent("warning", "new_flight", (
            f"state step {step} is far older than step {self.newest_step}: new flight, trackers reset"
            + (" (the latched stop stays until reset)" if self.decision.tripped else "")))
        self.tracker.reset()
        self.reward_tracker.reset()
        if self.consistency is not None:
            self.consistency.reset()
        self.last_residual, self._by_consistency = None, False
        if not self.decision.tripped:
            self.decision.reset()
        for store in (self._early, self._judged, self._stamps, self._rows, self._held, self._held_rewards):
            store.clear()
        self.pairer.clear()
        self.newest_step = None
        self.last_prediction_step = None
        self.last_reward_step = None
        return event

    # ------------------------------------------------------------------ predictions and rewards
    def add_prediction(self, stamp_ns: int, obs_pred: np.ndarray,
                       reward_pred: Optional[np.ndarray]) -> Tuple[LogEvent, ...]:
        """The world model's prediction of base ``stamp``: ``obs_pred`` (n, m) in the order of
        :attr:`names`, ``reward_pred`` (n,) or None. Returns events to log."""
        self.counters.predictions += 1
        step, logs = self.step_of(stamp_ns, "prediction")
        if step is None:
            return logs
        if not self.order.plausible(stamp_ns):
            return self._implausible(stamp_ns, "prediction")
        self.last_prediction_step = step
        events = list(self._add_prediction(self.tracker, self._held, step, obs_pred))
        if reward_pred is not None:
            events += self._add_prediction(self.reward_tracker, self._held_rewards, step,
                                           np.asarray(reward_pred, np.float64)[:, None])
        if self._deferred is not None and step == self._deferred.step - 1:
            self._judge_deferred(met=True)  # the node publishes it: take_released()
        return tuple(events)

    def reject_prediction(self, stamp_ns: int, reason: Any) -> Tuple[LogEvent, ...]:
        """A prediction the decoder refused (counted, with the event to log)."""
        self.counters.predictions += 1
        return self._rejected(stamp_ns / 1e9, reason)

    def _rejected(self, stamp_s: float, reason: Any) -> Tuple[LogEvent, ...]:
        self.counters.rejected_predictions += 1
        return (LogEvent("warning", "rejected_prediction", (
            f"rejected prediction stamped {stamp_s:.3f} s (#{self.counters.rejected_predictions}): {reason}")),)

    def _add_prediction(self, tracker: ErrorTracker, held: Dict[int, np.ndarray], step: int,
                        pred: np.ndarray) -> Tuple[LogEvent, ...]:
        """Prediction of base ``step`` into ``tracker`` now, or once state ``step`` is in."""
        last = tracker.last_step
        if last is None or step > last:
            held[step] = pred
            while len(held) > self.horizon:
                del held[min(held)]
                self.counters.held_predictions_dropped += 1
            return ()
        try:
            tracker.add_prediction(step, pred)
        except ValueError as exc:  # a shape the tracker refuses
            return self._rejected(step * self.config.period_ns / 1e9, exc)
        return ()

    def _release(self, tracker: ErrorTracker, held: Dict[int, np.ndarray]) -> None:
        """Hand the held predictions whose base state has now been added to ``tracker``."""
        last = tracker.last_step
        if last is None:
            return
        for base in sorted(b for b in held if b <= last):
            self._add_prediction(tracker, held, base, held.pop(base))

    def add_reward(self, stamp_ns: int, reward: float) -> Tuple[LogEvent, ...]:
        """The reward r_t received on reaching state t (task state of the policy)."""
        self.counters.task_states += 1
        step, logs = self.step_of(stamp_ns, "task state")
        if step is None:
            return logs
        if not self.order.plausible(stamp_ns):
            return self._implausible(stamp_ns, "task state")
        if not math.isfinite(reward):
            return self.reject_task_state(stamp_ns, f"reward is not finite ({reward})", counted=True)
        upd = self.reward_tracker.add_observation(step, np.array([reward], dtype=np.float64))
        self._release(self.reward_tracker, self._held_rewards)
        self.last_reward_step = step
        for h in upd.horizon:
            row = self._rows.setdefault(h.base_step, _RowParts())
            row.reward_error, row.reward_done = h.obs_error, True
        return ()

    def _implausible(self, stamp_ns: int, what: str) -> Tuple[LogEvent, ...]:
        """A prediction or task state stamped further than ``max_stamp_jump_s`` from the newest
        state: it cannot belong to this flight (dropped, counted)."""
        self.counters.implausible_stamps += 1
        return (LogEvent("warning", "implausible_stamp", (
            f"{what} stamped {stamp_ns / 1e9:.3f} s is more than {self.config.max_stamp_jump_s:g} s from the "
            f"newest state ({self._newest_stamp_s()}); dropped (#{self.counters.implausible_stamps})")),)

    def reject_task_state(self, stamp_ns: int, reason: str, counted: bool = False) -> Tuple[LogEvent, ...]:
        """A task state without a usable reward (counted; ``counted``: already in ``task_states``)."""
        self.counters.task_states += not counted
        self.counters.rejected_task_states += 1
        return (LogEvent("warning", "rejected_task_state", (
            f"task state stamped {stamp_ns / 1e9:.3f} s: {reason} (#{self.counters.rejected_task_states})")),)

    # ------------------------------------------------------------------ error rows
    def flush_rows(self) -> List[ErrorRow]:
        """Rows of ``/monitor/errors`` that are complete now: eq. 1 known and eq. 2 known, or
        ``reward_grace_steps`` waited for it."""
        out: List[ErrorRow] = []
        newest = self.newest_step
        for base in sorted(self._rows):
            parts = self._rows[base]
            if parts.horizon is None:
                continue
            waited = newest is not None and newest >= base + self.horizon + self.config.reward_grace_steps
            if parts.reward_done or waited:
                out.append(self._row(base, parts))
                del self._rows[base]
        while len(self._rows) > 2 * self.horizon:  # e.g. rewards for states never seen
            del self._rows[min(self._rows)]
            self.counters.error_rows_dropped += 1
        if newest is not None:
            for old in [s for s in self._early if s < newest - 2 * self.horizon]:
                del self._early[old]
                self._judged.pop(old, None)
                self._stamps.pop(old, None)
        self.counters.error_rows_published += len(out)
        return out

    def pending_horizon_errors(self) -> List[HorizonError]:
        """Eq. 1 of the bases whose row still waits for its reward error (end of a recording)."""
        return [parts.horizon for _, parts in sorted(self._rows.items()) if parts.horizon is not None]

    def _row(self, base: int, parts: _RowParts) -> ErrorRow:
        h = parts.horizon
        early = self._early.get(base)
        nan = math.nan
        m = len(self.names)
        stamp_ns = self._stamps.get(base, int(round(base * self.config.period_ns)))
        return ErrorRow(
            base_step=base, stamp_ns=stamp_ns, obs_error=h.obs_error,
            reward_error=nan if parts.reward_error is None else parts.reward_error, steps_used=h.steps_used,
            early_score=nan if early is None or early.score is None else early.score,
            smoothed=self._judged.get(base, nan),
            n_predictions=nan if early is None else float(early.n_predictions),
            obs_per_variable=np.asarray(h.per_variable, np.float64),
            early_per_variable=np.full(m, nan) if early is None else early.per_variable_error)

    def check_clock(self, now_s: float, stamp_ns: int) -> Tuple[LogEvent, ...]:
        """Once per run: a warning when state stamps and the node clock ``now_s`` are far apart."""
        gap = abs(now_s - stamp_ns / 1e9)
        if self._clock_warned or gap <= self.config.clock_mismatch_warn_s:
            return ()
        self._clock_warned = True
        return (LogEvent("warning", "clock", (
            f"state stamps are {gap:.3g} s from this node's clock: STALE timing needs them on one clock "
            "(run with use_sim_time:=true when the bridge publishes /clock)")),)

    def describe(self) -> str:
        """One line saying what is monitored and how (the node logs it at start-up)."""
        d = self.params.decision
        return (f"monitoring {len(self.names)} variables ({', '.join(self.layout.groups)}), horizon {self.horizon}, "
                f"thresholds warn {d.warn_threshold:g} / error {d.error_threshold:g} x {d.persistence_steps} steps, "
                f"{'calibrated' if self.calibrated else 'UNCALIBRATED (raw-unit placeholders)'}, "
                f"{self.config.control_hz:g} Hz")

    # ------------------------------------------------------------------ reset, poll, report
    def reset(self, now_s: float) -> Tuple[bool, str]:
        """Clear a latched trip (``monitor/reset``). Returns (was tripped, message)."""
        was = self.decision.tripped
        trip_step = self.decision.poll(now_s).trip_step
        judging = self.decision.last_judged_time is not None
        # Past the warm-up the stale clock keeps running from the reset: a monitor reset while the
        # world model is still dead must trip again, not stay STALE for ever.
        self.decision.reset(stale_since=now_s if judging else None)
        self.counters.resets += 1
        self._stop_published = False
        self._trip_by_clock = False
        self.trip_reason = ""
        self.blamed = None
        message = f"cleared the stop latched at step {trip_step}" if was else "was not tripped"
        if self.config.latch_file:
            try:
                clear_latch(self.config.latch_file)
                message += f"; cleared {self.config.latch_file}"
            except OSError as exc:  # the next start-up will come back tripped: safe, but say so
                message += f"; could NOT clear {self.config.latch_file} ({exc}): a restart comes back tripped"
        if self.world_model_id is not None and self.calibrated_model and self.world_model_id != self.calibrated_model:
            self.check_model(self.world_model_id, now_s)  # still another model's predictions: trips again
            message += f"; the world model still runs {self.world_model_id or '(unnamed model)'}: tripped again"
        return was, message

    # ------------------------------------------------------------------ the model judged
    @property
    def calibrated_model(self) -> str:
        """The model the calibration was made for ("" when it does not say)."""
        return self.params.calibration.model if self.params.calibration is not None else ""

    def check_model(self, model_id: str, now_s: float) -> Tuple[LogEvent, ...]:
        """The world model announced the model it runs (``world_model/model``). The thresholds and
        the normaliser are in units of one model's nominal errors: another model's predictions
        cannot be judged by them, so a mismatch trips the stop at once (latched, published by
        the next :meth:`poll_stop`). A calibration that names no model is not checked (said)."""
        self.world_model_id = model_id
        expected = self.calibrated_model
        if not expected:
            return (LogEvent("warning", "model", f"the world model runs {model_id or '(unnamed model)'}; the "
                                                 "calibration does not name its model: not checked"),)
        if model_id == expected:
            return (LogEvent("info", "model", f"the world model runs {model_id}, the calibrated model"),)
        self._trip_by_clock = True
        self.decision.trip(f"model mismatch: the world model runs {model_id or '(unnamed model)'}, the "
                           f"calibration is for {expected}", now_s, self.newest_step)
        return ()

    # ------------------------------------------------------------------ latch file
    def _restore_latch(self) -> Tuple[LogEvent, ...]:
        """At start-up: come back tripped when the latch file says so, or cannot be trusted."""
        path = self.config.latch_file
        if not path:
            return ()
        record = read_latch(path)
        if not record.tripped:
            try:  # create it now: a path that cannot be written fails at start-up, not at the trip
                write_latch(path, record)
            except OSError as exc:
                raise ValueError(f"parameter latch_file: cannot write {path!r}: {exc}") from None
            return (LogEvent("info", "latch", f"latch file {path}: not tripped"),)
        reason = record.reason if record.problem else f"restored from {path}: {record.reason}"
        self.decision.trip(reason, record.trip_time, record.trip_step)
        self._stop_published = True
        self.trip_reason = reason
        return (LogEvent("error", "latch", f"EMERGENCY STOP restored at start-up: {reason}"),)

    def _persist_trip(self, verdict: Verdict) -> Tuple[LogEvent, ...]:
        path = self.config.latch_file
        if not path:
            return ()
        try:
            write_latch(path, LatchRecord(True, self.trip_reason, verdict.trip_step, verdict.trip_time))
        except OSError as exc:  # the stop itself stands; only its survival of a restart is lost
            return (LogEvent("error", "latch", f"could not persist the trip to {path}: {exc}"),)
        return ()

    def poll_stop(self, now_s: float, wall_s: float) -> Tuple[Verdict, Optional[bool], Tuple[LogEvent, ...]]:
        """:meth:`poll`, plus the stop to publish (True when the poll path tripped it now) and the
        events to log."""
        if self._deferred is not None and wall_s - self._deferred.wall_s > self.config.prediction_wait_s:
            self._judge_deferred()  # the wait ran out: judged without it (take_released())
        verdict = self.poll(now_s, wall_s)
        stop = self._stop_change(verdict)
        if not stop:
            return verdict, stop, ()
        return verdict, stop, (LogEvent("error", "trip", f"EMERGENCY STOP: {self.trip_reason}"),
                               *self._persist_trip(verdict))

    def poll(self, now_s: float, wall_s: float) -> Verdict:
        """The decision at node-clock ``now_s``, STALE also when no state came for
        ``wall_state_timeout_s`` of wall time (``wall_s``).

        Poll-path stale trip: once a state has been judged, no new valid state *arriving* for longer
        than ``decision.stale_trip_s`` of node-clock time (measured from the node clock at the last
        arrival, so a monitor working through a backlog does not count as stale; invalid states,
        duplicates, re-sends and suspect stamps do not count as arrivals) trips the stop.
        Why node clock and not wall time: under ``use_sim_time`` a dead bridge also stops
        ``/clock``, and a frozen sim is a frozen vehicle (nothing to stop; and the end of every
        lock-step flight would trip); on a vehicle the node clock is the system clock, which keeps
        running, so a dead state source trips. (Call :meth:`_stop_change` via :meth:`poll_stop`.)

        The wall-time STALE replaces any other reason of an untripped verdict, a per-state STALE
        included: when the last state before a freeze was unjudged (a late prediction), "no state
        for ... s of wall time" is what is wrong now, not the missing prediction.
        """
        limit = self.params.decision.stale_trip_s
        if (not self.decision.tripped and self.decision.last_judged_time is not None
                and self._last_state_clock is not None and now_s - self._last_state_clock > limit):
            age = now_s - self._last_state_clock
            self._trip_by_clock = True
            self.decision.trip(f"stale: no state for {age:.3g} s of node-clock time (limit {limit:g} s)",
                               now_s, self.newest_step)
        verdict = self.decision.poll(now_s)
        wall_limit = self.config.wall_state_timeout_s
        if wall_limit > 0 and not verdict.tripped and self._last_state_wall is not None:
            age = wall_s - self._last_state_wall
            if age > wall_limit:
                verdict = dataclasses.replace(
                    verdict, state=MonitorState.STALE,
                    reason=f"no state for {age:.3f} s of wall time (limit {wall_limit:g} s)")
        return verdict

    def report(self, verdict: Verdict) -> List[Tuple[str, Any]]:
        """Key/value pairs of the diagnostics status (formatting is the node's)."""
        d = self.params.decision
        upd = self.last_update
        values: List[Tuple[str, Any]] = [
            ("state", verdict.state.name), ("score", verdict.score),
            ("raw_score", None if upd is None else upd.score),
            ("consecutive_over", verdict.consecutive_over), ("tripped", verdict.tripped),
            ("trip_step", verdict.trip_step), ("trip_time", verdict.trip_time), ("trip_reason", self.trip_reason),
            ("warn_threshold", d.warn_threshold), ("error_threshold", d.error_threshold),
            ("persistence_steps", d.persistence_steps), ("calibrated", self.calibrated),
            ("calibrated_model", self.calibrated_model), ("world_model_model", self.world_model_id),
            ("blamed_group", None if self.blamed is None else self.blamed.group),
            ("blamed_group_score", None if self.blamed is None else self.blamed.score),
            ("last_state_step", self.newest_step), ("last_prediction_step", self.last_prediction_step),
            ("last_reward_step", self.last_reward_step),
            ("n_predictions", None if upd is None else upd.n_predictions),
        ]
        if upd is not None:
            values += [(f"score.{n}", float(v)) for n, v in zip(self.names, upd.per_variable_score)]
            values += [(f"error.{n}", float(v)) for n, v in zip(self.names, upd.per_variable_error)]
        if self.params.consistency is not None:
            cs = self.params.consistency
            res = self.last_residual
            values += [("consistency.window_steps", cs.window_steps), ("consistency.gain", cs.gain),
                       ("consistency.offset", cs.offset),
                       ("consistency.drives_score", self._by_consistency),
                       ("consistency.score", None if res is None else consistency_score(res, cs))]
            if res is not None:
                values += [(f"consistency.residual.{n}", float(v)) for n, v in zip(CHANNELS, res)]
        values += list(dataclasses.asdict(self.counters).items())
        values += [(f"tracker.{k}", v) for k, v in self.tracker.counters.as_dict().items()]
        values += [(f"reward_tracker.{k}", v) for k, v in self.reward_tracker.counters.as_dict().items()]
        return values


__all__ = ["NODE_DESCRIPTIONS", "ErrorRow", "LogEvent", "MonitorCounters", "MonitorNodeConfig", "MonitorRuntime", "REWARD_VARIABLE", "STATE_GROUPS",
           "StateResult", "monitor_layout"]
