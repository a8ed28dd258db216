"""How precisely can anything predict this simulator? The noise floor of the n-step predictions.

    python benchmarks/prediction_floor.py [--model M] [--episodes 6] [--seconds 30] [--every 30]
        [--n 16] [--seed-base 940000] [--json runs/prediction_floor.json]

PyFlyt's motor noise (one common-mode throttle gain drawn every physics step, 8 per control step:
``sim_bridge.quadcopter.QuadcopterSim._mean_throttle_gain``) makes the next observations random even
given the vehicle's complete state. The floor of a predictor's error is the error of one that knows
the complete simulator state (pybullet's bodies, the motors' throttles, the rate controller's
integrators) and the exact dynamics. We build that predictor as a *twin* of each flight: for a base
step t, a second simulator replays the flight's own actions from its seed up to t (the same state,
bit for bit: checked below; pybullet's saveState / restoreState is not exact, so it is not used),
then flies k = 1..n steps with the motor noise held at its mean, the same policy choosing the
actions from the twin's own observations (its filter state copied from the flight at t). To first
order in the noise the mean-noise twin is the conditional mean of the future given the state, so
|flight - twin| per variable and horizon is the floor of any model of this simulator (to first
order); a model that sees only the observations cannot do better.

Self-check, on the last base of every flight: the same twin flown with the flight's own noise draws
reproduces the flight's observations t+1..t+n exactly; a mismatch stops the run.

Printed beside it, on the same flights and the same base steps: the model's own errors, as
``evaluate_agent`` scores them (``prediction_errors``: open loop, the actor imagining the actions),
per variable at h = 1, 4 and 16, and the paper's eq. 1 (mean over the n ages) per variable and
averaged over the monitored variables (``eq1_mean``, the figure issue 12's target is stated in).
Flights: nominal, courses and starts drawn from config/course.yaml's envelope by seed (seed base
940000: no suite, calibration, training or evaluation uses it); ``--fixed-course``: its fixed course.
"""
from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_bridge.quadcopter import SimConfig  # noqa: E402
from wm_monitor.agent.agent import Agent, load_agent  # noqa: E402
from wm_monitor.common.paths import REPO_ROOT, SHIPPED_MODEL  # noqa: E402
from wm_monitor.common.provenance import write_result  # noqa: E402
from wm_monitor.evaluation.evaluate_agent import fly_episode, prediction_errors  # noqa: E402
from wm_monitor.task.course_envelope import load_course_envelope  # noqa: E402
from wm_monitor.task.flight_env import FlightEnv  # noqa: E402

HORIZONS = (1, 4, 16)
SEED_BASE = 940_000


class MeanNoise:
    """Stands in for the motors' random generator: every draw is its mean (``loc``).

    PyFlyt 0.29 draws ``rng.normal(*throttle.shape)``, i.e. ``normal(4)`` for a 1-D throttle: the
    4 is the mean, and that is what this returns."""

    def normal(self, loc: float = 0.0, scale: float = 1.0, size: Any = None) -> Any:
        return loc if size is None else np.full(size, loc, dtype=np.float64)


def make_env(seconds: float, envelope: bool = True) -> FlightEnv:
    """Nominal flights on courses drawn from config/course.yaml's envelope (or its fixed course)."""
    return FlightEnv(SimConfig(), episode_seconds=seconds, course_envelope=load_course_envelope() if envelope else None)


def twin(agent: Agent, env: FlightEnv, flight: Dict[str, Any], t: int, n: int, mean_noise: bool) -> np.ndarray:
    """Observations x_{t+1..t+n} (n, O) of the twin: the flight's actions replayed up to t, then n
    steps with the policy acting from the twin's observations (its filter copied at t)."""
    obs = env.reset(seed=flight["seed"])
    for a in flight["actions"][:t]:
        obs = env.step(a)[0]
    if not np.array_equal(obs, flight["obs"][t]):
        raise RuntimeError(f"seed {flight['seed']}: the replay's x_{t} differs from the flight's "
                           f"(max {np.abs(obs - flight['obs'][t]).max():.3g}): the simulator is not deterministic")
    motors = env.sim._drone.motors
    if mean_noise:
        if np.ndim(motors.throttle) != 1:
            raise RuntimeError(f"PyFlyt's throttle has shape {np.shape(motors.throttle)}: MeanNoise assumes 1-D")
        motors.np_random = MeanNoise()
    filt = copy.deepcopy(flight["filters"][t], {id(agent): agent})
    action = flight["actions"][t]  # from the same latent as the flight's: the same action
    out = []
    for k in range(n):
        obs, _, terminated, truncated, _ = env.step(action)
        out.append(obs)
        if k + 1 < n:
            if terminated or truncated:
                raise RuntimeError(f"seed {flight['seed']}: the twin from step {t} ended after {k + 1} steps")
            action = agent.act(filt.update(obs, env.last_action))
    return np.asarray(out, dtype=np.float64)


def given_action_errors(agent: Agent, flight: Dict[str, Any], bases: Sequence[int], n: int,
                        flown: bool) -> np.ndarray:
    """|x̂ - x| (B, n, O) of the model imagining from each base through the training code path
    (``Agent.imagine_reference``), with the flight's own actions a_t..a_{t+n-1} given (``flown``)
    or the actor choosing them (the same path, so the two differ by the actions alone)."""
    import torch

    idx = np.asarray(bases)
    start_obs = torch.as_tensor(flight["obs"][idx], dtype=torch.float32)
    actions = None
    if flown:
        actions = torch.as_tensor(np.stack([np.stack(flight["actions"][t:t + n]) for t in bases], axis=1),
                                  dtype=torch.float32)  # (n, B, A)
    obs, _, _ = agent.imagine_reference(flight["h"][idx], flight["z"][idx], n, start_obs=start_obs, actions=actions)
    truth = flight["obs"][idx[:, None] + np.arange(1, n + 1)[None, :]]  # (B, n, O)
    return np.abs(obs.numpy().transpose(1, 0, 2) - truth)


