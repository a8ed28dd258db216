"""How close a stored run's nominal flights came to each detector's stop, and whether the
calibration's tail model foresaw it.

    python -m wm_monitor.evaluation.nominal_margin STORE [STORE ...] --suite config/detection_suite_long.yaml \\
        [--monitor-config F] [--calibration F] [--json OUT] [--md OUT]

Reads the nominal flights that ``evaluate_detectors --checkpoint-dir STORE`` kept: one run, or the
parts of one run (every store must hold the same fingerprint, i.e. commit and input files, and no
flight twice). The thresholds are the ones the benchmark scores with (``load_decisions``: the same
files and checks), and the stores must have been flown with those very files (sha256), since the
stored scores depend on their normaliser. Per detector:

* each nominal flight's persistent peak: the largest threshold it would still stop at (score above
  it for the decision's persistence, :func:`persistent_peak`), so a flight stops exactly when its peak
  is above ERROR; their quantiles, and the largest with its seed and time;
* the margin: ERROR over the largest peak (above 1: no nominal flight came within it);
* the tail check, where the calibration fitted an exponential tail to its own flights' peaks: at
  levels u, u + beta, u + 2 beta, ... up to ERROR, the flights over the level against the count the
  fit predicted for these hours, with the observed count's 95 % Poisson interval.

Fresh flights test the fit the calibration extrapolated from: its 0.025 / h budget is ~0.5 flights
in 20 h, below what 20 h can count, but the levels between u and ERROR hold tens of flights each.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.evaluation.detection_benchmark import LABELS, REPORTED, SCORE_OF, load_decisions, run_inputs
from wm_monitor.evaluation.detection_suite import LONG_SUITE, DetectorCalibration, SuiteError, jsonable, load_suite
from wm_monitor.evaluation.flight_store import read_store
from wm_monitor.monitor.calibration import (TailFit, persistent_peak, persistent_peak_step, poisson_lower_bound,
                                            poisson_upper_bound)
from wm_monitor.monitor.error_tracker import DecisionConfig

QUANTILES = (0.5, 0.9, 0.99)
CONFIDENCE = 0.95
EARLY_PEAK_S = (1.0, 5.0)
"""Counted: flights whose peak came in the first this many seconds (the take-off)."""
TOP_PEAKS = 5
MAX_TAIL_LEVELS = 10
"""Levels u + j beta checked below ERROR: the tenth predicts e^-9 of the flights over u (none, in 20 h)."""
SECONDS_PER_HOUR = 3600.0


@dataclass(frozen=True)
class NominalFlight:
    """What the margin needs of one stored nominal flight."""

    seed: int
    time: np.ndarray                # (T,) s
    scores: Mapping[str, np.ndarray]  # score name -> (T,), NaN where not judged


def load_nominal_flights(stores: Sequence[Path], nominal_keys: Sequence[str],
                         input_digests: Mapping[str, str]) -> Tuple[Dict[str, Any], List[NominalFlight]]:
    """(the run's fingerprint, its nominal flights by seed) from ``stores``, which must be one run's
    parts: the same fingerprint, no flight in two stores, and flown with the input files whose sha256
    ``input_digests`` gives (name -> digest, the names a store's fingerprint uses). ValueError names
    the store and what differs."""
    if not stores:
        raise ValueError("no flight store given")
    first: Optional[Dict[str, Any]] = None
    owner: Dict[Tuple[str, int], Path] = {}
    out: List[NominalFlight] = []
    for root in stores:
        manifest, flights = read_store(root)
        fp = manifest.get("fingerprint", {})
        if first is None:
            first = fp
            for name, digest in input_digests.items():
                if fp.get(name) != digest:
                    raise ValueError(f"{root} was flown with another {name} (sha256 {str(fp.get(name))[:12]}, the file "
                                     f"given has {digest[:12]}): its stored scores are not this calibration's")
        elif fp != first:
            differs = sorted(k for k in set(fp) | set(first) if fp.get(k) != first.get(k))
            raise ValueError(f"{root} holds another run than {stores[0]} (differs in {', '.join(differs)})")
        for f in flights.values():
            flight = (str(f["key"]), int(f["index"]))  # a part's store numbers its own slice from 0
            if flight in owner:
                raise ValueError(f"{flight[0]} flight {flight[1]} is in both {owner[flight]} and {root}: "
                                 "a flight counted twice")
            owner[flight] = root
            if f["key"] in nominal_keys:
                out.append(NominalFlight(int(f["seed"]), np.asarray(f["time"], np.float64),
                                         {n: np.asarray(v, np.float64) for n, v in f["scores"].items()}))
    return dict(first or {}), sorted(out, key=lambda f: f.seed)


def tail_levels(tail: TailFit, error_threshold: float) -> List[float]:
    """u, u + beta, u + 2 beta, ... below ``error_threshold`` (at most ``MAX_TAIL_LEVELS``: each step
    divides the predicted count by e), then ``error_threshold`` itself."""
    if not error_threshold > tail.u:
        return [error_threshold]
    steps = min(int(math.floor((error_threshold - tail.u) / tail.beta)), MAX_TAIL_LEVELS - 1)
    levels = [tail.u + j * tail.beta for j in range(steps + 1) if tail.u + j * tail.beta < error_threshold]
    return levels + [error_threshold]


def detector_margin(flights: Sequence[NominalFlight], score_name: str, decision: DecisionConfig,
                    tail: Optional[TailFit]) -> Dict[str, Any]:
    """Peaks, margin and tail check of one detector on ``flights`` (see the module docstring)."""
    k = decision.persistence_steps
    peaks = np.array([persistent_peak(f.scores[score_name], k) for f in flights], np.float64)
    hours = sum(float(f.time[-1]) for f in flights) / SECONDS_PER_HOUR
    error = float(decision.error_threshold)
    finite = np.isfinite(peaks)
    row: Dict[str, Any] = {"flights": len(flights), "hours": hours, "error_threshold": error,
                           "persistence_steps": k, "judged_flights": int(finite.sum()),
                           "flights_over_error": int((peaks > error).sum())}
    if not finite.any():
        return row
    # when in its flight each peak came: a thin margin at take-off asks for another remedy than one in cruise
    steps = [persistent_peak_step(f.scores[score_name], k) for f in flights]
    top = int(np.nanargmax(np.where(finite, peaks, -np.inf)))
    step = steps[top]
    peak_times = np.array([f.time[s] for f, s in zip(flights, steps) if s is not None], np.float64)
    row.update({"peak_quantiles": {str(q): float(np.quantile(peaks[finite], q)) for q in QUANTILES},
                "peak_max": float(peaks[top]), "peak_max_seed": flights[top].seed,
                "peak_max_time_s": float(flights[top].time[step]) if step is not None else None,
                "margin": error / float(peaks[top]) if peaks[top] > 0 else math.inf,
                "peak_time_median_s": float(np.median(peak_times)),
                "peaks_in_first_s": {str(t): int((peak_times < t).sum()) for t in EARLY_PEAK_S},
                # the largest peaks, for a look at their flights
                "top_peaks": [{"seed": flights[i].seed, "peak": float(peaks[i]),
                               "time_s": float(flights[i].time[steps[i]]) if steps[i] is not None else None}
                              for i in np.argsort(np.where(finite, -peaks, np.inf))[:TOP_PEAKS]]})
    if tail is not None:
        levels = []
        side = 1.0 - (1.0 - CONFIDENCE) / 2.0  # each one-sided bound of the two-sided interval
        for level in tail_levels(tail, error):
            n = int((peaks > level).sum())
            levels.append({"level": level, "observed": n,
                           "observed_interval": [poisson_lower_bound(n, side), poisson_upper_bound(n, side)],
                           "predicted": tail.rate_per_hour(level) * hours})
        row["tail"] = {"u": tail.u, "beta": tail.beta, "calibration_hours": tail.hours,
                       "calibration_flights_over_u": tail.n_over, "levels": levels}
    return row


def tail_of(det_cal: DetectorCalibration, detector: str) -> Optional[TailFit]:
    """The exponential tail the calibration fitted for ``detector``; None where it fitted none, or where
    the threshold was not set from it (a shipped limit, such as PX4's: ``evidence.calibrated`` false)."""
    thresholds = det_cal.detectors.get(detector)
    if thresholds is None or thresholds.evidence.get("calibrated", True) is False:
        return None
    fit = thresholds.evidence.get("tail_fit") or None
    if fit is None:
        return None
    return TailFit(u=float(fit["u"]), beta=float(fit["beta"]), n_over=int(fit["n_over"]), hours=float(fit["hours"]))


def to_markdown(result: Mapping[str, Any]) -> str:
    """The margin table and, per detector with a tail fit, the tail check."""
    L = [f"{result['flights']} nominal flights ({result['hours']:.2f} h) from {len(result['stores'])} store(s), "
         f"flown at {str(result['git_commit'])[:12]}; read by `{result['command']}` at {result['analysis_commit']}", "",
         "| detector | ERROR | median peak | p99 peak | largest peak (seed, t) | ERROR / largest | flights over ERROR | "
         + " | ".join(f"peaks in the first {t:g} s" for t in EARLY_PEAK_S) + " |",
         "|---|---|---|---|---|---|---|" + "---|" * len(EARLY_PEAK_S)]
    for d, row in result["detectors"].items():
        if "peak_max" not in row:
            L.append(f"| {LABELS[d]} | {row['error_threshold']:.4g} | – | – | – | – | {row['flights_over_error']} |"
                     + " – |" * len(EARLY_PEAK_S))
            continue
        q = row["peak_quantiles"]
        t = row["peak_max_time_s"]
        L.append(f"| {LABELS[d]} | {row['error_threshold']:.4g} | {q['0.5']:.4g} | {q['0.99']:.4g} | "
                 f"{row['peak_max']:.4g} ({row['peak_max_seed']}, {t:.2f} s) | {row['margin']:.2f} | "
                 f"{row['flights_over_error']} | "
                 + " | ".join(f"{row['peaks_in_first_s'][str(t)]}" for t in EARLY_PEAK_S) + " |")
    for d, row in result["detectors"].items():
        if "tail" not in row:
            continue
        tl = row["tail"]
        L += ["", f"{LABELS[d]}: the calibration's tail (u {tl['u']:.4g}, beta {tl['beta']:.4g}, "
              f"{tl['calibration_flights_over_u']} flights over u in {tl['calibration_hours']:.2f} h) against these flights",
              "", "| level | flights over it | 95 % interval | the tail predicted |", "|---|---|---|---|"]
        for lv in tl["levels"]:
            lo, hi = lv["observed_interval"]
            L.append(f"| {lv['level']:.4g} | {lv['observed']} | {lo:.1f}-{hi:.1f} | {lv['predicted']:.1f} |")
    return "\n".join(L) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    from wm_monitor.common.provenance import file_sha256, git_commit

    ap = argparse.ArgumentParser(prog="nominal_margin", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stores", type=Path, nargs="+", metavar="STORE", help="--checkpoint-dir folders of one run")
    ap.add_argument("--suite", default=LONG_SUITE, help="the suite the run flew (its nominal scenarios)")
    ap.add_argument("--monitor-config", default=None, help="ours' calibration (default: the suite's)")
    ap.add_argument("--calibration", default=None, help="the baselines' calibration (default: the suite's)")
    ap.add_argument("--json", type=Path, default=None, help="also write the result here")
    ap.add_argument("--md", type=Path, default=None, help="also write the Markdown tables here")
    args = ap.parse_args(argv)
    try:
        suite = load_suite(args.suite)
        _, det_cal, decisions = load_decisions(suite, args.monitor_config, args.calibration)
        inputs = run_inputs(suite, None, args.monitor_config, args.calibration)  # what the store was fingerprinted by
        fingerprint, flights = load_nominal_flights(args.stores, [s.name for s in suite.nominal],
                                                    {k: file_sha256(p) for k, p in inputs.items()})
    except (SuiteError, ValueError) as exc:
        ap.error(str(exc))
    if not flights:
        ap.error("the stores hold no nominal flight")
    result: Dict[str, Any] = {
        "command": " ".join(["python -m wm_monitor.evaluation.nominal_margin"] + list(sys.argv[1:] if argv is None else argv)),
        "analysis_commit": git_commit(),  # this code's; git_commit: the code that flew the flights
        "stores": [str(s) for s in args.stores], "git_commit": fingerprint.get("git_commit"),
        "flights": len(flights), "hours": sum(float(f.time[-1]) for f in flights) / SECONDS_PER_HOUR,
        "detectors": {d: detector_margin(flights, SCORE_OF[d], decisions[d], tail_of(det_cal, d))
                      for d in REPORTED if d in decisions}}
    md = to_markdown(result)
    print(md, end="")
    for path, text in ((args.json, json.dumps(jsonable(result), indent=1) + "\n"), (args.md, md)):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
