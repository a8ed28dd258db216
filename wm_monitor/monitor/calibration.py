"""Calibration of the monitor from nominal flights (pure logic, no rclpy).

Two steps, both from recorded traces of nominal (fault-free) flights:

1. ``fit_normaliser``: per (horizon row, variable) nominal statistics of the absolute early error
   (median and 1.4826 * MAD by default, or mean and std), so the early score counts every variable in
   units of its own nominal error.
2. ``calibrate_thresholds``: WARN and ERROR thresholds on a smoothed per-step score. WARN is the
   per-step exceedance quantile ``1 - warn_exceedance``. ERROR starts at the ``1 - error_exceedance``
   quantile and is raised, if needed, until the false-trip rate under the persistence rule (k
   consecutive judged steps above the threshold, latched, so a flight trips at most once) over the
   calibration flights is at most the target, in trips per flight-hour. The rate's one-sided Poisson
   upper bound is reported too: with H flight-hours and no trip it is about 3/H at 95 %, so a target
   below that cannot be *verified* with that much data (``target_verified`` says so).

``calibrate_from_traces`` runs both and returns a ``Calibration``, which saves to and loads from the
ROS parameter file config/monitor.yaml (``monitor: ros__parameters: ...``). The calibration command
(flying the episodes) is wired to the agent elsewhere; the threshold machinery is shared by every
detector of the benchmark (see baselines.py).
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import yaml

from wm_monitor.monitor.error_tracker import (DecisionConfig, Normaliser, TrackerConfig,
                                      score_error_trace)

SCHEMA_VERSION = 1
NODE_NAME = "monitor"
PARAMS_KEY = "ros__parameters"
NORMALISER_METHODS = ("median_mad", "mean_std")
# 1.4826 * MAD estimates the standard deviation of a normal distribution.
MAD_TO_STD = 1.4826
from wm_monitor.common.units import SECONDS_PER_HOUR


class CalibrationError(ValueError):
    """A calibration file or input is invalid; the message names the field."""


@dataclass(frozen=True)
class CalibrationConfig:
    """How thresholds are chosen (defaults; the calibrate command may override them).

    false_alarm_target_per_hour: allowed false trips per flight-hour on nominal flights.
    warn_exceedance: fraction of nominal judged steps allowed above WARN.
    error_exceedance: per-step quantile where the ERROR search starts.
    normaliser_method: "median_mad" (robust) or "mean_std".
    per_horizon: statistics per (horizon row, variable) rather than per variable.
    min_scale: floor of a normaliser scale (an error that is always 0 must not divide by 0).
    confidence: level of the reported upper bound on the false-trip rate.
    tail_fraction: share of the flights (those with the highest persistent peaks) whose peaks fit
        the exponential tail that extrapolates the trip rate beyond the calibration hours (see
        :func:`tail_threshold`); 0 = no extrapolation (empirical rate only).
    min_tail_flights: fewest flights in that tail for the fit to be used.
    """

    false_alarm_target_per_hour: float = 1.0
    warn_exceedance: float = 0.01
    error_exceedance: float = 0.001
    normaliser_method: str = "median_mad"
    per_horizon: bool = True
    min_scale: float = 1e-6
    confidence: float = 0.95
    tail_fraction: float = 0.3
    min_tail_flights: int = 10

    def __post_init__(self) -> None:
        if not (self.false_alarm_target_per_hour >= 0 and math.isfinite(self.false_alarm_target_per_hour)):
            raise CalibrationError(
                f"false_alarm_target_per_hour must be finite and >= 0, got {self.false_alarm_target_per_hour!r}")
        for name in ("warn_exceedance", "error_exceedance"):
            v = getattr(self, name)
            if not (0.0 < v < 1.0):
                raise CalibrationError(f"{name} must be in (0, 1), got {v!r}")
        if self.error_exceedance > self.warn_exceedance:
            raise CalibrationError("error_exceedance must not exceed warn_exceedance")
        if self.normaliser_method not in NORMALISER_METHODS:
            raise CalibrationError(
                f"normaliser_method must be one of {NORMALISER_METHODS}, got {self.normaliser_method!r}")
        if not (self.min_scale > 0):
            raise CalibrationError(f"min_scale must be > 0, got {self.min_scale!r}")
        if not (0.0 < self.confidence < 1.0):
            raise CalibrationError(f"confidence must be in (0, 1), got {self.confidence!r}")
        if not (0.0 <= self.tail_fraction < 1.0):
            raise CalibrationError(f"tail_fraction must be in [0, 1), got {self.tail_fraction!r}")
        if isinstance(self.min_tail_flights, bool) or not isinstance(self.min_tail_flights, int) \
                or self.min_tail_flights < 2:
            raise CalibrationError(f"min_tail_flights must be an int >= 2, got {self.min_tail_flights!r}")


# ====================================================================== normaliser
def fit_normaliser(error_traces: Sequence[np.ndarray], variables: Sequence[str],
                   config: CalibrationConfig = CalibrationConfig()) -> Normaliser:
    """Nominal statistics of |early error| from traces of shape (T, n, m) (StepUpdate.abs_errors).

    NaN entries (no prediction, non-finite value) are ignored. Raises CalibrationError naming the
    variable and horizon row that has fewer than two finite samples.
    """
    if not error_traces:
        raise CalibrationError("error_traces is empty: need at least one nominal flight")
    arrays = [np.asarray(t, dtype=np.float64) for t in error_traces]
    m = len(variables)
    for k, a in enumerate(arrays):
        if a.ndim != 3 or a.shape[2] != m or a.shape[1] != arrays[0].shape[1]:
            raise CalibrationError(
                f"error_traces[{k}] must have shape (T, n, {m}) like the first trace, got {a.shape}")
    pooled = np.concatenate(arrays, axis=0)  # (sum T, n, m)
    if not config.per_horizon:
        pooled = pooled.reshape(-1, 1, m)
    counts = np.isfinite(pooled).sum(axis=0)
    if np.any(counts < 2):
        row, col = (int(v) for v in np.argwhere(counts < 2)[0])
        where = f"horizon i={row + 1}" if config.per_horizon else "all horizons"
        raise CalibrationError(f"variable {variables[col]!r} ({where}) has fewer than 2 finite nominal errors")
    if config.normaliser_method == "median_mad":
        center = np.nanmedian(pooled, axis=0)
        scale = MAD_TO_STD * np.nanmedian(np.abs(pooled - center), axis=0)
    else:
        center = np.nanmean(pooled, axis=0)
        scale = np.nanstd(pooled, axis=0)
    scale = np.maximum(scale, config.min_scale)
    if not config.per_horizon:
        center, scale = center[0], scale[0]
    return Normaliser(tuple(variables), center, scale)


# ====================================================================== false trips
def _first_trip(score: np.ndarray, threshold: float, persistence_steps: int) -> Optional[int]:
    """Index of the step where k consecutive judged steps above threshold complete (NaN steps skipped)."""
    run = 0
    for k, s in enumerate(score):
        if not np.isfinite(s):
            continue  # not judged: neither counts nor resets, as in Decision
        run = run + 1 if s > threshold else 0
        if run >= persistence_steps:
            return k
    return None


def persistent_peak(score: np.ndarray, persistence_steps: int) -> float:
    """Largest threshold the trace would still trip: max over k-runs of judged steps of their min.

    A flight trips at threshold θ (score > θ for k judged steps in a row) exactly when θ is below this.
    -inf when the trace has fewer than k judged steps.
    """
    judged = np.asarray(score, dtype=np.float64)
    judged = judged[np.isfinite(judged)]
    k = persistence_steps
    if judged.size < k:
        return -math.inf
    windows = np.lib.stride_tricks.sliding_window_view(judged, k)
    return float(windows.min(axis=1).max())


def poisson_upper_bound(count: int, confidence: float) -> float:
    """One-sided upper confidence bound on a Poisson mean after observing ``count`` events."""
    alpha = 1.0 - confidence

    def cdf(lam: float) -> float:
        term, total = math.exp(-lam), math.exp(-lam)
        for j in range(1, count + 1):
            term *= lam / j
            total += term
        return total

    lo, hi = 0.0, max(10.0, 10.0 * (count + 1))
    for _ in range(200):  # bisection: cdf decreases in lam
        mid = 0.5 * (lo + hi)
        if cdf(mid) > alpha:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class FalseTripStats:
    """False trips (latched) of one threshold over nominal flights."""

    threshold: float
    flights: int
    tripped_flights: int
    exposure_hours: float
    flight_hours: float
    rate_per_hour: float
    rate_upper_per_hour: float
    trip_steps: Tuple[Optional[int], ...]


def false_trip_stats(score_traces: Sequence[np.ndarray], threshold: float, persistence_steps: int,
                     control_hz: float, confidence: float = 0.95) -> FalseTripStats:
    """False trips over nominal flights: a flight trips at most once (latched) and is then over.

    Exposure counts each flight up to its trip (or its end); rate = trips / exposure hours.
    Use it on held-out flights to check a calibration.
    """
    if control_hz <= 0:
        raise CalibrationError(f"control_hz must be > 0, got {control_hz!r}")
    trips: List[Optional[int]] = []
    exposure_steps = 0
    total_steps = 0
    for trace in score_traces:
        s = np.asarray(trace, dtype=np.float64)
        k = _first_trip(s, threshold, persistence_steps)
        trips.append(k)
        exposure_steps += (k + 1) if k is not None else s.size
        total_steps += s.size
    n_trips = sum(t is not None for t in trips)
    exposure_h = exposure_steps / control_hz / SECONDS_PER_HOUR
    rate = n_trips / exposure_h if exposure_h > 0 else math.inf
    upper = poisson_upper_bound(n_trips, confidence) / exposure_h if exposure_h > 0 else math.inf
    return FalseTripStats(float(threshold), len(trips), n_trips, exposure_h,
                          total_steps / control_hz / SECONDS_PER_HOUR, rate, upper, tuple(trips))


@dataclass(frozen=True)
class TailFit:
    """Exponential tail of the per-flight persistent peaks (peaks-over-threshold, shape 0).

    Rate of flights whose peak exceeds θ >= u:  λ(θ) = n_over / hours * exp(-(θ - u) / beta).
    """

    u: float
    beta: float
    n_over: int
    hours: float

    def rate_per_hour(self, threshold: float) -> float:
        """Extrapolated false trips per flight-hour at ``threshold`` (>= u)."""
        return self.n_over / self.hours * math.exp(-(threshold - self.u) / self.beta)

    def threshold_for(self, rate_per_hour: float) -> float:
        """The threshold whose extrapolated rate is ``rate_per_hour`` (never below u)."""
        if rate_per_hour <= 0:
            return math.inf
        return self.u + self.beta * max(0.0, math.log(self.n_over / (self.hours * rate_per_hour)))


def tail_threshold(peaks: Sequence[float], hours: float, config: CalibrationConfig) -> Optional[TailFit]:
    """Fit :class:`TailFit` to the top ``tail_fraction`` of per-flight persistent peaks.

    Why: H hours of nominal flights can only show rates down to about 1/H; a budget below that
    (1 false trip per 10 h from 2 h of data) needs the tail of the peak distribution. The excesses
    over u are taken as exponential (the maximum-likelihood scale is their mean), the usual model
    for maxima of light-tailed noise. None when too few flights for a fit.
    """
    p = np.sort(np.asarray([v for v in peaks if math.isfinite(v)], dtype=np.float64))
    n_over = int(math.floor(config.tail_fraction * p.size))
    if config.tail_fraction <= 0 or n_over < config.min_tail_flights or hours <= 0:
        return None
    u = float(p[p.size - n_over - 1])  # the largest peak below the tail
    excess = p[p.size - n_over:] - u
    beta = float(excess.mean())
    if not beta > 0:
        return None
    return TailFit(u=u, beta=beta, n_over=n_over, hours=float(hours))


@dataclass(frozen=True)
class ThresholdResult:
    """Chosen thresholds and the false-trip check that supports them."""

    warn_threshold: float
    error_threshold: float
    persistence_steps: int
    stats: FalseTripStats
    target_verified: bool
    tail: Optional[TailFit] = None


def calibrate_thresholds(score_traces: Sequence[np.ndarray], persistence_steps: int, control_hz: float,
                         config: CalibrationConfig = CalibrationConfig()) -> ThresholdResult:
    """WARN / ERROR thresholds on smoothed per-step scores of nominal flights (NaN = not judged).

    ERROR is the smallest of {the (1 - error_exceedance) quantile, each flight's persistent peak}
    that is at least that quantile and keeps the false-trip rate at or below the target. The rate
    falls monotonically as the threshold rises (fewer flights trip, exposure grows), and at the
    largest persistent peak no flight trips, so a threshold always exists. When the per-flight
    peaks allow a tail fit (:func:`tail_threshold`), ERROR is raised to where the extrapolated rate
    meets the target, if that is higher: the empirical rule alone cannot tell rates below one trip
    per calibration span.
    """
    if not score_traces:
        raise CalibrationError("score_traces is empty: need at least one nominal flight")
    if isinstance(persistence_steps, bool) or not isinstance(persistence_steps, int) or persistence_steps < 1:
        raise CalibrationError(f"persistence_steps must be an int >= 1, got {persistence_steps!r}")
    traces = [np.asarray(t, dtype=np.float64).reshape(-1) for t in score_traces]
    pooled = np.concatenate(traces)
    pooled = pooled[np.isfinite(pooled)]
    if pooled.size == 0:
        raise CalibrationError("score_traces hold no finite (judged) score")
    warn_q = float(np.quantile(pooled, 1.0 - config.warn_exceedance))
    err_q = float(np.quantile(pooled, 1.0 - config.error_exceedance))
    target = config.false_alarm_target_per_hour

    def stats(th: float) -> FalseTripStats:
        return false_trip_stats(traces, th, persistence_steps, control_hz, config.confidence)

    peaks = [persistent_peak(t, persistence_steps) for t in traces]
    chosen = stats(err_q)
    if chosen.rate_per_hour > target:
        for p in sorted({p for p in peaks if p > err_q}):  # ascending: the first meeting the target is the lowest
            st = stats(p)
            if st.rate_per_hour <= target:
                chosen = st
                break
    tail = tail_threshold(peaks, sum(t.size for t in traces) / control_hz / SECONDS_PER_HOUR, config)
    # a zero budget has no finite tail threshold: the empirical rule (highest peak) is all there is
    if tail is not None and target > 0 and tail.threshold_for(target) > chosen.threshold:
        chosen = stats(tail.threshold_for(target))
    error_th = chosen.threshold
    return ThresholdResult(min(warn_q, error_th), error_th, persistence_steps, chosen,
                           target_verified=chosen.rate_upper_per_hour <= target, tail=tail)


# ====================================================================== the Calibration record
@dataclass(frozen=True)
class Calibration:
    """A calibration: thresholds, the settings they hold for, and the evidence behind them.

    score names the detector the thresholds belong to ("early" drives the monitor's stop).
    normaliser is None for detectors scored in raw units.
    """

    warn_threshold: float
    error_threshold: float
    persistence_steps: int
    ema_alpha: float
    combine: str
    horizon: int
    control_hz: float
    false_alarm_target_per_hour: float
    warn_exceedance: float
    error_exceedance: float
    n_flights: int
    flight_hours: float
    seeds: Tuple[int, ...]
    false_trips: int
    false_trip_rate_per_hour: float
    false_trip_rate_upper_per_hour: float
    confidence: float
    target_verified: bool
    score: str = "early"
    normaliser: Optional[Normaliser] = None
    warmup_steps: int = 0
    max_prediction_age: int = 0
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        # Reuse the config classes' checks so a loaded file fails with the same clear messages.
        try:
            self.decision_config()
            self.tracker_config()
        except ValueError as exc:
            raise CalibrationError(str(exc)) from exc
        if self.n_flights < 1 or len(self.seeds) != self.n_flights:
            raise CalibrationError(
                f"calibration.seeds must list one seed per flight: {len(self.seeds)} seeds, "
                f"n_flights={self.n_flights}")
        if self.normaliser is not None and self.normaliser.horizon not in (None, self.horizon):
            raise CalibrationError(
                f"normaliser.rows={self.normaliser.horizon} differs from horizon={self.horizon}")
        if self.schema_version != SCHEMA_VERSION:
            raise CalibrationError(
                f"calibration.schema_version {self.schema_version} is not supported (expected {SCHEMA_VERSION})")

    def decision_config(self, state_timeout_s: Optional[float] = None) -> DecisionConfig:
        """The DecisionConfig these thresholds were calibrated for."""
        kwargs: Dict[str, Any] = {}
        if state_timeout_s is not None:
            kwargs["state_timeout_s"] = state_timeout_s
        return DecisionConfig(warn_threshold=self.warn_threshold, error_threshold=self.error_threshold,
                              persistence_steps=self.persistence_steps, **kwargs)

    def tracker_config(self, **overrides: Any) -> TrackerConfig:
        """The TrackerConfig (horizon, smoothing, combine) the scores were computed with."""
        kwargs = dict(horizon=self.horizon, ema_alpha=self.ema_alpha, combine=self.combine,
                      warmup_steps=self.warmup_steps, max_prediction_age=self.max_prediction_age)
        kwargs.update(overrides)
        return TrackerConfig(**kwargs)

    # ---------------------------------------------------------------- YAML (ROS params)
    def to_params(self) -> Dict[str, Any]:
        """Nested dict of the parameters it sets under ``monitor.ros__parameters``."""
        params: Dict[str, Any] = {
            "horizon": self.horizon,
            "score": {"ema_alpha": float(self.ema_alpha), "combine": self.combine,
                      "warmup_steps": int(self.warmup_steps),
                      "max_prediction_age": int(self.max_prediction_age)},
            "decision": {"warn_threshold": float(self.warn_threshold),
                         "error_threshold": float(self.error_threshold),
                         "persistence_steps": int(self.persistence_steps)},
            "calibration": {
                "calibrated": True, "schema_version": self.schema_version, "score": self.score,
                "control_hz": float(self.control_hz),
                "false_alarm_target_per_hour": float(self.false_alarm_target_per_hour),
                "warn_exceedance": float(self.warn_exceedance),
                "error_exceedance": float(self.error_exceedance),
                "n_flights": int(self.n_flights), "flight_hours": float(self.flight_hours),
                "seeds": [int(s) for s in self.seeds], "false_trips": int(self.false_trips),
                "false_trip_rate_per_hour": float(self.false_trip_rate_per_hour),
                "false_trip_rate_upper_per_hour": float(self.false_trip_rate_upper_per_hour),
                "confidence": float(self.confidence), "target_verified": bool(self.target_verified),
            },
        }
        if self.normaliser is not None:
            nz = self.normaliser
            # ROS parameters hold flat arrays only: (n, m) is stored row-major with its row count.
            params["normaliser"] = {
                "variables": list(nz.variables), "rows": int(nz.horizon or 0),
                "center": [float(v) for v in nz.center.reshape(-1)],
                "scale": [float(v) for v in nz.scale.reshape(-1)],
            }
        return params

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "Calibration":
        """Inverse of to_params; accepts nested or dotted ("decision.warn_threshold") keys."""
        p = unflatten(params)
        cal = _section(p, "calibration")
        if not _get(cal, "calibration", "calibrated", bool):
            raise CalibrationError("calibration.calibrated is false: this file holds no calibration")
        dec = _section(p, "decision")
        sc = _section(p, "score")
        _reject_unknown(cal, "calibration", {
            "calibrated", "schema_version", "score", "control_hz", "false_alarm_target_per_hour",
            "warn_exceedance", "error_exceedance", "n_flights", "flight_hours", "seeds", "false_trips",
            "false_trip_rate_per_hour", "false_trip_rate_upper_per_hour", "confidence", "target_verified"})
        normaliser = None
        if "normaliser" in p:
            normaliser = normaliser_from_params(_section(p, "normaliser"))
        seeds = _get(cal, "calibration", "seeds", list)
        if not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
            raise CalibrationError(f"calibration.seeds must be a list of ints, got {seeds!r}")
        return cls(
            warn_threshold=_get(dec, "decision", "warn_threshold", float),
            error_threshold=_get(dec, "decision", "error_threshold", float),
            persistence_steps=_get(dec, "decision", "persistence_steps", int),
            ema_alpha=_get(sc, "score", "ema_alpha", float),
            combine=_get(sc, "score", "combine", str),
            warmup_steps=_get(sc, "score", "warmup_steps", int),
            max_prediction_age=_get(sc, "score", "max_prediction_age", int, default=0),
            horizon=_get(p, "", "horizon", int),
            control_hz=_get(cal, "calibration", "control_hz", float),
            false_alarm_target_per_hour=_get(cal, "calibration", "false_alarm_target_per_hour", float),
            warn_exceedance=_get(cal, "calibration", "warn_exceedance", float),
            error_exceedance=_get(cal, "calibration", "error_exceedance", float),
            n_flights=_get(cal, "calibration", "n_flights", int),
            flight_hours=_get(cal, "calibration", "flight_hours", float),
            seeds=tuple(seeds),
            false_trips=_get(cal, "calibration", "false_trips", int),
            false_trip_rate_per_hour=_get(cal, "calibration", "false_trip_rate_per_hour", float),
            false_trip_rate_upper_per_hour=_get(cal, "calibration", "false_trip_rate_upper_per_hour", float),
            confidence=_get(cal, "calibration", "confidence", float),
            target_verified=_get(cal, "calibration", "target_verified", bool),
            score=_get(cal, "calibration", "score", str),
            normaliser=normaliser,
            schema_version=_get(cal, "calibration", "schema_version", int),
        )

    def save(self, path: str, node: str = NODE_NAME) -> None:
        """Write into a ROS params YAML file, keeping every other key already there.

        Written to a temporary file and renamed, so a reader never sees half a file. (PyYAML keeps
        no comments: document parameters in docs/ARCHITECTURE.md, not in the file.)
        """
        doc: Dict[str, Any] = {}
        if os.path.exists(path):
            doc = _read_yaml(path)
        params = doc.setdefault(node, {}).setdefault(PARAMS_KEY, {})
        if not isinstance(params, dict):
            raise CalibrationError(f"{path}: {node}.{PARAMS_KEY} is not a mapping")
        _deep_update(params, self.to_params())
        if self.normaliser is None:
            params.pop("normaliser", None)
        folder = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".monitor-", suffix=".yaml")
        try:
            with os.fdopen(fd, "w") as fh:
                yaml.safe_dump(doc, fh, sort_keys=False, default_flow_style=None)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path: str, node: str = NODE_NAME) -> "Calibration":
        """Read the calibration of ``node`` from a ROS params YAML file (CalibrationError if invalid)."""
        doc = _read_yaml(path)
        try:
            params = doc[node][PARAMS_KEY]
        except (KeyError, TypeError):
            raise CalibrationError(f"{path}: no '{node}: {PARAMS_KEY}:' section") from None
        try:
            return cls.from_params(params)
        except CalibrationError as exc:
            raise CalibrationError(f"{path}: {exc}") from exc


def calibrate_from_traces(error_traces: Sequence[np.ndarray], variables: Sequence[str], seeds: Sequence[int],
                          control_hz: float, tracker_config: TrackerConfig = TrackerConfig(),
                          persistence_steps: int = 3,
                          config: CalibrationConfig = CalibrationConfig(),
                          step_traces: Optional[Sequence[np.ndarray]] = None) -> Calibration:
    """Calibrate the early score from nominal flights.

    error_traces: per flight, (T, n, m) StepUpdate.abs_errors recorded with any normaliser (the
    raw errors do not depend on it). seeds: one per flight. step_traces: per flight, the states'
    step numbers (StepUpdate.step; default 0..T-1). Fits the normaliser on the judged steps (after
    the warm-up), re-scores every flight with it exactly as online (score_error_trace), and
    chooses the thresholds.
    """
    if len(seeds) != len(error_traces):
        raise CalibrationError(f"seeds has {len(seeds)} entries for {len(error_traces)} flights")
    steps = list(step_traces) if step_traces is not None else [None] * len(error_traces)
    if len(steps) != len(error_traces):
        raise CalibrationError(f"step_traces has {len(steps)} entries for {len(error_traces)} flights")
    judged = []
    for t, st in zip(error_traces, steps):
        t = np.asarray(t, dtype=np.float64)
        st_arr = np.arange(t.shape[0]) if st is None else np.asarray(st)
        judged.append(t[st_arr - st_arr[0] >= tracker_config.warmup_steps] if t.shape[0] else t)
    normaliser = fit_normaliser(judged, variables, config)
    scores = [score_error_trace(t, normaliser, tracker_config, st)[1] for t, st in zip(error_traces, steps)]
    th = calibrate_thresholds(scores, persistence_steps, control_hz, config)
    return calibration_record(th, config, tracker_config, control_hz, seeds, "early", normaliser)


def calibration_record(th: ThresholdResult, config: CalibrationConfig, tracker_config: TrackerConfig,
                       control_hz: float, seeds: Sequence[int], score: str,
                       normaliser: Optional[Normaliser] = None) -> Calibration:
    """Assemble a Calibration from a ThresholdResult (shared by the baselines)."""
    st = th.stats
    return Calibration(
        warn_threshold=th.warn_threshold, error_threshold=th.error_threshold,
        persistence_steps=th.persistence_steps, ema_alpha=tracker_config.ema_alpha,
        combine=tracker_config.combine, horizon=tracker_config.horizon, control_hz=float(control_hz),
        warmup_steps=tracker_config.warmup_steps, max_prediction_age=tracker_config.max_prediction_age,
        false_alarm_target_per_hour=config.false_alarm_target_per_hour,
        warn_exceedance=config.warn_exceedance, error_exceedance=config.error_exceedance,
        n_flights=st.flights, flight_hours=st.flight_hours, seeds=tuple(int(s) for s in seeds),
        false_trips=st.tripped_flights, false_trip_rate_per_hour=st.rate_per_hour,
        false_trip_rate_upper_per_hour=st.rate_upper_per_hour, confidence=config.confidence,
        target_verified=th.target_verified, score=score, normaliser=normaliser)


# ====================================================================== monitor.yaml
MONITOR_KEYS = {"horizon", "monitored_groups", "score", "decision", "calibration", "normaliser"}
SCORE_KEYS = {"ema_alpha", "combine", "min_predictions", "warmup_steps", "max_prediction_age"}
DECISION_KEYS = {"warn_threshold", "error_threshold", "persistence_steps", "state_timeout_s", "latch"}


@dataclass(frozen=True)
class MonitorParams:
    """Everything the monitor node reads from config/monitor.yaml, validated."""

    tracker: TrackerConfig
    decision: DecisionConfig
    monitored_groups: Tuple[str, ...]
    normaliser: Optional[Normaliser] = None
    calibration: Optional[Calibration] = None
    extra: Dict[str, Any] = field(default_factory=dict)


def monitor_params_from_dict(params: Mapping[str, Any], strict: bool = True) -> MonitorParams:
    """Validate ``monitor.ros__parameters`` (nested or dotted keys). Unknown keys raise when strict;
    otherwise they are returned in ``extra`` (e.g. topic names the node adds)."""
    p = unflatten(params)
    unknown = set(p) - MONITOR_KEYS
    if unknown and strict:
        raise CalibrationError(f"unknown monitor parameter(s): {sorted(unknown)}")
    sc = _section(p, "score")
    dec = _section(p, "decision")
    _reject_unknown(sc, "score", SCORE_KEYS)
    _reject_unknown(dec, "decision", DECISION_KEYS)
    groups = _get(p, "", "monitored_groups", list)
    if not groups or not all(isinstance(g, str) for g in groups):
        raise CalibrationError(f"monitored_groups must be a non-empty list of names, got {groups!r}")
    try:
        tracker = TrackerConfig(
            horizon=_get(p, "", "horizon", int), ema_alpha=_get(sc, "score", "ema_alpha", float),
            combine=_get(sc, "score", "combine", str),
            min_predictions=_get(sc, "score", "min_predictions", int, default=1),
            warmup_steps=_get(sc, "score", "warmup_steps", int, default=TrackerConfig().warmup_steps),
            max_prediction_age=_get(sc, "score", "max_prediction_age", int, default=0))
        decision = DecisionConfig(
            warn_threshold=_get(dec, "decision", "warn_threshold", float),
            error_threshold=_get(dec, "decision", "error_threshold", float),
            persistence_steps=_get(dec, "decision", "persistence_steps", int),
            state_timeout_s=_get(dec, "decision", "state_timeout_s", float),
            latch=_get(dec, "decision", "latch", bool, default=True))
    except CalibrationError:
        raise
    except ValueError as exc:
        raise CalibrationError(str(exc)) from exc
    calibration = None
    cal = p.get("calibration", {})
    if isinstance(cal, dict) and cal.get("calibrated", False):
        calibration = Calibration.from_params(p)
    normaliser = normaliser_from_params(_section(p, "normaliser")) if "normaliser" in p else None
    if normaliser is not None and normaliser.horizon not in (None, tracker.horizon):
        raise CalibrationError(f"normaliser.rows={normaliser.horizon} differs from horizon={tracker.horizon}")
    return MonitorParams(tracker, decision, tuple(groups), normaliser, calibration,
                         {k: p[k] for k in unknown})


def load_monitor_params(path: str, node: str = NODE_NAME, strict: bool = True) -> MonitorParams:
    """Read and validate config/monitor.yaml; CalibrationError names the file and field."""
    doc = _read_yaml(path)
    try:
        params = doc[node][PARAMS_KEY]
    except (KeyError, TypeError):
        raise CalibrationError(f"{path}: no '{node}: {PARAMS_KEY}:' section") from None
    try:
        return monitor_params_from_dict(params, strict=strict)
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}") from exc


def normaliser_from_params(nz: Mapping[str, Any]) -> Normaliser:
    """Normaliser from its flat ROS-parameter form (variables, rows, center, scale)."""
    _reject_unknown(nz, "normaliser", {"variables", "rows", "center", "scale"})
    names = _get(nz, "normaliser", "variables", list)
    rows = _get(nz, "normaliser", "rows", int)
    center = np.asarray(_get(nz, "normaliser", "center", list), dtype=np.float64)
    scale = np.asarray(_get(nz, "normaliser", "scale", list), dtype=np.float64)
    m = len(names)
    expected = (rows if rows > 0 else 1) * m
    for label, arr in (("center", center), ("scale", scale)):
        if arr.size != expected:
            raise CalibrationError(
                f"normaliser.{label} has {arr.size} values; rows={rows} x {m} variables needs {expected}")
    if rows > 0:
        center, scale = center.reshape(rows, m), scale.reshape(rows, m)
    try:
        return Normaliser(tuple(names), center, scale)
    except ValueError as exc:
        raise CalibrationError(str(exc)) from exc


# ====================================================================== helpers
def unflatten(params: Mapping[str, Any]) -> Dict[str, Any]:
    """{"a.b": 1} -> {"a": {"b": 1}} (rclpy's get_parameters_by_prefix gives dotted names)."""
    out: Dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, Mapping):
            value = unflatten(value)
        parts = str(key).split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise CalibrationError(f"parameter {key!r} conflicts with a value at {part!r}")
        if isinstance(value, dict) and isinstance(node.get(parts[-1]), dict):
            _deep_update(node[parts[-1]], value)
        else:
            node[parts[-1]] = value
    return out


def _deep_update(dst: Dict[str, Any], src: Mapping[str, Any]) -> None:
    for k, v in src.items():
        if isinstance(v, Mapping) and isinstance(dst.get(k), dict):
            _deep_update(dst[k], v)
        else:
            dst[k] = v


def _read_yaml(path: str) -> Dict[str, Any]:
    try:
        with open(path) as fh:
            doc = yaml.safe_load(fh)
    except OSError as exc:
        raise CalibrationError(f"cannot read {path}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{path} is not valid YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise CalibrationError(f"{path}: top level must be a mapping")
    return doc


def _section(p: Mapping[str, Any], name: str) -> Dict[str, Any]:
    if name not in p:
        raise CalibrationError(f"missing section {name!r}")
    sec = p[name]
    if not isinstance(sec, dict):
        raise CalibrationError(f"{name} must be a mapping, got {type(sec).__name__}")
    return sec


def _reject_unknown(sec: Mapping[str, Any], name: str, allowed: set) -> None:
    unknown = set(sec) - allowed
    if unknown:
        raise CalibrationError(f"unknown key(s) in {name}: {sorted(unknown)}")


_MISSING = object()


def _get(sec: Mapping[str, Any], where: str, key: str, kind: type, default: Any = _MISSING) -> Any:
    """Typed read of sec[key]; the error names the dotted field. int is accepted for float."""
    label = f"{where}.{key}" if where else key
    if key not in sec:
        if default is _MISSING:
            raise CalibrationError(f"missing field {label!r}")
        return default
    v = sec[key]
    if kind is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise CalibrationError(f"{label} must be a number, got {v!r}")
        return float(v)
    if kind is int and (isinstance(v, bool) or not isinstance(v, int)):
        raise CalibrationError(f"{label} must be an integer, got {v!r}")
    if not isinstance(v, kind):
        raise CalibrationError(f"{label} must be of type {kind.__name__}, got {v!r}")
    return v
