"""``calibrate``: thresholds of the monitor (and of every baseline) for a false-alarm rate.

    calibrate [--suite config/detection_suite.yaml] [--flights N] [--holdout-flights N]
              [--target-per-hour R] [--workers 2] [--monitor-out config/monitor.yaml]
              [--detectors-out config/detector_calibration.json]

1. Flies the suite's calibration flights and held-out flights (nominal, seeds disjoint from each
   other and from every evaluation scenario; see ``detection_suite.py``) headless through the
   node classes (``headless_flight``), recording our raw early errors (``normaliser=None``), the
   paper-horizon score, the attitude score and the flight itself. 2 worker processes, 1 torch thread.
2. Fits the linear dynamics baseline on the calibration flights and replays it on every flight.
3. Ours: ``calibrate_with_consistency`` (the world-model score's normaliser, the kinematic
   consistency term's normaliser and gain, and WARN/ERROR of what the monitor judges for the target
   false-trip rate with the persistence of config/monitor.yaml; ``--consistency-window-steps 0``:
   the world-model score alone, ``calibrate_from_traces``), re-scored on the held-out flights as
   the monitor scores them (``monitor_statistic_traces``) and checked with ``false_trip_stats``.
   Written to config/monitor.yaml with ``Calibration.save``.
4. Baselines, the same way and to the same budget and persistence: one-step and linear (their own
   normalisers), the paper's horizon error and the attitude score (thresholds only). Also the
   attitude limit as PX4 ships it (60 deg, 0.3 s), checked on the same held-out flights. Written to
   config/detector_calibration.json (with the linear model) for ``evaluate_detectors``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from sim_bridge.airframe import airframe_id, airframe_mismatch, resolve_vehicle_file, trained_airframe
from wm_monitor.common.provenance import DIRTY_SUFFIX, git_commit
from wm_monitor.common.units import SECONDS_PER_HOUR

from wm_monitor.monitor.baselines import (AttitudeLimitDetector, LinearDynamicsModel, LinearModelDetector,
                                  baseline_tracker_config, load_baseline_config)
from wm_monitor.monitor.calibration import (CalibrationConfig, ThresholdResult, calibrate_from_traces,
                                            calibrate_thresholds, calibrate_with_consistency, false_trip_stats,
                                            monitor_statistic_traces, persistent_peak, persistent_peak_step,
                                            tail_threshold)
from wm_monitor.monitor.consistency import DEFAULT_WINDOW_STEPS, consistency_residuals
from wm_monitor.monitor.params import Calibration, load_monitor_params
from wm_monitor.common.paths import recorded_path
from wm_monitor.evaluation.detection_suite import (DEFAULT_SUITE, DetectorCalibration, DetectorThresholds, Suite,
                                        jsonable, load_suite, repo_path)
from wm_monitor.monitor.error_tracker import TrackerConfig, score_error_trace
from wm_monitor.evaluation.headless_flight import (ATTITUDE, EARLY, LINEAR, ONE_STEP, PAPER, FlightJob, FlightRecord,
                                        WorkerSetup, progress_printer, replay_errors, run_flights)
from wm_monitor.evaluation.flight_store import add_checkpoint_argument, open_run_store, resumed_count
from wm_monitor.evaluation.ray_flights import add_ray_argument, flight_workers, workers_label



def _calibration_reduce(record: FlightRecord, job: FlightJob, worker: Any) -> Dict[str, Any]:
    """What calibration keeps of a flight (raw errors and scores; no predictions)."""
    return {"seed": job.seed, "key": job.key, "time": record.time, "obs": record.obs.astype(np.float32),
            "actions": record.actions.astype(np.float32), "abs_errors": record.abs_errors,
            PAPER: record.scores[PAPER], ATTITUDE: record.scores[ATTITUDE],
            "termination": record.termination_reason, "control_hz": record.control_hz}


def one_step_config(tc: TrackerConfig, ema_alpha: float) -> TrackerConfig:
    """The one-step baseline's TrackerConfig (as ``baselines.one_step_detector`` builds it)."""
    return dataclasses.replace(baseline_tracker_config(tc, ema_alpha), min_predictions=1, max_prediction_age=1)


def _stats_dict(st: Any) -> Dict[str, Any]:
    return {"flights": st.flights, "flight_hours": st.flight_hours, "exposure_hours": st.exposure_hours,
            "false_trips": st.tripped_flights, "rate_per_hour": st.rate_per_hour,
            "rate_upper_per_hour": st.rate_upper_per_hour,
            "tripped_flights": [k for k, t in enumerate(st.trip_steps) if t is not None]}


