"""Accuracy of the inference backends against float64 truth, judged on the measured float32 noise floor.

    python benchmarks/inference_accuracy_floor.py [--flights 3] [--seconds 20] [--backends ...]
        [--json runs/acc_floor.json]

The rule (rule F, fixed in docs/inference_speed.md before any measurement with it; it replaces the
old R1-R3 of ``inference_accuracy.py``, whose limit R3 was never compared with what float rounding
alone gives):

  Truth     the reference arithmetic (``fast_rollout.InferenceKernel``: the same folded weights, the
            same step order) in float64: every float32 weight array of the reference kernel cast to
            float64; the inputs (the recorded float32 observations and commands) are the same.
  Floor     the deviation of the fp32 numpy reference (the default backend) from truth on the same
            states: what any float32 implementation of this model already has.
  F1        the monitor's smoothed early score, over every judged step of every flight:
            max |b - truth| <= max(K x floor max, 5 % of the ERROR threshold) and
            p99 |b - truth| <= max(K x floor p99, 1 % of the ERROR threshold);
  F2        per flight, the trip outcome (tripped or not) and step equal truth's; on a flight where
            the fp32 reference itself differs from truth, the backend may instead match the
            reference, or trip within the reference's distance (in steps) of truth's step;
  F3        the policy's action (in [-1, 1]), max over states and components:
            max |b - truth| <= max(K x floor max, 0.01);
  K = 3     (the floor is one draw of float32 rounding: another valid summation order flips other
            near-tied argmax latents, and a maximum over a few thousand states is set by one or two
            such events, so an implementation exactly as accurate as float32 allows may land a small
            multiple above the reference's draw; quantised weights perturb each layer 1e2-1e5 times
            more than float32 rounding and are not meant to fit under 3x).

A backend passes if F1, F2 and F3 hold. The absolute parts are the old rule's limits (R1, R3): a
backend also passes where the floor is smaller than those.

Flights (held out: seeds 910000.., never used before by any suite or by the old rule, whose seeds
900000.. were its development data): ``--flights`` nominal (910000 + i) and ``--flights`` with the
paper's push (config/faults/push_paper.yaml; 910100 + i), ``--seconds`` long, flown closed-loop
once by the fp32 reference; truth, the reference and every backend then run the policy's filter +
actor and the world model's filter + 16-step imagination open-loop on exactly those states and
commands, and the monitor (config/monitor.yaml) judges each one's predictions
(``inference_accuracy.replay``).

Also reported, honestly beside rule F: the old rule's verdict (R1-R3 against the fp32 reference)
on these flights, the argmax-latent flips of the filter against truth, and the prediction
difference per horizon step in units of the monitor's nominal spread (MAD).
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from inference_accuracy import ACTION_MAX, SCORE_MAX_FRACTION, SCORE_P99_FRACTION, record, replay  # noqa: E402
from wm_monitor.agent import Agent, load_agent  # noqa: E402
from wm_monitor.agent.fast_rollout import InferenceKernel  # noqa: E402
from wm_monitor.agent.jit_kernel import BACKENDS, REFERENCE_BACKEND  # noqa: E402
from wm_monitor.common.paths import default_model_path  # noqa: E402
from wm_monitor.common.provenance import git_commit  # noqa: E402
from wm_monitor.evaluation.headless_flight import DetectorBank, monitored_variables  # noqa: E402
from wm_monitor.monitor.error_tracker import DecisionConfig  # noqa: E402
from wm_monitor.monitor.params import load_monitor_params  # noqa: E402
from wm_monitor.task.flight_env import FlightEnv  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SEED_BASE = 910000
PUSH_SEED_OFFSET = 100
FLOOR_MULTIPLE = 3.0
P99 = 99
TRUTH = "float64"

Trips = List[Tuple[Optional[int], Optional[int]]]


def _cast_float64(obj: Any) -> None:
    """Cast every float32 array attribute of ``obj`` (and of the layers it holds) to float64, in place."""
    for name, value in list(vars(obj).items()):
        if isinstance(value, np.ndarray) and value.dtype == np.float32:
            setattr(obj, name, value.astype(np.float64))
        elif isinstance(value, list):
            for item in value:
                if hasattr(item, "__dict__"):
                    _cast_float64(item)
        elif hasattr(value, "__dict__") and not isinstance(value, type):
            _cast_float64(value)


def float64_kernel(ref: InferenceKernel) -> InferenceKernel:
    """A copy of the reference kernel computing in float64 (same folded weights, cast)."""
    kernel = copy.deepcopy(ref)
    _cast_float64(kernel)
    return kernel


def truth_agent(model: str) -> Agent:
    """The reference agent whose inference runs on :func:`float64_kernel` (the recurrent state, the
    predictions and the score stay float64; the actions are returned as float32, as every backend's)."""
    agent = load_agent(model, backend=REFERENCE_BACKEND, warm_up=False)
    kernel = float64_kernel(agent.inference())
    agent.inference = lambda: kernel  # type: ignore[method-assign]
    return agent


def deviation(out: Dict[str, Any], base: Dict[str, Any], indices: List[int], mad: np.ndarray
              ) -> Dict[str, np.ndarray]:
    """Per-state differences of one replay ``out`` from ``base`` (same flight)."""
    ok = np.isfinite(base["smoothed"]) & np.isfinite(out["smoothed"])
    return {"score": np.abs(out["smoothed"][ok] - base["smoothed"][ok]),
            "action": np.abs(out["actions"] - base["actions"]).max(-1),
            "pred": np.abs(out["preds"][:, :, indices] - base["preds"][:, :, indices]) / mad[None],
            "flips": out["post_z"] != base["post_z"]}


def summarise(parts: List[Dict[str, np.ndarray]], trips: Trips) -> Dict[str, Any]:
    """Statistics of a backend's deviations over all flights."""
    score = np.concatenate([p["score"] for p in parts])
    action = np.concatenate([p["action"] for p in parts])
    pred = np.concatenate([p["pred"] for p in parts])
    flips = np.concatenate([p["flips"] for p in parts])
    return {"score_max": float(score.max()), "score_p99": float(np.percentile(score, P99)),
            "score_mean": float(score.mean()), "action_max": float(action.max()),
            "action_p99": float(np.percentile(action, P99)), "trips": trips,
            "latent_flip_fraction": float(flips.mean()), "state_with_flip_fraction": float(flips.any(-1).mean()),
            "pred_diff_mad_mean_by_horizon": pred.mean((0, 2)).tolist(),
            "pred_diff_mad_p99_by_horizon": np.percentile(pred, P99, axis=(0, 2)).tolist(),
            "per_flight": [{"score_max": float(p["score"].max()) if p["score"].size else None,
                            "action_max": float(p["action"].max()),
                            "policy_latent_flip_fraction": float(p["flips"].mean())} for p in parts]}


def trips_pass(truth_ref: Trips, truth_b: Trips) -> bool:
    """F2: per flight (truth step, reference step) and (truth step, backend step)."""
    for (t, r), (_, b) in zip(truth_ref, truth_b):
        if b == t:
            continue
        if r == t:
            return False
        if b == r:
            continue
        if b is None or t is None or r is None or abs(b - t) > abs(r - t):
            return False
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(default_model_path()))
    ap.add_argument("--flights", type=int, default=3, help="per scenario (nominal, push_paper)")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seed-base", type=int, default=SEED_BASE,
                    help="first nominal seed (held-out default; another value only to debug the script)")
    ap.add_argument("--backends", nargs="+", default=[b for b in BACKENDS if b != REFERENCE_BACKEND])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    params = load_monitor_params(str(REPO / "config" / "monitor.yaml"))
    decision = DecisionConfig(params.decision.warn_threshold, params.decision.error_threshold,
                              params.decision.persistence_steps)
    threshold = params.decision.error_threshold
    agents: Dict[str, Agent] = {TRUTH: truth_agent(args.model)}
    for b in [REFERENCE_BACKEND] + list(args.backends):
        agents[b] = load_agent(args.model, backend=b)
    ref_agent = agents[REFERENCE_BACKEND]
    layout = ref_agent.layout
    indices, names = monitored_variables(layout, params.monitored_groups)
    # the world-model term alone (no monitor.consistency): the kinematic term does not depend on the
    # backend, and the max() of the two would hide a backend's score differences
    bank = DetectorBank(indices=indices, names=names, attitude_index=layout.slice("attitude").start,
                        tracker_config=params.tracker, normalisers={"early": params.normaliser},
                        detectors=["early"], agent_names=tuple(layout.names))
    mad = np.asarray(params.normaliser.scale)  # (n, m) nominal spread per horizon step and variable
    push = yaml.safe_load((REPO / "config" / "faults" / "push_paper.yaml").read_text())["faults"]
    env = FlightEnv(episode_seconds=args.seconds)
    flights = [("nominal", None, args.seed_base + i) for i in range(args.flights)]
    flights += [("push_paper", push, args.seed_base + PUSH_SEED_OFFSET + i) for i in range(args.flights)]
    judged = [REFERENCE_BACKEND] + list(args.backends)
    vs_truth: Dict[str, List[Dict[str, np.ndarray]]] = {b: [] for b in judged}
    vs_ref: Dict[str, List[Dict[str, np.ndarray]]] = {b: [] for b in args.backends}
    trips_truth: Dict[str, Trips] = {b: [] for b in judged}
    trips_ref: Dict[str, Trips] = {b: [] for b in args.backends}
    states = 0
    try:
        for name, faults, seed in flights:
            steps = record(ref_agent, env, seed, faults)
            states += len(steps)
            truth = replay(agents[TRUTH], env, steps, bank, decision)
            ref = replay(ref_agent, env, steps, bank, decision)
            line = f"{name:10s} seed {seed}: {len(steps)} states, trip truth {truth['trip_step']} ref {ref['trip_step']}"
            for b in judged:
                out = ref if b == REFERENCE_BACKEND else replay(agents[b], env, steps, bank, decision)
                vs_truth[b].append(deviation(out, truth, indices, mad))
                trips_truth[b].append((truth["trip_step"], out["trip_step"]))
                if b != REFERENCE_BACKEND:
                    vs_ref[b].append(deviation(out, ref, indices, mad))
                    trips_ref[b].append((ref["trip_step"], out["trip_step"]))
                    line += f" | {b} {out['trip_step']}"
            print(line, flush=True)
    finally:
        env.close()

    floor = summarise(vs_truth[REFERENCE_BACKEND], trips_truth[REFERENCE_BACKEND])
    limits = {"score_max": max(FLOOR_MULTIPLE * floor["score_max"], SCORE_MAX_FRACTION * threshold),
              "score_p99": max(FLOOR_MULTIPLE * floor["score_p99"], SCORE_P99_FRACTION * threshold),
              "action_max": max(FLOOR_MULTIPLE * floor["action_max"], ACTION_MAX)}
    report: Dict[str, Any] = {"command": " ".join(["python", "benchmarks/inference_accuracy_floor.py", *sys.argv[1:]]),
                              "git_commit": git_commit(), "model": args.model,
                              "rule": "F (docs/inference_speed.md)", "floor_multiple": FLOOR_MULTIPLE,
                              "flights": [(n, s) for n, _, s in flights], "seconds": args.seconds,
                              "states": states, "error_threshold": threshold, "floor": floor,
                              "limits": limits, "backends": {}}
    print(f"floor (fp32 numpy reference vs float64 truth, {states} states): score |d| max {floor['score_max']:.3g} "
          f"p99 {floor['score_p99']:.3g}; action |d| max {floor['action_max']:.3g}; latents flipped "
          f"{100 * floor['latent_flip_fraction']:.2f}% (states with a flip {100 * floor['state_with_flip_fraction']:.1f}%);"
          f" trips truth/ref {floor['trips']}")
    print(f"rule F limits: score max {limits['score_max']:.3g} p99 {limits['score_p99']:.3g}; action max "
          f"{limits['action_max']:.3g}")
    for b in args.backends:
        new = summarise(vs_truth[b], trips_truth[b])
        old = summarise(vs_ref[b], trips_ref[b])
        f1 = new["score_max"] <= limits["score_max"] and new["score_p99"] <= limits["score_p99"]
        f2 = trips_pass(trips_truth[REFERENCE_BACKEND], trips_truth[b])
        f3 = new["action_max"] <= limits["action_max"]
        r1 = old["score_max"] <= SCORE_MAX_FRACTION * threshold and old["score_p99"] <= SCORE_P99_FRACTION * threshold
        r2 = all(a == c for a, c in trips_ref[b])
        r3 = old["action_max"] <= ACTION_MAX
        report["backends"][b] = {
            "vs_truth": new, "F1": bool(f1), "F2": bool(f2), "F3": bool(f3), "passes_rule_F": bool(f1 and f2 and f3),
            "vs_reference": old, "R1": bool(r1), "R2": bool(r2), "R3": bool(r3),
            "passes_old_rule": bool(r1 and r2 and r3)}
        print(f"{b}: vs truth score |d| max {new['score_max']:.3g} p99 {new['score_p99']:.3g} F1 {f1}; trips "
              f"{new['trips']} F2 {f2}; action |d| max {new['action_max']:.3g} F3 {f3}; latents flipped "
              f"{100 * new['latent_flip_fraction']:.2f}% -> {'PASSES' if f1 and f2 and f3 else 'FAILS'} rule F | "
              f"old rule vs reference: score max {old['score_max']:.3g} p99 {old['score_p99']:.3g} R1 {r1}, R2 {r2}, "
              f"action max {old['action_max']:.3g} R3 {r3} -> {'passes' if r1 and r2 and r3 else 'fails'}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1, default=lambda o: None if o is None else int(o)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
