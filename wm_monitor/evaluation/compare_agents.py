"""Paired comparison of models evaluated on the same flights (``evaluate_agent`` JSONs).

    python -m wm_monitor.evaluation.compare_agents A.json B.json [C.json ...] [--key eq1_mean]
        [--json OUT]

The first file is the reference; every file must have flown the same seeds (the same courses,
starts and noise; each model flies its own trajectory from them). For each other model: its
completions and crashes, the key's value (``eq1_mean``: eq. 1 over the monitored variables, the
actor imagining the actions; ``given_eq1_mean``: with the actions flown), and a percentile
interval of (other - reference) from a paired bootstrap over seeds: the same resampled seeds for
both models, each flight's value weighted by its own base steps, so the point estimate is exactly
the difference of the two files' ``eq1_mean``. An interval entirely below 0 means the other model
predicts better on flights like these; one that contains 0 does not separate the two.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from wm_monitor.common.provenance import git_commit

# resamples and seed fixed, so the interval is reproducible; 2 000 put the 2.5 / 97.5 % points on
# 50 draws each
RESAMPLES = 2000
SEED = 0
KEYS = ("eq1_mean", "given_eq1_mean")


def _per_flight(result: dict, key: str, where: str) -> tuple:
    """(seeds, base steps, values) of ``result``'s episodes, ValueError naming ``where`` if absent."""
    episodes = result.get("per_episode") or []
    missing = [ep.get("seed") for ep in episodes if key not in ep or "bases" not in ep]
    if not episodes or missing:
        given = " with --given-actions" if key != "eq1_mean" else ""
        raise ValueError(f"{where}: no per-episode '{key}' (episodes {missing[:5]}...); evaluate_agent "
                         f"writes it per episode{given} (older files lack it)")
    return ([int(ep["seed"]) for ep in episodes], np.array([ep["bases"] for ep in episodes], dtype=np.float64),
            np.array([ep[key] for ep in episodes], dtype=np.float64))


def compare(results: Sequence[dict], names: Sequence[str], key: str = "eq1_mean",
            resamples: int = RESAMPLES, seed: int = SEED, confidence: float = 0.95) -> dict:
    """The comparison of every result against ``results[0]`` (see the module docstring)."""
    if key not in KEYS:
        raise ValueError(f"key must be one of {KEYS}, got {key!r}")
    if len(results) < 2:
        raise ValueError("compare needs a reference and at least one other evaluation")
    ref_seeds, bases, ref = _per_flight(results[0], key, names[0])
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(ref_seeds), size=(resamples, len(ref_seeds)))
    tail = 50.0 * (1.0 - confidence)

    def weighted(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
        return (values[picks] * weights[picks]).sum(1) / weights[picks].sum(1)

    rows: List[Dict[str, object]] = []
    for result, name in zip(results, names):
        seeds, their_bases, values = _per_flight(result, key, name)
        if seeds != ref_seeds:
            raise ValueError(f"{name}: not the seeds of {names[0]}; a paired comparison needs the same "
                             "seeds in the same order")
        row: Dict[str, object] = {
            "name": name, "completed": int(sum(ep["completed"] for ep in result["per_episode"])),
            "crashes": int(sum(ep["termination"] is not None for ep in result["per_episode"])),
            "episodes": len(seeds), key: float((values * their_bases).sum() / their_bases.sum())}
        if name != names[0]:
            diff = weighted(values, their_bases) - weighted(ref, bases)
            row["minus_reference"] = row[key] - rows[0][key]
            row["interval"] = [float(np.percentile(diff, tail)), float(np.percentile(diff, 100.0 - tail))]
        rows.append(row)
    return {"key": key, "reference": names[0], "resamples": resamples, "seed": seed,
            "confidence": confidence, "models": rows}


def format_comparison(out: dict) -> str:
    """A plain-text table of :func:`compare`'s result."""
    key = out["key"]
    lines = [f"{key}, paired bootstrap over seeds ({out['resamples']} resamples, "
             f"{100 * out['confidence']:.0f} % interval of model - {out['reference']})"]
    for row in out["models"]:
        text = (f"{row['name']:<40} {row['completed']}/{row['episodes']} completed, {row['crashes']} crashes, "
                f"{row[key]:.4f}")
        if "interval" in row:
            low, high = row["interval"]
            text += f"   {row['minus_reference']:+.4f} [{low:+.4f}, {high:+.4f}]"
        lines.append(text)
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("evaluations", nargs="+", help="evaluate_agent JSONs; the first is the reference")
    parser.add_argument("--key", default="eq1_mean", choices=KEYS)
    parser.add_argument("--json", help="write the comparison here")
    args = parser.parse_args(argv)
    try:
        results = [json.loads(Path(p).read_text()) for p in args.evaluations]
        out = compare(results, [Path(p).stem for p in args.evaluations], args.key)
    except (OSError, ValueError) as exc:
        print(f"compare_agents: {exc}", file=sys.stderr)
        return 2
    out["evaluations"] = list(args.evaluations)
    out["git_commit"] = git_commit()  # the code that compared ("-dirty": not a committed result)
    print(format_comparison(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
