"""``evaluate_agent``: completion rate of the learned policy and world-model accuracy.

    evaluate_agent --model models/envelope_aa.pt --episodes 20 --out runs/eval/envelope_aa.json

Each episode (nominal, no faults, seeds ``seed_base + i``, disjoint from the training and
validation seeds of ``train``) is flown by the learned actor exactly as deployed: the stateful
filter and the deterministic actor. Success: every corner within the reach radius, in order, and no
termination (crash, out of bounds, tilt) over the whole episode.

World-model accuracy on the same episodes, open loop: from every base step t the model imagines
x̂_{t+1..t+n} with the actor choosing the actions (``Agent.imagine_batch``, no observation after t),
and the prediction is compared with what then happened:

    mae[k][var]  = mean_t |x̂_{t+k} - x_{t+k}|                        (horizons k, e.g. 1, 4, 16)
    eq1[var]     = mean_t (1/n) sum_{i=1..n} |x̂_{t+i} - x_{t+i}|     (paper eq. 1 per variable)
    eq1_mean     = mean over the monitored variables of eq1           (the paper's e_obs, averaged)
    eq2_mean     = mean_t (1/n) sum_i |r̂_{t+i} - r_{t+i}|              (paper eq. 2)

Each ``per_episode`` record also has its ``bases`` and ``eq1_mean`` (and ``given_eq1_mean``), so two
models flown on the same seeds compare flight by flight (``python -m
wm_monitor.evaluation.compare_agents``: a paired bootstrap of the difference).
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable, Collection, Dict, List, Mapping, Optional, Sequence

import numpy as np
import torch

from wm_monitor.common.paths import REPO_ROOT, SHIPPED_MODEL
from wm_monitor.common.provenance import git_commit

from wm_monitor.agent.agent import Agent, load_agent

EVAL_SEED_BASE = 100_000  # = train.EVAL_SEED_BASE; kept here too so this command needs no trainer
DEFAULT_HORIZONS = (1, 4, 16)
DEFAULT_N = 16
# starts imagined per batched call: bounds memory, one call per ~30 s of flight
IMAGINE_CHUNK = 1024


def fly_episode(agent: Agent, env: Any, seed: int, keep_filters_at: Collection[int] = ()) -> dict:
    """One deterministic episode; returns observations, rewards, latents, the actions flown and the
    outcome. ``keep_filters_at``: steps t at which to keep a copy of the filter (after folding in
    x_t, before acting), under ``filters`` (a twin of the flight can go on from there)."""
    filt = agent.new_filter()
    obs = env.reset(seed=seed)
    obs_list, rewards, hs, zs, actions = [obs], [0.0], [], [], []
    filters: Dict[int, Any] = {}
    terminated = truncated = False
    info: dict = {"progress": {"corners_reached": 0, "completed_square": False},
                  "termination_reason": None}
    while not (terminated or truncated):
        latent = filt.update(obs, env.last_action)
        hs.append(latent.h[0])
        zs.append(latent.z[0])
        if len(actions) in keep_filters_at:
            filters[len(actions)] = copy.deepcopy(filt, {id(agent): agent})  # the agent is shared, not copied
        actions.append(agent.act(latent))
        obs, reward, terminated, truncated, info = env.step(actions[-1])
        obs_list.append(obs)
        rewards.append(reward)
    prog = info["progress"]
    return {
        "seed": int(seed),
        "obs": np.asarray(obs_list, dtype=np.float64),  # (T + 1, O)
        "reward": np.asarray(rewards, dtype=np.float64),  # (T + 1,), reward[t] on arriving at t
        "h": torch.stack(hs), "z": torch.stack(zs),  # (T, ...) latent at obs 0..T-1
        "actions": actions, "filters": filters,  # a_t (T arrays) as flown; filter copies by step
        "completed": bool(prog["completed_square"]) and not terminated,
        "corners": int(prog["corners_reached"]),
        "termination": info["termination_reason"],
        "steps": len(hs),
    }


def prediction_errors(agent: Agent, episode: dict, n: int, given_actions: bool = False) -> Optional[dict]:
    """Absolute open-loop errors (B, n, O) and reward errors (B, n) for bases t = 0..T-n; with
    ``given_actions`` also ``given``: the errors (B, n, O) of the predictions made with the actions
    flown, a_t..a_{t+n-1}, instead of the actor's imagined ones (``Agent.imagine_reference``)."""
    steps = episode["steps"]
    bases = steps - n + 1  # base t needs x_{t+n}, which exists for t + n <= T
    if bases < 1:
        return None
    obs_err, rew_err, given_err = [], [], []
    flown = np.asarray(episode["actions"], dtype=np.float32)  # (T, A): a_t as flown
    for lo in range(0, bases, IMAGINE_CHUNK):
        hi = min(bases, lo + IMAGINE_CHUNK)
        start_obs = torch.as_tensor(episode["obs"][lo:hi], dtype=torch.float32)
        pred_obs, pred_rew, _ = agent.imagine_batch(episode["h"][lo:hi], episode["z"][lo:hi], n,
                                                    start_obs=start_obs)
        # pred_obs[i-1, k] predicts obs[lo + k + i]
        idx = np.arange(lo, hi)[:, None] + np.arange(1, n + 1)[None, :]  # (K, n)
        truth_obs = episode["obs"][idx]  # (K, n, O)
        truth_rew = episode["reward"][idx]  # (K, n)
        obs_err.append(np.abs(pred_obs.numpy().transpose(1, 0, 2) - truth_obs))
        rew_err.append(np.abs(pred_rew.numpy().T - truth_rew))
        if given_actions:
            taken = torch.from_numpy(flown[idx - 1].transpose(1, 0, 2).copy())  # (n, K, A): a_{t+i-1}
            given_obs, _, _ = agent.imagine_reference(episode["h"][lo:hi], episode["z"][lo:hi], n,
                                                      start_obs=start_obs, actions=taken)
            given_err.append(np.abs(given_obs.numpy().transpose(1, 0, 2) - truth_obs))
    out = {"obs": np.concatenate(obs_err), "reward": np.concatenate(rew_err)}
    if given_actions:
        out["given"] = np.concatenate(given_err)
    return out


