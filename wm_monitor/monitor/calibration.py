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

``calibrate_from_traces`` runs both and returns a ``Calibration`` (see params.py), which saves to and
loads from the ROS parameter file config/monitor.yaml (``monitor: ros__parameters: ...``). The calibration command
(flying the episodes) is wired to the agent elsewhere; the threshold machinery is shared by every
detector of the benchmark (see baselines.py).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.common.units import SECONDS_PER_HOUR
from wm_monitor.monitor.consistency import CHANNELS, ConsistencyConfig, combined_statistic, consistency_score
from wm_monitor.monitor.error_tracker import Normaliser, TrackerConfig, score_error_trace
# The record and the file format live in params.py; re-exported because calibrate_from_traces
# returns a Calibration and its callers catch CalibrationError from here.
from wm_monitor.monitor.params import Calibration, CalibrationError

NORMALISER_METHODS = ("median_mad", "mean_std")
# 1.4826 * MAD estimates the standard deviation of a normal distribution.
MAD_TO_STD = 1.4826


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


def _run_minima(score: np.ndarray, persistence_steps: int) -> Tuple[np.ndarray, np.ndarray]:
    """(indices of the judged steps, min of each run of k consecutive judged steps)."""
    s = np.asarray(score, dtype=np.float64)
    judged = np.flatnonzero(np.isfinite(s))
    if judged.size < persistence_steps:
        return judged, np.empty(0)
    return judged, np.lib.stride_tricks.sliding_window_view(s[judged], persistence_steps).min(axis=1)


def persistent_peak(score: np.ndarray, persistence_steps: int) -> float:
    """Largest threshold the trace would still trip: max over k-runs of judged steps of their min.

    A flight trips at threshold θ (score > θ for k judged steps in a row) exactly when θ is below this.
    -inf when the trace has fewer than k judged steps.
    """
    _, minima = _run_minima(score, persistence_steps)
    return float(minima.max()) if minima.size else -math.inf


def persistent_peak_step(score: np.ndarray, persistence_steps: int) -> Optional[int]:
    """The step at which a threshold just below :func:`persistent_peak` first trips (the last of its
    k judged steps): when in the flight its peak came. None when fewer than k steps are judged."""
    judged, minima = _run_minima(score, persistence_steps)
    if not minima.size:
        return None
    return int(judged[int(np.argmax(minima)) + persistence_steps - 1])


def _poisson_cdf(count: int, lam: float) -> float:
    """P(X <= count) for X ~ Poisson(lam); the terms in log space, so that no exp(-lam) underflows
    (exp(-lam) alone is 0 from lam ~ 745 on, which would make every bound above ~700 events wrong)."""
    if count < 0:
        return 0.0
    if lam <= 0:
        return 1.0
    log_lam = math.log(lam)
    return min(1.0, math.fsum(math.exp(j * log_lam - lam - math.lgamma(j + 1)) for j in range(count + 1)))


def poisson_upper_bound(count: int, confidence: float) -> float:
    """One-sided upper confidence bound on a Poisson mean after observing ``count`` events."""
    alpha = 1.0 - confidence
    lo, hi = 0.0, max(10.0, 10.0 * (count + 1))
    for _ in range(200):  # bisection: the cdf decreases in lam
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _poisson_cdf(count, mid) > alpha else (lo, mid)
    return 0.5 * (lo + hi)


def poisson_lower_bound(count: int, confidence: float) -> float:
    """One-sided lower confidence bound on a Poisson mean after ``count`` events (0 for none)."""
    if count == 0:
        return 0.0
    lo, hi = 0.0, float(count)
    for _ in range(200):  # bisection for P(X >= count; lam) = 1 - confidence, increasing in lam
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if 1.0 - _poisson_cdf(count - 1, mid) < 1.0 - confidence else (lo, mid)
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
class ErrorRule:
    """What :func:`error_threshold_rule` chose: the empirical threshold, the tail fit, and the larger."""

    empirical: float
    tail: Optional[TailFit]
    threshold: float


