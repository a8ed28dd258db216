"""Accuracy of the inference backends against the fp32 numpy reference on held-out flights.

    python benchmarks/inference_accuracy.py [--flights 3] [--seconds 20] [--json runs/acc.json]

The rule a backend must pass (fixed in docs/inference_speed.md before any measurement):

  R1  the monitor's smoothed early score, per judged step: max |delta| <= 5 % and p99 |delta| <= 1 %
      of the calibrated ERROR threshold (config/monitor.yaml);
  R2  the trip step identical on every flight (none on nominal flights, the same on fault flights);
  R3  the policy's action (in [-1, 1]) max |delta| <= 0.01.

Flights: seeds 900000.. (no suite uses them), ``--flights`` nominal and ``--flights`` with the
paper's push (config/faults/push_paper.yaml, at 8 s), flown closed-loop once by the reference
(policy + world model + monitor on the numpy backend). Each backend then runs the policy's filter
+ actor and the world model's filter + 16-step imagination on exactly those states and commands
(open loop, so that the comparison is of the inference, not of a diverged flight), and the monitor
(config/monitor.yaml) judges its predictions. Also reported: how often the posterior argmax latents
of the filter differ from the reference (per latent and per state), and the prediction difference
per horizon step in units of the monitor's nominal spread (MAD).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim_bridge.faults import FaultSchedule  # noqa: E402
from wm_monitor.agent import load_agent  # noqa: E402
from wm_monitor.agent.jit_kernel import BACKENDS, REFERENCE_BACKEND  # noqa: E402
from wm_monitor.common.paths import default_model_path  # noqa: E402
from wm_monitor.evaluation.headless_flight import DetectorBank, monitored_variables  # noqa: E402
from wm_monitor.monitor.baselines import StepInput  # noqa: E402
from wm_monitor.monitor.error_tracker import DecisionConfig  # noqa: E402
from wm_monitor.monitor.params import load_monitor_params  # noqa: E402
from wm_monitor.runtime.policy import PolicyRuntime  # noqa: E402
from wm_monitor.runtime.world_model import WorldModelRuntime  # noqa: E402
from wm_monitor.task.flight_env import FlightEnv  # noqa: E402
from wm_monitor.task.sensed_state import readings_from_vehicle, sensed_state  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SEED_BASE = 900000
SCORE_MAX_FRACTION = 0.05
SCORE_P99_FRACTION = 0.01
ACTION_MAX = 0.01


def record(agent: Any, env: FlightEnv, seed: int, faults: Any) -> List[Dict[str, Any]]:
    """Fly once with ``agent`` (closed loop); per state: readings, sensed state, command."""
    env.sim.faults = FaultSchedule.from_config(faults)
    env.reset(seed=seed)
    policy = PolicyRuntime(agent, env.course.config)
    gravity = env.sim_config.gravity
    steps: List[Dict[str, Any]] = []
    while True:
        odom, imu = readings_from_vehicle(env.state)
        sensed = sensed_state(odom, imu, gravity, float(env.state.time))
        stamp = int(round(len(steps) * 1e9 / env.sim_config.control_hz))
        step = policy.step(stamp, sensed.position, sensed.orientation,
                           lambda a, c, s=sensed: env.layout.build(s, a, c))
        steps.append({"stamp": stamp, "odom": odom, "imu": imu, "sensed": sensed, "command": step.command,
                      "obs": np.asarray(step.obs, np.float64),
                      "reward": None if step.task.first else float(step.task.reward)})
        _, _, term, trunc, _ = env.step_command(step.command)
        if term or trunc:
            return steps


def replay(agent: Any, env: FlightEnv, steps: List[Dict[str, Any]], bank: DetectorBank,
           decision: DecisionConfig) -> Dict[str, Any]:
    """The policy's and world model's inference of ``agent`` on the recorded states; the monitor."""
    policy = PolicyRuntime(agent, env.course.config)
    wm = WorldModelRuntime(agent, env.course.config, horizon=bank.tracker_config.horizon)
    bank.reset(decision)
    det = bank.early
    actions, preds, post_z, smoothed = [], [], [], []
    for s, st in enumerate(steps):
        sensed = st["sensed"]

        def observe(a, c, sensed=sensed):
            return env.layout.build(sensed, a, c)

        pstep = policy.step(st["stamp"], sensed.position, sensed.orientation, observe)
        actions.append(pstep.action)
        post_z.append(pstep.latent.z[0].numpy().reshape(agent.cfg.stoch, agent.cfg.classes).argmax(-1))
        wm.observe(st["stamp"], sensed.position, sensed.orientation, observe)
        wm.add_command(st["stamp"], st["command"])
        pred = wm.predict()
        preds.append(pred.obs.astype(np.float64))
        inp = StepInput(step=s, obs=st["obs"], action=None, reward=st["reward"], obs_pred=preds[-1],
                        reward_pred=pred.reward.astype(np.float64), odometry=st["odom"], imu=st["imu"])
        smoothed.append(det.update(inp))
    verdict = det.runtime.decision.poll(float(steps[-1]["sensed"].time))
    return {"actions": np.asarray(actions), "preds": np.asarray(preds), "post_z": np.asarray(post_z),
            "smoothed": np.asarray(smoothed), "trip_step": verdict.trip_step if verdict.tripped else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(default_model_path()))
    ap.add_argument("--flights", type=int, default=3, help="per scenario (nominal, push_paper)")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--backends", nargs="+", default=[b for b in BACKENDS if b != REFERENCE_BACKEND])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    params = load_monitor_params(str(REPO / "config" / "monitor.yaml"))
    decision = DecisionConfig(params.decision.warn_threshold, params.decision.error_threshold,
                              params.decision.persistence_steps)
    threshold = params.decision.error_threshold
    agents = {b: load_agent(args.model, backend=b) for b in [REFERENCE_BACKEND] + list(args.backends)}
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
    flights = [("nominal", None, SEED_BASE + i) for i in range(args.flights)]
    flights += [("push_paper", push, SEED_BASE + 100 + i) for i in range(args.flights)]
    per: Dict[str, Dict[str, List[Any]]] = {b: {"score": [], "action": [], "pred": [], "flip_latent": [],
                                                "flip_state": [], "trips": []} for b in args.backends}
    try:
        for name, faults, seed in flights:
            steps = record(ref_agent, env, seed, faults)
            ref = replay(ref_agent, env, steps, bank, decision)
            line = f"{name:10s} seed {seed}: {len(steps)} states, reference trip {ref['trip_step']}"
            for b in args.backends:
                out = replay(agents[b], env, steps, bank, decision)
                ok = np.isfinite(ref["smoothed"]) & np.isfinite(out["smoothed"])
                d = per[b]
                d["score"].append(np.abs(out["smoothed"][ok] - ref["smoothed"][ok]))
                d["action"].append(np.abs(out["actions"] - ref["actions"]).max())
                diff = np.abs(out["preds"][:, :, indices] - ref["preds"][:, :, indices]) / mad[None]
                d["pred"].append(diff)
                flips = out["post_z"] != ref["post_z"]
                d["flip_latent"].append(flips.mean())
                d["flip_state"].append(flips.any(-1).mean())
                d["trips"].append((ref["trip_step"], out["trip_step"]))
                line += f" | {b} trip {out['trip_step']}"
            print(line, flush=True)
    finally:
        env.close()

    report: Dict[str, Any] = {"flights": [(n, s) for n, _, s in flights], "seconds": args.seconds,
                              "error_threshold": threshold, "backends": {}}
    for b in args.backends:
        d = per[b]
        score = np.concatenate(d["score"])
        pred = np.concatenate(d["pred"])  # (states, n, m)
        r1 = bool(score.max() <= SCORE_MAX_FRACTION * threshold and
                  np.percentile(score, 99) <= SCORE_P99_FRACTION * threshold)
        r2 = all(a == c for a, c in d["trips"])
        action = float(max(d["action"]))
        r3 = action <= ACTION_MAX
        res = {"score_abs_diff_max": float(score.max()), "score_abs_diff_p99": float(np.percentile(score, 99)),
               "score_abs_diff_mean": float(score.mean()), "trips": d["trips"], "action_abs_diff_max": action,
               "latent_flip_fraction": float(np.mean(d["flip_latent"])),
               "state_with_flip_fraction": float(np.mean(d["flip_state"])),
               "pred_diff_mad_mean_by_horizon": pred.mean((0, 2)).tolist(),
               "pred_diff_mad_p99_by_horizon": np.percentile(pred, 99, axis=(0, 2)).tolist(),
               "R1": r1, "R2": r2, "R3": r3, "passes": r1 and r2 and r3}
        report["backends"][b] = res
        print(f"{b}: score |d| max {res['score_abs_diff_max']:.3g} p99 {res['score_abs_diff_p99']:.3g} "
              f"(limits {SCORE_MAX_FRACTION * threshold:.3g} / {SCORE_P99_FRACTION * threshold:.3g}) R1 {r1}; "
              f"trips {'same' if r2 else 'DIFFER'} R2 {r2}; action |d| max {action:.3g} R3 {r3}; "
              f"filter latents flipped {100 * res['latent_flip_fraction']:.2f}% "
              f"(states with a flip {100 * res['state_with_flip_fraction']:.1f}%); prediction |d|/MAD mean "
              f"h1 {res['pred_diff_mad_mean_by_horizon'][0]:.3g} h16 {res['pred_diff_mad_mean_by_horizon'][-1]:.3g}, "
              f"p99 h1 {res['pred_diff_mad_p99_by_horizon'][0]:.3g} h16 {res['pred_diff_mad_p99_by_horizon'][-1]:.3g}"
              f" -> {'PASSES' if res['passes'] else 'FAILS'} the rule")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1, default=lambda o: None if o is None else int(o)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