def summarise(err: np.ndarray, names: Sequence[str], monitored: Sequence[int], n: int) -> Dict[str, Any]:
    """The figures evaluate_agent reports, from errors (B, n, O)."""
    eq1 = err[:, :n].mean(1).mean(0)
    return {"mae": {str(k): dict(zip(names, err[:, k - 1].mean(0).round(6).tolist())) for k in HORIZONS if k <= n},
            "eq1": dict(zip(names, eq1.round(6).tolist())),
            "eq1_mean": float(eq1[list(monitored)].mean())}


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(REPO_ROOT / SHIPPED_MODEL))
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--every", type=int, default=30, help="a base step every this many steps")
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--seed-base", type=int, default=SEED_BASE)
    ap.add_argument("--fixed-course", action="store_true",
                    help="fly config/course.yaml's fixed course instead of drawing from its envelope")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.every < 1 or args.n < 1:
        ap.error("--episodes, --every and --n must be >= 1")
    agent = load_agent(args.model)
    layout = agent.layout
    names, monitored = list(layout.names), list(layout.monitored_indices)
    steps = int(round(args.seconds * SimConfig().control_hz))
    bases = list(range(args.every, steps - args.n + 1, args.every))
    if not bases:
        ap.error(f"no base step: --seconds {args.seconds} is too short for --every {args.every} and --n {args.n}")
    envelope = not args.fixed_course
    env, twin_env = make_env(args.seconds, envelope), make_env(args.seconds + 1.0, envelope)
    floor_errs, model_errs, flights = [], [], []
    variants: Dict[str, List[np.ndarray]] = {"imagined_reference": [], "flown_actions": []}
    start = time.monotonic()
    for i in range(args.episodes):
        seed = args.seed_base + i
        flight = fly_episode(agent, env, seed, keep_filters_at=set(bases))
        if flight["termination"] is not None:
            raise RuntimeError(f"seed {seed}: the nominal flight ended early; the floor needs whole flights")
        rows = []
        for t in bases:
            pred = twin(agent, twin_env, flight, t, args.n, mean_noise=True)
            rows.append(np.abs(pred - flight["obs"][t + 1:t + 1 + args.n]))
        check_t = bases[-1]
        same = twin(agent, twin_env, flight, check_t, args.n, mean_noise=False)
        if not np.array_equal(same, flight["obs"][check_t + 1:check_t + 1 + args.n]):
            raise RuntimeError(f"seed {seed}: the twin with the flight's own noise does not reproduce it from step "
                               f"{check_t} (max {np.abs(same - flight['obs'][check_t + 1:]).max():.3g})")
        floor_errs.append(np.asarray(rows))
        model_errs.append(prediction_errors(agent, flight, args.n)["obs"][bases])  # row b = base step b
        for key in variants:
            variants[key].append(given_action_errors(agent, flight, bases, args.n, flown=key == "flown_actions"))
        flights.append({"seed": seed, "steps": flight["steps"]})
        print(f"seed {seed}: {len(bases)} bases, self-check passed ({time.monotonic() - start:.0f} s)", flush=True)
    env.close()
    twin_env.close()
    floor = summarise(np.concatenate(floor_errs), names, monitored, args.n)
    model = summarise(np.concatenate(model_errs), names, monitored, args.n)
    other = {key: summarise(np.concatenate(v), names, monitored, args.n) for key, v in variants.items()}
    flown = other["flown_actions"]
    print("\nfloor = the twin; model = the world model, the actor imagining the actions (as evaluate_agent);"
          "\nflown = the world model given the flight's own actions")
    print(f"{'variable':20s} " + " ".join(f"{'h=' + str(k) + ' floor / model / flown':>33s}" for k in (1, 16))
          + f" {'eq.1 floor / model / flown':>30s}")
    for j in monitored:
        name = names[j]
        cells = [f"{floor['mae'][str(k)][name]:9.5f} / {model['mae'][str(k)][name]:9.5f} / {flown['mae'][str(k)][name]:9.5f}"
                 for k in (1, 16)]
        print(f"{name:20s} " + " ".join(cells)
              + f" {floor['eq1'][name]:8.5f} / {model['eq1'][name]:8.5f} / {flown['eq1'][name]:8.5f}")
    print(f"\neq. 1 (n = {args.n}), mean over the monitored variables: floor {floor['eq1_mean']:.4f}, "
          f"model {model['eq1_mean']:.4f} (ratio {model['eq1_mean'] / floor['eq1_mean']:.2f}; the training code path: "
          f"{other['imagined_reference']['eq1_mean']:.4f}), model given the flown actions {flown['eq1_mean']:.4f}")
    if args.json:
        write_result(args.json, {
            "model_path": args.model, "course": "fixed" if args.fixed_course else "envelope",
            "episodes": args.episodes, "seconds": args.seconds, "every": args.every, "n": args.n,
            "seed_base": args.seed_base, "bases_per_flight": len(bases), "flights": flights,
            "monitored": [names[j] for j in monitored], "floor": floor, "model": model, **other,
            "wall_s": round(time.monotonic() - start, 1)},
            ["python benchmarks/prediction_floor.py", *(sys.argv[1:] if argv is None else argv)])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