def accuracy(err: np.ndarray, layout: Any, horizons: Sequence[int]) -> dict:
    """``mae`` per horizon, ``eq1`` per variable, ``eq1_mean`` (monitored) and ``eq1_group`` of
    absolute errors ``err`` (B, n, O) over all base steps."""
    names = list(layout.names)
    eq1 = err.mean(1).mean(0)  # (O,): eq. 1 per variable, averaged over base steps
    return {"mae": {str(k): dict(zip(names, err[:, k - 1].mean(0).round(6).tolist())) for k in horizons},
            "eq1": dict(zip(names, eq1.round(6).tolist())),
            "eq1_mean": float(eq1[layout.monitored_indices].mean()),
            "eq1_group": {g: float(eq1[layout.slice(g)].mean()) for g in layout.monitored}}


def episode_accuracy(errs: Mapping[str, np.ndarray], monitored: Sequence[int]) -> dict:
    """One episode's ``bases`` and eq. 1 over the monitored variables (``eq1_mean``, and
    ``given_eq1_mean`` with the actions flown when scored): the result's ``eq1_mean`` is their mean
    weighted by ``bases``, so whole episodes can be resampled (``compare_agents``)."""
    def eq1(err: np.ndarray) -> float:
        return float(err.mean(1).mean(0)[list(monitored)].mean())
    out = {"bases": int(errs["obs"].shape[0]), "eq1_mean": eq1(errs["obs"])}
    if "given" in errs:
        out["given_eq1_mean"] = eq1(errs["given"])
    return out


