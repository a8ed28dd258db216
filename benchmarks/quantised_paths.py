"""Where a quantised backend's prediction error comes from: the filter step or the imagination.

    python benchmarks/quantised_paths.py [--model M] [--backends jit_int16 jit_int8 jit_int16_imagination]
        [--seed 942000] [--seconds 15] [--json runs/quantised_paths.json]

One nominal flight on an envelope course, flown by the fp32 reference (numpy). Then, in nominal MADs
of the monitor's normaliser (config/monitor.yaml: per prediction age and monitored variable), the
deviation of each backend's predictions from the reference's:

* imagination: every backend imagines n steps from the reference filter's latents (the same start
  states), so only the rollout's arithmetic differs;
* filter: each backend runs its own filter over the flight's observations and actions, and the
  reference imagines from those latents, so only the filter's arithmetic differs; with the share of
  posterior latents whose class differs from the reference's (and of states with any such flip) and
  the deviation on states with and without a flip.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_bridge.quadcopter import SimConfig  # noqa: E402
from wm_monitor.agent.agent import Agent, load_agent  # noqa: E402
from wm_monitor.common.paths import REPO_ROOT, SHIPPED_MODEL  # noqa: E402
from wm_monitor.common.provenance import write_result  # noqa: E402
from wm_monitor.evaluation.evaluate_agent import fly_episode  # noqa: E402
from wm_monitor.evaluation.headless_flight import monitored_variables  # noqa: E402
from wm_monitor.monitor.params import load_monitor_params  # noqa: E402
from wm_monitor.task.course_envelope import load_course_envelope  # noqa: E402
from wm_monitor.task.flight_env import FlightEnv  # noqa: E402

SEED = 942_000  # no suite, calibration, training or evaluation seed


def filter_latents(agent: Agent, episode: Dict[str, Any]) -> Tuple[torch.Tensor, torch.Tensor]:
    """``agent``'s own filter over the flight's observations, each with the action before it
    (the observation's last_action part, as the flight's filter got it)."""
    cols = agent.layout.slice("last_action")
    filt = agent.new_filter()
    hs, zs = [], []
    for t in range(episode["steps"]):
        obs = episode["obs"][t]
        latent = filt.update(obs, obs[cols] if t else np.zeros(agent.act_dim))
        hs.append(latent.h[0])
        zs.append(latent.z[0])
    return torch.stack(hs), torch.stack(zs)


def deviation(pred: np.ndarray, ref: np.ndarray, mad: np.ndarray) -> np.ndarray:
    """|pred - ref| / MAD, (n, K, m)."""
    return np.abs(pred - ref) / mad[:, None, :]


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(REPO_ROOT / SHIPPED_MODEL))
    ap.add_argument("--backends", nargs="+", default=["jit_fp32", "jit_int16", "jit_int8", "jit_int16_imagination"])
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    ref = load_agent(args.model)
    params = load_monitor_params(str(REPO_ROOT / "config" / "monitor.yaml"))
    idx, names = monitored_variables(ref.layout, params.monitored_groups)
    mad = np.asarray(params.normaliser.scale, dtype=np.float64)  # (n, m)
    n = mad.shape[0]
    env = FlightEnv(SimConfig(), episode_seconds=args.seconds, course_envelope=load_course_envelope())
    try:
        episode = fly_episode(ref, env, args.seed)
    finally:
        env.close()
    k = episode["steps"]
    start = torch.as_tensor(episode["obs"][:k], dtype=torch.float32)
    cfg = ref.cfg

    def imagine(agent: Agent, h: torch.Tensor, z: torch.Tensor) -> np.ndarray:
        return agent.imagine_batch(h, z, n, start_obs=start)[0].numpy()[:, :, idx].astype(np.float64)

    ref_pred = imagine(ref, episode["h"], episode["z"])
    ref_h, ref_z = filter_latents(ref, episode)
    ref_classes = ref_z.numpy().reshape(k, cfg.stoch, cfg.classes).argmax(-1)
    ref_from_filter = imagine(ref, ref_h, ref_z)
    out: Dict[str, Any] = {}
    for backend in args.backends:
        agent = load_agent(args.model, backend=backend)
        d_img = deviation(imagine(agent, episode["h"], episode["z"]), ref_pred, mad)
        h, z = filter_latents(agent, episode)
        d_filt = deviation(imagine(ref, h, z), ref_from_filter, mad)
        flips = z.numpy().reshape(k, cfg.stoch, cfg.classes).argmax(-1) != ref_classes
        flipped = flips.any(1)
        row = {"imagination": {"h1_mean": float(d_img[0].mean()), "mean_by_age": d_img.mean((1, 2)).round(5).tolist(),
                               "h1_state_max_quantiles_50_90_99_max": np.quantile(d_img[0].max(-1), [0.5, 0.9, 0.99, 1.0]).round(5).tolist()},
               "filter": {"h1_mean": float(d_filt[0].mean()), "mean_by_age": d_filt.mean((1, 2)).round(5).tolist(),
                          "latents_flipped": float(flips.mean()), "states_with_a_flip": float(flipped.mean()),
                          "h_max_abs_diff": float((h - ref_h).abs().max()),
                          "h1_mean_states_with_flip": float(d_filt[0][flipped].mean()) if flipped.any() else None,
                          "h1_mean_states_without_flip": float(d_filt[0][~flipped].mean()) if (~flipped).any() else None}}
        out[backend] = row
        f, i = row["filter"], row["imagination"]
        print(f"{backend:24s} imagination from the same latents: h=1 {i['h1_mean']:.4f} MAD (by age 1/4/16: "
              f"{i['mean_by_age'][0]:.4f} / {i['mean_by_age'][3]:.4f} / {i['mean_by_age'][-1]:.4f})")
        print(f"{'':24s} its own filter, the reference imagining: h=1 {f['h1_mean']:.4f} MAD; latents flipped "
              f"{100 * f['latents_flipped']:.2f} % (states {100 * f['states_with_a_flip']:.1f} %), h max |diff| "
              f"{f['h_max_abs_diff']:.3g}; h=1 with / without a flip {f['h1_mean_states_with_flip']} / "
              f"{f['h1_mean_states_without_flip']}", flush=True)
    if args.json:
        write_result(args.json, {"model": args.model, "seed": args.seed, "seconds": args.seconds, "states": k, "n": n,
                                 "monitored": list(names), "backends": out},
                     ["python benchmarks/quantised_paths.py", *(sys.argv[1:] if argv is None else argv)])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
