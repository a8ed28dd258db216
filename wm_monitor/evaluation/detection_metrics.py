"""Detection metrics for the detection benchmark (pure numpy, no rclpy, no sklearn).

Per flight the benchmark records, per control step: time (s), a raw score, alarm flags (the
detector's latched or unlatched decision) and the ground truth of fault activity. Definitions:

* fault window: each maximal run of fault-active steps, extended by ``grace_s`` after it ends
  (a fault that is over can still show in the errors for a while);
* detection: an alarm *onset* (a False -> True edge, or True at the first step) inside a fault
  window. An alarm already raised before the fault is a false alarm, not a detection;
* delay: time of the first detecting alarm onset minus the onset of the fault window it falls in;
* false alarm: an alarm onset outside every fault window; the rate is per flight-hour of nominal
  exposure (whole nominal flights, and the part of faulty flights before the first onset), each
  step counting for the flight's median step interval;
* AUROC: raw score of fault-active steps (positives) against steps outside fault windows
  (negatives), by the rank-sum (Mann-Whitney U) formula with mid-ranks for ties;
* drift caught in time (:func:`drift_outcome`): the detector alarms after the fault's onset and no
  later than the first step at which the vehicle is more than a limit from where its fault-free
  twin (the same seed flown without the fault) is at the same step. An alarm already raised before
  the onset is a false stop, not a catch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.common.units import SECONDS_PER_HOUR
P90 = 90.0


@dataclass(frozen=True)
class FlightTrace:
    """One flight's per-step record. All arrays have length T; time strictly increasing, seconds."""

    time: np.ndarray
    score: np.ndarray
    alarm: np.ndarray
    fault_active: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.time, dtype=np.float64).reshape(-1)
        arrays = {"score": np.asarray(self.score, dtype=np.float64).reshape(-1),
                  "alarm": np.asarray(self.alarm, dtype=bool).reshape(-1),
                  "fault_active": np.asarray(self.fault_active, dtype=bool).reshape(-1)}
        if t.size == 0:
            raise ValueError("FlightTrace.time is empty")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ValueError("FlightTrace.time must be finite and strictly increasing")
        for name, a in arrays.items():
            if a.size != t.size:
                raise ValueError(f"FlightTrace.{name} has {a.size} steps, time has {t.size}")
        object.__setattr__(self, "time", t)
        for name, a in arrays.items():
            object.__setattr__(self, name, a)

    @property
    def dt(self) -> float:
        """Median step interval (s); a one-step flight counts as zero length."""
        return float(np.median(np.diff(self.time))) if self.time.size > 1 else 0.0

    @property
    def is_faulty(self) -> bool:
        return bool(self.fault_active.any())


