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
(``error_tracker.score_error_trace``). Per fault type it gets the AUROC the benchmark computes
(fault-active steps against steps outside fault windows and nominal steps) and, what decides, the
share of flights the stop catches (``decision_trace`` with the monitor's persistence, caught as
the benchmark counts it: within the fault window plus grace) at the threshold that gives no false
trip on the nominal negatives (their largest persistent peak). The rule, fixed before looking
(``RULE``): the highest worst-case detection rate over fault types; ties: the higher mean rate,
then the lower median delay, then the earlier candidate (simplest first). (Until 2026-12-16 the
rule was the highest worst-case AUROC; it chose a per-variable CUSUM whose nominal values grow
along a flight, which AUROC over steps does not show and a calibrated threshold does:
docs/detection_report.md.) The linear baseline is scored on the same flights for reference.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.common.provenance import git_commit
from wm_monitor.monitor.baselines import LinearDynamicsModel, LinearModelDetector, load_baseline_config
from wm_monitor.monitor.calibration import fit_normaliser, persistent_peak
from wm_monitor.monitor.params import load_monitor_params
from wm_monitor.evaluation.detection_benchmark import negatives_positives
from wm_monitor.evaluation.detection_metrics import FlightTrace, auroc, evaluate_flight
from wm_monitor.evaluation.detection_suite import (DEFAULT_SUITE, LONG_SUITE, QUICK_SUITE, Suite, jsonable, load_suite,
                                        repo_path, scenario_jobs)
from wm_monitor.monitor.error_tracker import DecisionConfig, TrackerConfig, decision_trace, score_error_trace
from wm_monitor.evaluation.headless_flight import (EARLY, FlightJob, FlightRecord, WorkerSetup, monitored_variables,
                                        progress_printer, replay_errors, run_flights)
from wm_monitor.evaluation.ray_flights import add_ray_argument, flight_workers

CANDIDATE_AGES = (1, 2, 4, 8, 16)
# How the per-variable scores become the statistic the decision judges (TrackerConfig: combine,
# accumulate, and the EMA weight or the CUSUM allowance), tried at STATISTIC_AGES: slower EMAs
# (a small persistent excess is averaged over more states), the max over variables (a fault on one
# variable is not averaged with eleven quiet ones), and per-variable CUSUMs with allowances from 1
# to 4 nominal scales (at 1 the nominal CUSUMs grow along a flight: docs/detection_report.md).
CANDIDATE_STATISTICS = (("mean", "ema", 0.1), ("mean", "ema", 0.03), ("max", "ema", 0.3), ("max", "ema", 0.1),
                        ("mean", "cusum", 1.0), ("mean", "cusum", 2.0), ("mean", "cusum", 4.0),
                        ("max", "cusum", 2.0), ("max", "cusum", 4.0))
STATISTIC_AGES = (1, 4)  # the new statistics at the freshest and a middle prediction age
# default suite 14x0000.. -> 25x0000..; quick uses 7x, long 8x (-> 18x, 19x). 500000 (-> 19x) until
# the first selection with CUSUMs had seen those flights; 24x were meant as evaluation seeds once.
DEV_SEED_OFFSET = 1100000


def _reduce(record: FlightRecord, job: FlightJob, worker: Any) -> Dict[str, Any]:
    return {"key": job.key, "seed": job.seed, "time": record.time, "obs": record.obs.astype(np.float32),
            "actions": record.actions.astype(np.float32), "abs_errors": record.abs_errors,
            "fault_active": record.fault_active, "control_hz": record.control_hz}


def _test_seeds(suite: Suite) -> List[int]:
    return list(suite.evaluation_seeds()) + list(suite.calibration.holdout_seeds)


def _traces(flights: Sequence[Mapping[str, Any]], scores: Sequence[np.ndarray]) -> List[FlightTrace]:
    return [FlightTrace(f["time"], s, np.zeros(s.size, bool), f["fault_active"]) for f, s in zip(flights, scores)]