def error_threshold_rule(peaks: Sequence[float], hours: float, config: CalibrationConfig,
                         floor: float = -math.inf,
                         rate_at: Optional[Callable[[float], float]] = None) -> ErrorRule:
    """The ERROR rule on per-flight persistent peaks (a flight trips at θ exactly when its peak exceeds θ).

    Empirical: the lowest of {floor, each peak above it} whose false-trip rate ``rate_at(θ)`` meets the
    target (the highest peak, where no flight trips, always does). Then raised to where the exponential
    tail of the peaks (:func:`tail_threshold`) extrapolates the target, if that is higher. ``rate_at``
    defaults to flights whose peak exceeds θ per flight-hour; ``calibrate_thresholds`` passes the rate
    over exposure (each flight counted up to its trip), which it can compute from the traces.
    """
    target = config.false_alarm_target_per_hour
    finite = [float(v) for v in peaks if math.isfinite(v)]
    if rate_at is None:
        if hours <= 0:
            raise CalibrationError(f"hours must be > 0, got {hours!r}")

        def rate_at(th: float) -> float:
            return sum(v > th for v in finite) / hours
    above = sorted({v for v in finite if v > floor})
    candidates = ([floor] if math.isfinite(floor) else []) + above
    if not candidates:
        raise CalibrationError("no finite persistent peak and no floor: nothing to set a threshold from")
    empirical = candidates[-1]
    for th in candidates:  # ascending: the first meeting the target is the lowest
        if rate_at(th) <= target:
            empirical = th
            break
    tail = tail_threshold(finite, hours, config)
    # a zero budget has no finite tail threshold: the empirical rule (highest peak) is all there is
    if tail is not None and target > 0 and tail.threshold_for(target) > empirical:
        return ErrorRule(empirical, tail, tail.threshold_for(target))
    return ErrorRule(empirical, tail, empirical)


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
    hours = sum(t.size for t in traces) / control_hz / SECONDS_PER_HOUR
    rule = error_threshold_rule(peaks, hours, config, floor=err_q, rate_at=lambda th: stats(th).rate_per_hour)
    chosen, tail = stats(rule.threshold), rule.tail
    error_th = chosen.threshold
    return ThresholdResult(min(warn_q, error_th), error_th, persistence_steps, chosen,
                           target_verified=chosen.rate_upper_per_hour <= target, tail=tail)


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


def monitor_statistic_traces(world_model: Sequence[np.ndarray], residuals: Sequence[np.ndarray],
                             config: Optional[ConsistencyConfig]) -> List[np.ndarray]:
    """Offline, what the monitor's decision judges per state: ``consistency.combined_statistic`` of
    the world-model statistic (``score_error_trace``'s, NaN = not judged) and the residuals
    (``consistency.consistency_residuals``, NaN rows = window not full), state by state as the
    runtime does. ``config`` None: the world-model statistic itself."""
    out = []
    for wm, res in zip(world_model, residuals):
        wm = np.asarray(wm, dtype=np.float64)
        stat = np.full(wm.shape, np.nan)
        for k in range(wm.size):
            r = res[k] if np.isfinite(res[k]).all() else None
            v, _ = combined_statistic(float(wm[k]) if np.isfinite(wm[k]) else None, r, config)
            stat[k] = math.nan if v is None else v
        out.append(stat)
    return out


