"""Choose the kinematic consistency term's offset on development flights (never on test seeds).

    python benchmarks/consistency_offset_selection.py [--nominal 120] [--episodes 6] [--json OUT]

Why: ours judges max(world-model statistic, gain * c) (``monitor.consistency``). On the force faults
(wind, payload, the ramps) only the world-model term carries the fault, and wherever the consistency
term's own nominal values lie above the world-model statistic they lift the nominal states: the
step-wise AUROC of the combined score falls below its world-model term's (default suite, session 16:
payload 0.91 against 0.98). An offset k (``ConsistencyConfig.offset``, the q-quantile of the term's
nominal values, ``calibrate_with_consistency(offset_quantile=q)``) with the gain re-derived maps the
term's own threshold to the same point, but keeps it below 0 on the nominal states below its quantile.

Flights: ``score_selection.development_flights`` (the first ``--nominal`` calibration seeds, half to
calibrate and half as negatives; every fault scenario of the default suite on its seeds + 1 100 000).
Each candidate is calibrated on the first half exactly as ``calibrate`` calibrates ours (the suite's
false-alarm budget and the monitor's score, persistence and window), then scored on the rest with
``monitor_statistic_traces`` (what the monitor judges). The one-step and linear baselines are
calibrated on the same flights as ``calibrate`` calibrates them.

The rule, fixed before this ran (2026-12-17, session 17): candidates q in ``CANDIDATES`` (None: no
offset, the shipped design). Eligible: per fault type at least as many flights detected at the
calibrated threshold as without the offset, less one, and no more false trips on the negatives.
Chosen: the eligible candidate with the highest worst-case margin over fault types of
AUROC(ours) - max(AUROC one-step, AUROC linear); margins within 0.001 tie, and ties go to the smaller
q (None first). The choice is then calibrated on the suite's 10 h and evaluated on fresh seeds.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, Optional, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wm_monitor.common.provenance import git_commit  # noqa: E402
from wm_monitor.evaluation.detection_benchmark import negatives_positives  # noqa: E402
from wm_monitor.evaluation.detection_metrics import FlightTrace, auroc, evaluate_flight  # noqa: E402
from wm_monitor.evaluation.detection_suite import DEFAULT_SUITE, jsonable, repo_path  # noqa: E402
from wm_monitor.evaluation.headless_flight import monitored_variables, replay_errors  # noqa: E402
from wm_monitor.evaluation.score_selection import _traces, development_flights  # noqa: E402
from wm_monitor.monitor.calibration import (CalibrationConfig, calibrate_from_traces,  # noqa: E402
                                            calibrate_with_consistency, monitor_statistic_traces, persistent_peak)
from wm_monitor.monitor.consistency import consistency_residuals  # noqa: E402
from wm_monitor.monitor.error_tracker import DecisionConfig, decision_trace, score_error_trace  # noqa: E402
from wm_monitor.monitor.baselines import (LinearDynamicsModel, LinearModelDetector,  # noqa: E402
                                         baseline_tracker_config, load_baseline_config)
from wm_monitor.tools.calibrate import one_step_config  # noqa: E402

CANDIDATES = (None, 0.5, 0.9, 0.99)
TIE = 0.001


def score_table(neg: Sequence[Dict[str, Any]], faulty: Sequence[Dict[str, Any]], scores: Dict[int, np.ndarray],
                threshold: float, warn: float, persistence: int, type_of: Dict[str, str], types: Sequence[str],
                grace_s: float) -> Dict[str, Any]:
    """AUROC per fault type, flights detected at the threshold, false trips on the negatives."""
    decision = DecisionConfig(warn_threshold=min(warn, threshold), error_threshold=threshold,
                              persistence_steps=persistence)
    row: Dict[str, Any] = {"auroc": {}, "detected": {}, "flights": {}, "threshold": threshold,
                           "false_trips": int(sum(persistent_peak(scores[id(f)], persistence) > threshold
                                                  for f in neg)),
                           "negative_hours": float(sum(f["time"][-1] - f["time"][0] for f in neg) / 3600.0)}
    for ft in types:
        fl = [f for f in faulty if type_of[f["key"]] == ft]
        n_, p_ = negatives_positives(_traces(list(fl) + list(neg), [scores[id(f)] for f in list(fl) + list(neg)]),
                                     grace_s)
        row["auroc"][ft] = auroc(n_, p_)
        hits = 0
        for f in fl:
            alarm = np.array([v.tripped for v in decision_trace(scores[id(f)], f["time"], decision)])
            hits += evaluate_flight(FlightTrace(f["time"], scores[id(f)], alarm, f["fault_active"]), grace_s).detected
        row["detected"][ft], row["flights"][ft] = int(hits), len(fl)
    return row


def run(nominal: int, episodes: int, workers: Optional[int]) -> Dict[str, Any]:
    t0 = time.monotonic()
    suite, st, params, flights, dev = development_flights(str(DEFAULT_SUITE), nominal, episodes, workers)
    if params.consistency is None:
        raise SystemExit("the suite's monitor config has no consistency term: nothing to select")
    from wm_monitor.agent.agent import load_agent

    agent = load_agent(str(repo_path(st.model)), threads=1, warm_up=False)
    idx, names = monitored_variables(agent.layout, params.monitored_groups)
    tc, k = params.tracker, params.decision.persistence_steps
    hz = float(flights[0]["control_hz"])
    w = params.consistency.window_steps
    bcfg = load_baseline_config(str(repo_path(st.baselines_config)))
    for f in flights:  # as calibrate: the residuals of the recorded state vectors, in the layout's names
        f["residuals"] = consistency_residuals(f["obs"], agent.layout.names, 1.0 / hz, w)
    nom = [f for f in flights if f["key"] == "nominal"]
    fit, neg = nom[: len(nom) // 2], nom[len(nom) // 2:]
    faulty = [f for f in flights if f["key"] != "nominal"]
    type_of = {s.name: s.fault_type for s in dev}
    types = list(dict.fromkeys(s.fault_type for s in dev))
    cfg = CalibrationConfig(false_alarm_target_per_hour=suite.calibration.false_alarm_target_per_hour)
    seeds = [f["seed"] for f in fit]
    tc_lin = baseline_tracker_config(tc, bcfg.linear_model.ema_alpha)
    lin = LinearDynamicsModel.fit([(f["obs"].astype(np.float64), f["actions"][:-1].astype(np.float64)) for f in fit],
                                  rcond=bcfg.linear_model.rcond)
    for f in flights:
        f["linear"] = replay_errors(LinearModelDetector(lin, idx, names, tc_lin), f["obs"].astype(np.float64),
                                    f["actions"].astype(np.float64))[0]
    rest = list(neg) + faulty
    rows: Dict[str, Dict[str, Any]] = {}
    for name, key, tcd in (("one_step", "abs_errors", one_step_config(tc, bcfg.one_step.ema_alpha)),
                           ("linear", "linear", tc_lin)):
        c = calibrate_from_traces([f[key] for f in fit], names, seeds, hz, tcd, k, cfg)
        scores = {id(f): score_error_trace(f[key], c.normaliser, tcd)[1] for f in rest}
        rows[name] = score_table(neg, faulty, scores, c.error_threshold, c.warn_threshold, k, type_of, types,
                                 st.grace_s)
    for q in CANDIDATES:
        cal = calibrate_with_consistency([f["abs_errors"] for f in fit], [f["residuals"] for f in fit], names, seeds,
                                         hz, w, tc, k, cfg, offset_quantile=q)
        wm = [score_error_trace(f["abs_errors"], cal.normaliser, tc)[1] for f in rest]
        stat = monitor_statistic_traces(wm, [f["residuals"] for f in rest], cal.consistency)
        row = score_table(neg, faulty, {id(f): s for f, s in zip(rest, stat)}, cal.error_threshold,
                          cal.warn_threshold, k, type_of, types, st.grace_s)
        row.update(offset=cal.consistency.offset, gain=cal.consistency.gain)
        rows[f"ours q={q}"] = row
    base = rows["ours q=None"]
    best_baseline = {t: max(rows["one_step"]["auroc"][t], rows["linear"]["auroc"][t]) for t in types}
    verdict: Dict[str, Any] = {}
    for q in CANDIDATES:
        r = rows[f"ours q={q}"]
        margin = min(r["auroc"][t] - best_baseline[t] for t in types)
        eligible = (all(r["detected"][t] >= base["detected"][t] - 1 for t in types)
                    and r["false_trips"] <= base["false_trips"])
        verdict[str(q)] = {"worst_margin": margin, "eligible": eligible,
                           "worst_type": min(types, key=lambda t: r["auroc"][t] - best_baseline[t])}
    chosen = None
    for q in CANDIDATES:  # smaller q first: a later one must beat the best so far by more than TIE
        v = verdict[str(q)]
        if v["eligible"] and (chosen is None or v["worst_margin"] > verdict[str(chosen)]["worst_margin"] + TIE):
            chosen = q
    return jsonable({
        "command": f"python benchmarks/consistency_offset_selection.py --nominal {nominal} --episodes {episodes}",
        "git_commit": git_commit(), "model": st.model, "monitor_config": st.monitor_config,
        "nominal_seeds": [nom[0]["seed"], nom[-1]["seed"]], "fit_flights": len(fit), "negative_flights": len(neg),
        "episodes_per_scenario": episodes, "fault_types": types, "candidates": list(CANDIDATES),
        "rows": rows, "verdict": verdict, "chosen_offset_quantile": chosen, "rule": __doc__.split("The rule")[1],
        "wall_s": time.monotonic() - t0})


def format_table(res: Dict[str, Any]) -> str:
    types = res["fault_types"]
    lines = [f"{'':16s} " + " ".join(f"{t[:9]:>9s}" for t in types) + "  false trips / threshold"]
    for name, r in res["rows"].items():
        lines.append(f"{name:16s} " + " ".join(f"{r['auroc'][t]:9.4f}" for t in types)
                     + f"  {r['false_trips']} / {r['threshold']:.3f}")
        lines.append(f"{'  detected':16s} " + " ".join(f"{r['detected'][t]:>6d}/{r['flights'][t]:<2d}" for t in types))
    for q, v in res["verdict"].items():
        lines.append(f"q={q}: worst margin {v['worst_margin']:+.4f} ({v['worst_type']}), eligible {v['eligible']}")
    lines.append(f"chosen: q={res['chosen_offset_quantile']}")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nominal", type=int, default=120, help="calibration-seed flights (half fit, half negatives)")
    ap.add_argument("--episodes", type=int, default=6, help="development flights per fault scenario")
    ap.add_argument("--workers", type=int)
    ap.add_argument("--json", type=Path, help="write the result here")
    args = ap.parse_args(argv)
    res = run(args.nominal, args.episodes, args.workers)
    print(format_table(res))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