def development_flights(suite_path: str, nominal: int, episodes: int, workers: Optional[int] = None,
                        ray_address: Optional[str] = None, model: Optional[str] = None
                        ) -> Tuple[Suite, Any, Any, List[Dict[str, Any]], List[Any]]:
    """Fly the development flights (module docstring): the first ``nominal`` calibration seeds and
    ``episodes`` flights of every fault scenario on its seeds + ``DEV_SEED_OFFSET``, checked disjoint
    from every evaluation and held-out seed. Returns (suite, settings, monitor params, flights, the
    development scenarios); each flight has key, seed, time, obs, actions, abs_errors, fault_active."""
    suite = load_suite(suite_path)
    st = suite.settings
    if model is not None:
        st = dataclasses.replace(st, model=model)
    params = load_monitor_params(str(repo_path(st.monitor_config)))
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
                        tracker_config=params.tracker,
                        baseline_config=load_baseline_config(str(repo_path(st.baselines_config))),
                        detectors=(EARLY,), course_envelope=st.course_envelope)
    flights = run_flights(setup, jobs, _reduce, flight_workers(workers, st.workers, ray_address),
                          progress_printer(time.monotonic()), ray_address=ray_address)
    return suite, st, params, flights, dev


def select(suite_path: str, nominal: int, episodes: int, workers: Optional[int] = None,
           ray_address: Optional[str] = None, model: Optional[str] = None) -> Dict[str, Any]:
    """Fly the development flights and score every candidate; returns the table and the choice.
    ``ray_address``: fly on that Ray cluster (:mod:`wm_monitor.evaluation.ray_flights`). ``model``:
    the checkpoint to fly and predict with (default: the suite's)."""
    t0 = time.monotonic()
    suite, st, params, flights, dev = development_flights(suite_path, nominal, episodes, workers, ray_address, model)
    tc = params.tracker
    cal = suite.calibration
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

    persistence = params.decision.persistence_steps

    def table(key: str, config: Any) -> Dict[str, Any]:
        """AUROC and detection per fault type; detection at the threshold with no false trip on
        the nominal negatives (their largest persistent peak), under the monitor's persistence."""
        score = {id(f): score_error_trace(f[key], normaliser[key], config)[1] for f in neg + faulty}
        tau = max(persistent_peak(score[id(f)], persistence) for f in neg)
        decision = DecisionConfig(warn_threshold=tau, error_threshold=tau, persistence_steps=persistence)
        row: Dict[str, Any] = {"auroc": {}, "detected": {}, "delays_s": [], "threshold": tau}
        for ft in types:
            fl = [f for f in faulty if type_of[f["key"]] == ft]
            n_, p_ = negatives_positives(_traces(fl + neg, [score[id(f)] for f in fl + neg]), st.grace_s)
            row["auroc"][ft] = auroc(n_, p_)
            results = []
            for f in fl:
                alarm = np.array([v.tripped for v in decision_trace(score[id(f)], f["time"], decision)])
                results.append(evaluate_flight(FlightTrace(f["time"], score[id(f)], alarm, f["fault_active"]),
                                               st.grace_s))
            row["detected"][ft] = float(np.mean([r.detected for r in results]))
            row["delays_s"] += [r.delay_s for r in results if r.detected]
        row["median_delay_s"] = float(np.median(row["delays_s"])) if row["delays_s"] else math.inf
        return row

    rows: Dict[str, Dict[str, Any]] = {}
    base = dataclasses.replace(tc, combine="mean", accumulate="ema")
    for k in CANDIDATE_AGES:  # the linear baseline is scored exactly like ours (same k), as in the benchmark
        config = dataclasses.replace(base, max_prediction_age=k % tc.horizon)
        rows[f"linear k={k}"] = table("linear", config)
    candidates = candidate_configs(tc)
    for label, config in candidates.items():
        rows[label] = table("abs_errors", config)

    def merit(label: str) -> tuple:
        det = rows[label]["detected"].values()
        return (min(det), float(np.mean(list(det))), -rows[label]["median_delay_s"], -list(candidates).index(label))

    worst = {label: min(rows[label]["detected"].values()) for label in candidates}  # ours only decides
    chosen = max(candidates, key=merit)
    pick = candidates[chosen]
    agent = load_agent(str(repo_path(st.model)), threads=1, warm_up=False)
    return jsonable({
        "command": f"python -m wm_monitor.evaluation.score_selection --suite {suite_path} --nominal {nominal} "
                   f"--episodes {episodes}" + (f" --model {model}" if model is not None else ""),
        "model": st.model, "model_provenance": agent.provenance.get("git_commit"), "git_commit": git_commit(),
        "nominal_seeds": [cal.seeds[0], cal.seeds[nominal - 1]], "fault_seed_offset": DEV_SEED_OFFSET,
        "episodes_per_scenario": episodes, "fault_types": types,
        "auroc": {label: row["auroc"] for label, row in rows.items()},
        "detected": {label: row["detected"] for label, row in rows.items()},
        "median_delay_s": {label: row["median_delay_s"] for label, row in rows.items()},
        "threshold": {label: row["threshold"] for label, row in rows.items()},
        "persistence_steps": persistence, "worst_case_ours": worst, "chosen": chosen,
        "chosen_settings": {"max_prediction_age": pick.max_prediction_age, "combine": pick.combine,
                            "accumulate": pick.accumulate, "cusum_allowance": pick.cusum_allowance,
                            "ema_alpha": pick.ema_alpha},
        "rule": RULE,
        "wall_s": time.monotonic() - t0})


