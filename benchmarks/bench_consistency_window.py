"""Thread CPU per ``KinematicConsistency.update`` on a fixed 3000-state random stream (a skipped step
and a NaN state included), and a hash of every residual it returned (equal hashes = equal bits).

    python benchmarks/bench_consistency_window.py      # at any commit: compare the hash and the time

Session 16's ring buffer against the stacked deque before it (commit 96da17d): the same hash.
"""
from __future__ import annotations

import hashlib
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wm_monitor.monitor.consistency import KinematicConsistency  # noqa: E402

STATES = 3000


def main() -> int:
    names = [f"{g}.{a}" for g in ("position", "velocity", "acceleration", "other") for a in "xyz"]
    rng = np.random.default_rng(0)
    x = rng.normal(size=(STATES, len(names)))
    x[700, 4] = np.nan
    steps = np.arange(STATES)
    steps[1500:] += 1
    kc = KinematicConsistency(names, 1 / 30, 30)
    digest = hashlib.sha256()
    t0 = time.thread_time()
    for k in range(STATES):
        r = kc.update(int(steps[k]), x[k])
        digest.update(b"N" if r is None else r.tobytes())
    per = (time.thread_time() - t0) / STATES * 1e6
    print(f"residuals sha256 {digest.hexdigest()[:16]}, {per:.1f} us per update (thread CPU)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