def calibrate_with_consistency(error_traces: Sequence[np.ndarray], residual_traces: Sequence[np.ndarray],
                               variables: Sequence[str], seeds: Sequence[int], control_hz: float,
                               window_steps: int, tracker_config: TrackerConfig = TrackerConfig(),
                               persistence_steps: int = 3,
                               config: CalibrationConfig = CalibrationConfig(),
                               offset_quantile: Optional[float] = None) -> Calibration:
    """Calibrate the world-model score and the kinematic consistency term together (nominal flights).

    1. The world-model score alone (``calibrate_from_traces``): its normaliser and its ERROR
       threshold T_wm.
    2. The consistency residuals of the judged states (``residual_traces``: per flight (T, 6) |R|
       from ``consistency_residuals`` with ``window_steps``): their normaliser, and the ERROR
       threshold T_c of the largest normalised channel score alone, under the same rule and
       persistence; gain = T_wm / T_c, so each term alone would trip where its own nominal
       flights put it. With ``offset_quantile`` q the offset is the q-quantile of that score over
       the judged calibration states, subtracted before the threshold (gain = T_wm / (T_c - offset)).
    3. The thresholds of what the monitor judges, ``max(world-model statistic, gain * c)``
       (``monitor_statistic_traces``), for the target: two terms that may each trip raise the
       false-trip rate of either alone, and this step accounts for it.
    """
    if len(residual_traces) != len(error_traces):
        raise CalibrationError(f"residual_traces has {len(residual_traces)} flights, error_traces {len(error_traces)}")
    wm = calibrate_from_traces(error_traces, variables, seeds, control_hz, tracker_config, persistence_steps, config)
    wm_stats = [score_error_trace(t, wm.normaliser, tracker_config)[1] for t in error_traces]
    judged = []
    for stat, res in zip(wm_stats, residual_traces):
        res = np.asarray(res, dtype=np.float64)
        if res.shape != (stat.size, len(CHANNELS)):
            raise CalibrationError(f"a residual trace has shape {res.shape}; its flight needs ({stat.size}, "
                                   f"{len(CHANNELS)})")
        judged.append(res[np.isfinite(stat) & np.isfinite(res).all(axis=1)][:, None, :])
    normaliser = fit_normaliser(judged, CHANNELS, dataclasses.replace(config, per_horizon=False))
    unit = ConsistencyConfig(window_steps, 1.0, normaliser)
    alone = []
    for stat, res in zip(wm_stats, residual_traces):
        c = np.full(stat.size, np.nan)
        for k in np.flatnonzero(np.isfinite(stat)):
            if np.isfinite(res[k]).all():
                c[k] = consistency_score(np.asarray(res[k], np.float64), unit)
        alone.append(c)
    offset = 0.0
    if offset_quantile is not None:
        if not 0.0 < offset_quantile < 1.0:
            raise CalibrationError(f"offset_quantile must be in (0, 1), got {offset_quantile!r}")
        pooled = np.concatenate(alone)
        offset = float(np.quantile(pooled[np.isfinite(pooled)], offset_quantile))
        alone = [c - offset for c in alone]
    t_c = calibrate_thresholds(alone, persistence_steps, control_hz, config).error_threshold
    if not (math.isfinite(t_c) and t_c > 0):
        raise CalibrationError(f"the consistency term's nominal threshold is {t_c!r}: its residuals do not "
                               "separate from their own centre (need > 0)")
    consistency = ConsistencyConfig(window_steps, wm.error_threshold / t_c, normaliser, offset)
    th = calibrate_thresholds(monitor_statistic_traces(wm_stats, residual_traces, consistency), persistence_steps,
                              control_hz, config)
    return calibration_record(th, config, tracker_config, control_hz, seeds, "early", wm.normaliser, consistency)


def calibration_record(th: ThresholdResult, config: CalibrationConfig, tracker_config: TrackerConfig,
                       control_hz: float, seeds: Sequence[int], score: str,
                       normaliser: Optional[Normaliser] = None,
                       consistency: Optional[ConsistencyConfig] = None) -> Calibration:
    """Assemble a Calibration from a ThresholdResult (shared by the baselines)."""
    st = th.stats
    return Calibration(
        warn_threshold=th.warn_threshold, error_threshold=th.error_threshold,
        persistence_steps=th.persistence_steps, ema_alpha=tracker_config.ema_alpha,
        combine=tracker_config.combine, horizon=tracker_config.horizon, control_hz=float(control_hz),
        warmup_steps=tracker_config.warmup_steps, max_prediction_age=tracker_config.max_prediction_age,
        accumulate=tracker_config.accumulate, cusum_allowance=tracker_config.cusum_allowance,
        false_alarm_target_per_hour=config.false_alarm_target_per_hour,
        warn_exceedance=config.warn_exceedance, error_exceedance=config.error_exceedance,
        n_flights=st.flights, flight_hours=st.flight_hours, seeds=tuple(int(s) for s in seeds),
        false_trips=st.tripped_flights, false_trip_rate_per_hour=st.rate_per_hour,
        false_trip_rate_upper_per_hour=st.rate_upper_per_hour, confidence=config.confidence,
        target_verified=th.target_verified, score=score, normaliser=normaliser, consistency=consistency)