def _peaks(peaks: Sequence[float]) -> Dict[str, float]:
    p = np.asarray(peaks, dtype=np.float64)
    p = p[np.isfinite(p)]
    if p.size == 0:
        return {}
    return {"max": float(p.max()), "p90": float(np.percentile(p, 90)), "median": float(np.median(p))}


@dataclasses.dataclass
class DetectorResult:
    """Thresholds of one detector with the calibration and held-out evidence."""

    thresholds: DetectorThresholds
    calibration_stats: Any
    holdout_stats: Optional[Any]
    target_verified: bool
    # each flight's persistent peak (the highest level held for the persistence), calibration and
    # held-out flights in seed order: the summary carries them so the tail model can be checked offline
    peaks: Dict[str, List[float]] = dataclasses.field(default_factory=dict)
    # when each of those peaks came, s after the flight's first state (None: too few judged states)
    peak_times_s: Dict[str, List[Optional[float]]] = dataclasses.field(default_factory=dict)


def _evaluate(name: str, th: ThresholdResult, cal_scores: Sequence[np.ndarray], hold_scores: Sequence[np.ndarray],
              hz: float, cfg: CalibrationConfig, normaliser: Any = None, extra: Optional[Dict[str, Any]] = None
              ) -> DetectorResult:
    hold = (false_trip_stats(hold_scores, th.error_threshold, th.persistence_steps, hz, cfg.confidence)
            if hold_scores else None)
    peaks = [persistent_peak(t, th.persistence_steps) for t in cal_scores]
    evidence = {"calibration": _stats_dict(th.stats), "holdout": _stats_dict(hold) if hold else None,
                "target_per_hour": cfg.false_alarm_target_per_hour, "target_verified": th.target_verified,
                "nominal_persistent_peaks": _peaks(peaks)}
    tail = tail_threshold(peaks, th.stats.flight_hours, cfg)
    if tail is not None:  # what the exponential tail of the calibration peaks says of this threshold
        evidence["tail_fit"] = {**dataclasses.asdict(tail),
                                "extrapolated_rate_per_hour": tail.rate_per_hour(max(th.error_threshold, tail.u))}
    evidence.update(extra or {})
    det = DetectorThresholds(name, th.warn_threshold, th.error_threshold, th.persistence_steps, normaliser,
                             jsonable(evidence))
    hold_peaks = [persistent_peak(t, th.persistence_steps) for t in hold_scores]

    def times(scores: Sequence[np.ndarray]) -> List[Optional[float]]:
        steps = [persistent_peak_step(t, th.persistence_steps) for t in scores]
        return [None if k is None else k / hz for k in steps]

    return DetectorResult(det, th.stats, hold, th.target_verified,
                          {"calibration": [float(v) for v in peaks], "holdout": [float(v) for v in hold_peaks]},
                          {"calibration": times(cal_scores), "holdout": times(hold_scores)})


def _fixed(name: str, warn: float, error: float, k: int, cal_scores: Sequence[np.ndarray],
           hold_scores: Sequence[np.ndarray], hz: float, cfg: CalibrationConfig, note: str) -> DetectorResult:
    """A detector with fixed (not calibrated) thresholds, checked on the same nominal flights."""
    st = false_trip_stats(cal_scores, error, k, hz, cfg.confidence)
    th = ThresholdResult(warn, error, k, st, st.rate_upper_per_hour <= cfg.false_alarm_target_per_hour)
    return _evaluate(name, th, cal_scores, hold_scores, hz, cfg, extra={"calibrated": False, "note": note})


def _linear_job(args: Any) -> Any:
    model, obs, actions, indices, names, tc = args
    det = LinearModelDetector(model, indices, names, tc)
    return replay_errors(det, np.asarray(obs, np.float64), np.asarray(actions, np.float64))[0]


