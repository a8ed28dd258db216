"""``evaluate_detectors``: the detection benchmark (issue 5).

    evaluate_detectors [--suite config/detection_suite.yaml | --quick | --long] --out runs/detection/default.json
                       [--md docs/...md] [--figures docs/figures] [--workers 2]

Flies every scenario of a suite headless (``headless_flight``: the node classes without DDS; the
flight goes on after a trip, the monitor stays latched) and scores every detector, each with the
thresholds ``calibrate`` chose for the same false-alarm budget and persistence:

* ``early`` (ours): the early score, config/monitor.yaml (normaliser + thresholds);
* ``paper_horizon``: the paper's eq. 1 as written (known n steps late), smoothed;
* ``one_step``: our score from the i = 1 prediction only;
* ``linear``: a least-squares linear dynamics model scored like ours;
* ``attitude_limit``: roll/pitch score calibrated like the others; ``attitude_px4``: the same
  score with PX4's shipped limit (60 deg for 0.3 s), uncalibrated.

Per scenario and detector: detection rate, delay median / p90 (s from onset), false alarms (nominal
flights and the pre-onset part of faulty ones) per flight-hour, AUROC of the per-step score (fault-
active steps against the steps outside fault windows of the scenario's flights *and* of the nominal
flights), and, for ours, which monitored group's error rose most. Definitions: detection_metrics.py.
Writes JSON, a Markdown summary, ROC curves, delay distributions and one paper-style flight figure
per fault type (the scenario listed last for that type, meant to be its larger magnitude).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from statistics import NormalDist
from collections import Counter
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.monitor.calibration import poisson_upper_bound
from wm_monitor.monitor.params import CalibrationError, load_monitor_params
from wm_monitor.evaluation.detection_metrics import (FlightTrace, auroc, drift_outcome, fault_windows, group_errors,
                                                     group_rise,
                                          paired_bootstrap_auroc, summarise)
from wm_monitor.common.paths import recorded_path
from wm_monitor.evaluation.detection_suite import (DEFAULT_SUITE, LONG_SUITE, QUICK_SUITE, DetectorCalibration,
                                        Suite, SuiteError, jsonable, load_suite, repo_path, scenario_jobs)
from wm_monitor.monitor.error_tracker import DecisionConfig, decision_trace, smooth_trace
from wm_monitor.evaluation.headless_flight import (ATTITUDE, EARLY, LINEAR, ONE_STEP, PAPER, FlightJob, FlightRecord,
                                        WorkerSetup, progress_printer, run_flights)
from wm_monitor.evaluation.flight_store import add_checkpoint_argument, open_run_store, resumed_count
from wm_monitor.evaluation.ray_flights import add_ray_argument, flight_workers, workers_label

# Reported detectors, in table order; attitude_px4 reuses the attitude score with PX4's thresholds.
REPORTED = (EARLY, PAPER, ONE_STEP, LINEAR, ATTITUDE, "attitude_px4")
SCORE_OF = {EARLY: EARLY, PAPER: PAPER, ONE_STEP: ONE_STEP, LINEAR: LINEAR, ATTITUDE: ATTITUDE,
            "attitude_px4": ATTITUDE}
LABELS = {EARLY: "ours (early score)", PAPER: "paper eq. 1 (horizon)", ONE_STEP: "one-step",
          LINEAR: "linear model", ATTITUDE: "attitude (calibrated)", "attitude_px4": "attitude (PX4 60°)"}
THRESHOLD_RTOL = 1e-9
"""monitor.yaml and the detector calibration must hold the same thresholds for ours (both are
written by one `calibrate` run; YAML and JSON round-trip a float exactly, this allows for nothing else)."""
MODEL_IDENTITY_KEYS = ("git_commit", "created_utc")
"""Provenance fields that tell one training run from another (train writes both)."""
# Attribution's ground truth: the observation group a fault shows in first. A sensor fault: the group of
# the field it corrupts. A physical fault: a force (push, wind, payload, gravity) is felt by the
# accelerometer (the specific force, group acceleration) before it moves the vehicle; a weak motor is a
# torque first, so the body rates (angular_velocity).
SENSOR_FIELD_GROUP = {"position": "position", "linear_velocity": "velocity", "angular_velocity": "angular_velocity",
                      "specific_force": "acceleration"}
PHYSICAL_CAUSE_GROUP = {"push": "acceleration", "wind": "acceleration", "payload": "acceleration",
                        "gravity": "acceleration", "actuator": "angular_velocity"}
ROC_POINTS = 150  # per curve in the JSON and figure: enough for the plot, small file
# Paired bootstrap over flights of AUROC(ours) - AUROC(baseline): resamples and a fixed seed (the
# interval is then reproducible); 200 resamples put the 2.5 / 97.5 % points on 5 draws each.
BOOTSTRAP_RESAMPLES = 200
BOOTSTRAP_SEED = 0
# The targets and their rules are the suite file's (``targets:``, detection_suite.SuiteTargets).


# ====================================================================== per flight (in the workers)
def _benchmark_reduce(record: FlightRecord, job: FlightJob, worker: Any) -> Dict[str, Any]:
    """Scores, truth and ours' per-group errors of one flight; the first episode of each scenario
    also keeps what its paper-style figure needs."""
    from wm_monitor.evaluation.flight_figure import aligned_predictions
    from wm_monitor.evaluation.headless_flight import monitored_group_columns
    from wm_monitor.runtime.monitor import monitor_layout

    bank = worker.bank
    n = record.abs_errors.shape[1]
    per_var = _nanmean_rows(record.abs_errors)          # (T+1, m) mean |err| over covering predictions
    per_var[: bank.tracker_config.warmup_steps + 1] = np.nan  # take-off is not judged: not attributed
    groups = group_errors(per_var, monitored_group_columns(worker.layout, worker.setup.monitored_groups))
    out: Dict[str, Any] = {
        "key": job.key, "index": job.index, "seed": job.seed, "faults": record.faults,
        "time": record.time, "fault_active": record.fault_active, "scores": dict(record.scores),
        "groups": {g: v.astype(np.float32) for g, v in groups.items()},
        "termination": record.termination_reason, "corners": record.corners_reached,
        "completed": record.completed_square, "control_hz": record.control_hz,
        "true_position": record.true_position.astype(np.float32),
        "per_variable_evidence": record.per_variable_evidence.astype(np.float32),
        "group_columns": {g: list(c) for g, c in monitor_layout(worker.setup.monitored_groups)
                          .monitored_group_columns.items()},
    }
    if job.index == 0:
        idx = bank.indices
        h = min(int(worker.setup.options.get("figure_horizon", n)), n)
        preds = aligned_predictions(np.arange(record.steps), record.predictions, record.steps, h)
        out["figure"] = {"names": list(bank.names), "measured": record.obs[:, idx].astype(np.float32),
                         "predicted": preds[:, idx].astype(np.float32), "horizon": h,
                         "obs_error": record.obs_error, "reward_error": record.reward_error}
    return out


def _nanmean_rows(abs_errors: np.ndarray) -> np.ndarray:
    """(T, n, m) -> (T, m) mean over the finite rows (NaN where none)."""
    e = np.asarray(abs_errors, np.float64)
    finite = np.isfinite(e)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(finite.any(axis=1),
                        np.where(finite, e, 0.0).sum(axis=1) / np.maximum(finite.sum(axis=1), 1), np.nan)


# ====================================================================== scoring
def alarm_trace(score: np.ndarray, time_s: np.ndarray, cfg: DecisionConfig) -> np.ndarray:
    """Latched trip flags of ``Decision`` fed the score per state (NaN = not judged)."""
    return np.array([v.tripped for v in decision_trace(score, time_s, cfg)], dtype=bool)


def roc_points(neg: np.ndarray, pos: np.ndarray, max_points: int = ROC_POINTS) -> Tuple[np.ndarray, np.ndarray]:
    """(fpr, tpr) of thresholding score > θ, θ over the pooled scores (subsampled), from (0,0) to (1,1)."""
    neg = np.sort(neg[np.isfinite(neg)])
    pos = np.sort(pos[np.isfinite(pos)])
    if neg.size == 0 or pos.size == 0:
        return np.array([0.0, 1.0]), np.array([0.0, 1.0])
    thr = np.unique(np.concatenate([neg, pos]))
    if thr.size > max_points:
        thr = np.quantile(thr, np.linspace(0.0, 1.0, max_points))
    fpr = 1.0 - np.searchsorted(neg, thr, side="right") / neg.size
    tpr = 1.0 - np.searchsorted(pos, thr, side="right") / pos.size
    return np.concatenate([[1.0], fpr, [0.0]])[::-1], np.concatenate([[1.0], tpr, [0.0]])[::-1]


def flight_classes(trace: FlightTrace, grace_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """(negatives, positives) of one flight: scores outside every fault window (and its grace),
    and scores of fault-active steps."""
    outside = np.ones(trace.time.size, dtype=bool)
    for a, b in fault_windows(trace, grace_s):
        outside[a:b] = False
    return trace.score[outside], trace.score[trace.fault_active]


def pool_classes(classes: Sequence[Tuple[np.ndarray, np.ndarray]]) -> Tuple[np.ndarray, np.ndarray]:
    """All flights' (negatives, positives) pooled into one pair."""
    return (np.concatenate([n for n, _ in classes]) if classes else np.empty(0),
            np.concatenate([p for _, p in classes]) if classes else np.empty(0))


