"""A checkpoint that predicts differently from the same weights (inference options of ModelConfig).

    python -m wm_monitor.tools.derive_model --model models/envelope_aa.pt \\
        --integrate position:velocity --out models/envelope_ai.pt

Copies the weights, layouts and normalisation of ``--model`` unchanged and sets the inference
options given (``--integrate INTEGRAL:RATE ...``: ``ModelConfig.integrated_groups``, with the
control period 1 / ``--control-hz`` as ``integration_dt``). The new file gets its own identity
(``checkpoint.model_id``: a new ``created_utc`` and this commit), so a calibration made for one of
the two is never used for the other; its provenance keeps the parent's and says what was derived
from what (``derived_from``: the parent's path, model id and SHA-256).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from wm_monitor.agent.agent import load_agent
from wm_monitor.agent.checkpoint import CheckpointError, model_id
from wm_monitor.common.provenance import file_sha256, git_commit


def parse_pairs(values: Sequence[str]) -> list:
    """["position:velocity"] -> [("position", "velocity")]; ValueError naming a malformed pair."""
    pairs = []
    for v in values:
        parts = v.split(":")
        if len(parts) != 2 or not all(parts):
            raise ValueError(f"--integrate takes INTEGRAL:RATE group pairs, got {v!r}")
        pairs.append((parts[0], parts[1]))
    return pairs


def derive(model: Path, out: Path, integrate: Sequence[str], control_hz: float) -> Path:
    """Write ``out``: ``model``'s weights with the integrated groups set; returns the path."""
    if out.resolve() == model.resolve():
        raise ValueError(f"--out {out} is the parent model itself: a derived model gets a file of its own")
    if not control_hz > 0:
        raise ValueError(f"--control-hz must be > 0, got {control_hz!r}")
    agent = load_agent(model, warm_up=False, threads=None)
    parent = dict(agent.provenance)
    agent.set_integrated_groups(parse_pairs(integrate), 1.0 / control_hz)  # validates against the layout
    changes = {"integrated_groups": [list(p) for p in agent.cfg.integrated_groups],
               "integration_dt": agent.cfg.integration_dt}
    provenance = {**parent, "git_commit": git_commit(),
                  "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                  "derived_from": {"path": str(model), "model_id": model_id(parent), "sha256": file_sha256(model),
                                   "git_commit": parent.get("git_commit"), "created_utc": parent.get("created_utc"),
                                   "model_config_changes": changes}}
    return agent.save(out, provenance)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, type=Path, help="the parent checkpoint")
    ap.add_argument("--out", required=True, type=Path, help="the derived checkpoint")
    ap.add_argument("--integrate", nargs="+", required=True, metavar="INTEGRAL:RATE",
                    help="groups predicted as the integral of another group's prediction")
    ap.add_argument("--control-hz", type=float, default=None,
                    help="the model's control rate (default: the simulator's, SimConfig.control_hz)")
    args = ap.parse_args(argv)
    if args.control_hz is None:
        from sim_bridge.quadcopter import SimConfig
        args.control_hz = float(SimConfig().control_hz)
    try:
        path = derive(args.model, args.out, args.integrate, args.control_hz)
    except (CheckpointError, ValueError) as exc:
        print(f"derive_model: {exc}", file=sys.stderr)
        return 2
    agent = load_agent(path, warm_up=False, threads=None)
    print(f"wrote {path}: model {model_id(agent.provenance)}, integrated {[list(p) for p in agent.cfg.integrated_groups]}"
          f" at dt {agent.cfg.integration_dt:.6g} s, from {args.model} ({model_id(agent.provenance['derived_from'])})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
