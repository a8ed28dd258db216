"""Choose the early score and the statistic the decision judges on development flights (never on
the test seeds).

    python -m wm_monitor.evaluation.score_selection [--suite config/detection_suite.yaml] [--nominal 40]
        [--episodes 6] [--out docs/score_selection.json]

The early score of a state compares it with every earlier prediction that covered it
(``TrackerConfig.max_prediction_age`` = k: the predictions made 1..k steps before), normalised per
(age, variable); the per-variable scores are combined over the variables (mean or max) and turned
into the statistic the decision judges (the EMA of the combined score, or per-variable CUSUMs that
add up a small persistent excess: ``TrackerConfig.accumulate``). Which combination separates
faulty from nominal states best is an empirical question, so it is decided here, on flights the
benchmark never scores:

* nominal: the first ``--nominal`` calibration flights (seeds of the suite's calibration section),
  split in two halves: the first fits the normaliser (and the linear baseline), the second gives
  the nominal negatives;
* faulty: every fault scenario of the suite, ``--episodes`` flights each, on its seeds shifted by
  ``DEV_SEED_OFFSET`` (checked disjoint from every evaluation and held-out seed of the default,
  quick and long suites).

Each candidate (``candidate_configs``) re-scores the raw errors exactly as the monitor scores them
(``error_tracker.score_error_trace``) and the AUROC per fault type is computed as the benchmark
does (fault-active steps against steps outside fault windows and nominal steps). The rule, fixed
before looking: the candidate with the highest worst-case AUROC over fault types (ties: the
earlier candidate, simplest first). The linear baseline is scored on the same flights for reference.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np

from wm_monitor.monitor.baselines import LinearDynamicsModel, LinearModelDetector, load_baseline_config
from wm_monitor.monitor.calibration import fit_normaliser
from wm_monitor.monitor.params import load_monitor_params
from wm_monitor.evaluation.detection_benchmark import negatives_positives
from wm_monitor.evaluation.detection_metrics import FlightTrace, auroc
from wm_monitor.evaluation.detection_suite import (DEFAULT_SUITE, LONG_SUITE, QUICK_SUITE, Suite, jsonable, load_suite,
                                        repo_path, scenario_jobs)
from wm_monitor.monitor.error_tracker import TrackerConfig, score_error_trace
from wm_monitor.evaluation.headless_flight import (EARLY, FlightJob, FlightRecord, WorkerSetup, monitored_variables,
                                        progress_printer, replay_errors, run_flights)
from wm_monitor.evaluation.ray_flights import add_ray_argument, flight_workers

CANDIDATE_AGES = (1, 2, 4, 8, 16)
# How the per-variable scores become the statistic the decision judges (TrackerConfig: combine,
# accumulate, cusum_allowance), tried at the ages below: the EMA of the mean (the score so far),
# the max over variables (a fault on one variable is not averaged with eleven quiet ones), and
# per-variable CUSUMs (a small persistent excess adds up) at three allowances around the nominal
# spread of z (median-centred, unit MAD-scale: nominal |z| is mostly below 1).
CANDIDATE_STATISTICS = (("mean", "ema", 0.0), ("max", "ema", 0.0),
                        ("mean", "cusum", 0.5), ("mean", "cusum", 1.0), ("mean", "cusum", 2.0),
                        ("max", "cusum", 0.5), ("max", "cusum", 1.0), ("max", "cusum", 2.0))
STATISTIC_AGES = (1, 4, 16)  # the new statistics at a fresh, a middle and every prediction age
DEV_SEED_OFFSET = 500000  # default suite 14x0000.. -> 19x0000..; quick uses 7x, long 8x (-> 12x, 13x)


def _reduce(record: FlightRecord, job: FlightJob, worker: Any) -> Dict[str, Any]:
    return {"key": job.key, "seed": job.seed, "time": record.time, "obs": record.obs.astype(np.float32),
            "actions": record.actions.astype(np.float32), "abs_errors": record.abs_errors,
            "fault_active": record.fault_active}


def _test_seeds(suite: Suite) -> List[int]:
    return list(suite.evaluation_seeds()) + list(suite.calibration.holdout_seeds)


def _traces(flights: Sequence[Mapping[str, Any]], scores: Sequence[np.ndarray]) -> List[FlightTrace]:
    return [FlightTrace(f["time"], s, np.zeros(s.size, bool), f["fault_active"]) for f, s in zip(flights, scores)]


def select(suite_path: str, nominal: int, episodes: int, workers: Optional[int] = None,
           ray_address: Optional[str] = None) -> Dict[str, Any]:
    """Fly the development flights and score every candidate; returns the table and the choice.
    ``ray_address``: fly on that Ray cluster (:mod:`wm_monitor.evaluation.ray_flights`)."""
    suite = load_suite(suite_path)
    st = suite.settings
    params = load_monitor_params(str(repo_path(st.monitor_config)))
    tc = params.tracker
    used = {seed for s in {suite_path, str(DEFAULT_SUITE), str(QUICK_SUITE), str(LONG_SUITE)}
            for seed in _test_seeds(load_suite(s))}
    # no twins: selection scores separability, not how far a drift has pushed the vehicle
    dev = [dataclasses.replace(s, episodes=episodes, seed_base=s.seed_base + DEV_SEED_OFFSET, twin=False)
           for s in suite.faulty]
    clash = sorted(used & {seed for s in dev for seed in s.seeds})
    if clash:
        raise ValueError(f"development seeds overlap evaluation seeds, e.g. {clash[:3]}")
    cal = suite.calibration
    jobs = [FlightJob("nominal", i, seed, None, cal.episode_seconds) for i, seed in enumerate(cal.seeds[:nominal])]
    jobs += scenario_jobs(dev)
    setup = WorkerSetup(model=str(repo_path(st.model)), monitored_groups=params.monitored_groups,
                        tracker_config=tc, baseline_config=load_baseline_config(str(repo_path(st.baselines_config))),
                        detectors=(EARLY,), course_envelope=st.course_envelope)
    t0 = time.monotonic()
    flights = run_flights(setup, jobs, _reduce, flight_workers(workers, st.workers, ray_address),
                          progress_printer(t0), ray_address=ray_address)
    from wm_monitor.agent.agent import load_agent
    from wm_monitor.task.observation import default_layout

    idx, names = monitored_variables(default_layout(), params.monitored_groups)
    nom = [f for f in flights if f["key"] == "nominal"]
    fit, neg = nom[: len(nom) // 2], nom[len(nom) // 2:]
    type_of = {s.name: s.fault_type for s in dev}
    types = list(dict.fromkeys(s.fault_type for s in dev))
    faulty = [f for f in flights if f["key"] != "nominal"]

    lin = LinearDynamicsModel.fit([(f["obs"].astype(np.float64), f["actions"][:-1].astype(np.float64)) for f in fit])
    for f in flights:
        f["linear"] = replay_errors(LinearModelDetector(lin, idx, names, tc), f["obs"].astype(np.float64),
                                    f["actions"].astype(np.float64))[0]

    # the normaliser depends on the errors only, not on k: one per predictor (judged steps, as calibrate)
    normaliser = {key: fit_normaliser([f[key][tc.warmup_steps:] for f in fit], names)
                  for key in ("abs_errors", "linear")}

    def table(key: str, config: Any) -> Dict[str, float]:
        score = {id(f): score_error_trace(f[key], normaliser[key], config)[1] for f in neg + faulty}
        row = {}
        for ft in types:
            fl = [f for f in faulty if type_of[f["key"]] == ft] + neg
            n_, p_ = negatives_positives(_traces(fl, [score[id(f)] for f in fl]), st.grace_s)
            row[ft] = auroc(n_, p_)
        return row

    rows: Dict[str, Dict[str, float]] = {}
    base = dataclasses.replace(tc, combine="mean", accumulate="ema")
    for k in CANDIDATE_AGES:  # the linear baseline is scored exactly like ours (same k), as in the benchmark
        config = dataclasses.replace(base, max_prediction_age=k % tc.horizon)
        rows[f"linear k={k}"] = table("linear", config)
    candidates = candidate_configs(tc)
    for label, config in candidates.items():
        rows[label] = table("abs_errors", config)
    worst = {label: min(rows[label].values()) for label in candidates}  # ours only decides
    # ties: the earlier candidate (candidate_configs' order: simplest first)
    chosen = max(candidates, key=lambda label: (worst[label], -list(candidates).index(label)))
    pick = candidates[chosen]
    agent = load_agent(str(repo_path(st.model)), threads=1, warm_up=False)
    return jsonable({
        "command": f"python -m wm_monitor.evaluation.score_selection --suite {suite_path} --nominal {nominal} "
                   f"--episodes {episodes}",
        "model": st.model, "model_provenance": agent.provenance.get("git_commit"),
        "nominal_seeds": [cal.seeds[0], cal.seeds[nominal - 1]], "fault_seed_offset": DEV_SEED_OFFSET,
        "episodes_per_scenario": episodes, "fault_types": types, "auroc": rows,
        "worst_case_ours": worst, "chosen": chosen,
        "chosen_settings": {"max_prediction_age": pick.max_prediction_age, "combine": pick.combine,
                            "accumulate": pick.accumulate, "cusum_allowance": pick.cusum_allowance,
                            "ema_alpha": pick.ema_alpha},
        "rule": "highest worst-case AUROC over fault types; ties: the earlier candidate (simplest first)",
        "wall_s": time.monotonic() - t0})


def candidate_label(config: TrackerConfig) -> str:
    """"k=<age> <combine> ema" or "k=<age> <combine> cusum(<allowance>)" (age 16 = all n)."""
    k = config.max_prediction_age or config.horizon
    stat = "ema" if config.accumulate == "ema" else f"cusum({config.cusum_allowance:g})"
    return f"k={k} {config.combine} {stat}"


def candidate_configs(tc: TrackerConfig) -> Dict[str, TrackerConfig]:
    """Every candidate score, simplest first: the EMA of the mean at each of ``CANDIDATE_AGES``
    (the score so far), then each of ``CANDIDATE_STATISTICS`` at ``STATISTIC_AGES``; ``tc``'s
    other settings (horizon, warm-up, EMA weight) kept."""
    configs = [dataclasses.replace(tc, max_prediction_age=k % tc.horizon, combine="mean", accumulate="ema")
               for k in CANDIDATE_AGES]
    for combine, accumulate, allowance in CANDIDATE_STATISTICS:
        for k in STATISTIC_AGES:
            configs.append(dataclasses.replace(tc, max_prediction_age=k % tc.horizon, combine=combine,
                                               accumulate=accumulate,
                                               cusum_allowance=allowance if accumulate == "cusum" else 1.0))
    out: Dict[str, TrackerConfig] = {}
    for config in configs:
        out.setdefault(candidate_label(config), config)  # "k=.. mean ema" appears in both lists
    return out


def format_table(res: Mapping[str, Any]) -> str:
    types = res["fault_types"]
    width = max(len(name) for name in res["auroc"])
    lines = [f"{'score':{width}s} " + " ".join(f"{t[:9]:>9s}" for t in types) + f" {'worst':>9s}"]
    for name, row in res["auroc"].items():
        vals = [row[t] for t in types]
        lines.append(f"{name:{width}s} " + " ".join(f"{v:9.4f}" for v in vals) + f" {min(vals):9.4f}")
    lines.append(f"chosen: {res['chosen']} ({res['rule']})")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default=str(DEFAULT_SUITE))
    ap.add_argument("--nominal", type=int, default=40, help="calibration flights used (half fit, half negatives)")
    ap.add_argument("--episodes", type=int, default=6, help="development flights per fault scenario")
    ap.add_argument("--workers", type=int)
    add_ray_argument(ap)
    ap.add_argument("--out", type=Path, help="write the result as JSON here")
    args = ap.parse_args(argv)
    res = select(args.suite, args.nominal, args.episodes, args.workers, args.ray)
    print(format_table(res))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1), encoding="utf-8")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
