"""Does a candidate design replace the shipped one? Its paired results against the shipped design's.

    python -m wm_monitor.evaluation.paired_adoption \\
        --shipped RESULTS.json --candidate RESULTS.json \\
        --shipped-saved FLIGHTS_SAVED.json --candidate-saved FLIGHTS_SAVED.json [--json OUT]

Both designs must have flown the same suite on the same seeds (checked): the flights are then the
same, and every difference is the detector's. The rule (docs/detection_report.md, fixed in session 17
before the candidate's test flights; the tie as in benchmarks/consistency_offset_selection.py):

- per fault type, ours' flights detected at its larger magnitude (the suite's last scenario of the
  type) are at least the shipped design's, less one;
- per fault type, ours' flights saved (flights_saved, stop in the loop) are at least the shipped
  design's, less one;
- ours has no more false stops in the nominal flights;
- ours' worst-case AUROC margin over fault types, AUROC(ours) - the best baseline's AUROC (every
  baseline the results hold), is higher by more than ``TIE``.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

OURS = "early"
TIE = 0.001


def _load(path: Path) -> Dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(f"paired_adoption: cannot read {path}: {exc}") from None


def check_paired(shipped: Mapping[str, Any], candidate: Mapping[str, Any]) -> None:
    """Refuse results that did not fly the same scenarios on the same seeds."""
    a, b = shipped["metrics"]["scenarios"], candidate["metrics"]["scenarios"]
    if list(a) != list(b):
        raise SystemExit(f"paired_adoption: the two results fly different scenarios: {sorted(set(a) ^ set(b))}")
    for name in a:
        sa, sb = a[name].get("seed_base"), b[name].get("seed_base")
        if sa is None or a[name]["episodes"] != b[name]["episodes"] or sa != sb:
            raise SystemExit(f"paired_adoption: scenario {name} was not flown on the same seeds by both "
                             f"(seed_base {sa}, {sb}; results older than session 18 do not record it)")
    if shipped["info"].get("model") != candidate["info"].get("model"):
        raise SystemExit("paired_adoption: the two results are of different models: "
                         f"{shipped['info'].get('model')} and {candidate['info'].get('model')}")


def worst_margin(results: Mapping[str, Any]) -> Dict[str, Any]:
    """min over fault types of AUROC(ours) - max over baselines of their AUROC, and where it is."""
    margins = {}
    for ft, row in results["metrics"]["fault_types"].items():
        dets = row["detectors"]
        best = max(d["auroc"] for name, d in dets.items() if name != OURS and d.get("auroc") is not None)
        margins[ft] = dets[OURS]["auroc"] - best
    worst = min(margins, key=margins.get)
    return {"margin": margins[worst], "fault_type": worst, "per_type": margins}


def saved_per_type(results: Mapping[str, Any], saved: Mapping[str, Any]) -> Dict[str, int]:
    """Ours' flights saved, summed over each fault type's scenarios (0 where none crashed)."""
    per = {ft: 0 for ft in results["metrics"]["fault_types"]}
    type_of = {name: ft for ft, row in results["metrics"]["fault_types"].items() for name in row["scenarios"]}
    for name, row in saved["summary"]["scenarios"].items():
        if name not in type_of:
            raise SystemExit(f"paired_adoption: flights saved has scenario {name}, which the results do not")
        per[type_of[name]] += int(row["saved"][OURS])
    return per


def verdict(shipped: Mapping[str, Any], candidate: Mapping[str, Any], shipped_saved: Mapping[str, Any],
            candidate_saved: Mapping[str, Any]) -> Dict[str, Any]:
    """The rule of the module docstring, criterion by criterion."""
    check_paired(shipped, candidate)
    for which, res, sv in (("shipped", shipped, shipped_saved), ("candidate", candidate, candidate_saved)):
        if sv["info"].get("model") != res["info"].get("model"):
            raise SystemExit(f"paired_adoption: the {which} flights saved are not of the {which} results' model")
    types = list(shipped["metrics"]["fault_types"])
    rows: List[Dict[str, Any]] = []
    ok_det = ok_saved = True
    sa, sc = saved_per_type(shipped, shipped_saved), saved_per_type(candidate, candidate_saved)
    for ft in types:
        largest = shipped["metrics"]["fault_types"][ft]["largest"]
        da = shipped["metrics"]["scenarios"][largest]["detectors"][OURS]["detected"]
        dc = candidate["metrics"]["scenarios"][largest]["detectors"][OURS]["detected"]
        ok_det &= dc >= da - 1
        ok_saved &= sc[ft] >= sa[ft] - 1
        rows.append({"fault_type": ft, "largest": largest, "detected": [da, dc], "saved": [sa[ft], sc[ft]]})

    def false_stops(res: Mapping[str, Any]) -> int:
        return int(sum(s["detectors"][OURS]["false_alarms"] for s in res["metrics"]["scenarios"].values()
                       if s["fault_type"] == "nominal"))

    fa, fc = false_stops(shipped), false_stops(candidate)
    ma, mc = worst_margin(shipped), worst_margin(candidate)
    criteria = {"detected_at_larger_magnitude": ok_det, "flights_saved": ok_saved,
                "no_more_false_stops": fc <= fa, "higher_worst_margin": mc["margin"] > ma["margin"] + TIE}
    return {"per_type": rows, "false_stops": [fa, fc], "worst_margin": [ma, mc], "criteria": criteria,
            "adopt": all(criteria.values()), "rule": __doc__.split("The rule")[1].strip()}


def format_verdict(v: Mapping[str, Any]) -> str:
    lines = ["| fault type | detected at the larger magnitude (shipped, candidate) | flights saved | AUROC margin |",
             "|---|---|---|---|"]
    for r in v["per_type"]:
        ft = r["fault_type"]
        ma, mc = (m["per_type"][ft] for m in v["worst_margin"])
        lines.append(f"| {ft} | {r['detected'][0]}, {r['detected'][1]} | {r['saved'][0]}, {r['saved'][1]} "
                     f"| {ma:+.3f}, {mc:+.3f} |")
    (ma, mc), (fa, fc) = v["worst_margin"], v["false_stops"]
    lines += ["", f"- false stops in the nominal flights: shipped {fa}, candidate {fc}",
              (f"- worst AUROC margin: shipped {ma['margin']:+.4f} ({ma['fault_type']}), "
               f"candidate {mc['margin']:+.4f} ({mc['fault_type']})")]
    lines += [f"- {name}: {'met' if ok else 'NOT met'}" for name, ok in v["criteria"].items()]
    lines.append(f"- **adopt: {'yes' if v['adopt'] else 'no'}**")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shipped", type=Path, required=True, help="the shipped design's evaluate_detectors JSON")
    ap.add_argument("--candidate", type=Path, required=True, help="the candidate's, on the same suite and seeds")
    ap.add_argument("--shipped-saved", type=Path, required=True, help="the shipped design's flights_saved JSON")
    ap.add_argument("--candidate-saved", type=Path, required=True, help="the candidate's flights_saved JSON")
    ap.add_argument("--json", type=Path, help="write the verdict here")
    args = ap.parse_args(argv)
    v = verdict(_load(args.shipped), _load(args.candidate), _load(args.shipped_saved), _load(args.candidate_saved))
    v["inputs"] = {k: str(getattr(args, k)) for k in ("shipped", "candidate", "shipped_saved", "candidate_saved")}
    print(format_verdict(v))
    if args.json:
        args.json.write_text(json.dumps(v, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