def negatives_positives(traces: Sequence[FlightTrace], grace_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """Pooled :func:`flight_classes` of ``traces``."""
    return pool_classes([flight_classes(tr, grace_s) for tr in traces])


def _summary_dict(s: Any) -> Dict[str, Any]:
    return {"faulty_flights": s.faulty_flights, "detected": s.detected, "detection_rate": s.detection_rate,
            "delay_median_s": s.delays.median_s, "delay_p90_s": s.delays.p90_s, "false_alarms": s.false_alarms,
            "nominal_hours": s.nominal_hours, "false_alarms_per_hour": s.false_alarms_per_hour}


def _group_summary(flights: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """Which monitored group's (ours) error rose most during the fault, over a scenario's flights."""
    tops: Counter = Counter()
    ratios: Dict[str, List[float]] = {}
    for f in flights:
        active = np.asarray(f["fault_active"], bool)
        if not active.any():
            continue
        rises = group_rise(f["groups"], active)
        if rises and math.isfinite(rises[0].ratio):
            tops[rises[0].group] += 1
        for g in rises:
            if math.isfinite(g.ratio):
                ratios.setdefault(g.group, []).append(g.ratio)
    med = {g: float(np.median(v)) for g, v in ratios.items()}
    return {"top_group_counts": dict(tops.most_common()), "median_ratio": med,
            "top_group": max(med, key=med.get) if med else None}


def aligned_to_base(trace: FlightTrace, lag_steps: int) -> FlightTrace:
    """The trace with each score moved back to the base step it judges: the paper's eq. 1 score at
    step s is that of base s - n (known once the n predicted states are in), so its AUROC against
    the fault at s mixes the horizon's latency into separability; aligned, the score of base b is
    classed by whether the fault was active at b (the last ``lag_steps`` steps have no score)."""
    score = np.full(trace.score.shape, np.nan)
    if lag_steps < trace.score.size:
        score[:trace.score.size - lag_steps] = trace.score[lag_steps:]
    return FlightTrace(trace.time, score, trace.alarm, trace.fault_active)


def score_flights(flights: Sequence[Mapping[str, Any]], decisions: Mapping[str, DecisionConfig],
                  suite: Suite, paper_lag_steps: int = 0) -> Dict[str, Any]:
    """All metrics from the reduced flights (see module docstring). ``paper_lag_steps`` (the
    horizon n): also report the paper baseline's AUROC aligned to its base step (:func:`aligned_to_base`)."""
    grace = suite.settings.grace_s
    by_key: Dict[str, List[Mapping[str, Any]]] = {}
    for f in flights:
        by_key.setdefault(f["key"], []).append(f)
    traces: Dict[str, Dict[str, List[FlightTrace]]] = {det: {} for det in decisions}
    delays: Dict[str, Dict[str, List[float]]] = {det: {} for det in decisions}
    for det, cfg in decisions.items():
        for key, fl in by_key.items():
            lst = []
            for f in fl:
                sc = np.asarray(f["scores"][SCORE_OF[det]], np.float64)
                lst.append(FlightTrace(f["time"], sc, alarm_trace(sc, f["time"], cfg), f["fault_active"]))
            traces[det][key] = lst
    nominal_keys = [s.name for s in suite.nominal]
    out: Dict[str, Any] = {"scenarios": {}, "fault_types": {}, "overall": {}, "roc": {}}
    for sc in suite.scenarios:
        ended = [f for f in by_key.get(sc.name, []) if f["termination"] is not None]
        row: Dict[str, Any] = {"fault_type": sc.fault_type, "magnitude": sc.magnitude, "episodes": sc.episodes,
                               "seed_base": sc.seed_base, "episode_seconds": sc.episode_seconds, "fault": sc.fault,
                               "terminated": len(ended),
                               # the flights that end early without a stop (flights_saved flies them again)
                               "terminated_flights": [{"index": int(f["index"]), "seed": int(f["seed"]),
                                                       "termination": f["termination"],
                                                       "end_time_s": float(f["time"][-1])}
                                                      for f in sorted(ended, key=lambda f: f["index"])],
                               "detectors": {}}
        for det in decisions:
            trs = traces[det].get(sc.name, [])
            s = summarise(trs, grace)
            d = _summary_dict(s)
            # which flights alarmed outside a fault window: their seeds can be flown again
            alarmed = [(int(f["seed"]), list(r.false_alarm_times))
                       for f, r in zip(by_key.get(sc.name, []), s.flights) if r.false_alarms > 0]
            d["false_alarm_seeds"] = [seed for seed, _ in alarmed]
            d["false_alarm_times_s"] = [times for _, times in alarmed]  # aligned with the seeds
            if sc.fault is not None:
                nom = [t for k in nominal_keys for t in traces[det].get(k, [])]
                neg, pos = negatives_positives(trs + nom, grace)
                d["auroc"] = auroc(neg, pos)
                delays[det][sc.name] = [r.delay_s for r in s.flights if r.detected]
            row["detectors"][det] = d
        if sc.fault is not None:
            row["groups"] = _group_summary(by_key.get(sc.name, []))
            row["attribution"] = _attribution_summary(by_key.get(sc.name, []), traces[EARLY].get(sc.name, []),
                                                      sc.fault) if EARLY in decisions else {}
        if sc.twin:
            row["drift"] = _drift_summary(by_key.get(sc.name, []), by_key.get(sc.twin_key, []),
                                          {det: traces[det].get(sc.name, []) for det in decisions},
                                          suite.targets.drift_tracking_error_m)
        out["scenarios"][sc.name] = row
    for ft in suite.fault_types:
        names = [s.name for s in suite.faulty if s.fault_type == ft]
        out["fault_types"][ft] = {"scenarios": names, "largest": names[-1], "detectors": {}}
        out["roc"][ft] = {}
        per_flight: Dict[str, List[Tuple[np.ndarray, np.ndarray]]] = {}  # the same flights, in order
        for det in decisions:
            trs = [t for k in names for t in traces[det].get(k, [])]
            nom = [t for k in nominal_keys for t in traces[det].get(k, [])]
            per_flight[det] = [flight_classes(t, grace) for t in trs + nom]
            neg, pos = pool_classes(per_flight[det])
            s = summarise(trs, grace)
            out["fault_types"][ft]["detectors"][det] = {**_summary_dict(s), "auroc": auroc(neg, pos)}
            if det == PAPER and paper_lag_steps > 0:
                aligned = pool_classes([flight_classes(aligned_to_base(t, paper_lag_steps), grace) for t in trs + nom])
                out["fault_types"][ft]["detectors"][det]["auroc_aligned_to_base"] = auroc(*aligned)
            fpr, tpr = roc_points(neg, pos)
            out["roc"][ft][det] = {"fpr": fpr, "tpr": tpr}
        rows = [out["scenarios"][n].get("attribution") or {} for n in names]
        attributed, correct = sum(r.get("attributed", 0) for r in rows), sum(r.get("correct", 0) for r in rows)
        out["fault_types"][ft]["attribution"] = {
            "expected": sorted({r["expected"] for r in rows if r.get("expected")}), "attributed": attributed,
            "correct": correct, "accuracy": correct / attributed if attributed else None}
        # is ours' AUROC really above or below each baseline's, or within what the flights allow?
        scored = [d for d in decisions if SCORE_OF[d] == d]  # attitude_px4 shares attitude's score
        if EARLY in scored and any(np.isfinite(np.asarray(p, np.float64)).any() for _, p in per_flight[EARLY]):
            # (a part of a run may hold none of this type's flights: nothing to resample)
            ci = paired_bootstrap_auroc({d: per_flight[d] for d in scored}, EARLY, BOOTSTRAP_RESAMPLES,
                                        seed=BOOTSTRAP_SEED)
            out["fault_types"][ft]["auroc_diff_ci95"] = {d: list(v) for d, v in ci.items()}
    for det in decisions:
        alltr = [t for lst in traces[det].values() for t in lst]
        nom = [t for k in nominal_keys for t in traces[det].get(k, [])]
        s_all, s_nom = summarise(alltr, grace), summarise(nom, grace)
        out["overall"][det] = {
            "false_alarms": s_all.false_alarms, "nominal_exposure_hours": s_all.nominal_hours,
            "false_alarms_per_hour": s_all.false_alarms_per_hour,
            "nominal_flights": len(nom), "nominal_flight_hours": s_nom.nominal_hours,
            "false_stops_in_nominal_flights": sum(1 for r in s_nom.flights if r.false_alarms > 0)}
    out["delays"] = delays
    return out


def expected_group(fault: Mapping[str, Any]) -> Optional[str]:
    """The group a fault should be blamed on (see SENSOR_FIELD_GROUP, PHYSICAL_CAUSE_GROUP)."""
    if fault["type"] == "sensor":
        return SENSOR_FIELD_GROUP.get(fault["field"])
    return PHYSICAL_CAUSE_GROUP.get(fault["type"])


def _attribution_summary(flights: Sequence[Mapping[str, Any]], traces: Sequence[FlightTrace],
                         fault: Mapping[str, Any]) -> Dict[str, Any]:
    """Which group ours blames when it trips after the onset (``monitor.attribution.blame`` on the
    evidence at the trip (``ErrorTracker.evidence``), as the monitor node does), against the expected group."""
    from wm_monitor.monitor.attribution import blame

    want = expected_group(fault)
    counts: Counter = Counter()
    for f, tr in zip(flights, traces):
        active = np.flatnonzero(np.asarray(f["fault_active"], bool))
        trips = np.flatnonzero(tr.alarm)
        if active.size == 0 or trips.size == 0 or trips[0] < active[0]:
            continue  # no trip, or a false stop before the fault: nothing to attribute
        got = blame(np.asarray(f["per_variable_evidence"][trips[0]], np.float64), f["group_columns"])
        counts[got.group if got is not None else "none"] += 1
    attributed = sum(counts.values())
    return {"expected": want, "attributed": attributed, "correct": counts.get(want, 0),
            "blamed_counts": dict(counts.most_common())}


def _drift_summary(faulty: Sequence[Mapping[str, Any]], twins: Sequence[Mapping[str, Any]],
                   traces: Mapping[str, Sequence[FlightTrace]], limit_m: float) -> Dict[str, Any]:
    """Per detector: in how many flights it alarmed before the vehicle was ``limit_m`` from its twin."""
    twin_of = {f["index"]: f for f in twins}
    out: Dict[str, Any] = {"limit_m": limit_m, "detectors": {}}
    for det, trs in traces.items():
        rows = []
        for f, tr in zip(faulty, trs):
            twin = twin_of.get(f["index"])
            if twin is None:
                raise ValueError(f"scenario flight {f['key']!r} #{f['index']} has no twin flight")
            rows.append(drift_outcome(f["time"], f["true_position"], twin["true_position"], tr.alarm,
                                      f["fault_active"], limit_m))
        dev = [r.deviation_at_alarm_m for r in rows if r.deviation_at_alarm_m is not None]
        out["detectors"][det] = {
            "flights": len(rows), "caught_in_time": sum(r.caught_in_time for r in rows),
            "alarmed_after_onset": sum(r.alarm_time is not None for r in rows),
            "exceeded_limit": sum(r.exceed_time is not None for r in rows),
            "false_stops_before_onset": sum(r.false_stop_before_onset for r in rows),
            "deviation_at_alarm_median_m": float(np.median(dev)) if dev else None,
            "max_deviation_median_m": float(np.median([r.max_deviation_m for r in rows])) if rows else None}
    return out


def wilson_interval(successes: int, trials: int, confidence: float) -> Tuple[float, float]:
    """Wilson score interval of a proportion (two-sided); (0, 1) without trials."""
    if trials <= 0:
        return 0.0, 1.0
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


def _num(x: Any) -> Any:
    """A metric read back from JSON, where NaN was written as null."""
    return math.nan if x is None else x


def check_targets(metrics: Mapping[str, Any], suite: Suite) -> List[Dict[str, Any]]:
    """The suite's targets (``suite.targets``), each met / not met with the numbers and the interval
    behind it."""
    tg = suite.targets
    pct = f"{tg.confidence:.0%}"
    checks: List[Dict[str, Any]] = []
    ft = metrics["fault_types"]
    for t, info in ft.items():
        big = {k: _num(v) for k, v in metrics["scenarios"][info["largest"]]["detectors"][EARLY].items()
               if k in ("detected", "faulty_flights", "detection_rate", "delay_median_s")}
        lo, hi = wilson_interval(big["detected"], big["faulty_flights"], tg.confidence)
        rate = f"{big['detected']}/{big['faulty_flights']} ({pct} interval {lo:.2f}-{hi:.2f})"
        if t == "push":
            ok = big["detection_rate"] >= tg.push_detection_rate and big["delay_median_s"] <= tg.push_median_delay_s
            checks.append({"target": f"push ({info['largest']}) detected >= {tg.push_detection_rate:.0%} with median "
                                     f"delay <= {tg.push_median_delay_s} s", "met": bool(ok),
                           "value": f"{rate}, median {big['delay_median_s']:.3f} s"})
        else:
            ok = big["detection_rate"] >= tg.other_detection_rate
            checks.append({"target": f"{t} ({info['largest']}) detected >= {tg.other_detection_rate:.0%}",
                           "met": bool(ok), "value": rate})
    ov = metrics["overall"][EARLY]
    stops, hours = ov["false_stops_in_nominal_flights"], ov["nominal_flight_hours"]
    upper = poisson_upper_bound(int(stops), tg.confidence)
    where = f"{stops} of {ov['nominal_flights']} flights ({hours:.2f} h)"
    if hours >= tg.rate_hours - 0.01:  # the long run: the rate target (hours rounded from steps)
        per = tg.rate_hours / hours if hours > 0 else math.inf
        checks.append({"target": f"at most {tg.max_false_stops_per_rate_hours} false stop of ours per "
                                 f"{tg.rate_hours:g} nominal flight-hours",
                       "met": stops * per <= tg.max_false_stops_per_rate_hours + 1e-9,
                       "value": f"{where}: {stops * per:.2f} per {tg.rate_hours:g} h ({pct} upper bound "
                                f"{upper * per:.2f})"})
    else:
        checks.append({"target": "no false stop of ours in the nominal flights", "met": stops == 0,
                       "value": f"{where} ({pct} upper bound {upper / hours if hours > 0 else math.inf:.2f} per h)"})
    for name, row in metrics["scenarios"].items():
        if "drift" not in row:
            continue
        d = row["drift"]["detectors"][EARLY]
        lo, hi = wilson_interval(d["caught_in_time"], d["flights"], tg.confidence)
        rate = d["caught_in_time"] / d["flights"] if d["flights"] else 0.0
        checks.append({"target": f"{name}: ours alarms before the vehicle is {tg.drift_tracking_error_m:g} m from its "
                                 f"fault-free twin in >= {tg.drift_detection_rate:.0%} of flights",
                       "met": bool(d["flights"]) and rate >= tg.drift_detection_rate,
                       "value": f"{d['caught_in_time']}/{d['flights']} ({pct} interval {lo:.2f}-{hi:.2f}); the limit "
                                f"was exceeded in {d['exceeded_limit']}, deviation at the alarm median "
                                f"{_fmt(d['deviation_at_alarm_median_m'])} m"})
    for t, info in ft.items():
        ours = _num(info["detectors"][EARLY]["auroc"])
        others = {d: _num(v["auroc"]) for d, v in info["detectors"].items() if d not in (EARLY, "attitude_px4")}
        ci = info.get("auroc_diff_ci95") or {}
        below = [d for d, (lo, hi) in ci.items() if hi < 0]  # a baseline separably better than ours
        checks.append({"target": f"ours AUROC >= every baseline on {t} (no paired-bootstrap interval of ours - "
                                 "baseline entirely below 0)", "met": not below and bool(ci),
                       "value": f"ours {ours:.3f}; " + ", ".join(
                           f"{d} {v:.3f}" + (f" (diff {ci[d][0]:+.3f}..{ci[d][1]:+.3f})" if d in ci else "")
                           for d, v in others.items())})
    return checks


# ====================================================================== figures and Markdown
def draw_roc(metrics: Mapping[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    types = list(metrics["roc"])
    cols = min(3, max(1, len(types)))
    rows = int(math.ceil(len(types) / cols)) or 1
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False)
    for ax, ft in zip(axes.flat, types):
        for det, c in metrics["roc"][ft].items():
            if det == "attitude_px4":
                continue  # same score as attitude_limit: same curve
            a = metrics["fault_types"][ft]["detectors"][det]["auroc"]
            ax.plot(c["fpr"], c["tpr"], lw=1.2, label=f"{LABELS[det]} ({a:.3f})")
        ax.plot([0, 1], [0, 1], color="gray", ls=":", lw=0.8)
        ax.set_xscale("symlog", linthresh=1e-3)
        ax.set_xlim(0, 1)
        ax.set_title(f"{ft}: per-step ROC (AUROC)", fontsize=9)
        ax.set_xlabel("false-positive rate (nominal steps)", fontsize=8)
        ax.set_ylabel("true-positive rate (fault steps)", fontsize=8)
        ax.legend(fontsize=6, loc="lower right")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(types):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_delays(metrics: Mapping[str, Any], suite: Suite, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scen = [s.name for s in suite.faulty]
    dets = [d for d in metrics["delays"] if d != "attitude_px4"] + (["attitude_px4"] if "attitude_px4" in
                                                                     metrics["delays"] else [])
    fig, ax = plt.subplots(figsize=(10, 0.42 * len(scen) * 1.0 + 1.8))
    width = 0.8 / max(1, len(dets))
    for j, det in enumerate(dets):
        for i, name in enumerate(scen):
            d = metrics["delays"][det].get(name, [])
            y = i + (j - (len(dets) - 1) / 2) * width
            if d:
                ax.scatter(d, np.full(len(d), y), s=8, alpha=0.6, color=f"C{j}",
                           label=LABELS[det] if i == 0 else None)
                ax.plot([np.median(d)] * 2, [y - width / 2, y + width / 2], color=f"C{j}", lw=2)
            elif i == 0:
                ax.scatter([], [], color=f"C{j}", label=LABELS[det])
    ax.set_yticks(range(len(scen)))
    ax.set_yticklabels(scen, fontsize=8)
    ax.set_xlim(left=0.0)
    ax.set_xlabel("detection delay from fault onset [s] (detected flights; bar = median)")
    ax.invert_yaxis()
    ax.grid(alpha=0.3, axis="x")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_flight_figures(flights: Sequence[Mapping[str, Any]], metrics: Mapping[str, Any],
                        decisions: Mapping[str, DecisionConfig], tracker_alpha: float, folder: Path) -> List[Path]:
    """One paper-style figure per fault type: the first episode of its largest-magnitude scenario."""
    from wm_monitor.evaluation.flight_figure import FlightFigureData, draw_flight_figure

    out = []
    for ft, info in metrics["fault_types"].items():
        f = next((x for x in flights if x["key"] == info["largest"] and "figure" in x), None)
        if f is None:
            continue
        fig = f["figure"]
        score = np.asarray(f["scores"][EARLY], np.float64)
        alarm = alarm_trace(score, f["time"], decisions[EARLY])
        stop = float(f["time"][int(np.argmax(alarm))]) if alarm.any() else None
        intervals = []
        for fault in f["faults"]:
            end = fault.get("end")
            if end is None and fault.get("duration") is not None:
                end = fault["start"] + fault["duration"]
            intervals.append((fault["start"], end))
        trace = FlightFigureData(
            time=f["time"], names=fig["names"], measured=np.asarray(fig["measured"], np.float64),
            predicted=np.asarray(fig["predicted"], np.float64),
            obs_error=smooth_trace(np.asarray(fig["obs_error"]), tracker_alpha),
            reward_error=smooth_trace(np.asarray(fig["reward_error"]), tracker_alpha),
            score=score, score_threshold=decisions[EARLY].error_threshold, fault_intervals=intervals,
            stop_time=stop, horizon_label=f"{fig['horizon']} steps ahead")
        p = folder / f"flight_{ft}.png"
        # no title: draw_flight_figure puts its legend where a title would go; the caption is in the report
        draw_flight_figure(trace, str(p))
        out.append(p)
    return out


def _fmt(v: Any, spec: str = ".3f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, spec)


def _negatives(by_type: Mapping[str, str]) -> str:
    """What each fault type's AUROC was scored against, said once when it is the same for all."""
    if len(set(by_type.values())) == 1:
        return f"{next(iter(by_type.values()))} (every fault type)"
    return "; ".join(f"{ft}: {v}" for ft, v in by_type.items())


def markdown_summary(metrics: Mapping[str, Any], targets: Sequence[Mapping[str, Any]], info: Mapping[str, Any],
                     thresholds: Mapping[str, Any], figures: Sequence[str]) -> str:
    """The benchmark's Markdown summary (tables of every number in the JSON's headline fields)."""
    dets = list(metrics["overall"])
    L: List[str] = [f"# Detection benchmark: suite `{info['suite_name']}`", ""]
    if not info.get("clean_tree", True):
        L += [f"**NOT A COMMITTED RESULT: the source tree differed from commit `{info['git_commit']}` when this ran; "
              "regenerate it from a clean checkout before citing it.**", ""]
    L += [f"- command: `{info['command']}`", f"- git commit: `{info['git_commit']}`",
                    f"- model: `{info['model']}` (training commit `{info.get('model_commit', '?')}`)",
                    f"- flights: {info['flights']} ({info['flight_hours']:.2f} flight-hours, of which "
                    f"{info['nominal_flight_hours']:.2f} h nominal flights), wall {info['wall_s']:.0f} s, "
                    f"{info['workers']}", f"- grace after a fault ends: {info['grace_s']} s; after a trip "
                    "the flight goes on (monitor latched), so every flight is scored to its end"]
    jobs = info.get("jobs")
    if jobs and jobs.get("merged"):
        L += [f"- joined from {len(info['parts'])} parts of one run (`--merge` at `{info['merge_git_commit']}`; "
              "wall = the parts' added): "
              + "; ".join(f"`{s}`" for s in info["parts"]),
              "- AUROC per fault type: scored in the part that flew it, against " + _negatives(info["auroc_negatives"])]
    elif jobs:
        L += [f"- **a part of a run**: jobs {jobs['start']}:{jobs['stop']} of {jobs['total']}; the targets are "
              "judged on the merge of all parts (`evaluate_detectors --merge`)"]
    L += ["",
                    "## Thresholds (same false-alarm budget and persistence for all calibrated detectors)", "",
                    "| detector | warn | error | persistence | calibrated on | held-out false trips |",
                    "|---|---|---|---|---|---|"]
    for d in dets:
        t = thresholds.get(d, {})
        ev = t.get("evidence", {}) or {}
        cal, hold = ev.get("calibration") or {}, ev.get("holdout") or {}
        L.append(f"| {LABELS[d]} | {_fmt(t.get('warn_threshold'), '.4g')} | {_fmt(t.get('error_threshold'), '.4g')} | "
                 f"{t.get('persistence_steps', '–')} | "
                 f"{cal.get('false_trips', '–')} trips / {_fmt(cal.get('flight_hours'), '.2f')} h | "
                 f"{hold.get('false_trips', '–')} / {_fmt(hold.get('flight_hours'), '.2f')} h |")
    L += ["", "## Targets", "", "| target | met | value |", "|---|---|---|"]
    for t in targets:
        L.append(f"| {t['target']} | {'yes' if t['met'] else '**no**'} | {t['value']} |")
    L += ["", "## False alarms", "",
          "| detector | false stops in nominal flights | false alarms (nominal + pre-onset) | exposure h | per flight-hour |",
          "|---|---|---|---|---|"]
    for d in dets:
        o = metrics["overall"][d]
        L.append(f"| {LABELS[d]} | {o['false_stops_in_nominal_flights']} / {o['nominal_flights']} | {o['false_alarms']} | "
                 f"{o['nominal_exposure_hours']:.2f} | {_fmt(o['false_alarms_per_hour'], '.2f')} |")
    stops = []
    for row in metrics["scenarios"].values():
        if row.get("fault") is not None:
            continue
        for d in dets:
            v = row["detectors"].get(d)
            if v and v["false_alarm_seeds"]:
                when = zip(v["false_alarm_seeds"], v["false_alarm_times_s"])
                stops.append(f"{LABELS[d]}: " + ", ".join(f"seed {seed} at {times[0]:.2f} s" for seed, times in when))
    if stops:
        L += ["", "Nominal flights that stopped (when the first false alarm began): " + "; ".join(stops) + "."]
    if jobs and jobs.get("merged"):
        against = "AUROC as each fault type's part scored it, see above"
    elif jobs and not any(info.get("scenario_flights", {}).get(k, 0) for k in info.get("nominal_keys", ())):
        against = "AUROC against the faulted flights' steps outside fault windows: this part flew no nominal flight"
    else:
        against = "AUROC against nominal steps"
    L += ["", f"## Per fault type (magnitudes pooled; {against})", "",
          "| fault type | " + " | ".join(LABELS[d] for d in dets) + " |", "|---|" + "---|" * len(dets)]
    for ft, info_ft in metrics["fault_types"].items():
        cells = []
        for d in dets:
            v = info_ft["detectors"][d]
            cells.append(f"{v['detected']}/{v['faulty_flights']}, AUROC {_fmt(v['auroc'])}")
        L.append(f"| {ft} | " + " | ".join(cells) + " |")
    attr = {ft: v.get("attribution") for ft, v in metrics["fault_types"].items() if v.get("attribution")}
    if attr:
        L += ["", "## Attribution (the group ours blames when it trips, as /diagnostics `blamed_group` says)", "",
              "Expected: the corrupted field's group for a sensor fault; for a physical one the group it shows in "
              "first (a force: acceleration, the accelerometer's specific force; a weak motor: angular_velocity).", "",
              "| fault type | expected | blamed as expected | accuracy | blamed (all trips after the onset) |",
              "|---|---|---|---|---|"]
        for ft, a in attr.items():
            counts: Counter = Counter()
            for n in metrics["fault_types"][ft]["scenarios"]:
                counts.update(metrics["scenarios"][n].get("attribution", {}).get("blamed_counts", {}))
            L.append(f"| {ft} | {', '.join(a['expected'])} | {a['correct']}/{a['attributed']} | "
                     f"{_fmt(a['accuracy'], '.0%') if a['accuracy'] is not None else '–'} | "
                     + ", ".join(f"{g} {c}" for g, c in counts.most_common()) + " |")
    aligned = {ft: v["detectors"][PAPER].get("auroc_aligned_to_base") for ft, v in metrics["fault_types"].items()
               if PAPER in v["detectors"]}
    if any(a is not None for a in aligned.values()):
        L += ["", f"{LABELS[PAPER]} aligned to its base step (the score of base b, known at b + n, classed by the "
              "fault at b: separability without the horizon's latency): "
              + ", ".join(f"{ft} AUROC {_fmt(a)}" for ft, a in aligned.items())]
    cis = {ft: v.get("auroc_diff_ci95") for ft, v in metrics["fault_types"].items() if v.get("auroc_diff_ci95")}
    if cis:
        others = list(next(iter(cis.values())))
        L += ["", "AUROC of ours minus each baseline, 95 % interval of a paired bootstrap over flights "
              f"({BOOTSTRAP_RESAMPLES} resamples; an interval containing 0 does not separate the two):", "",
              "| fault type | " + " | ".join(LABELS[d] for d in others) + " |", "|---|" + "---|" * len(others)]
        for ft, ci in cis.items():
            L.append(f"| {ft} | " + " | ".join(f"[{ci[d][0]:+.4f}, {ci[d][1]:+.4f}]" for d in others) + " |")
    L += ["", "## Per scenario", ""]
    for name, row in metrics["scenarios"].items():
        if row["fault"] is None:
            continue
        g = row.get("groups", {})
        L += [f"### {name} ({row['fault_type']}, {row['magnitude']}; {row['episodes']} x {row['episode_seconds']:g} s; "
              f"{row['terminated']} flights ended early)", "",
              f"fault: `{json.dumps(row['fault'])}`; ours' largest error rise: **{g.get('top_group')}** "
              f"(median during/before ratio per group: "
              + ", ".join(f"{k} {v:.2f}" for k, v in sorted(g.get('median_ratio', {}).items(), key=lambda kv: -kv[1]))
              + ")", "",
              "| detector | detected | delay median s | delay p90 s | false alarms pre-onset | AUROC |",
              "|---|---|---|---|---|---|"]
        for d in dets:
            v = row["detectors"][d]
            L.append(f"| {LABELS[d]} | {v['detected']}/{v['faulty_flights']} | {_fmt(v['delay_median_s'])} | "
                     f"{_fmt(v['delay_p90_s'])} | {v['false_alarms']} | {_fmt(v['auroc'])} |")
        if "drift" in row:
            lim = row["drift"]["limit_m"]
            L += ["", f"Against each seed's fault-free twin: alarmed before the vehicle was {lim:g} m from it", "",
                  "| detector | caught in time | limit exceeded | deviation at the alarm, median m | "
                  "largest deviation, median m |", "|---|---|---|---|---|"]
            for d in dets:
                v = row["drift"]["detectors"][d]
                L.append(f"| {LABELS[d]} | {v['caught_in_time']}/{v['flights']} | {v['exceeded_limit']} | "
                         f"{_fmt(v['deviation_at_alarm_median_m'])} | {_fmt(v['max_deviation_median_m'])} |")
        L.append("")
    if figures:
        L += ["## Figures", ""] + [f"![{Path(p).stem}]({p})" for p in figures]
    return "\n".join(L) + "\n"


# ====================================================================== the command
def run_inputs(suite: Suite, model: Optional[str] = None, monitor_config: Optional[str] = None,
               calibration: Optional[str] = None) -> Dict[str, Path]:
    """The files a run's flights depend on (name -> path): its flight store is fingerprinted by them."""
    st = suite.settings
    return {"suite": Path(suite.path), "model": repo_path(model or st.model),
            "baselines_config": repo_path(st.baselines_config),
            "monitor_config": repo_path(monitor_config or st.monitor_config),
            "detector_calibration": repo_path(calibration or st.detector_calibration)}


def load_decisions(suite: Suite, monitor_config: Optional[str] = None, calibration: Optional[str] = None
                   ) -> Tuple[Any, DetectorCalibration, Dict[str, DecisionConfig]]:
    """Ours from config/monitor.yaml (must be calibrated), the baselines from the calibration file."""
    mpath = repo_path(monitor_config or suite.settings.monitor_config)
    params = load_monitor_params(str(mpath))
    if params.calibration is None or params.normaliser is None:
        raise CalibrationError(f"{mpath}: not calibrated (calibration.calibrated false or no normaliser): "
                               "run `calibrate` first")
    det_cal = DetectorCalibration.load(calibration or suite.settings.detector_calibration)
    missing = [d for d in REPORTED if d != EARLY and d not in det_cal.detectors]
    if missing:
        raise SuiteError(f"detector calibration lacks {missing}: rerun `calibrate`")
    if det_cal.linear_model is None:
        raise SuiteError("detector calibration has no linear_model: rerun `calibrate`")
    decisions = {EARLY: DecisionConfig(params.decision.warn_threshold, params.decision.error_threshold,
                                       params.decision.persistence_steps)}
    for d in REPORTED[1:]:
        decisions[d] = det_cal.detectors[d].decision_config()
    early_json = det_cal.detectors.get(EARLY)
    if early_json is not None:
        for key in ("warn_threshold", "error_threshold"):
            ours, recorded = getattr(params.decision, key), getattr(early_json, key)
            if not math.isclose(ours, recorded, rel_tol=THRESHOLD_RTOL):
                raise SuiteError(f"{mpath} {key} {ours:.9g} differs from the detector calibration's {recorded:.9g} "
                                 f"({calibration or suite.settings.detector_calibration}): the two files come from "
                                 "different calibrations; rerun `calibrate`")
    check_seeds_unused(suite, params.calibration.seeds, det_cal.info)
    return params, det_cal, decisions


def check_seeds_unused(suite: Suite, monitor_seeds: Sequence[int], calibration_info: Mapping[str, Any]) -> None:
    """SuiteError when a scenario flies a seed that the loaded calibrations were fitted or checked on:
    ``monitor_seeds`` (monitor.yaml's calibration.seeds) and the detector calibration's recorded
    ``calibration_seeds`` / ``holdout_seeds`` ranges (first, last). The suite file's own sections are
    checked disjoint when it is read; this checks the files the benchmark actually loads."""
    used: Dict[int, str] = {int(seed): "monitor.yaml calibration.seeds" for seed in monitor_seeds}
    for key in ("calibration_seeds", "holdout_seeds"):
        bounds = calibration_info.get(key) or []
        if len(bounds) == 2:
            for seed in range(int(bounds[0]), int(bounds[1]) + 1):
                used.setdefault(seed, f"the detector calibration's {key}")
    for scenario in suite.scenarios:
        clash = [seed for seed in scenario.seeds if seed in used]
        if clash:
            raise SuiteError(f"scenario {scenario.name!r} flies seed {clash[0]}, which {used[clash[0]]} used "
                             f"({len(clash)} seed(s) in all): evaluation seeds must be fresh")


def check_same_model(model_provenance: Mapping[str, Any], calibration_info: Mapping[str, Any]) -> None:
    """SuiteError when the detector calibration records another training run than the model
    benchmarked (its provenance's git_commit and created_utc): thresholds belong to one model."""
    recorded = calibration_info.get("model_provenance") or {}
    for key in MODEL_IDENTITY_KEYS:
        if key in recorded and recorded.get(key) != model_provenance.get(key):
            raise SuiteError(f"the detector calibration was made for another model ({key} {recorded.get(key)!r}, "
                             f"this model's {model_provenance.get(key)!r}): calibrate this model first")


def add_model_arguments(ap: argparse.ArgumentParser) -> None:
    """The options that score another design on a suite: its model and its two calibration files."""
    ap.add_argument("--model", help="checkpoint (default: the suite's)")
    ap.add_argument("--monitor-config", help="calibrated monitor params (default: the suite's)")
    ap.add_argument("--calibration", help="detector calibration JSON (default: the suite's)")


def worker_setup(suite: Suite, params: Any, det_cal: DetectorCalibration, baseline_config: Any,
                 model: Optional[str] = None) -> WorkerSetup:
    """What the benchmark's workers build: every baseline with its calibrated normaliser, ours with
    the monitor node's parameters whole (``params``: every section the node reads)."""
    st = suite.settings
    return WorkerSetup(
        model=str(repo_path(model or st.model)), monitored_groups=params.monitored_groups,
        baseline_config=baseline_config,
        normalisers={ONE_STEP: det_cal.detectors[ONE_STEP].normaliser, LINEAR: det_cal.detectors[LINEAR].normaliser},
        linear_model=det_cal.linear_model, detectors=(EARLY, ONE_STEP, PAPER, LINEAR, ATTITUDE),
        options={"figure_horizon": st.figure_horizon}, course_envelope=st.course_envelope,
        monitor_params=params)


def run_benchmark(suite: Suite, workers: Optional[int] = None, model: Optional[str] = None,
                  monitor_config: Optional[str] = None, calibration: Optional[str] = None,
                  verbose: bool = True, ray_address: Optional[str] = None,
                  checkpoint_dir: Optional[Path] = None, job_range: Optional[Tuple[int, int]] = None
                  ) -> Dict[str, Any]:
    """Fly the suite and compute every metric; returns flights, metrics, targets and info.
    ``ray_address``: fly on that Ray cluster (:mod:`wm_monitor.evaluation.ray_flights`).
    ``checkpoint_dir``: keep each finished flight there and fly only those it lacks (a long run
    stopped part way goes on; :mod:`wm_monitor.evaluation.flight_store`).
    ``job_range`` (start, stop): fly only those jobs of the suite's job list, a part of a run that
    ``--merge`` joins with the others (:mod:`wm_monitor.evaluation.benchmark_parts`); its targets are
    judged on the merge, not here."""
    from wm_monitor.evaluation.benchmark_parts import job_groups, select_jobs
    from wm_monitor.monitor.baselines import load_baseline_config
    from wm_monitor.common.provenance import DIRTY_SUFFIX, git_commit

    t0 = time.monotonic()
    st = suite.settings
    params, det_cal, decisions = load_decisions(suite, monitor_config, calibration)
    bcfg = load_baseline_config(str(repo_path(st.baselines_config)))
    workers = flight_workers(workers, st.workers, ray_address)
    setup = worker_setup(suite, params, det_cal, bcfg, model)
    all_jobs = scenario_jobs(suite.scenarios)
    jobs = select_jobs(all_jobs, job_range, job_groups(suite.scenarios))

    commit = git_commit()
    inputs = run_inputs(suite, model, monitor_config, calibration)
    model_path = inputs["model"]
    store = open_run_store(checkpoint_dir, jobs, f"{__name__}._benchmark_reduce", inputs)
    resumed, resumed_clause = resumed_count(store)

    progress = progress_printer(t0, verbose)
    if verbose:
        print(f"evaluate_detectors: suite {st.name!r}, {len(jobs)} flights "
              f"({sum(j.episode_seconds for j in jobs) / 3600:.2f} flight-hours), {workers_label(workers, ray_address)}"
              + resumed_clause, flush=True)
    flights = run_flights(setup, jobs, _benchmark_reduce, workers, progress, ray_address=ray_address, store=store)
    metrics = score_flights(flights, decisions, suite, paper_lag_steps=params.tracker.horizon)
    targets = check_targets(metrics, suite) if job_range is None else []
    from wm_monitor.agent.checkpoint import read_checkpoint
    from wm_monitor.common.provenance import file_sha256

    prov = read_checkpoint(model_path).get("provenance", {})
    check_same_model(prov, det_cal.info)
    nominal_keys = {n.name for n in suite.nominal}
    info = {"clean_tree": not commit.endswith(DIRTY_SUFFIX),
            "suite_name": st.name, "suite": recorded_path(suite.path), "command": " ".join(["evaluate_detectors"] + sys.argv[1:]),
            "git_commit": commit, "model": str(model or st.model), "model_commit": prov.get("git_commit", prov.get("commit")),
            "flights": len(flights), "flight_hours": sum(float(f["time"][-1]) for f in flights) / 3600.0,
            "nominal_flight_hours": sum(j.episode_seconds for j in jobs if j.key in nominal_keys) / 3600.0,
            "workers": workers_label(workers, ray_address), "grace_s": st.grace_s,
            "course_envelope": st.course_envelope,
            "monitor_config": recorded_path(monitor_config or st.monitor_config),
            "detector_calibration": recorded_path(calibration or st.detector_calibration),
            "after_trip": "continue", "wall_s": time.monotonic() - t0,
            # a resumed run: wall_s is this part's; the flights before came from the checkpoint folder
            "resumed_flights": resumed, "checkpoint_dir": recorded_path(checkpoint_dir) if checkpoint_dir else None,
            # what a merge of parts checks is the same in every part
            "inputs_sha256": {k: file_sha256(v) for k, v in inputs.items()},
            "scenario_flights": dict(Counter(j.key for j in jobs)), "nominal_keys": sorted(nominal_keys)}
    if job_range is not None:
        info["jobs"] = {"start": job_range[0], "stop": min(job_range[1], len(all_jobs)), "total": len(all_jobs)}
    thresholds = {EARLY: {"warn_threshold": params.decision.warn_threshold,
                          "error_threshold": params.decision.error_threshold,
                          "persistence_steps": params.decision.persistence_steps,
                          "evidence": (det_cal.detectors[EARLY].evidence if EARLY in det_cal.detectors else {
                              "calibration": {"false_trips": params.calibration.false_trips,
                                              "flight_hours": params.calibration.flight_hours}})}}
    for d in REPORTED[1:]:
        thresholds[d] = det_cal.detectors[d].to_dict()
        thresholds[d].pop("normaliser", None)
    return {"flights": flights, "metrics": metrics, "targets": targets, "info": info, "thresholds": thresholds,
            "decisions": decisions, "tracker_alpha": params.tracker.ema_alpha}


def write_outputs(res: Dict[str, Any], suite: Suite, out: Path, md: Optional[Path], figures: Optional[Path]
                  ) -> List[Path]:
    """JSON, Markdown and figures; returns the paths written."""
    written: List[Path] = []
    fig_paths: List[str] = []
    md_path = md or out.with_suffix(".md")
    if figures is not None:
        figures.mkdir(parents=True, exist_ok=True)
        paths = [draw_roc(res["metrics"], figures / "roc.png"), draw_delays(res["metrics"], suite, figures / "delays.png")]
        paths += draw_flight_figures(res["flights"], res["metrics"], res["decisions"], res["tracker_alpha"], figures)
        written += paths
        fig_paths = [str(Path(p).resolve().relative_to(md_path.parent.resolve()))
                     if Path(p).resolve().is_relative_to(md_path.parent.resolve()) else str(p) for p in paths]
    metrics = dict(res["metrics"])
    doc = {"info": res["info"], "thresholds": res["thresholds"], "targets": res["targets"], "metrics": metrics}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(jsonable(doc), indent=1) + "\n", encoding="utf-8")
    written.append(out)
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(markdown_summary(res["metrics"], res["targets"], res["info"], res["thresholds"], fig_paths),
                       encoding="utf-8")
    written.append(md_path)
    return written


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Console script ``evaluate_detectors``."""
    ap = argparse.ArgumentParser(description="Detection benchmark: every detector on a suite of fault scenarios.")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--suite", help=f"suite file (default {DEFAULT_SUITE.relative_to(DEFAULT_SUITE.parents[1])})")
    g.add_argument("--quick", action="store_true", help="the CI suite (config/detection_suite_quick.yaml)")
    g.add_argument("--long", action="store_true", help="20 nominal flight-hours (config/detection_suite_long.yaml)")
    ap.add_argument("--out", required=True, help="JSON result")
    ap.add_argument("--md", help="Markdown summary (default: next to --out)")
    ap.add_argument("--figures", help="folder for the figures (default: next to --out)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--workers", type=int, help="worker processes (default: the suite's)")
    add_checkpoint_argument(ap)
    add_ray_argument(ap)
    add_model_arguments(ap)
    part = ap.add_mutually_exclusive_group()
    part.add_argument("--jobs", metavar="START:STOP",
                      help="fly only these jobs of the suite's job list: a part of the run, joined by --merge "
                           "(cut at scenario boundaries; targets are judged on the merge)")
    part.add_argument("--merge", nargs="+", metavar="PART",
                      help="fly nothing: join the part results (--jobs runs of this suite at one clean commit) "
                           "into one result and judge the targets")
    args = ap.parse_args(argv)
    path = QUICK_SUITE if args.quick else LONG_SUITE if args.long else (args.suite or DEFAULT_SUITE)
    suite = load_suite(path)
    from wm_monitor.evaluation import benchmark_parts

    try:
        if args.merge:
            res = benchmark_parts.merge_parts(benchmark_parts.load_parts(args.merge), suite,
                                              " ".join(["evaluate_detectors"] + sys.argv[1:]))
        else:
            res = run_benchmark(suite, args.workers, args.model, args.monitor_config, args.calibration,
                                ray_address=args.ray, checkpoint_dir=args.checkpoint_dir,
                                job_range=benchmark_parts.parse_job_range(args.jobs) if args.jobs else None)
    except benchmark_parts.PartError as exc:
        ap.error(str(exc))  # a wrong slice or parts that do not join: the user's to mend, no traceback
    out = Path(args.out)
    figures = None if args.no_figures or args.jobs or args.merge else (
        Path(args.figures) if args.figures else out.parent / (out.stem + "_figures"))
    written = write_outputs(res, suite, out, Path(args.md) if args.md else None, figures)
    md = [p for p in written if p.suffix == ".md"][0]
    print(md.read_text(encoding="utf-8"))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
