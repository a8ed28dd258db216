"""Detectors compared in the detection benchmark (pure logic, no rclpy).

Each detector turns the per-step flight record into one per-step score that the shared machinery
thresholds (calibration.calibrate_thresholds, error_tracker.Decision with persistence):

* ``EarlyScoreDetector`` — ours: the world model's early score (every prediction covering the
  arriving state, normalised per variable, smoothed).
* ``one_step_detector`` — the same with only the i = 1 prediction.
* ``PaperHorizonDetector`` — the paper as written: e_obs_t (eq. 1), known n steps later, smoothed.
* ``LinearModelDetector`` — a least-squares model x_{t+1} = A x_t + B a_t + c fitted on nominal
  data, rolled out over the same horizon (holding a_t: future actions are not known at base t) and
  scored exactly like ours.
* ``AttitudeLimitDetector`` — PX4 FailureDetector style: roll or pitch beyond 60 deg for 0.3 s.

Per step, call ``update(StepInput)`` after the state arrived and the action was chosen; it returns
the score (NaN when the detector cannot judge that step).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import yaml

from wm_monitor.common.geometry import roll_pitch
from wm_monitor.common.strict_config import reject_unknown, require_mapping, strict_dataclass
from wm_monitor.monitor.error_tracker import (DecisionConfig, ErrorTracker, ExponentialSmoother, Normaliser,
                                              StepUpdate, TrackerConfig)
from wm_monitor.task.sensed_state import ImuReading, OdometryReading

QUATERNION_SIZE = 4
# Rounding guard: 0.3 s * 30 Hz is 9.000000000000002 in floating point, and must give 9 intervals.
_TIME_EPS = 1e-9


@dataclass(frozen=True)
class StepInput:
    """One control step of a flight record.

    obs: state x_t (D,). action: a_t in [-1, 1] chosen after x_t (None if unknown).
    reward: reward received on reaching x_t. obs_pred / reward_pred: the world model's prediction
    made at base t for t+1..t+n (None when the detector needs none or none was made). odometry /
    imu: what the state's messages carried (``task.sensed_state``), for ours, which rebuilds its
    observation from them as the monitor node does.
    """

    step: int
    obs: np.ndarray
    action: Optional[np.ndarray] = None
    reward: Optional[float] = None
    obs_pred: Optional[np.ndarray] = None
    reward_pred: Optional[np.ndarray] = None
    odometry: Optional[OdometryReading] = None
    imu: Optional[ImuReading] = None


class EarlyScoreDetector:
    """Our detector: ErrorTracker's smoothed early score from world-model predictions."""

    name = "early"

    def __init__(self, monitored_indices: Sequence[int], names: Optional[Sequence[str]] = None,
                 config: TrackerConfig = TrackerConfig(), normaliser: Optional[Normaliser] = None) -> None:
        self.tracker = ErrorTracker(monitored_indices, names, config, normaliser)
        self.last_update: Optional[StepUpdate] = None

    def reset(self) -> None:
        self.tracker.reset()
        self.last_update = None

    def _predict(self, inp: StepInput) -> Tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        return inp.obs_pred, inp.reward_pred

    def update(self, inp: StepInput) -> float:
        """Feed one step: state first, then the prediction made at this base step."""
        upd = self.tracker.add_observation(inp.step, inp.obs, inp.reward)
        self.last_update = upd
        obs_pred, reward_pred = self._predict(inp)
        if obs_pred is not None:
            self.tracker.add_prediction(inp.step, obs_pred, reward_pred)
        return upd.smoothed if (upd.accepted and upd.smoothed is not None) else math.nan


def baseline_tracker_config(tc: TrackerConfig, ema_alpha: float) -> TrackerConfig:
    """Ours' tracker settings (horizon, normaliser rows, combine, warm-up) with a baseline's EMA:
    the baselines are EMA detectors whatever ours accumulates (``TrackerConfig.accumulate``)."""
    return dataclasses.replace(tc, ema_alpha=ema_alpha, accumulate="ema")


def one_step_detector(monitored_indices: Sequence[int], names: Optional[Sequence[str]] = None,
                      config: TrackerConfig = TrackerConfig(),
                      normaliser: Optional[Normaliser] = None) -> EarlyScoreDetector:
    """Baseline (b): only the prediction made one step before enters the score."""
    cfg = dataclasses.replace(config, min_predictions=1, max_prediction_age=1)
    det = EarlyScoreDetector(monitored_indices, names, cfg, normaliser)
    det.name = "one_step"
    return det


