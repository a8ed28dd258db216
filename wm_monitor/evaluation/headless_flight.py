"""Headless flights with the monitor: the node runtimes without DDS (pure logic, no rclpy).

One episode is flown through the runtimes the ROS nodes run: ``FlightEnv`` (sim + fault schedule),
each state turned into what its odometry + IMU messages carry (``task.sensed_state``, the same
function the nodes apply to the messages), ``PolicyRuntime`` (the policy node: course, observation,
filter, actor), the world model's imagination with ``first_action`` = the action actually sent, and
``MonitorRuntime`` (the monitor node: pairing-free states, predictions, rewards, decision), with the
benchmark's baselines fed the very same steps. test/test_one_timeline.py flies a seed through the DDS
nodes and here and checks the per-step scores agree.

Timeline at control step t (ARCHITECTURE.md, "Timeline"), as the nodes see it::

    x_t arrives (odometry of state t, reward r_t received on reaching it)
      policy:       latent_t = filter.update(x_t, a_{t-1});  a_t = actor(latent_t);  a_t sent
      world model:  P_t = imagine(latent_t, n, first_action=a_t)   rows = x̂_{t+1} .. x̂_{t+n}
      monitor:      add_observation(t, x_t, r_t)   (early score of x_t against P_{t-1} .. P_{t-n})
                    add_prediction(t, P_t)
    the sim steps with a_t -> x_{t+1}

Two ways to run the world model, with the same result (the imagination does not feed back into the
flight unless the monitor may stop it):

* ``after_trip="continue"`` (benchmark scoring): the flight goes on after a trip, so the predictions
  are computed after the flight from the recorded latents in batches (``Agent.imagine_batch``), and
  the monitor and baselines are then fed step by step in the order above. Much faster on a CPU.
* ``after_trip="land"`` (the demo's behaviour): ``WorldModelRuntime`` (the world-model node, with
  its own filter) and the monitor run inside the loop; when the early score trips,
  ``sim.begin_emergency_landing()`` is called before a_t is applied (the e-stop wins the race with
  that step's command), and the flight records until touchdown.

All per-step arrays are indexed by state s = 0..T (T control steps flown): a prediction made at base
s is ``predictions[s]`` and its row i-1 is compared with ``obs[s + i]``.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch

from sim_bridge.faults import FaultSchedule
from sim_bridge.quadcopter import SimConfig
from wm_monitor.common.units import NANOSECONDS_PER_SECOND
from wm_monitor.monitor.baselines import (AttitudeLimitDetector, BaselineConfig, EarlyScoreDetector,
                                          LinearDynamicsModel, LinearModelDetector, PaperHorizonDetector,
                                          StepInput, baseline_tracker_config, one_step_detector)
from wm_monitor.monitor.params import MonitorParams
from wm_monitor.monitor.error_tracker import (Decision, DecisionConfig, Normaliser, StepUpdate, TrackerConfig,
                                              decision_trace)
from wm_monitor.runtime.monitor import ErrorRow, MonitorNodeConfig, MonitorRuntime, monitor_layout
from wm_monitor.runtime.policy import PolicyRuntime
from wm_monitor.runtime.world_model import WorldModelRuntime
from wm_monitor.task.flight_env import FlightEnv
from wm_monitor.task.observation import ObservationLayout
from wm_monitor.task.sensed_state import ImuReading, OdometryReading, readings_from_vehicle, sensed_state

AFTER_TRIP_MODES = ("continue", "land")
EARLY = "early"
ONE_STEP = "one_step"
PAPER = "paper_horizon"
LINEAR = "linear"
ATTITUDE = "attitude_limit"
DETECTORS = (EARLY, ONE_STEP, PAPER, LINEAR, ATTITUDE)
# Detectors scored like ours (ErrorTracker early score); they take a normaliser and record abs errors.
TRACKER_DETECTORS = (EARLY, ONE_STEP, LINEAR)
# Starts per batched imagination call: bounds memory (chunk x n x feat floats).
DEFAULT_IMAGINE_CHUNK = 512
RECORD_ONLY = DecisionConfig(sys.float_info.max, sys.float_info.max)
"""The decision of a flight flown without one (calibration records errors before any threshold
exists): thresholds no score can exceed, so the monitor judges and records but never trips."""


def monitored_variables(layout: ObservationLayout, groups: Sequence[str]) -> Tuple[np.ndarray, Tuple[str, ...]]:
    """Indices and names of the variables of ``groups`` in ``layout`` (vector order), as the monitor
    node maps ``monitored_groups`` of config/monitor.yaml."""
    sub = ObservationLayout(groups=layout.groups, monitored=tuple(groups))
    return sub.monitored_indices, sub.monitored_names


def monitored_group_columns(layout: ObservationLayout, groups: Sequence[str]) -> Dict[str, List[int]]:
    """Group name -> columns within the monitored variables (for ``detection_metrics.group_errors``)."""
    return ObservationLayout(groups=layout.groups, monitored=tuple(groups)).monitored_group_columns


def monitored_groups_of(names: Sequence[str]) -> Tuple[str, ...]:
    """The groups of monitored variable names (``position.x`` -> ``position``), in order."""
    return tuple(dict.fromkeys(n.split(".")[0] for n in names))


class MonitorDetector:
    """Ours: the monitor node's ``MonitorRuntime`` with the node's ``MonitorParams``, fed one flight
    step at a time as the node is: the state (its odometry + IMU readings), then the prediction made
    at it, then its reward. ``params.decision`` is replaced per flight (:meth:`reset`)."""

    name = EARLY

    def __init__(self, params: MonitorParams, agent_names: Sequence[str], control_hz: float,
                 gravity: float) -> None:
        names = monitor_layout(params.monitored_groups).monitored_names
        self.names = names
        self._params = params
        # prediction_wait_s 0: here P_{s-1} is added before state s, nothing is in flight, so a
        # missing prediction will never come (the node waits only for the transport).
        self._config = MonitorNodeConfig(control_hz=float(control_hz), gravity=float(gravity), prediction_wait_s=0.0)
        # columns of the monitored names in the world model's prediction (the decoder maps by name too)
        self._columns = np.array([list(agent_names).index(n) for n in names], dtype=np.int64)
        self.reset()

    def reset(self, decision: Optional[DecisionConfig] = None) -> None:
        """A new flight; ``decision``: the thresholds that may stop it (None: record only)."""
        params = dataclasses.replace(self._params, decision=decision or RECORD_ONLY)
        self.runtime = MonitorRuntime(params, self._config)
        self.last_update: Optional[StepUpdate] = None
        self.rows: List[ErrorRow] = []

    def stamp_ns(self, step: int) -> int:
        return int(round(step * NANOSECONDS_PER_SECOND / self._config.control_hz))

    @property
    def evidence(self) -> np.ndarray:
        """The per-variable evidence the runtime blames a trip on (``MonitorRuntime.evidence``)."""
        return self.runtime.evidence

    def update(self, inp: StepInput) -> float:
        stamp = self.stamp_ns(inp.step)
        result = self.runtime.add_state(stamp, inp.odometry, inp.imu, wall_s=0.0)
        self.last_update = result.update
        if inp.obs_pred is not None:
            reward_pred = None if inp.reward_pred is None else np.asarray(inp.reward_pred, np.float64)
            self.runtime.add_prediction(stamp, np.asarray(inp.obs_pred, np.float64)[:, self._columns], reward_pred)
        if inp.reward is not None:
            self.runtime.add_reward(stamp, inp.reward)
        self.rows += self.runtime.flush_rows()
        return result.score if result.score is not None else math.nan


@dataclass
class DetectorBank:
    """Our early-score tracker and the baselines, each fed the same ``StepInput`` per state.

    agent_names: the agent layout's variable names (the prediction's columns). monitor_params: ours,
    whole: every section the monitor node reads from config/monitor.yaml (tracker, groups,
    normaliser, consistency term, ...; the decision is set per flight), so that the benchmark scores
    what the node runs. None: ours records the world-model score alone in raw units over the groups
    of ``names``, as calibration does. tracker_config: the baselines' base TrackerConfig (None:
    ``monitor_params.tracker``, else the defaults; given with monitor_params it must equal its
    tracker). normalisers: per baseline tracker detector (one_step, linear), or ours' (early) only
    without monitor_params; missing or None = raw units. linear_model: None leaves the linear
    baseline out (it must be fitted first). detectors: which to run (default all that can run).
    control_hz, gravity: the monitor node's (stamps, acceleration).
    """

    indices: np.ndarray
    names: Tuple[str, ...]
    attitude_index: int
    tracker_config: Optional[TrackerConfig] = None
    baseline_config: BaselineConfig = BaselineConfig()
    normalisers: Mapping[str, Optional[Normaliser]] = field(default_factory=dict)
    linear_model: Optional[LinearDynamicsModel] = None
    detectors: Optional[Sequence[str]] = None
    agent_names: Optional[Sequence[str]] = None
    control_hz: float = MonitorNodeConfig.control_hz
    gravity: float = MonitorNodeConfig.gravity
    monitor_params: Optional[MonitorParams] = None

    def __post_init__(self) -> None:
        if self.agent_names is None:
            raise ValueError("agent_names: the agent layout's variable names are needed (prediction columns)")
        wanted = tuple(self.detectors) if self.detectors is not None else tuple(
            d for d in DETECTORS if d != LINEAR or self.linear_model is not None)
        unknown = [d for d in wanted if d not in DETECTORS]
        if unknown:
            raise ValueError(f"detectors: unknown {unknown}; known {list(DETECTORS)}")
        if EARLY not in wanted:
            raise ValueError("detectors: 'early' (ours) is always run")
        if LINEAR in wanted and self.linear_model is None:
            raise ValueError("detectors: 'linear' needs a fitted linear_model")
        bad = [k for k in self.normalisers if k not in TRACKER_DETECTORS]
        if bad:
            raise ValueError(f"normalisers: {bad} take no normaliser (only {list(TRACKER_DETECTORS)})")
        ours = self._ours_params()
        self.tracker_config = ours.tracker
        tc, bc = self.tracker_config, self.baseline_config
        nz = dict(self.normalisers)
        made: Dict[str, Any] = {EARLY: MonitorDetector(ours, self.agent_names, self.control_hz, self.gravity)}
        if made[EARLY].names != tuple(self.names):
            raise ValueError(f"monitored names {tuple(self.names)} are not ours' groups "
                             f"{list(ours.monitored_groups)} in layout order")
        if ONE_STEP in wanted:
            made[ONE_STEP] = one_step_detector(
                self.indices, self.names, baseline_tracker_config(tc, bc.one_step.ema_alpha),
                nz.get(ONE_STEP))
        if PAPER in wanted:
            made[PAPER] = PaperHorizonDetector(self.indices, self.names, tc.horizon,
                                               bc.paper_horizon.ema_alpha, bc.paper_horizon.min_steps_used)
        if LINEAR in wanted:
            made[LINEAR] = LinearModelDetector(
                self.linear_model, self.indices, self.names,
                baseline_tracker_config(tc, bc.linear_model.ema_alpha), nz.get(LINEAR))
        if ATTITUDE in wanted:
            a = bc.attitude_limit
            made[ATTITUDE] = AttitudeLimitDetector(self.attitude_index, a.roll_limit_deg, a.pitch_limit_deg,
                                                   a.trigger_time_s)
        self.bank: Dict[str, Any] = made

    def _ours_params(self) -> MonitorParams:
        """Ours' parameters: ``monitor_params`` (checked against the other fields), or the
        record-only world-model score of ``names`` (calibration's)."""
        mp = self.monitor_params
        if mp is None:
            return MonitorParams(tracker=self.tracker_config or TrackerConfig(), decision=RECORD_ONLY,
                                 monitored_groups=monitored_groups_of(self.names),
                                 normaliser=dict(self.normalisers).get(EARLY))
        if EARLY in self.normalisers:
            raise ValueError("normalisers: ours' (early) comes from monitor_params.normaliser; give it once")
        if self.tracker_config is not None and self.tracker_config != mp.tracker:
            raise ValueError(f"tracker_config {self.tracker_config} differs from monitor_params.tracker "
                             f"{mp.tracker}: ours and the baselines share one tracker config")
        return dataclasses.replace(mp, decision=RECORD_ONLY)

    @property
    def early(self) -> MonitorDetector:
        return self.bank[EARLY]

    def reset(self, decision: Optional[DecisionConfig] = None) -> None:
        """A new flight; ``decision``: the thresholds that may stop it (None: ours records only)."""
        for name, det in self.bank.items():
            det.reset(decision) if name == EARLY else det.reset()

    def step(self, inp: StepInput) -> Dict[str, float]:
        """Feed one state to every detector; returns name -> score (NaN = not judged)."""
        return {name: float(det.update(inp)) for name, det in self.bank.items()}


@dataclass
class FlightRecord:
    """Per-state arrays of one headless flight (length T + 1 for states 0..T unless noted).

    time (s); obs (T+1, D); actions (T+1, A): a_s chosen after x_s (NaN at the last state);
    rewards: r on reaching x_s (NaN at s = 0); predictions (T+1, n, D) / reward_predictions
    (T+1, n): made at base s (NaN where none); abs_errors (T+1, n, m): ours' StepUpdate.abs_errors
    (raw, normaliser-independent); per_variable_evidence (T+1, m): ours' per-variable evidence after
    state s (``ErrorTracker.evidence``: what the monitor blames a trip on, ``monitor.attribution``);
    early_raw / early_smoothed: ours' score; obs_error /
    reward_error / horizon_steps_used: paper eq. 1/2 of base s (NaN / 0 when never completed);
    fault_active: a fault acted during the step that produced x_s (sensor faults: at its report);
    true_position (T+1, 3): where the vehicle was at state s (the sim's, not the reported one);
    scores: detector -> (T+1,) score trace; detector_abs_errors: linear baseline's abs errors;
    trip_step / trip_time: where the stopping detector (``stop_on``, ours by default) tripped (only
    with a decision config).
    """

    seed: int
    faults: List[Dict[str, Any]]
    time: np.ndarray
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    predictions: np.ndarray
    reward_predictions: np.ndarray
    abs_errors: np.ndarray
    per_variable_evidence: np.ndarray
    early_raw: np.ndarray
    early_smoothed: np.ndarray
    obs_error: np.ndarray
    reward_error: np.ndarray
    horizon_steps_used: np.ndarray
    fault_active: np.ndarray
    true_position: np.ndarray
    scores: Dict[str, np.ndarray]
    detector_abs_errors: Dict[str, np.ndarray]
    termination_reason: Optional[str]
    corners_reached: int
    completed_square: bool
    after_trip: str
    control_hz: float
    trip_step: Optional[int] = None
    trip_time: Optional[float] = None
    landed: bool = False

    @property
    def steps(self) -> int:
        """States recorded (T + 1)."""
        return int(self.time.size)

    @property
    def duration_s(self) -> float:
        return float(self.time[-1] - self.time[0]) if self.time.size > 1 else 0.0


def _step_inputs(obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, preds: np.ndarray,
                 rpreds: np.ndarray, s: int, readings: Optional[Sequence[Tuple[OdometryReading, ImuReading]]] = None
                 ) -> StepInput:
    has_pred = bool(np.isfinite(preds[s]).any())
    act = actions[s] if np.all(np.isfinite(actions[s])) else None
    rew = float(rewards[s]) if np.isfinite(rewards[s]) else None
    odom, imu = readings[s] if readings is not None else (None, None)
    return StepInput(step=s, obs=obs[s], action=act, reward=rew,
                     obs_pred=preds[s] if has_pred else None,
                     reward_pred=rpreds[s] if has_pred else None, odometry=odom, imu=imu)


class _Recorder:
    """Collects detector outputs per state in the node order."""

    def __init__(self, bank: DetectorBank) -> None:
        self.bank = bank
        self.scores: Dict[str, List[float]] = {k: [] for k in bank.bank}
        self.abs_errors: List[np.ndarray] = []
        self.per_variable_evidence: List[np.ndarray] = []
        self.linear_abs: List[np.ndarray] = []
        self.early_raw: List[float] = []
        self.early_smoothed: List[float] = []

    def feed(self, inp: StepInput) -> Dict[str, float]:
        out = self.bank.step(inp)
        for k, v in out.items():
            self.scores[k].append(v)
        upd = self.bank.early.last_update
        self.abs_errors.append(upd.abs_errors.astype(np.float32))
        self.per_variable_evidence.append(self.bank.early.evidence.astype(np.float32))
        self.early_raw.append(upd.score if (upd.accepted and upd.score is not None) else math.nan)
        self.early_smoothed.append(out[EARLY])
        if LINEAR in self.bank.bank:
            self.linear_abs.append(self.bank.bank[LINEAR].last_update.abs_errors.astype(np.float32))
        return out

    def horizon_errors(self) -> Dict[int, Tuple[float, float, int]]:
        """Base step -> (eq. 1, eq. 2, states used): the monitor's error rows, and the bases whose
        row is still waiting for its reward error when the flight ended (eq. 2 then NaN)."""
        out = {r.base_step: (r.obs_error, r.reward_error, r.steps_used) for r in self.bank.early.rows}
        for h in self.bank.early.runtime.pending_horizon_errors():
            out.setdefault(h.base_step, (h.obs_error, math.nan, h.steps_used))
        return out


def fly(agent: Any, env: FlightEnv, seed: int, bank: DetectorBank, faults: Optional[Sequence[Mapping]] = None,
        max_steps: Optional[int] = None, after_trip: str = "continue",
        decision_config: Optional[DecisionConfig] = None, keep_predictions: bool = True,
        imagine_chunk: int = DEFAULT_IMAGINE_CHUNK, stop_on: str = EARLY, after_corner: int = 0) -> FlightRecord:
    """Fly one episode (seed, fault list as in config/faults/*.yaml) and run the monitor on it.

    ``env`` is reused across flights (its fault schedule is replaced); ``bank`` is reset here.
    ``decision_config``: the calibrated decision of detector ``stop_on`` (default ours); with it the
    trip step/time are recorded (and ``after_trip="land"`` needs it: that detector's trip lands the
    vehicle, so a baseline's stop can be flown in the loop too). ``keep_predictions=False`` drops the
    (T+1, n, D) predictions from the record (memory) once the monitor has used them.
    ``after_corner`` > 0: the faults' ``start`` times count from the state at which the agent has
    reached that many corners (a fault in a corner turn); until then no fault acts, and a flight that
    never gets there flies without its fault.
    """
    if after_trip not in AFTER_TRIP_MODES:
        raise ValueError(f"after_trip must be one of {AFTER_TRIP_MODES}, got {after_trip!r}")
    if stop_on not in bank.bank:
        raise ValueError(f"stop_on: {stop_on!r} is not a detector of the bank {list(bank.bank)}")
    if after_trip == "land" and decision_config is None:
        raise ValueError("after_trip='land' needs a decision_config (the thresholds that stop the flight)")
    n = bank.tracker_config.horizon
    if after_corner < 0:
        raise ValueError(f"after_corner must be >= 0, got {after_corner}")
    pending = list(faults) if faults and after_corner > 0 else None  # armed at the corner
    schedule = FaultSchedule.from_config(None if pending else (list(faults) if faults else None))
    env.sim.faults = schedule
    online = after_trip == "land"
    gravity = env.sim_config.gravity
    env.reset(seed=seed)  # first: with a course envelope the reset draws this flight's course
    policy = PolicyRuntime(agent, env.course.config)
    world_model = WorldModelRuntime(agent, env.course.config, horizon=n, control_hz=1.0 / env.dt) if online else None
    # ours decides in its runtime (as the node); a baseline's decision runs on its score, as alarm_trace does
    baseline_stop = Decision(decision_config) if stop_on != EARLY and decision_config is not None else None
    bank.reset(decision_config if stop_on == EARLY else None)
    monitor = bank.early.runtime
    baseline_verdict = None
    stamp_ns = bank.early.stamp_ns
    rec = _Recorder(bank)
    limit = env.max_steps if max_steps is None else min(int(max_steps), env.max_steps)

    obs_l: List[np.ndarray] = []
    time_l: List[float] = []
    rew_l: List[float] = []
    fault_l: List[bool] = [bool(schedule.active(float(env.state.time)))]
    readings_l: List[Tuple[OdometryReading, ImuReading]] = []
    true_l: List[np.ndarray] = []
    act_l: List[np.ndarray] = []
    latents: List[Any] = []
    preds_l: List[np.ndarray] = []
    rpreds_l: List[np.ndarray] = []
    landing = False
    reason: Optional[str] = None
    nan_pred, nan_rpred = np.full((n, env.obs_dim), np.nan), np.full(n, np.nan)
    steps = 0
    while True:
        s = len(obs_l)
        odom, imu = readings_from_vehicle(env.state)     # what the bridge publishes
        sensed = sensed_state(odom, imu, gravity, float(env.state.time))
        readings_l.append((odom, imu))
        time_l.append(sensed.time)
        true_l.append(env.sim.true_position)

        def observe(last_action: np.ndarray, course: Any) -> np.ndarray:
            return env.layout.build(sensed, last_action, course)

        done = steps >= limit or (landing and env.sim.landed)
        step = policy.step(stamp_ns(s), sensed.position, sensed.orientation, observe)   # policy node
        if step.skipped is not None or step.action is None:
            raise RuntimeError(f"policy runtime skipped state {s}: {step.skipped}")
        obs_l.append(np.asarray(step.obs, np.float64))
        rew_l.append(math.nan if step.task.first else step.task.reward)
        applied = env.scaling.to_action(step.command)                # what the bridge flies (clipped)
        act_l.append(np.full(env.action_dim, np.nan) if done else applied)
        if online:
            pred = None
            if not done:
                world_model.observe(stamp_ns(s), sensed.position, sensed.orientation, observe)
                world_model.add_command(stamp_ns(s), step.command)
                pred = world_model.predict()
            preds_l.append(nan_pred if pred is None else pred.obs.astype(np.float64))
            rpreds_l.append(nan_rpred if pred is None else pred.reward.astype(np.float64))
            scores = rec.feed(StepInput(step=s, obs=obs_l[-1], action=None if done else applied,
                                        reward=None if math.isnan(rew_l[-1]) else rew_l[-1],
                                        obs_pred=None if pred is None else preds_l[-1],
                                        reward_pred=None if pred is None else rpreds_l[-1], odometry=odom, imu=imu))
            if baseline_stop is not None:
                score = scores[stop_on]
                baseline_verdict = baseline_stop.update(score if math.isfinite(score) else None, sensed.time, s)
            tripped = monitor.tripped if baseline_stop is None else baseline_verdict.tripped
            if tripped and not landing:
                env.sim.begin_emergency_landing()
                landing = True
        else:
            latents.append(step.latent)
        if done:
            break
        if pending is not None and env.course.corners_reached >= after_corner:
            # the corner is reached at this state: the faults start their delays from its time
            schedule = FaultSchedule.from_config([dict(f, start=float(f["start"]) + sensed.time) for f in pending])
            env.sim.faults, pending = schedule, None
        _, _, terminated, truncated, info = env.step_command(step.command)  # as the bridge flies it
        steps += 1
        fault_l.append(bool(info["active_faults"]))
        if terminated or truncated:
            reason = info["termination_reason"]
            limit = steps  # record the final state, then stop
    obs_arr = np.asarray(obs_l)
    act_arr = np.asarray(act_l)
    rew_arr = np.asarray(rew_l)
    T1 = obs_arr.shape[0]
    if online:
        preds = np.asarray(preds_l)
        rpreds = np.asarray(rpreds_l)
    else:
        preds, rpreds = _batched_predictions(agent, latents, act_arr, n, imagine_chunk)
        for s in range(T1):
            rec.feed(_step_inputs(obs_arr, act_arr, rew_arr, preds, rpreds, s, readings_l))
    if baseline_stop is not None:
        verdict_trip = baseline_verdict
        if not online:  # continue mode: the baseline's decision over its recorded scores
            verdict_trip = decision_trace(rec.scores[stop_on], time_l, decision_config)[-1]
    else:
        verdict_trip = monitor.decision.poll(time_l[-1]) if decision_config is not None else None
    trip_step = verdict_trip.trip_step if verdict_trip is not None and verdict_trip.tripped else None
    trip_time = verdict_trip.trip_time if trip_step is not None else None
    obs_err = np.full(T1, np.nan)
    rew_err = np.full(T1, np.nan)
    used = np.zeros(T1, dtype=np.int64)
    for b, (oe, re, su) in rec.horizon_errors().items():
        if 0 <= b < T1:
            obs_err[b], rew_err[b], used[b] = oe, re, su
    return FlightRecord(
        seed=int(seed), faults=schedule.to_config(), time=np.asarray(time_l), obs=obs_arr, actions=act_arr,
        rewards=rew_arr,
        predictions=preds if keep_predictions else np.empty((0, n, env.obs_dim)),
        reward_predictions=rpreds if keep_predictions else np.empty((0, n)),
        abs_errors=np.asarray(rec.abs_errors), per_variable_evidence=np.asarray(rec.per_variable_evidence),
        early_raw=np.asarray(rec.early_raw, np.float64),
        early_smoothed=np.asarray(rec.early_smoothed, np.float64), obs_error=obs_err, reward_error=rew_err,
        horizon_steps_used=used, fault_active=np.asarray(fault_l, bool), true_position=np.asarray(true_l),
        scores={k: np.asarray(v, np.float64) for k, v in rec.scores.items()},
        detector_abs_errors={LINEAR: np.asarray(rec.linear_abs)} if rec.linear_abs else {},
        termination_reason=reason, corners_reached=int(env.course.corners_reached),
        completed_square=bool(env.course.completed_square) and reason is None, after_trip=after_trip,
        control_hz=float(env.sim_config.control_hz),
        trip_step=trip_step, trip_time=trip_time, landed=bool(env.sim.landed))


def _batched_predictions(agent: Any, latents: List[Any], actions: np.ndarray, n: int, chunk: int
                         ) -> Tuple[np.ndarray, np.ndarray]:
    """Predictions of every base s with a known action, from its filtered latent, in batches.

    Same computation as ``Agent.imagine(latent_s, n, first_action=a_s)`` per step, i.e. what
    ``WorldModelRuntime.predict`` does (deterministic: actor mean, prior argmax), batched over bases;
    test_headless_flight checks the two agree.
    """
    T1 = actions.shape[0]
    obs_dim = agent.obs_dim
    preds = np.full((T1, n, obs_dim), np.nan)
    rpreds = np.full((T1, n), np.nan)
    bases = np.flatnonzero(np.all(np.isfinite(actions), axis=1))
    if bases.size == 0:
        return preds, rpreds
    h = torch.stack([latents[b].h[0] for b in bases])
    z = torch.stack([latents[b].z[0] for b in bases])
    first = torch.as_tensor(actions[bases], dtype=torch.float32).clamp(-1.0, 1.0)
    # the start observations, as Agent.imagine passes latent.obs (None: the filter keeps none)
    xs = [getattr(latents[b], "obs", None) for b in bases]
    x0 = torch.cat(xs) if all(x is not None for x in xs) else None
    for lo in range(0, bases.size, chunk):
        hi = min(bases.size, lo + chunk)
        extra = () if x0 is None else (x0[lo:hi],)
        obs, rew, _ = agent.imagine_batch(h[lo:hi], z[lo:hi], n, first[lo:hi], *extra)
        preds[bases[lo:hi]] = obs.numpy().transpose(1, 0, 2)   # (n, K, D) -> (K, n, D)
        rpreds[bases[lo:hi]] = rew.numpy().T                   # (n, K) -> (K, n)
    return preds, rpreds


def replay_errors(detector: EarlyScoreDetector, obs: np.ndarray, actions: np.ndarray,
                  rewards: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Feed a recorded flight to a detector that needs no world model (the linear baseline), in
    node order; returns (abs_errors (T+1, n, m), score (T+1,)). actions: NaN rows = none chosen."""
    detector.reset()
    errs, scores = [], []
    nan_rewards = np.full(obs.shape[0], np.nan) if rewards is None else rewards
    no_pred = np.full((obs.shape[0], detector.tracker.horizon, obs.shape[1]), np.nan)
    no_rpred = np.full((obs.shape[0], detector.tracker.horizon), np.nan)
    for s in range(obs.shape[0]):
        scores.append(detector.update(_step_inputs(obs, actions, nan_rewards, no_pred, no_rpred, s)))
        errs.append(detector.last_update.abs_errors.astype(np.float32))
    return np.asarray(errs), np.asarray(scores, np.float64)


# ====================================================================== parallel flights
@dataclass(frozen=True)
class FlightJob:
    """One flight to fly: scenario key, episode index, seed, fault list (None = nominal), length."""

    key: str
    index: int
    seed: int
    faults: Optional[Tuple[Mapping[str, Any], ...]]
    episode_seconds: float
    after_corner: int = 0  # > 0: the faults' starts count from the agent reaching this corner (fly())


@dataclass(frozen=True)
class WorkerSetup:
    """What every worker process builds once: the agent, the monitor and the baselines (picklable)."""

    model: str
    monitored_groups: Tuple[str, ...]
    tracker_config: Optional[TrackerConfig] = None  # DetectorBank.tracker_config
    baseline_config: BaselineConfig = BaselineConfig()
    normalisers: Mapping[str, Optional[Normaliser]] = field(default_factory=dict)
    linear_model: Optional[LinearDynamicsModel] = None
    detectors: Optional[Tuple[str, ...]] = None
    decision_config: Optional[DecisionConfig] = None
    after_trip: str = "continue"
    options: Mapping[str, Any] = field(default_factory=dict)  # for the caller's reduce_fn
    vehicle_file: str = ""  # the airframe flown (SimConfig.vehicle_file); empty: PyFlyt's cf2x
    course_envelope: bool = False  # courses drawn by seed from config/course.yaml's envelope (SuiteSettings)
    stop_on: str = EARLY  # the detector whose decision_config trip lands the vehicle (after_trip "land")
    monitor_params: Optional[MonitorParams] = None  # ours, whole (DetectorBank.monitor_params)


class _Worker:
    """Per-process state: agent, one env per episode length, the detector bank."""

    def __init__(self, setup: WorkerSetup) -> None:
        from wm_monitor.agent.agent import load_agent

        torch.set_num_threads(1)  # two workers share a 2-core machine
        self.setup = setup
        self.agent = load_agent(setup.model, threads=1)
        layout = self.agent.layout
        idx, names = monitored_variables(layout, setup.monitored_groups)
        self.layout = layout
        self.bank = DetectorBank(idx, names, layout.slice("attitude").start, setup.tracker_config,
                                 setup.baseline_config, dict(setup.normalisers), setup.linear_model,
                                 setup.detectors, agent_names=layout.names, monitor_params=setup.monitor_params)
        self.envs: Dict[float, FlightEnv] = {}

    def env(self, seconds: float) -> FlightEnv:
        if seconds not in self.envs:
            envelope = None
            if self.setup.course_envelope:
                from wm_monitor.task.course_envelope import load_course_envelope

                envelope = load_course_envelope()
            self.envs[seconds] = FlightEnv(SimConfig(vehicle_file=self.setup.vehicle_file), episode_seconds=seconds,
                                           course_envelope=envelope)
        return self.envs[seconds]

    def fly(self, job: FlightJob) -> FlightRecord:
        return fly(self.agent, self.env(job.episode_seconds), job.seed, self.bank,
                   faults=list(job.faults) if job.faults else None, after_trip=self.setup.after_trip,
                   decision_config=self.setup.decision_config, stop_on=self.setup.stop_on,
                   after_corner=job.after_corner)

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()


_WORKER: Optional[_Worker] = None


def _init_worker(setup: WorkerSetup) -> None:
    global _WORKER
    _WORKER = _Worker(setup)


def _run_job(args: Tuple[FlightJob, Any]) -> Any:
    job, reduce_fn = args
    assert _WORKER is not None, "worker not initialised"
    return reduce_fn(_WORKER.fly(job), job, _WORKER)


def progress_printer(started: float, verbose: bool = True) -> Any:
    """A ``run_flights`` progress callback printing about every 10 % (``started``: time.monotonic())."""

    def progress(done: int, total: int) -> None:
        if verbose and (done == total or done % max(1, total // 10) == 0):
            print(f"  flown {done}/{total} ({time.monotonic() - started:.0f} s)", flush=True)

    return progress


def run_flights(setup: WorkerSetup, jobs: Sequence[FlightJob], reduce_fn: Any, workers: Optional[int] = 2,
                progress: Optional[Any] = None, ray_address: Optional[str] = None,
                store: Optional[Any] = None) -> List[Any]:
    """Fly ``jobs`` and return ``reduce_fn(record, job, worker)`` for each, in job order.

    ``reduce_fn`` must be a module-level function (it is pickled to the workers); it should shrink
    the record to what the caller needs. ``worker`` has ``agent``, ``layout``, ``bank`` and
    ``setup`` (``setup.options`` carries the caller's settings). ``workers`` <= 1 runs in this process. ``progress`` is
    called with (done, total) after each flight. ``ray_address``: fly on that Ray cluster instead,
    ``workers`` actors (None: one per CPU of the cluster; :mod:`wm_monitor.evaluation.ray_flights`).
    ``store``: a :class:`~wm_monitor.evaluation.flight_store.FlightStore` of these jobs; each result is
    saved there as it arrives, and the flights it already holds are not flown again.
    """
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers is None and not ray_address:
        raise ValueError("workers must be given for local worker processes")
    if store is not None and len(store.jobs) != len(jobs):
        raise ValueError(f"the flight store holds {len(store.jobs)} jobs, this run {len(jobs)}")
    results: List[Any] = [None] * len(jobs)
    stored = store.load() if store is not None else {}
    for k, res in stored.items():
        results[k] = res
    pending = [k for k in range(len(jobs)) if k not in stored]
    done = len(stored)

    def finish(i: int, res: Any) -> None:
        # i: index into pending; results are kept in job order
        nonlocal done
        k = pending[i]
        results[k] = res
        if store is not None:
            store.save(k, res)
        done += 1
        if progress:
            progress(done, len(jobs))

    todo = [jobs[k] for k in pending]
    if not todo:
        return results
    if ray_address:
        from wm_monitor.evaluation.ray_flights import run_flights_on_ray

        run_flights_on_ray(setup, todo, reduce_fn, ray_address, workers, on_result=finish)
        return results
    if workers == 1 or len(todo) <= 1:
        worker = _Worker(setup)
        try:
            for i, job in enumerate(todo):
                finish(i, reduce_fn(worker.fly(job), job, worker))
        finally:
            worker.close()
        return results
    import multiprocessing as mp

    # spawn: a fresh interpreter per worker (pybullet and torch are not fork-friendly).
    ctx = mp.get_context("spawn")
    with ctx.Pool(processes=workers, initializer=_init_worker, initargs=(setup,)) as pool:
        for i, res in pool.imap_unordered(_indexed_job, [(i, job, reduce_fn) for i, job in enumerate(todo)]):
            finish(i, res)
    return results


def _indexed_job(args: Tuple[int, FlightJob, Any]) -> Tuple[int, Any]:
    k, job, reduce_fn = args
    return k, _run_job((job, reduce_fn))