def evaluate(agent: Agent, make_env: Callable[[], Any], episodes: int, seed_base: int,
             horizons: Sequence[int] = DEFAULT_HORIZONS, n: int = DEFAULT_N, given_actions: bool = False) -> dict:
    """Completion rate and world-model accuracy over ``episodes`` seeded episodes (``given_actions``:
    also the accuracy of predictions made with the actions flown, under ``given_actions``)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    bad = [k for k in horizons if not 1 <= k <= n]
    if bad:
        raise ValueError(f"horizons {bad} outside 1..n (n = {n})")
    layout = agent.layout
    names = list(layout.names)
    monitored = layout.monitored_indices
    env = make_env()
    records: List[dict] = []
    obs_errs: List[np.ndarray] = []
    rew_errs: List[np.ndarray] = []
    given_errs: List[np.ndarray] = []
    start = time.monotonic()
    try:
        for i in range(episodes):
            ep = fly_episode(agent, env, seed_base + i)
            records.append({**{k: ep[k] for k in ("seed", "completed", "corners", "termination", "steps")},
                            "course": env.course.config.to_dict()})
            errs = prediction_errors(agent, ep, n, given_actions)
            if errs is not None:
                records[-1].update(episode_accuracy(errs, monitored))
                obs_errs.append(errs["obs"])
                rew_errs.append(errs["reward"])
                if given_actions:
                    given_errs.append(errs["given"])
    finally:
        env.close()
    result: Dict[str, Any] = {
        "episodes": episodes, "seed_base": seed_base, "n": n,
        "completion_rate": float(np.mean([r["completed"] for r in records])),
        "mean_corners": float(np.mean([r["corners"] for r in records])),
        "crash_rate": float(np.mean([r["termination"] is not None for r in records])),
        "per_episode": records,
        "monitored": [names[i] for i in monitored],
    }
    if obs_errs:
        err = np.concatenate(obs_errs)  # (B, n, O) over all bases of all episodes
        rew = np.concatenate(rew_errs)  # (B, n)
        result["bases"] = int(err.shape[0])
        result.update(accuracy(err, layout, horizons))
        result["eq2_mean"] = float(rew.mean())
        if given_errs:
            result["given_actions"] = accuracy(np.concatenate(given_errs), layout, horizons)
    result["wall_s"] = round(time.monotonic() - start, 1)
    return result


def format_report(result: dict) -> str:
    """Human-readable summary of :func:`evaluate`'s result."""
    lines = [f"completion rate {result['completion_rate']:.3f} over {result['episodes']} episodes "
             f"(seeds {result['seed_base']}..{result['seed_base'] + result['episodes'] - 1}); "
             f"mean corners {result['mean_corners']:.1f}; crash rate {result['crash_rate']:.3f}"]
    if "mae" in result:
        monitored = result["monitored"]
        head = "variable".ljust(20) + "".join(f"MAE h={k}".rjust(11) for k in result["mae"]) \
            + "eq1 n={}".format(result["n"]).rjust(11)
        lines.append(head)
        for name in monitored:
            lines.append(name.ljust(20) + "".join(f"{result['mae'][k][name]:11.4f}"
                                                  for k in result["mae"])
                         + f"{result['eq1'][name]:11.4f}")
        lines.append("eq1 by group: " + ", ".join(f"{g} {v:.4f}"
                                                  for g, v in result["eq1_group"].items()))
        lines.append(f"eq1 mean over monitored variables: {result['eq1_mean']:.4f}   "
                     f"eq2 (reward) mean: {result['eq2_mean']:.4f}   ({result['bases']} base steps)")
    if "given_actions" in result:
        given = result["given_actions"]
        lines.append(f"given the actions flown: eq1 mean {given['eq1_mean']:.4f}; by group: "
                     + ", ".join(f"{g} {v:.4f}" for g, v in given["eq1_group"].items()))
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Console script ``evaluate_agent``."""
    parser = argparse.ArgumentParser(description="Evaluate a trained agent on nominal episodes.")
    parser.add_argument("--model", default=str(REPO_ROOT / SHIPPED_MODEL))
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed-base", type=int, default=EVAL_SEED_BASE,
                        help="first episode seed (held out: train uses 1000.., 50000..)")
    parser.add_argument("--episode-seconds", type=float, default=60.0)
    parser.add_argument("--horizons", type=int, nargs="+", default=list(DEFAULT_HORIZONS))
    parser.add_argument("--n", type=int, default=DEFAULT_N, help="eq. 1 horizon")
    parser.add_argument("--vehicle-file", default="",
                        help="airframe flown: a vehicle file or a shipped name (quad_600g); default: PyFlyt's "
                             "cf2x. Evaluate on the airframe the model was trained on (README 'Your airframe')")
    parser.add_argument("--envelope", action="store_true",
                        help="draw each episode's course and start from config/course.yaml's envelope (by its "
                             "seed) instead of flying the fixed course")
    parser.add_argument("--outside", choices=["altitude", "side"],
                        help="with --envelope: the same draws on courses just outside the envelope (0.5 m above "
                             "its top altitude, or a side twice its largest): unfamiliar by definition")
    parser.add_argument("--given-actions", action="store_true",
                        help="also score the predictions made with the actions flown instead of the actor's "
                             "imagined ones (the dynamics alone; under 'given_actions')")
    parser.add_argument("--out", help="write the JSON result here")
    args = parser.parse_args(argv)
    if args.outside and not args.envelope:
        parser.error("--outside needs --envelope (it moves the envelope's draws outside it)")
    from sim_bridge.airframe import airframe_id, airframe_mismatch, trained_airframe
    from sim_bridge.quadcopter import SimConfig
    from wm_monitor.task.flight_env import FlightEnv

    agent = load_agent(args.model)
    flown = airframe_id(args.vehicle_file)  # a bad vehicle file fails here, naming the key
    mismatch = airframe_mismatch(trained_airframe(agent.provenance), flown)
    if mismatch:
        print(f"evaluate_agent: WARNING: {mismatch}", flush=True)
    envelope = None
    if args.envelope:
        from wm_monitor.task.course_envelope import load_course_envelope, outside_envelope

        envelope = load_course_envelope()
        if args.outside:
            inside, envelope = envelope, outside_envelope(envelope, args.outside)
    result = evaluate(agent, lambda: FlightEnv(SimConfig(vehicle_file=args.vehicle_file),
                                               episode_seconds=args.episode_seconds, course_envelope=envelope),
                      args.episodes, args.seed_base, args.horizons, args.n, args.given_actions)
    result["model"] = str(args.model)
    result["airframe"] = flown
    result["course_envelope"] = bool(args.envelope)
    result["outside"] = args.outside
    if args.outside:  # what puts each flown course outside the envelope (never empty: tested)
        from wm_monitor.task.course import CourseConfig

        for rec in result["per_episode"]:
            rec["outside_because"] = inside.outside(CourseConfig.from_dict(rec["course"]))
    result["model_provenance"] = agent.provenance
    result["git_commit"] = git_commit()  # the code that flew and scored ("-dirty": not a committed result)
    result["command"] = " ".join(["evaluate_agent"] + list(sys.argv[1:] if argv is None else argv))
    print(format_report(result))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2, default=str), encoding="utf-8")
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