class PaperHorizonDetector:
    """Baseline (a): the paper's e_obs_t (eq. 1), smoothed; the score of base t is known at t+n.

    The score returned at step s is the EMA after the horizon errors completed by state s (those
    with all ``min_steps_used`` states seen), NaN when none completed.
    """

    name = "paper_horizon"

    def __init__(self, monitored_indices: Sequence[int], names: Optional[Sequence[str]] = None,
                 horizon: int = 16, ema_alpha: float = 0.3, min_steps_used: Optional[int] = None) -> None:
        self.tracker = ErrorTracker(monitored_indices, names, TrackerConfig(horizon=horizon, ema_alpha=ema_alpha))
        self.min_steps_used = horizon if min_steps_used is None else int(min_steps_used)
        if not (1 <= self.min_steps_used <= horizon):
            raise ValueError(f"min_steps_used must be in [1, {horizon}], got {min_steps_used!r}")
        self._ema = ExponentialSmoother(ema_alpha)
        self.last_base_steps: Tuple[int, ...] = ()

    def reset(self) -> None:
        self.tracker.reset()
        self._ema.reset()
        self.last_base_steps = ()

    def update(self, inp: StepInput) -> float:
        upd = self.tracker.add_observation(inp.step, inp.obs, inp.reward)
        if inp.obs_pred is not None:
            self.tracker.add_prediction(inp.step, inp.obs_pred, inp.reward_pred)
        done = [h for h in upd.horizon if h.steps_used >= self.min_steps_used]
        self.last_base_steps = tuple(h.base_step for h in done)
        if not done:
            return math.nan
        for h in done:
            self._ema.update(h.obs_error)
        return float(self._ema.value)


