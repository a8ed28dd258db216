"""Open-loop prediction error with and without anchoring (ModelConfig.anchor_groups), per horizon.

    python benchmarks/anchored_predictions.py --model models/envelope_bc.pt --groups position velocity
    python benchmarks/anchored_predictions.py --model models/envelope_bc.pt --envelope --actor-anchored
    python benchmarks/anchored_predictions.py --model models/envelope_aa.pt --envelope --integrate position:velocity

Flies ``--episodes`` nominal episodes with the model's actor (development seeds 130000.. by default:
no training, validation, evaluation or suite seed), imagines n = 16 steps from every base step as
``evaluate_agent`` does, and prints the mean absolute error per monitored variable at horizons 1, 4
and 16 and the paper's eq. 1 (mean over the monitored variables), once with the anchored groups
shifted by the base step's reconstruction error and once without. ``--groups``: the groups to anchor
(default: the model's own ``anchor_groups``); ``--actor-anchored``: a third variant whose actor reads
the anchored prediction in imagination (``ModelConfig.actor_anchored_input``). ``--integrate
INTEGRAL:RATE``: a variant "integrated", anchored as trained with each INTEGRAL group predicted as
the integral of its RATE group's prediction (``ModelConfig.integrated_groups``, the control period as
its step). ``--cost``: also the thread CPU time of the anchoring
alone (one decoder pass of the base state and the shift) against a whole anchored 16-step
``imagine``, best of 5 x 400 calls (what anchoring adds to the world-model node's step).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Dict, List

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wm_monitor.agent.agent import load_agent  # noqa: E402
from wm_monitor.evaluation.evaluate_agent import fly_episode, prediction_errors  # noqa: E402
from wm_monitor.tools.derive_model import parse_pairs  # noqa: E402

HORIZONS = (1, 4, 16)
N = 16


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--groups", nargs="*", help="groups to anchor (default: the model's anchor_groups)")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed-base", type=int, default=130_000)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--envelope", action="store_true", help="courses drawn from config/course.yaml's envelope")
    ap.add_argument("--actor-anchored", action="store_true",
                    help="also a third variant: anchored, with the actor reading the anchored prediction "
                         "in imagination (ModelConfig.actor_anchored_input), whatever the model was trained with")
    ap.add_argument("--integrate", nargs="+", metavar="INTEGRAL:RATE",
                    help="also a variant with these groups integrated from their rates (e.g. position:velocity)")
    ap.add_argument("--cost", action="store_true", help="also time the anchoring against a whole imagine")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    from sim_bridge.quadcopter import SimConfig
    from wm_monitor.task.course_envelope import load_course_envelope
    from wm_monitor.task.flight_env import FlightEnv

    agent = load_agent(args.model)
    groups = tuple(agent.cfg.anchor_groups if args.groups is None else args.groups)
    env = FlightEnv(SimConfig(), episode_seconds=args.seconds,
                    course_envelope=load_course_envelope() if args.envelope else None)
    layout = agent.layout
    names, monitored = list(layout.names), layout.monitored_indices
    trained_reads = agent.cfg.actor_anchored_input
    variants = {"plain": ((), False), "anchored": (groups, trained_reads)}
    if args.actor_anchored:
        variants["actor_anchored"] = (groups, True)
    try:
        pairs = parse_pairs(args.integrate or [])
    except ValueError as exc:
        ap.error(str(exc))
    if pairs:
        variants["integrated"] = (groups, trained_reads)
    errs: Dict[str, List[np.ndarray]] = {label: [] for label in variants}
    try:
        for i in range(args.episodes):
            agent.set_anchor_groups(groups, trained_reads)  # fly as trained
            agent.set_integrated_groups([])
            episode = fly_episode(agent, env, args.seed_base + i)
            for label, (anchored, reads) in variants.items():
                agent.set_anchor_groups(anchored, reads)
                agent.set_integrated_groups(pairs if label == "integrated" else [], env.dt)
                out = prediction_errors(agent, episode, N)
                if out is not None:
                    errs[label].append(out["obs"])
    finally:
        env.close()
    result: Dict[str, object] = {"model": args.model, "anchored_groups": list(groups),
                                 "integrated_groups": [list(p) for p in pairs], "episodes": args.episodes,
                                 "seed_base": args.seed_base, "envelope": args.envelope}
    print(f"model {args.model}; anchored groups {list(groups)}; {args.episodes} x {args.seconds:g} s episodes "
          f"from seed {args.seed_base}{' (envelope)' if args.envelope else ''}")
    labels = list(variants)
    print("variable".ljust(20) + "".join(f"{'h=' + str(k) + ' ' + labels[0]:>14}"
                                         + "".join(f"{lab:>16}" for lab in labels[1:]) for k in HORIZONS))
    table = {}
    err = {k: np.concatenate(v) for k, v in errs.items()}
    for i in monitored:
        row = [float(err[lab][:, k - 1, i].mean()) for k in HORIZONS for lab in labels]
        table[names[i]] = row
        print(names[i].ljust(20) + "".join(f"{v:14.4f}" if j % len(labels) == 0 else f"{v:16.4f}"
                                           for j, v in enumerate(row)))
    eq1 = {k: float(v.mean(1).mean(0)[monitored].mean()) for k, v in err.items()}
    print(f"eq. 1 (n = {N}, mean over the monitored variables): "
          + ", ".join(f"{lab} {eq1[lab]:.4f}" for lab in labels))
    result.update({"horizons": list(HORIZONS), "variants": labels, "mae_by_horizon_variant": table, "eq1": eq1})
    if args.cost:
        agent.set_anchor_groups(groups, trained_reads)
        result["cost_ms"] = anchoring_cost(agent)
        print("thread CPU per call, best of 5 x 400: " + ", ".join(f"{k} {v:.4f} ms" for k, v in result["cost_ms"].items()))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    return 0


def anchoring_cost(agent, calls: int = 400, repeats: int = 5) -> Dict[str, float]:
    """Thread CPU ms per call of the anchoring alone and of a whole anchored imagine (batch of one)."""
    import time

    latent = agent.new_filter().update(np.zeros(agent.obs_dim, np.float32), np.zeros(agent.act_dim))
    h, z, x = latent.h[0].numpy(), latent.z[0].numpy(), latent.obs[0].numpy()
    blank = np.zeros((N, agent.obs_dim), np.float32)
    work = {"anchoring": lambda: agent._anchored(blank, agent._anchor_shift(h, z, x)),
            "imagine": lambda: agent.imagine(latent, N)}
    out = {}
    for name, call in work.items():
        for _ in range(50):
            call()
        best = float("inf")
        for _ in range(repeats):
            t0 = time.thread_time()
            for _ in range(calls):
                call()
            best = min(best, (time.thread_time() - t0) / calls * 1e3)
        out[name] = best
    return out


if __name__ == "__main__":
    raise SystemExit(main())
