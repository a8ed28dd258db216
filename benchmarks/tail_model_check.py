"""Does the calibration's tail model predict the false-trip rate of flights it has not seen?

    python benchmarks/tail_model_check.py runs/calibration_10h.json [--detector early] [--sizes 120 300]

Reads the per-flight persistent peaks that ``calibrate --summary-out`` lists (calibration flights in
seed order, then the held-out ones; a flight trips at threshold θ exactly when its peak exceeds θ).
For each size N it calibrates on the first N calibration flights by calibrate's rule
(``calibration.error_threshold_rule``: the lowest peak at which the empirical rate meets the target,
raised to the exponential tail's threshold where that is higher), then counts how many of
every other flight (the rest of the calibration flights and the held-out ones) would trip there:
their rate per hour with its 95 % Poisson interval, beside the rate the tail fit predicted. The
normaliser is the one the whole calibration fitted (a nuisance here: the question is the tail).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Dict, List, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wm_monitor.monitor.calibration import (CalibrationConfig, error_threshold_rule,  # noqa: E402
                                            poisson_lower_bound, poisson_upper_bound)


def calibrate_on_peaks(peaks: Sequence[float], hours: float, config: CalibrationConfig) -> Dict[str, float]:
    """ERROR threshold from per-flight peaks alone: calibrate's rule (``error_threshold_rule``), with the
    rate per flight-hour (calibrate divides by exposure: flight time up to each trip; within 0.001 here)."""
    rule = error_threshold_rule(peaks, hours, config)
    tail_th = rule.tail.threshold_for(config.false_alarm_target_per_hour) if rule.tail else math.nan
    return {"empirical": rule.empirical, "tail": tail_th, "threshold": rule.threshold,
            "tail_rate_at_threshold": rule.tail.rate_per_hour(rule.threshold) if rule.tail else math.nan}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("summary", type=Path)
    ap.add_argument("--detector", default="early")
    ap.add_argument("--sizes", type=int, nargs="+", default=[120, 300])
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    summary = json.loads(args.summary.read_text())
    info = summary["info"]
    peaks = summary["persistent_peaks"][args.detector]
    cal, hold = list(peaks["calibration"]), list(peaks["holdout"])
    hours_per_flight = info["calibration_hours"] / len(cal)
    target = float(info["false_alarm_target_per_hour"])
    config = CalibrationConfig(false_alarm_target_per_hour=target)
    shipped = summary["detectors"][args.detector]["error_threshold"]
    rows: List[Dict[str, float]] = []
    print(f"{args.summary}: {args.detector}, {len(cal)} calibration + {len(hold)} held-out flights "
          f"({hours_per_flight * 60:.2f} min each), target {target:g} false trips per hour; "
          f"this calibration's ERROR {shipped:.3f}")
    print(f"{'N':>5s} {'hours':>6s} {'empirical':>9s} {'tail':>7s} {'ERROR':>7s} {'tail rate':>9s} | "
          f"{'others':>6s} {'hours':>6s} {'trips':>5s} {'rate /h':>7s} {'95 % interval':>15s}")
    for n in sorted(set(args.sizes + [len(cal)])):
        if n > len(cal):
            continue
        fit = calibrate_on_peaks(cal[:n], n * hours_per_flight, config)
        others = cal[n:] + hold
        trips = sum(1 for v in others if v > fit["threshold"])
        h = len(others) * hours_per_flight
        row = {"n": n, "hours": n * hours_per_flight, **fit, "other_flights": len(others), "other_hours": h,
               "other_trips": trips}
        if others:
            row["other_rate"] = trips / h
            row["other_rate_interval"] = [poisson_lower_bound(trips, 0.975) / h,
                                          poisson_upper_bound(trips, 0.975) / h]
            interval = f"[{row['other_rate_interval'][0]:.3f}, {row['other_rate_interval'][1]:.3f}]"
            tail_text = f"{trips:>5d} {row['other_rate']:7.3f} {interval:>15s}"
        else:
            tail_text = f"{'-':>5s}"
        rows.append(row)
        print(f"{n:5d} {row['hours']:6.2f} {fit['empirical']:9.3f} {fit['tail']:7.3f} {fit['threshold']:7.3f} "
              f"{fit['tail_rate_at_threshold']:9.3f} | {len(others):6d} {h:6.2f} {tail_text}")
    top = sorted((v for v in cal + hold if math.isfinite(v)), reverse=True)[:5]
    print("highest persistent peaks of all flights:", ", ".join(f"{v:.3f}" for v in top))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"summary": str(args.summary), "detector": args.detector, "rows": rows,
                                         "highest_peaks": top}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
