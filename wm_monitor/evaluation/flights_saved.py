"""Flights saved: does a detector's stop save the vehicle? (the detection issue, item 4)

    python -m wm_monitor.evaluation.flights_saved --benchmark runs/detection.json --out runs/saved.json

1. The flights that need saving: every faulty scenario flight that ends early (crash, out of bounds,
   tilt) with no stop in the loop. ``--benchmark`` reads them from an ``evaluate_detectors`` result
   of the same suite (its flights go on after a trip, so they are the flights without a stop);
   without it they are flown here first. Their end is the crash that would have happened.
2. Each of those seeds again with each detector's stop in the loop (``after_trip="land"``: its
   calibrated trip starts the sim's e-stop landing, as the monitor node's ``/emergency_stop`` makes
   the bridge do). Saved: the vehicle touched down with no termination.
3. Per detector: saved / flights that crash without a stop, the lead time from the alarm to the
   crash that would have happened (median), and the flights it did not stop before that crash.

The detectors' thresholds are the benchmark's (``evaluate_detectors``' ``load_decisions``); the
PX4-style attitude detector stops on the attitude score with its own decision.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np

from wm_monitor.common.paths import recorded_path, repo_path
from wm_monitor.common.provenance import DIRTY_SUFFIX, git_commit
from wm_monitor.evaluation.detection_benchmark import (LABELS, REPORTED, SCORE_OF, _fmt, add_model_arguments,
                                                       check_same_model, load_decisions, worker_setup)
from wm_monitor.evaluation.detection_suite import DEFAULT_SUITE, Suite, jsonable, load_suite
from wm_monitor.evaluation.headless_flight import FlightJob, FlightRecord, progress_printer, run_flights
from wm_monitor.evaluation.ray_flights import add_ray_argument, flight_workers, workers_label


def _outcome_reduce(record: FlightRecord, job: FlightJob, worker: Any) -> Dict[str, Any]:
    """What a flight's outcome needs: how it ended, when, and where the stop tripped."""
    return {"key": job.key, "index": job.index, "seed": job.seed, "termination": record.termination_reason,
            "end_time_s": float(record.time[-1]), "landed": bool(record.landed),
            "trip_time_s": record.trip_time}


def crashing_flights(suite: Suite, benchmark: Optional[Mapping[str, Any]], setup: Any, workers: Optional[int],
                     ray_address: Optional[str]) -> List[Dict[str, Any]]:
    """The faulty flights that end early without a stop: from a benchmark result, or flown here."""
    if benchmark is not None:
        out = []
        for sc in suite.faulty:
            row = benchmark["metrics"]["scenarios"].get(sc.name)
            if row is None or "terminated_flights" not in row:
                raise ValueError(f"the benchmark result has no terminated_flights for scenario {sc.name!r}: "
                                 "rerun evaluate_detectors with this code")
            for f in row["terminated_flights"]:
                # Its flights must be this suite's: the same seed at the same episode index.
                if not 0 <= f["index"] < len(sc.seeds) or sc.seeds[f["index"]] != f["seed"]:
                    raise ValueError(f"the benchmark result's {sc.name!r} flight {f['index']} has seed {f['seed']}, "
                                     "not this suite's: a result of another suite")
                out.append(dict(f, key=sc.name))
        return out
    from wm_monitor.evaluation.detection_suite import scenario_jobs

    jobs = [j for j in scenario_jobs(suite.faulty) if j.faults]
    flown = run_flights(setup, jobs, _outcome_reduce, workers, progress_printer(time.monotonic()),
                        ray_address=ray_address)
    return [f for f in flown if f["termination"] is not None]


def fly_saved(suite: Suite, crashes: Sequence[Mapping[str, Any]], setup: Any, decisions: Mapping[str, Any],
              workers: Optional[int], ray_address: Optional[str]) -> Dict[str, List[Dict[str, Any]]]:
    """Each crashing flight again, once per detector with its stop in the loop."""
    by_name = {s.name: s for s in suite.faulty}
    jobs = [FlightJob(c["key"], int(c["index"]), int(c["seed"]), by_name[c["key"]].faults_for(int(c["seed"])),
                      by_name[c["key"]].episode_seconds, by_name[c["key"]].start_after_corner) for c in crashes]
    out: Dict[str, List[Dict[str, Any]]] = {}
    for det in REPORTED:
        stop = dataclasses.replace(setup, after_trip="land", decision_config=decisions[det], stop_on=SCORE_OF[det])
        out[det] = run_flights(stop, jobs, _outcome_reduce, workers, ray_address=ray_address) if jobs else []
    return out


