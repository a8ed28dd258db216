"""Where do the nominal flights' persistent peaks come from, and what does an EMA started at 0 change?

    python benchmarks/ema_start_check.py FLIGHT_STORE [--calibration config/detector_calibration.json]

Reads the flights an ``evaluate_detectors --checkpoint-dir FLIGHT_STORE`` run kept, flown with score
EMAs that started at their *first* value (the code before ab9d4dd). An EMA is linear, so the same
scores started from 0 are exact to compute from the stored ones: with y the stored EMA and x_0 its
first value, the zero-start EMA after k judged values is y - (1 - alpha)^k x_0 (where a consistency
term took over the combined statistic, the correction is an upper bound, and it is below 0.5 % of
x_0 from the 15th judged state on). ``--later-warmup W``: also the EMA started at its first value
W states after the flight's first (a longer warm-up; the raw scores recovered from the stored
EMAs, so not for ours: from the consistency window on, its statistic is not an EMA). For each score
detector it prints first, for the start as flown, the 0.999-quantile over the nominal flights of the
score held for the persistence (its running minimum) in windows of states after the flight's first
(``WINDOWS``: where in a flight the spread is); then, on the nominal flights and the faulty flights
before their onset: the persistent peaks' quantiles, how many flights peak in their
first 30 states, and the flights that would trip at the calibration's thresholds, for both starts.
A development look (docs/detection_report.md, session 22), not an evaluation: the flights it reads
are development data once looked at.
"""
from __future__ import annotations

import argparse
import json
import pickle
import sys
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wm_monitor.monitor.calibration import persistent_peak, persistent_peak_step  # noqa: E402

SCORE_DETECTORS = ("early", "one_step", "linear", "paper_horizon")
EARLY_STATES = 30
"""'Peaks early': a persistent peak within this many states of the flight's first state."""
WINDOWS = ((16, 20), (20, 25), (25, 30), (30, 40), (40, 60), (60, 90), (90, 150), (150, 600), (600, 1801))
"""State windows [a, b) of the spread table (16: the first judged state of the shipped warm-up)."""
SPREAD_QUANTILE = 0.999


def held_values(score: np.ndarray, persistence: int) -> np.ndarray:
    """Per state, the score's minimum over the ``persistence`` states ending there (what a stop
    needs to stay above; NaN where any of them is NaN or before the first ``persistence``)."""
    out = np.full(score.shape, np.nan)
    if score.size >= persistence:
        windows = np.lib.stride_tricks.sliding_window_view(score, persistence)
        out[persistence - 1:] = windows.min(axis=1)
    return out


def zero_start(ema: np.ndarray, alpha: float) -> np.ndarray:
    """The EMA trace ``ema`` (started at its first finite value) as if started from 0."""
    y = np.asarray(ema, np.float64).copy()
    finite = np.flatnonzero(np.isfinite(y))
    if finite.size:
        first = y[finite[0]]
        y[finite] -= (1.0 - alpha) ** np.arange(1, finite.size + 1) * first
    return y


def later_start(ema: np.ndarray, alpha: float, first_state: int) -> np.ndarray:
    """The EMA trace ``ema`` re-started at its first value at index ``first_state`` (NaN before)."""
    y = np.asarray(ema, np.float64)
    raw = np.full_like(y, np.nan)
    finite = np.flatnonzero(np.isfinite(y))
    if finite.size:
        raw[finite[0]] = y[finite[0]]
        raw[finite[1:]] = (y[finite[1:]] - (1.0 - alpha) * y[finite[:-1]]) / alpha
    out = np.full_like(y, np.nan)
    value = None
    for k in range(first_state, y.size):
        if np.isfinite(raw[k]):
            value = raw[k] if value is None else alpha * raw[k] + (1.0 - alpha) * value
            out[k] = value
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store", type=Path, help="an evaluate_detectors --checkpoint-dir folder")
    ap.add_argument("--calibration", default="config/detector_calibration.json",
                    help="thresholds and persistence of the detectors (detector_calibration.json)")
    ap.add_argument("--alpha", type=float, default=0.3, help="the EMA weight the flights were scored with")
    ap.add_argument("--persistence", type=int, default=3, help="persistence steps of the decision")
    ap.add_argument("--later-warmup", type=int, default=0,
                    help="also: the first-value EMA started this many states after the first (0: not shown)")
    args = ap.parse_args()
    detectors = json.loads(Path(args.calibration).read_text(encoding="utf-8"))["detectors"]
    traces: Dict[str, List[Tuple[int, bool, np.ndarray]]] = {k: [] for k in SCORE_DETECTORS}
    files = sorted((args.store / "flights").glob("*.pkl"))
    if not files:
        raise SystemExit(f"{args.store}: no flights/*.pkl (not an evaluate_detectors --checkpoint-dir folder)")
    for path in files:
        with open(path, "rb") as fh:
            flight = pickle.load(fh)
        nominal = flight["key"] == "nominal"
        onset = np.flatnonzero(np.asarray(flight["fault_active"], bool))
        for k in SCORE_DETECTORS:
            score = np.asarray(flight["scores"][k], np.float64)
            traces[k].append((int(flight["seed"]), nominal, score if nominal or not onset.size else score[:onset[0]]))
    print(f"{len(files)} flights in {args.store}; {sum(n for _, n, _ in traces['early'])} nominal")
    for k in SCORE_DETECTORS:
        nominal = [held_values(s, args.persistence) for _, n, s in traces[k] if n]
        cells = []
        for a, b in WINDOWS:
            values = np.concatenate([h[a:b] for h in nominal])
            cells.append(f"{a}-{b}: {np.nanquantile(values, SPREAD_QUANTILE):.3f}")
        print(f"{k:14s} as flown, {SPREAD_QUANTILE:g}-quantile held for {args.persistence} states, by state: "
              + ", ".join(cells))
    for k in SCORE_DETECTORS:
        threshold = float(detectors[k]["error_threshold"])
        starts = [("first-value start", lambda s: s), ("zero start", lambda s: zero_start(s, args.alpha))]
        if args.later_warmup and k != "early":
            starts.append((f"first value at {args.later_warmup}", lambda s: later_start(s, args.alpha, args.later_warmup)))
        for label, convert in starts:
            rows = [(seed, nominal, convert(s)) for seed, nominal, s in traces[k]]
            peaks = np.array([persistent_peak(s, args.persistence) for _, n, s in rows if n])
            steps = [persistent_peak_step(s, args.persistence) for _, n, s in rows if n]
            early = sum(1 for st in steps if st is not None and st < EARLY_STATES)
            trips = [(seed, persistent_peak_step(s, args.persistence)) for seed, _, s in rows
                     if persistent_peak(s, args.persistence) > threshold]
            q = np.quantile(peaks, [0.5, 0.9, 0.99, 1.0])
            print(f"{k:14s} {label:20s} nominal peaks q50 {q[0]:.3f} q90 {q[1]:.3f} q99 {q[2]:.3f} max {q[3]:.3f}; "
                  f"{early} peak in the first {EARLY_STATES} states; over ERROR {threshold:.3f}: "
                  f"{len(trips)} {trips}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