RULE = ("highest worst-case detection rate over fault types at the threshold with no false trip on the "
        "nominal negatives (their largest persistent peak); ties: the higher mean detection rate, then the "
        "lower median delay, then the earlier candidate (simplest first)")


def candidate_label(config: TrackerConfig) -> str:
    """"k=<age> <combine> ema(<weight>)" or "k=<age> <combine> cusum(<allowance>)" (age 16 = all n)."""
    k = config.max_prediction_age or config.horizon
    stat = f"ema({config.ema_alpha:g})" if config.accumulate == "ema" else f"cusum({config.cusum_allowance:g})"
    return f"k={k} {config.combine} {stat}"


def candidate_configs(tc: TrackerConfig) -> Dict[str, TrackerConfig]:
    """Every candidate score, simplest first: the EMA of the mean at each of ``CANDIDATE_AGES``
    (the score so far), then each of ``CANDIDATE_STATISTICS`` at ``STATISTIC_AGES``; ``tc``'s
    other settings (horizon, warm-up, EMA weight) kept."""
    configs = [dataclasses.replace(tc, max_prediction_age=k % tc.horizon, combine="mean", accumulate="ema")
               for k in CANDIDATE_AGES]
    for combine, accumulate, value in CANDIDATE_STATISTICS:
        param = {"ema_alpha": value} if accumulate == "ema" else {"cusum_allowance": value}
        for k in STATISTIC_AGES:
            configs.append(dataclasses.replace(tc, max_prediction_age=k % tc.horizon, combine=combine,
                                               accumulate=accumulate, **param))
    out: Dict[str, TrackerConfig] = {}
    for config in configs:
        out.setdefault(candidate_label(config), config)  # "k=.. mean ema" appears in both lists
    return out


def format_table(res: Mapping[str, Any]) -> str:
    types = res["fault_types"]
    width = max(len(name) for name in res["auroc"])
    lines = []
    for what in ("auroc", "detected"):
        lines.append(f"{what:{width}s} " + " ".join(f"{t[:9]:>9s}" for t in types) + f" {'worst':>9s}"
                     + ("" if what == "auroc" else f" {'delay':>7s}"))
        for name, row in res[what].items():
            vals = [row[t] for t in types]
            extra = "" if what == "auroc" else f" {res['median_delay_s'][name]:7.3f}"
            lines.append(f"{name:{width}s} " + " ".join(f"{v:9.4f}" for v in vals) + f" {min(vals):9.4f}" + extra)
    lines.append(f"chosen: {res['chosen']} ({res['rule']})")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default=str(DEFAULT_SUITE))
    ap.add_argument("--nominal", type=int, default=40, help="calibration flights used (half fit, half negatives)")
    ap.add_argument("--episodes", type=int, default=6, help="development flights per fault scenario")
    ap.add_argument("--workers", type=int)
    ap.add_argument("--model", help="checkpoint (default: the suite's)")
    add_ray_argument(ap)
    ap.add_argument("--out", type=Path, help="write the result as JSON here")
    args = ap.parse_args(argv)
    res = select(args.suite, args.nominal, args.episodes, args.workers, args.ray, args.model)
    print(format_table(res))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1), encoding="utf-8")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