def summarise_saved(crashes: Sequence[Mapping[str, Any]], flown: Mapping[str, Sequence[Mapping[str, Any]]]
                    ) -> Dict[str, Any]:
    """Per detector: saved flights, lead times, misses; per scenario the same counts."""
    crash_of = {(c["key"], int(c["index"])): c for c in crashes}
    out: Dict[str, Any] = {"crashing_flights": len(crashes), "detectors": {}, "scenarios": {}}
    for det, rows in flown.items():
        saved, leads, missed = 0, [], 0
        for r in rows:
            crash = crash_of[(r["key"], int(r["index"]))]
            ok = bool(r["landed"]) and r["termination"] is None
            saved += ok
            if r["trip_time_s"] is not None and r["trip_time_s"] <= crash["end_time_s"]:
                leads.append(crash["end_time_s"] - r["trip_time_s"])
            else:
                missed += 1
            sc = out["scenarios"].setdefault(r["key"], {"crashing": 0, "saved": {}})
            sc["saved"][det] = sc["saved"].get(det, 0) + ok
        out["detectors"][det] = {"saved": saved, "flights": len(rows),
                                 "saved_fraction": saved / len(rows) if rows else None,
                                 "lead_time_median_s": float(np.median(leads)) if leads else None,
                                 "lead_time_min_s": float(np.min(leads)) if leads else None,
                                 "not_stopped_before_the_crash": missed}
    for c in crashes:
        out["scenarios"].setdefault(c["key"], {"crashing": 0, "saved": {}})["crashing"] += 1
    return out


def markdown(result: Mapping[str, Any]) -> str:
    """The report: one table per detector, one per scenario."""
    info, s = result["info"], result["summary"]
    L = ["# Flights saved: the stop in the loop", ""]
    if not info["clean_tree"]:
        L += [f"**NOT A COMMITTED RESULT: the source tree differed from commit `{info['git_commit']}`.**", ""]
    L += [f"- command: `{info['command']}`", f"- git commit: `{info['git_commit']}`", f"- suite: `{info['suite']}`, "
          f"model `{info['model']}`", f"- flights that end early without a stop: {s['crashing_flights']} "
          f"(from {info['crashes_from']})", f"- wall {info['wall_s']:.0f} s, {info['workers']}", "",
          "| detector | saved (landed, no termination) | lead time alarm -> would-be crash, median s (min) | "
          "not stopped before the crash |", "|---|---|---|---|"]
    for det, v in s["detectors"].items():
        frac = "–" if v["saved_fraction"] is None else f"{v['saved_fraction']:.0%}"
        L.append(f"| {LABELS[det]} | {v['saved']}/{v['flights']} ({frac}) | {_fmt(v['lead_time_median_s'])} "
                 f"({_fmt(v['lead_time_min_s'])}) | {v['not_stopped_before_the_crash']} |")
    dets = list(s["detectors"])
    L += ["", "| scenario | crashing without a stop | " + " | ".join(LABELS[d] for d in dets) + " |",
          "|---|---|" + "---|" * len(dets)]
    for name, v in s["scenarios"].items():
        L.append(f"| {name} | {v['crashing']} | " + " | ".join(str(v["saved"].get(d, 0)) for d in dets) + " |")
    return "\n".join(L) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default=str(DEFAULT_SUITE))
    ap.add_argument("--benchmark", type=Path, help="an evaluate_detectors JSON of the same suite (its crashes)")
    ap.add_argument("--workers", type=int)
    add_ray_argument(ap)
    add_model_arguments(ap)
    ap.add_argument("--out", type=Path, required=True, help="JSON result (Markdown next to it)")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    suite = load_suite(args.suite)
    st = suite.settings
    model = args.model or st.model
    params, det_cal, decisions = load_decisions(suite, args.monitor_config, args.calibration)
    from wm_monitor.agent.checkpoint import read_checkpoint
    from wm_monitor.monitor.baselines import load_baseline_config

    check_same_model(read_checkpoint(repo_path(model)).get("provenance", {}), det_cal.info)
    setup = worker_setup(suite, params, det_cal, load_baseline_config(str(repo_path(st.baselines_config))), model)
    benchmark = None
    if args.benchmark is not None:
        benchmark = json.loads(args.benchmark.read_text(encoding="utf-8"))
        if benchmark["info"]["suite_name"] != st.name:
            raise SystemExit(f"{args.benchmark}: a result of suite {benchmark['info']['suite_name']!r}, not {st.name!r}")
        # Its crashes are the flights of the model it flew: another model's would be other flights.
        if repo_path(benchmark["info"]["model"]).resolve() != repo_path(model).resolve():
            raise SystemExit(f"{args.benchmark}: a result of model {benchmark['info']['model']}, not {model}")
    workers = flight_workers(args.workers, st.workers, args.ray)
    crashes = crashing_flights(suite, benchmark, setup, workers, args.ray)
    print(f"flights_saved: {len(crashes)} flights end early without a stop; flying each with "
          f"{len(REPORTED)} detectors' stops", flush=True)
    flown = fly_saved(suite, crashes, setup, decisions, workers, args.ray)
    commit = git_commit()
    result = {"info": {"command": " ".join(["python -m wm_monitor.evaluation.flights_saved"] + sys.argv[1:]),
                       "git_commit": commit, "clean_tree": not commit.endswith(DIRTY_SUFFIX), "suite": recorded_path(suite.path),
                       "model": str(model),
                       "monitor_config": recorded_path(args.monitor_config or st.monitor_config),
                       "detector_calibration": recorded_path(args.calibration or st.detector_calibration), "crashes_from": str(args.benchmark) if args.benchmark else "flown here",
                       "workers": workers_label(workers, args.ray), "wall_s": time.monotonic() - t0},
              "crashes": crashes, "flights": flown, "summary": summarise_saved(crashes, flown)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(jsonable(result), indent=1) + "\n", encoding="utf-8")
    md = args.out.with_suffix(".md")
    md.write_text(markdown(result), encoding="utf-8")
    print(markdown(result))
    print(f"wrote {args.out} and {md}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