def _runs(flags: np.ndarray) -> List[Tuple[int, int]]:
    """(start, end_exclusive) of each maximal run of True."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    d = np.diff(padded)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def alarm_onsets(alarm: np.ndarray) -> np.ndarray:
    """Indices where an alarm begins (False -> True, or True at index 0)."""
    a = np.asarray(alarm, dtype=bool)
    return np.flatnonzero(a & ~np.concatenate([[False], a[:-1]]))


def fault_windows(trace: FlightTrace, grace_s: float) -> List[Tuple[int, int]]:
    """Index ranges (start, end_exclusive) of fault runs extended by grace_s after each run."""
    out = []
    for start, end in _runs(trace.fault_active):
        t_end = trace.time[end - 1] + grace_s
        stop = int(np.searchsorted(trace.time, t_end, side="right"))
        out.append((start, max(stop, end)))
    return out


@dataclass(frozen=True)
class FlightResult:
    """Outcome of one flight."""

    faulty: bool
    onset_time: Optional[float]
    detected: bool
    delay_s: Optional[float]
    false_alarms: int
    false_alarms_before_onset: int
    nominal_hours: float
    false_alarm_times: Tuple[float, ...] = ()  # s: when each false alarm began (a take-off transient reads early)


def evaluate_flight(trace: FlightTrace, grace_s: float) -> FlightResult:
    """Detection, delay and false alarms of one flight (definitions in the module docstring)."""
    if not (grace_s >= 0 and math.isfinite(grace_s)):
        raise ValueError(f"grace_s must be finite and >= 0, got {grace_s!r}")
    windows = fault_windows(trace, grace_s)
    onsets = alarm_onsets(trace.alarm)
    in_window = np.zeros(trace.time.size, dtype=bool)
    for a, b in windows:
        in_window[a:b] = True
    delay = None
    for k in onsets:
        if in_window[k]:
            start = max(a for a, b in windows if a <= k < b)
            delay = float(trace.time[k] - trace.time[start])
            break
    false_idx = [k for k in onsets if not in_window[k]]
    first = windows[0][0] if windows else trace.time.size
    before = sum(1 for k in false_idx if k < first)
    return FlightResult(
        faulty=bool(windows), onset_time=float(trace.time[first]) if windows else None,
        detected=delay is not None, delay_s=delay, false_alarms=len(false_idx),
        false_alarms_before_onset=before,
        nominal_hours=first * trace.dt / SECONDS_PER_HOUR,
        false_alarm_times=tuple(float(trace.time[k]) for k in false_idx))


def auroc(negatives: np.ndarray, positives: np.ndarray) -> float:
    """Area under the ROC curve: P(score_pos > score_neg) + 0.5 P(equal), by mid-rank sums.

    Non-finite scores are dropped. NaN when either class is empty (undefined); 0.5 when all
    scores tie. (One flight of weight one in :class:`WeightedAuroc`: the same ranking code.)
    """
    return WeightedAuroc([(negatives, positives)])(np.ones(1))


class WeightedAuroc:
    """AUROC of a pooled set of flights, each counted with an integer weight, in O(N) per call.

    The scores of every flight are sorted once; a call with weights w (one per flight) gives the
    AUROC (ties count one half) of the pool where flight i appears w_i times, which is what a
    bootstrap resample of flights needs, without re-sorting for every resample.
    """

    def __init__(self, flights: Sequence[Tuple[np.ndarray, np.ndarray]]) -> None:
        values, labels, owner = [], [], []
        for i, (neg, pos) in enumerate(flights):
            for arr, label in ((neg, 0), (pos, 1)):
                a = np.asarray(arr, dtype=np.float64).reshape(-1)
                a = a[np.isfinite(a)]
                values.append(a)
                labels.append(np.full(a.size, label, np.int8))
                owner.append(np.full(a.size, i, np.int64))
        v = np.concatenate(values) if values else np.empty(0)
        order = np.argsort(v, kind="mergesort")
        v = v[order]
        self._label = np.concatenate(labels)[order] if labels else np.empty(0, np.int8)
        self._owner = np.concatenate(owner)[order] if owner else np.empty(0, np.int64)
        self._starts = np.concatenate([[0], np.flatnonzero(np.diff(v)) + 1]) if v.size else np.empty(0, np.int64)
        self.flights = len(flights)

    def __call__(self, weights: np.ndarray) -> float:
        w = np.asarray(weights, dtype=np.float64)[self._owner]
        wn = np.where(self._label == 0, w, 0.0)
        wp = w - wn
        n0, n1 = wn.sum(), wp.sum()
        if n0 == 0 or n1 == 0:
            return math.nan
        gn = np.add.reduceat(wn, self._starts)  # weighted negatives / positives per tie group
        gp = np.add.reduceat(wp, self._starts)
        below = np.cumsum(gn) - gn
        return float((gp * (below + 0.5 * gn)).sum() / (n0 * n1))


def paired_bootstrap_auroc(per_flight: Mapping[str, Sequence[Tuple[np.ndarray, np.ndarray]]], reference: str,
                           resamples: int = 200, confidence: float = 0.95, seed: int = 0
                           ) -> Dict[str, Tuple[float, float]]:
    """Percentile intervals of AUROC(reference) - AUROC(other), resampling whole flights.

    per_flight[detector] = [(negatives_i, positives_i) for flight i], the same flights in the same
    order for every detector (each detector scores the same steps). Flights with positives (faulty)
    and without (nominal) are resampled separately with replacement, the same draw for every
    detector (paired), so the interval reflects which flights happened to be flown. Returns
    {other: (low, high)}; an interval above 0 means the reference ranks faults higher on these
    kinds of flights, one that contains 0 does not separate the two.
    """
    if reference not in per_flight:
        raise ValueError(f"reference {reference!r} not among {sorted(per_flight)}")
    n = {len(v) for v in per_flight.values()}
    if len(n) != 1:
        raise ValueError(f"every detector needs the same flights, got counts {sorted(n)}")
    ref = per_flight[reference]
    has_pos = np.array([bool(np.isfinite(np.asarray(p, dtype=np.float64)).any()) for _, p in ref])
    faulty, nominal = np.flatnonzero(has_pos), np.flatnonzero(~has_pos)
    if faulty.size == 0:
        raise ValueError("no flight has positive (fault-active) steps")
    area = {d: WeightedAuroc(v) for d, v in per_flight.items()}
    rng = np.random.default_rng(seed)
    diffs: Dict[str, List[float]] = {d: [] for d in per_flight if d != reference}
    for _ in range(resamples):
        pick = np.concatenate([rng.choice(faulty, faulty.size),
                               rng.choice(nominal, nominal.size) if nominal.size else nominal])
        weights = np.bincount(pick, minlength=len(ref))
        a_ref = area[reference](weights)
        for d in diffs:
            diffs[d].append(a_ref - area[d](weights))
    tail = 50.0 * (1.0 - confidence)
    return {d: (float(np.nanpercentile(v, tail)), float(np.nanpercentile(v, 100.0 - tail)))
            for d, v in diffs.items()}


def auroc_from_traces(traces: Sequence[FlightTrace], grace_s: float) -> float:
    """AUROC of the raw score: fault-active steps vs steps outside every fault window.

    Grace-window steps after a fault (recovery) belong to neither class.
    """
    neg: List[np.ndarray] = []
    pos: List[np.ndarray] = []
    for tr in traces:
        outside = np.ones(tr.time.size, dtype=bool)
        for a, b in fault_windows(tr, grace_s):
            outside[a:b] = False
        pos.append(tr.score[tr.fault_active])
        neg.append(tr.score[outside])
    return auroc(np.concatenate(neg) if neg else np.empty(0), np.concatenate(pos) if pos else np.empty(0))


@dataclass(frozen=True)
class DelayStats:
    count: int
    median_s: float
    p90_s: float


def delay_stats(delays: Sequence[float]) -> DelayStats:
    """Median and 90th percentile (linear interpolation) of detection delays; NaN when none."""
    d = np.asarray([x for x in delays if x is not None], dtype=np.float64)
    if d.size == 0:
        return DelayStats(0, math.nan, math.nan)
    return DelayStats(int(d.size), float(np.median(d)), float(np.percentile(d, P90)))


@dataclass(frozen=True)
class DetectionSummary:
    """Benchmark numbers of one detector over a set of flights."""

    faulty_flights: int
    detected: int
    detection_rate: float
    delays: DelayStats
    false_alarms: int
    nominal_hours: float
    false_alarms_per_hour: float
    auroc: float
    flights: Tuple[FlightResult, ...]


def summarise(traces: Sequence[FlightTrace], grace_s: float) -> DetectionSummary:
    """Evaluate every flight and pool the numbers (false alarms: outside fault windows, before onset)."""
    results = tuple(evaluate_flight(t, grace_s) for t in traces)
    faulty = [r for r in results if r.faulty]
    detected = [r for r in faulty if r.detected]
    # Rate over nominal exposure: only alarms before the first onset fall in that exposure.
    fa = sum(r.false_alarms_before_onset for r in results)
    hours = sum(r.nominal_hours for r in results)
    return DetectionSummary(
        faulty_flights=len(faulty), detected=len(detected),
        detection_rate=len(detected) / len(faulty) if faulty else math.nan,
        delays=delay_stats([r.delay_s for r in detected]), false_alarms=fa, nominal_hours=hours,
        false_alarms_per_hour=fa / hours if hours > 0 else math.nan,
        auroc=auroc_from_traces(traces, grace_s), flights=results)


@dataclass(frozen=True)
class DriftOutcome:
    """How far a fault had pushed the vehicle when the detector alarmed (times in s, None: never)."""

    onset_time: Optional[float]
    alarm_time: Optional[float]  # the first alarm at or after the onset
    exceed_time: Optional[float]  # the first time the vehicle is beyond the limit from its twin
    deviation_at_alarm_m: Optional[float]
    max_deviation_m: float
    false_stop_before_onset: bool

    @property
    def caught_in_time(self) -> bool:
        """Alarmed after the onset and not after the vehicle left the limit."""
        return self.alarm_time is not None and (self.exceed_time is None or self.alarm_time <= self.exceed_time)


def drift_outcome(time: np.ndarray, true_position: np.ndarray, twin_position: np.ndarray, alarm: np.ndarray,
                  fault_active: np.ndarray, limit_m: float) -> DriftOutcome:
    """One faulty flight against its twin, step by step over the steps both flew (a crash ends one)."""
    steps = min(len(time), len(true_position), len(twin_position), len(alarm), len(fault_active))
    dev = np.linalg.norm(np.asarray(true_position[:steps], np.float64)
                         - np.asarray(twin_position[:steps], np.float64), axis=1)
    active = np.flatnonzero(np.asarray(fault_active[:steps], bool))
    if active.size == 0:
        return DriftOutcome(None, None, None, None, float(dev.max(initial=0.0)), False)
    onset = int(active[0])
    flags = np.asarray(alarm[:steps], bool)
    before = bool(flags[:onset].any())
    after = np.flatnonzero(flags[onset:])
    alarm_i = None if before or after.size == 0 else onset + int(after[0])
    beyond = np.flatnonzero(dev[onset:] > limit_m)
    exceed_i = None if beyond.size == 0 else onset + int(beyond[0])
    t = np.asarray(time, np.float64)
    return DriftOutcome(
        onset_time=float(t[onset]), alarm_time=None if alarm_i is None else float(t[alarm_i]),
        exceed_time=None if exceed_i is None else float(t[exceed_i]),
        deviation_at_alarm_m=None if alarm_i is None else float(dev[alarm_i]),
        max_deviation_m=float(dev[onset:].max()), false_stop_before_onset=before)


def group_errors(per_variable: np.ndarray, groups: Mapping[str, Sequence[int]]) -> Dict[str, np.ndarray]:
    """(T, m) per-variable errors -> {group: (T,) NaN-ignoring mean over its variables}."""
    e = np.asarray(per_variable, dtype=np.float64)
    if e.ndim != 2:
        raise ValueError(f"per_variable must have shape (T, m), got {e.shape}")
    out = {}
    for name, idx in groups.items():
        cols = list(idx)
        if not cols or max(cols) >= e.shape[1] or min(cols) < 0:
            raise ValueError(f"group {name!r} indices {cols} out of range for {e.shape[1]} variables")
        sub = e[:, cols]
        finite = np.isfinite(sub)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[name] = np.where(finite.any(axis=1), np.where(finite, sub, 0.0).sum(axis=1)
                                 / np.maximum(finite.sum(axis=1), 1), np.nan)
    return out


@dataclass(frozen=True)
class GroupRise:
    group: str
    mean_before: float
    mean_during: float
    ratio: float


def group_rise(errors: Mapping[str, np.ndarray], fault_active: np.ndarray) -> List[GroupRise]:
    """Per group: mean error during the fault / mean before the first onset, largest rise first.

    ratio is inf when the error before was exactly 0 and rose; NaN when a side has no finite data.
    """
    active = np.asarray(fault_active, dtype=bool)
    if not active.any():
        raise ValueError("fault_active has no active step: nothing to attribute")
    first = int(np.argmax(active))
    out = []
    for name, e in errors.items():
        e = np.asarray(e, dtype=np.float64)
        if e.shape != active.shape:
            raise ValueError(f"errors[{name!r}] has shape {e.shape}, fault_active {active.shape}")
        before, during = e[:first], e[active]
        mb = float(np.mean(before[np.isfinite(before)])) if np.isfinite(before).any() else math.nan
        md = float(np.mean(during[np.isfinite(during)])) if np.isfinite(during).any() else math.nan
        if math.isnan(mb) or math.isnan(md):
            ratio = math.nan
        elif mb == 0.0:
            ratio = math.inf if md > 0 else math.nan
        else:
            ratio = md / mb
        out.append(GroupRise(name, mb, md, ratio))
    # NaN ratios sort last.
    out.sort(key=lambda g: (math.isnan(g.ratio), -g.ratio if not math.isnan(g.ratio) else 0.0))
    return out