def _map(fn: Any, items: List[Any], workers: int) -> List[Any]:
    if workers <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(workers) as pool:
        return pool.map(fn, items, chunksize=max(1, len(items) // (4 * workers)))


def run_calibration(suite: Suite, flights: Optional[int] = None, holdout_flights: Optional[int] = None,
                    target_per_hour: Optional[float] = None, workers: Optional[int] = None,
                    model: Optional[str] = None, monitor_config: Optional[str] = None,
                    verbose: bool = True, vehicle_file: str = "", ray_address: Optional[str] = None,
                    consistency_window_steps: int = DEFAULT_WINDOW_STEPS,
                    consistency_offset_quantile: Optional[float] = None,
                    checkpoint_dir: Optional[Path] = None) -> Dict[str, Any]:
    """Fly, fit and check (steps 1-4 of the module docstring); returns everything, writes nothing.
    ``ray_address``: fly on that Ray cluster (:mod:`wm_monitor.evaluation.ray_flights`).
    ``checkpoint_dir``: keep each finished flight there and fly only those it lacks
    (:mod:`wm_monitor.evaluation.flight_store`).
    ``consistency_window_steps``: W of ours' kinematic consistency term (0: the world-model score
    alone, no ``consistency`` section). ``consistency_offset_quantile``: the term's offset is this
    quantile of its nominal values (``calibrate_with_consistency``; None: no offset)."""
    if isinstance(consistency_window_steps, bool) or not isinstance(consistency_window_steps, int) \
            or consistency_window_steps < 0:
        raise ValueError(f"consistency_window_steps must be an int >= 0, got {consistency_window_steps!r}")
    if consistency_offset_quantile is not None and not consistency_window_steps:
        raise ValueError("consistency_offset_quantile needs the consistency term (consistency_window_steps > 0); "
                         "calibrate --no-consistency-offset for the world-model score alone")
    st = suite.settings
    cal_cfg = suite.calibration
    if flights is not None or holdout_flights is not None:
        cal_cfg = dataclasses.replace(cal_cfg, flights=flights if flights is not None else cal_cfg.flights,
                                      holdout_flights=(holdout_flights if holdout_flights is not None
                                                       else cal_cfg.holdout_flights))
        # the seed sets must stay disjoint from the evaluation seeds after resizing
        used = set(suite.evaluation_seeds())
        clash = sorted(used & set(cal_cfg.seeds + cal_cfg.holdout_seeds))
        if clash or set(cal_cfg.seeds) & set(cal_cfg.holdout_seeds):
            raise ValueError(f"calibration seeds overlap evaluation or held-out seeds (e.g. {clash[:3]}): "
                             "choose fewer flights or other seed bases")
    target = cal_cfg.false_alarm_target_per_hour if target_per_hour is None else float(target_per_hour)
    workers = flight_workers(workers, st.workers, ray_address)
    model = model or st.model
    params = load_monitor_params(str(repo_path(monitor_config or st.monitor_config)))
    bcfg = load_baseline_config(str(repo_path(st.baselines_config)))
    tc = params.tracker
    k = params.decision.persistence_steps
    cfg = CalibrationConfig(false_alarm_target_per_hour=target)
    setup = WorkerSetup(model=str(repo_path(model)), monitored_groups=params.monitored_groups, tracker_config=tc,
                        baseline_config=bcfg, detectors=(EARLY, PAPER, ATTITUDE), vehicle_file=vehicle_file,
                        course_envelope=st.course_envelope)
    jobs = [FlightJob("calibration", i, s, None, cal_cfg.episode_seconds) for i, s in enumerate(cal_cfg.seeds)]
    jobs += [FlightJob("holdout", i, s, None, cal_cfg.episode_seconds) for i, s in enumerate(cal_cfg.holdout_seeds)]
    t0 = time.monotonic()
    inputs = {"suite": suite.path, "model": repo_path(model), "baselines_config": repo_path(st.baselines_config),
              "monitor_config": repo_path(monitor_config or st.monitor_config)}
    if vehicle_file:
        inputs["vehicle_file"] = resolve_vehicle_file(vehicle_file)
    store = open_run_store(checkpoint_dir, jobs, f"{__name__}._calibration_reduce", inputs)
    resumed, resumed_clause = resumed_count(store)

    progress = progress_printer(t0, verbose)
    if verbose:
        print(f"calibrate: {len(jobs)} nominal flights of {cal_cfg.episode_seconds:g} s "
              f"({cal_cfg.flights} calibration, {cal_cfg.holdout_flights} held out), "
              f"{workers_label(workers, ray_address)}"
              + resumed_clause, flush=True)
    recs = run_flights(setup, jobs, _calibration_reduce, workers, progress, ray_address=ray_address, store=store)
    fly_s = time.monotonic() - t0
    cal = [r for r in recs if r["key"] == "calibration"]
    hold = [r for r in recs if r["key"] == "holdout"]
    hz = float(cal[0]["control_hz"])
    from wm_monitor.agent.agent import load_agent  # names and layout exactly as the workers had them
    from wm_monitor.agent.checkpoint import model_id

    agent = load_agent(str(repo_path(model)), threads=1, warm_up=False)
    from wm_monitor.evaluation.headless_flight import monitored_variables

    indices, names = monitored_variables(agent.layout, params.monitored_groups)
    seeds = [r["seed"] for r in cal]

    # linear baseline: fit on calibration flights, replay on all (numpy only)
    lin = LinearDynamicsModel.fit([(r["obs"], r["actions"][:-1]) for r in cal], rcond=bcfg.linear_model.rcond)
    tc_lin = baseline_tracker_config(tc, bcfg.linear_model.ema_alpha)
    lin_errs = _map(_linear_job, [(lin, r["obs"], r["actions"], indices, names, tc_lin) for r in recs],
                    workers or suite.settings.workers)  # local processes: light work on recorded flights
    for r, e in zip(recs, lin_errs):
        r["linear_abs_errors"] = e

    results: Dict[str, DetectorResult] = {}
    score = lambda rs, nz, c, key="abs_errors": [score_error_trace(r[key], nz, c)[1] for r in rs]  # noqa: E731
    if consistency_window_steps:
        # the monitor's state vector holds these names in the agent's order (one timeline)
        for r in recs:
            r["residuals"] = consistency_residuals(r["obs"], agent.layout.names, 1.0 / hz, consistency_window_steps)
        ours = calibrate_with_consistency([r["abs_errors"] for r in cal], [r["residuals"] for r in cal], names,
                                          seeds, hz, consistency_window_steps, tc, k, cfg,
                                          offset_quantile=consistency_offset_quantile)
    else:
        ours = calibrate_from_traces([r["abs_errors"] for r in cal], names, seeds, hz, tc, k, cfg)
    ours = dataclasses.replace(ours, model=model_id(agent.provenance))  # the monitor checks it in flight

    def ours_score(rs: Sequence[Dict[str, Any]]) -> List[np.ndarray]:
        """What the monitor judges on these flights (with the consistency term when calibrated)."""
        wm = score(rs, ours.normaliser, tc)
        if ours.consistency is None:
            return wm
        return monitor_statistic_traces(wm, [r["residuals"] for r in rs], ours.consistency)

    cal_scores = ours_score(cal)  # one re-scoring of the calibration flights for both uses below
    ours_th = ThresholdResult(ours.warn_threshold, ours.error_threshold, k,
                              false_trip_stats(cal_scores, ours.error_threshold, k, hz,
                                               cfg.confidence), ours.target_verified)
    extra = None if ours.consistency is None else {"consistency": {
        "window_steps": ours.consistency.window_steps, "gain": ours.consistency.gain,
        "offset": ours.consistency.offset, "offset_quantile": consistency_offset_quantile}}
    results[EARLY] = _evaluate(EARLY, ours_th, cal_scores, ours_score(hold), hz, cfg, ours.normaliser,
                               extra=extra)
    for name, key, tcd in ((ONE_STEP, "abs_errors", one_step_config(tc, bcfg.one_step.ema_alpha)),
                           (LINEAR, "linear_abs_errors", tc_lin)):
        c = calibrate_from_traces([r[key] for r in cal], names, seeds, hz, tcd, k, cfg)
        th = ThresholdResult(c.warn_threshold, c.error_threshold, k,
                             false_trip_stats(score(cal, c.normaliser, tcd, key), c.error_threshold, k, hz,
                                              cfg.confidence), c.target_verified)
        results[name] = _evaluate(name, th, score(cal, c.normaliser, tcd, key), score(hold, c.normaliser, tcd, key),
                                  hz, cfg, c.normaliser)
    for name in (PAPER, ATTITUDE):
        th = calibrate_thresholds([r[name] for r in cal], k, hz, cfg)
        results[name] = _evaluate(name, th, [r[name] for r in cal], [r[name] for r in hold], hz, cfg)
    att = AttitudeLimitDetector(0, bcfg.attitude_limit.roll_limit_deg, bcfg.attitude_limit.pitch_limit_deg,
                                bcfg.attitude_limit.trigger_time_s)
    px4 = att.decision_config(hz)
    results["attitude_px4"] = _fixed(
        "attitude_px4", px4.warn_threshold, px4.error_threshold, px4.persistence_steps,
        [r[ATTITUDE] for r in cal], [r[ATTITUDE] for r in hold], hz, cfg,
        f"PX4 FailureDetector as shipped: {bcfg.attitude_limit.roll_limit_deg:g} deg for "
        f"{bcfg.attitude_limit.trigger_time_s:g} s")
    terminations = [r["termination"] for r in recs if r["termination"] is not None]
    commit = git_commit()
    if verbose and commit.endswith(DIRTY_SUFFIX):
        print(f"calibrate: WARNING: the source tree differs from {commit[:-len(DIRTY_SUFFIX)]}: this calibration "
              "is not a committed result (info.clean_tree false); calibrate from a clean checkout to ship it",
              file=sys.stderr, flush=True)
    info = {"model": str(model), "model_provenance": jsonable(agent.provenance), "git_commit": commit,
            "clean_tree": not commit.endswith(DIRTY_SUFFIX),
            "command": " ".join(["calibrate"] + sys.argv[1:]), "suite": recorded_path(suite.path),
            "control_hz": hz, "episode_seconds": cal_cfg.episode_seconds,
            "calibration_seeds": [cal_cfg.seed_base, cal_cfg.seed_base + cal_cfg.flights - 1],
            "holdout_seeds": [cal_cfg.holdout_seed_base, cal_cfg.holdout_seed_base + cal_cfg.holdout_flights - 1]
            if cal_cfg.holdout_flights else [],
            "calibration_hours": sum(r["time"][-1] - r["time"][0] for r in cal) / SECONDS_PER_HOUR,
            "holdout_hours": sum(r["time"][-1] - r["time"][0] for r in hold) / SECONDS_PER_HOUR,
            "terminated_flights": len(terminations), "termination_reasons": sorted(set(terminations)),
            "persistence_steps": k, "false_alarm_target_per_hour": target,
            "tracker": dataclasses.asdict(tc), "consistency_window_steps": consistency_window_steps,
            "consistency_offset_quantile": consistency_offset_quantile,
            # fly_wall_s, wall_s: this run's part; resumed_flights came from the checkpoint folder
            "fly_wall_s": fly_s, "wall_s": time.monotonic() - t0, "workers": workers_label(workers, ray_address),
            "resumed_flights": resumed,
            "course_envelope": st.course_envelope,
            "airframe": airframe_id(vehicle_file)}
    mismatch = airframe_mismatch(trained_airframe(agent.provenance), info["airframe"])
    if verbose and mismatch:
        print(f"calibrate: WARNING: {mismatch}", file=sys.stderr, flush=True)
    return {"ours": ours, "results": results, "linear_model": lin, "info": jsonable(info)}


def format_summary(out: Dict[str, Any]) -> str:
    """Human-readable summary of :func:`run_calibration`."""
    info = out["info"]
    lines = [f"flown: {info['calibration_hours']:.2f} h calibration + {info['holdout_hours']:.2f} h held out "
             f"({info['terminated_flights']} flights ended early: {info['termination_reasons']}) in "
             f"{info['fly_wall_s']:.0f} s",
             f"target: {info['false_alarm_target_per_hour']:g} false trips per flight-hour, persistence "
             f"{info['persistence_steps']} steps",
             f"{'detector':15s} {'warn':>9s} {'error':>9s} {'k':>3s} {'cal trips':>9s} {'cal rate':>8s} "
             f"{'upper':>7s} {'verified':>8s} {'held-out trips':>14s} {'rate':>6s} {'upper':>7s} {'tail':>6s}"]
    for name, r in out["results"].items():
        t = r.thresholds
        c, h = r.calibration_stats, r.holdout_stats
        hold = (f"{h.tripped_flights:>8d}/{h.flights:<5d} {h.rate_per_hour:6.2f} {h.rate_upper_per_hour:7.2f}"
                if h else f"{'-':>14s}")
        tail = (t.evidence or {}).get("tail_fit")
        lines.append(f"{name:15s} {t.warn_threshold:9.4g} {t.error_threshold:9.4g} {t.persistence_steps:3d} "
                     f"{c.tripped_flights:>4d}/{c.flights:<4d} {c.rate_per_hour:8.2f} {c.rate_upper_per_hour:7.2f} "
                     f"{str(r.target_verified):>8s} {hold} "
                     f"{tail['extrapolated_rate_per_hour'] if tail else math.nan:6.3f}")
    lines.append("verified = the calibration flights bound the false-trip rate below the target at "
                 "95 % (0 trips in H hours bound it at ~3/H); tail = false trips per hour the exponential "
                 "tail of the calibration flights' peaks extrapolates at the error threshold")
    return "\n".join(lines)


def write_outputs(out: Dict[str, Any], monitor_out: str, detectors_out: str,
                  monitor_config: Optional[str] = None) -> None:
    """Ours into config/monitor.yaml (Calibration.save), all detectors into the JSON file. A new
    ``monitor_out`` starts as a copy of ``monitor_config`` (the monitor parameters the flights were
    scored with: groups, timeouts, latch), so it is a complete parameters file."""
    ours: Calibration = out["ours"]
    target = repo_path(monitor_out)
    if monitor_config is not None and not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(repo_path(monitor_config), target)
    ours.save(str(target))
    DetectorCalibration({k: r.thresholds for k, r in out["results"].items()}, out["linear_model"],
                        out["info"]).save(detectors_out)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Console script ``calibrate``."""
    ap = argparse.ArgumentParser(description="Calibrate the monitor and the baselines on nominal flights.")
    ap.add_argument("--suite", default=str(DEFAULT_SUITE), help="suite file (calibration: section)")
    ap.add_argument("--model", help="checkpoint (default: the suite's)")
    ap.add_argument("--flights", type=int, help="calibration flights (default: the suite's)")
    ap.add_argument("--holdout-flights", type=int, help="held-out check flights (default: the suite's)")
    ap.add_argument("--target-per-hour", type=float, help="false trips per flight-hour (default: the suite's)")
    ap.add_argument("--workers", type=int, help="worker processes (default: the suite's, 2)")
    add_ray_argument(ap)
    ap.add_argument("--monitor-config", help="monitor params read (default: the suite's config/monitor.yaml)")
    ap.add_argument("--monitor-out", help="where ours is written (default: the monitor config)")
    ap.add_argument("--detectors-out", help="detector calibration JSON (default: the suite's)")
    ap.add_argument("--summary-out", help="also write the summary and evidence as JSON here")
    ap.add_argument("--consistency-window-steps", type=int, default=DEFAULT_WINDOW_STEPS,
                    help="steps W of ours' kinematic consistency term (monitor.consistency; "
                         f"default {DEFAULT_WINDOW_STEPS}); 0: the world-model score alone")
    offset = ap.add_mutually_exclusive_group()
    offset.add_argument("--consistency-offset-quantile", type=float,
                        help="the consistency term's offset: this quantile (0 < q < 1) of its nominal values "
                             "(benchmarks/consistency_offset_selection.py); default: the suite's "
                             "calibration.consistency_offset_quantile")
    offset.add_argument("--no-consistency-offset", action="store_true",
                        help="no offset on the consistency term, whatever the suite says")
    ap.add_argument("--dry-run", action="store_true", help="fly and print, write nothing")
    ap.add_argument("--vehicle-file", default="",
                    help="airframe flown: a vehicle file or a shipped name (quad_600g); default: PyFlyt's cf2x. "
                         "Calibrate on the airframe the model was trained on (README 'Your airframe')")
    add_checkpoint_argument(ap)
    args = ap.parse_args(argv)
    suite = load_suite(args.suite)
    if args.vehicle_file:
        from sim_bridge.airframe import load_vehicle

        load_vehicle(args.vehicle_file)  # a bad file fails here, naming the key, before any worker starts
    offset_q = args.consistency_offset_quantile
    if offset_q is None and not args.no_consistency_offset:
        offset_q = suite.calibration.consistency_offset_quantile  # the shipped design's
    out = run_calibration(suite, args.flights, args.holdout_flights, args.target_per_hour, args.workers,
                          args.model, args.monitor_config, vehicle_file=args.vehicle_file, ray_address=args.ray,
                          consistency_window_steps=args.consistency_window_steps,
                          consistency_offset_quantile=offset_q, checkpoint_dir=args.checkpoint_dir)
    print(format_summary(out))
    if not args.dry_run:
        monitor_out = args.monitor_out or args.monitor_config or suite.settings.monitor_config
        detectors_out = args.detectors_out or suite.settings.detector_calibration
        write_outputs(out, monitor_out, detectors_out, args.monitor_config or suite.settings.monitor_config)
        print(f"wrote {repo_path(monitor_out)} and {repo_path(detectors_out)}")
    if args.summary_out:
        p = Path(args.summary_out)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps({"info": out["info"], "detectors": {
            k: r.thresholds.to_dict() for k, r in out["results"].items()},
            "persistent_peaks": {k: r.peaks for k, r in out["results"].items()},
            "persistent_peak_times_s": {k: r.peak_times_s for k, r in out["results"].items()}}, indent=1),
            encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
