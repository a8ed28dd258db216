"""The tables of docs/inference_speed.md (onnxruntime section) from the benchmarks' JSON files.

    python benchmarks/inference_speed_tables.py [--bench docs/inference_bench] [--accuracy docs/inference_accuracy_floor.json]

Speed: every ``wm_step_<backend>_run<k>.json`` of ``bench_world_model_step.py`` (thread CPU p50 / p99
of observe, predict, step and the policy step; the step's ratio to the reference workload of the
same run), one row per run, in the order the runs were made. ``--compare DIR``: the same for the
files ``wm_step_<backend>_<label>_run<k>.json`` of a before / after comparison (label: the code
measured), with the policy node alone on its core when the runs have it. Accuracy: the rule F report of
``inference_accuracy_floor.py`` (floor, limits, each backend against truth and the old rule's verdict).
"""
from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any, Dict, List

REPO = Path(__file__).resolve().parent.parent
RUN_FILE = re.compile(r"wm_step_(?P<backend>\w+?)_run(?P<run>\d+)\.json")
LABELLED_RUN_FILE = re.compile(r"wm_step_(?P<backend>numpy|jit_\w+?|ort_\w+?)_(?P<label>s\d+_\w+)_run(?P<run>\d+)\.json")


def _runs(folder: Path, pattern: "re.Pattern[str]") -> List[Any]:
    """(match, result) of every benchmark JSON in ``folder`` whose name matches ``pattern``, in the
    order the runs were made (run number, then file time)."""
    found = []
    for path in folder.glob("wm_step_*_run*.json"):
        m = pattern.fullmatch(path.name)
        if m:
            found.append((int(m["run"]), path.stat().st_mtime, m, json.loads(path.read_text())))
    return [(m, r) for _, _, m, r in sorted(found, key=lambda f: (f[0], f[1]))]


def _cell(cpu: Dict[str, Any], name: str, digits: int) -> str:
    """"p50 / p99" of one part's thread CPU (ms), "-" when the run did not time it."""
    return f"{cpu[name]['p50']:.{digits}f} / {cpu[name]['p99']:.{digits}f}" if name in cpu else "-"


def speed_table(folder: Path) -> List[str]:
    out = ["| run | backend | observe | predict | **step** | step / ref | policy step | policy / ref | ref CPU p50 |",
           "|---|---|---|---|---|---|---|---|---|"]
    for m, r in _runs(folder, RUN_FILE):
        c, ratios = r["cpu_ms"], r["ratios_to_reference_cpu_p50"]
        out.append(f"| {m['run']} | {m['backend']} | {_cell(c, 'observe', 2)} | {_cell(c, 'predict', 2)} | "
                   f"**{_cell(c, 'step', 2)}** | {ratios['step_cpu_p50']:.2f} | {_cell(c, 'policy_step', 2)} | "
                   f"{ratios['policy_cpu_p50']:.2f} | {r['reference']['cpu_p50_ms']:.2f} |")
    return out


def comparison_table(folder: Path) -> List[str]:
    out = ["| run | code | backend | observe | predict | **step** | step / ref | policy step (after the step) | "
           "**policy step alone** | policy alone / ref | ref CPU p50 |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for m, r in _runs(folder, LABELLED_RUN_FILE):
        c, ratios = r["cpu_ms"], r["ratios_to_reference_cpu_p50"]
        alone = f"{ratios['policy_alone_cpu_p50']:.2f}" if "policy_alone_cpu_p50" in ratios else "-"
        out.append(f"| {m['run']} | {m['label']} | {m['backend']} | {_cell(c, 'observe', 3)} | "
                   f"{_cell(c, 'predict', 3)} | **{_cell(c, 'step', 3)}** | {ratios['step_cpu_p50']:.2f} | "
                   f"{_cell(c, 'policy_step', 3)} | **{_cell(c, 'policy_step_alone', 3)}** | {alone} | "
                   f"{r['reference']['cpu_p50_ms']:.2f} |")
    return out


def accuracy_tables(report: Dict[str, Any]) -> List[str]:
    f, lim = report["floor"], report["limits"]
    out = [f"{len(report['flights'])} flights of {report['seconds']:.0f} s ({report['states']} states), seeds "
           f"{', '.join(str(s) for _, s in report['flights'])}; ERROR threshold {report['error_threshold']:.3f}.", "",
           "| | score max / p99 abs delta | action max abs delta | policy-filter latents flipped (states with a flip) | trips (truth, backend) |",
           "|---|---|---|---|---|",
           f"| floor: numpy fp32 vs float64 truth | {f['score_max']:.3g} / {f['score_p99']:.3g} | {f['action_max']:.3g} | "
           f"{100 * f['latent_flip_fraction']:.2f} % ({100 * f['state_with_flip_fraction']:.1f} %) | {fmt_trips(f['trips'])} |",
           f"| rule F limits (max(3 x floor, old limit)) | {lim['score_max']:.3g} / {lim['score_p99']:.3g} | "
           f"{lim['action_max']:.3g} | | |", "",
           "| backend | vs truth: score max / p99 | action max | latents flipped | trips | F1 | F2 | F3 | **rule F** | "
           "old rule (vs fp32 ref): score max / p99, action max | R1 R2 R3 | old verdict |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for b, r in report["backends"].items():
        t, o = r["vs_truth"], r["vs_reference"]
        yn = {True: "yes", False: "no"}
        out.append(f"| {b} | {t['score_max']:.3g} / {t['score_p99']:.3g} | {t['action_max']:.3g} | "
                   f"{100 * t['latent_flip_fraction']:.2f} % | {fmt_trips(t['trips'])} | {yn[r['F1']]} | {yn[r['F2']]} | "
                   f"{yn[r['F3']]} | **{'passes' if r['passes_rule_F'] else 'fails'}** | "
                   f"{o['score_max']:.3g} / {o['score_p99']:.3g}, {o['action_max']:.3g} | "
                   f"{' '.join(yn[r[k]] for k in ('R1', 'R2', 'R3'))} | {'passes' if r['passes_old_rule'] else 'fails'} |")
    if "per_flight" not in f:
        return out
    out += ["", "Per flight (score max abs delta vs truth; action max abs delta vs truth):", "",
            "| flight | floor | " + " | ".join(report["backends"]) + " |",
            "|---|---|" + "---|" * len(report["backends"])]
    for i, (name, seed) in enumerate(report["flights"]):
        cells = [f["per_flight"][i]] + [r["vs_truth"]["per_flight"][i] for r in report["backends"].values()]
        out.append(f"| {name} {seed} | " + " | ".join(
            f"{c['score_max']:.2g}; {c['action_max']:.2g}" for c in cells) + " |")
    return out


def fmt_trips(trips: List[Any]) -> str:
    return ", ".join("none" if t == [None, None] or t == (None, None) else f"{t[0]}/{t[1]}" for t in trips)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", default=str(REPO / "docs" / "inference_bench"))
    ap.add_argument("--accuracy", default=str(REPO / "docs" / "inference_accuracy_floor.json"))
    ap.add_argument("--compare", default="", help="print only the before / after table of this folder")
    args = ap.parse_args()
    if args.compare:
        print("\n".join(comparison_table(Path(args.compare))))
        return 0
    print("\n".join(speed_table(Path(args.bench))))
    if Path(args.accuracy).is_file():
        print()
        print("\n".join(accuracy_tables(json.loads(Path(args.accuracy).read_text()))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