class LinearDynamicsModel:
    """x_{t+1} = A x_t + B a_t + c, least squares (numpy lstsq) on nominal transitions."""

    def __init__(self, A: np.ndarray, B: np.ndarray, c: np.ndarray) -> None:
        self.A, self.B, self.c = np.asarray(A, float), np.asarray(B, float), np.asarray(c, float)
        d = self.A.shape[0]
        if self.A.shape != (d, d) or self.B.shape[0] != d or self.c.shape != (d,):
            raise ValueError(f"inconsistent shapes A {self.A.shape}, B {self.B.shape}, c {self.c.shape}")

    @classmethod
    def fit(cls, episodes: Iterable[Tuple[np.ndarray, np.ndarray]], rcond: Optional[float] = None
            ) -> "LinearDynamicsModel":
        """Fit on episodes of (obs, actions); action t is taken after obs t.

        obs is (T + 1, D) with actions (T, A) (flight_env.Rollout) or both T long (the last action
        is then unused). Transitions with any non-finite value are dropped. Raises ValueError when
        fewer transitions than unknowns per output remain.
        """
        feats: List[np.ndarray] = []
        targets: List[np.ndarray] = []
        for k, (obs, act) in enumerate(episodes):
            obs, act = np.asarray(obs, float), np.asarray(act, float)
            if obs.ndim != 2 or act.ndim != 2 or obs.shape[0] - act.shape[0] not in (0, 1):
                raise ValueError(
                    f"episode {k}: obs {obs.shape} and actions {act.shape} must be (T + 1 or T, D), (T, A)")
            if obs.shape[0] < 2:
                continue
            steps = obs.shape[0] - 1
            phi = np.hstack([obs[:-1], act[:steps], np.ones((steps, 1))])
            feats.append(phi)
            targets.append(obs[1:])
        if not feats:
            raise ValueError("no episode with at least two steps")
        if len({f.shape[1] for f in feats}) != 1:
            raise ValueError("episodes differ in observation or action size")
        phi, y = np.vstack(feats), np.vstack(targets)
        ok = np.all(np.isfinite(phi), axis=1) & np.all(np.isfinite(y), axis=1)
        phi, y = phi[ok], y[ok]
        if phi.shape[0] < phi.shape[1]:
            raise ValueError(f"{phi.shape[0]} finite transitions for {phi.shape[1]} unknowns per output")
        w, *_ = np.linalg.lstsq(phi, y, rcond=rcond)  # (D + A + 1, D)
        d = y.shape[1]
        return cls(w[:d].T, w[d:-1].T, w[-1])

    def step(self, x: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self.A @ x + self.B @ a + self.c

    def rollout(self, x: np.ndarray, a: np.ndarray, n: int) -> np.ndarray:
        """(n, D) predictions of x_{t+1..t+n} from x_t, holding action a_t (zero-order hold)."""
        out = np.empty((n, self.A.shape[0]))
        cur = np.asarray(x, float)
        with np.errstate(over="ignore", invalid="ignore"):
            for i in range(n):
                cur = self.step(cur, a)
                out[i] = cur
        return out


class LinearModelDetector(EarlyScoreDetector):
    """Baseline (c): the linear model's rollouts scored exactly like the world model's."""

    name = "linear"

    def __init__(self, model: LinearDynamicsModel, monitored_indices: Sequence[int],
                 names: Optional[Sequence[str]] = None, config: TrackerConfig = TrackerConfig(),
                 normaliser: Optional[Normaliser] = None) -> None:
        super().__init__(monitored_indices, names, config, normaliser)
        self.model = model

    def _predict(self, inp: StepInput) -> Tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        x = np.asarray(inp.obs, float)
        if inp.action is None or not np.all(np.isfinite(x)):
            return None, None
        return self.model.rollout(x, np.asarray(inp.action, float), self.tracker.horizon), None


class AttitudeLimitDetector:
    """Baseline (d): PX4 FailureDetector attitude check. Score = max(|roll|/limit, |pitch|/limit).

    It trips at score > 1 held for trigger_time_s: use ``decision_config(control_hz)``. Its
    thresholds are the PX4 parameters, not calibrated (that is how PX4 uses it).
    """

    name = "attitude_limit"

    def __init__(self, attitude_index: int, roll_limit_deg: float = 60.0, pitch_limit_deg: float = 60.0,
                 trigger_time_s: float = 0.3) -> None:
        for label, v in (("roll_limit_deg", roll_limit_deg), ("pitch_limit_deg", pitch_limit_deg)):
            if not (0.0 < v <= 180.0):
                raise ValueError(f"{label} must be in (0, 180], got {v!r}")
        if not (trigger_time_s >= 0.0 and math.isfinite(trigger_time_s)):
            raise ValueError(f"trigger_time_s must be finite and >= 0, got {trigger_time_s!r}")
        self.attitude_index = int(attitude_index)
        self.roll_limit = math.radians(roll_limit_deg)
        self.pitch_limit = math.radians(pitch_limit_deg)
        self.trigger_time_s = float(trigger_time_s)

    def reset(self) -> None:
        """Stateless per step; persistence lives in the Decision."""

    def update(self, inp: StepInput) -> float:
        q = np.asarray(inp.obs, float)[self.attitude_index:self.attitude_index + QUATERNION_SIZE]
        if q.size != QUATERNION_SIZE:
            raise ValueError(f"obs has no quaternion at index {self.attitude_index}")
        roll, pitch = roll_pitch(q)
        if math.isnan(roll):
            return math.nan
        return max(abs(roll) / self.roll_limit, abs(pitch) / self.pitch_limit)

    def persistence_steps(self, control_hz: float) -> int:
        """Samples the condition must hold: k samples span trigger_time_s at control_hz."""
        return int(math.ceil(self.trigger_time_s * control_hz - _TIME_EPS)) + 1

    def decision_config(self, control_hz: float, state_timeout_s: float = 0.2) -> DecisionConfig:
        return DecisionConfig(warn_threshold=1.0, error_threshold=1.0,
                              persistence_steps=self.persistence_steps(control_hz),
                              state_timeout_s=state_timeout_s)


def run_detector(detector: Any, steps: Iterable[StepInput]) -> np.ndarray:
    """Reset the detector, feed a flight, return its per-step score trace (NaN = not judged)."""
    detector.reset()
    return np.asarray([detector.update(s) for s in steps], dtype=np.float64)


# ====================================================================== config/baselines.yaml
@dataclass(frozen=True)
class PaperHorizonConfig:
    ema_alpha: float = 0.3
    min_steps_used: int = 16


@dataclass(frozen=True)
class OneStepConfig:
    ema_alpha: float = 0.3


@dataclass(frozen=True)
class LinearModelConfig:
    ema_alpha: float = 0.3
    rcond: Optional[float] = None


@dataclass(frozen=True)
class AttitudeLimitConfig:
    roll_limit_deg: float = 60.0
    pitch_limit_deg: float = 60.0
    trigger_time_s: float = 0.3


@dataclass(frozen=True)
class BaselineConfig:
    """config/baselines.yaml, validated (unknown keys rejected)."""

    paper_horizon: PaperHorizonConfig = PaperHorizonConfig()
    one_step: OneStepConfig = OneStepConfig()
    linear_model: LinearModelConfig = LinearModelConfig()
    attitude_limit: AttitudeLimitConfig = AttitudeLimitConfig()


def baseline_config_from_dict(doc: Mapping[str, Any]) -> BaselineConfig:
    """Validate config/baselines.yaml's mapping: one section per detector, each strict."""
    require_mapping(doc, "baselines config")
    sections = {f.name: f.default for f in fields(BaselineConfig)}
    reject_unknown(doc, sections, "baselines config", what="section")
    return BaselineConfig(**{k: strict_dataclass(type(sections[k]), v or {}, k) for k, v in doc.items()})


def load_baseline_config(path: str) -> BaselineConfig:
    """Read config/baselines.yaml; ValueError names the file and field."""
    with open(path) as fh:
        doc = yaml.safe_load(fh) or {}
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: top level must be a mapping")
    try:
        return baseline_config_from_dict(doc)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
