"""The machine's own timing noise, as a reference for latency percentiles.

A fixed, allocation-free workload (in-place BLAS dot products on arrays that stay in cache) is timed
as often as the benchmark's own step. On a quiet dedicated core its p99 equals its p50; whatever
the p99 rises above that is preemption by the host or other processes, not our code. Printing it
next to a step time separates the two.
"""
from __future__ import annotations

import os
import time
from typing import Dict, Optional

import numpy as np


def pin_to_core(core: Optional[int] = None) -> None:
    """Pin this process to one CPU core (default: the last one allowed), where the OS allows it."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core if core is not None else max(os.sched_getaffinity(0))})


def _work(reps: int, x: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
    for _ in range(reps):
        np.dot(x, w, out=out)


def fixed_work_percentiles(target_ms: float, samples: int) -> Dict[str, float]:
    """Time a fixed workload of about ``target_ms`` ``samples`` times; p50/p99/max in ms and the
    fraction of runs slower than twice the median."""
    rng = np.random.default_rng(0)
    w = rng.normal(size=(256, 256)).astype(np.float32)
    x = rng.normal(size=256).astype(np.float32)
    out = np.empty(256, np.float32)
    start = time.perf_counter()
    _work(200, x, w, out)
    per_rep = (time.perf_counter() - start) / 200
    reps = max(1, int(round(target_ms * 1e-3 / per_rep)))
    times = np.empty(samples)
    for i in range(samples):
        start = time.perf_counter()
        _work(reps, x, w, out)
        times[i] = time.perf_counter() - start
    ms = times * 1e3
    median = float(np.percentile(ms, 50))
    return {"p50": median, "p99": float(np.percentile(ms, 99)), "max": float(ms.max()),
            "slow_fraction": float(np.mean(ms > 2.0 * median))}


def describe(stats: Dict[str, float]) -> str:
    """One line for a benchmark's output."""
    return (f"machine noise reference (fixed allocation-free work, same core): p50 {stats['p50']:.3f} ms"
            f"   p99 {stats['p99']:.3f} ms   max {stats['max']:.3f} ms   "
            f"{100 * stats['slow_fraction']:.1f}% of runs > 2x median")


def stalls(seconds: float, threshold_ms: float = 1.0) -> Dict[str, float]:
    """Spin on the clock for ``seconds`` (like ``cyclictest``) and record every gap between two
    readings longer than ``threshold_ms``: the times this process was not running although it
    wanted to. Returns their count, the longest, the share of time lost, and the share of 33 ms
    windows (one 30 Hz period) that contain a gap of more than 15 ms."""
    threshold = threshold_ms * 1e-3
    gaps = []
    start = last = time.perf_counter()
    end = start + seconds
    while last < end:
        now = time.perf_counter()
        if now - last > threshold:
            gaps.append((last - start, now - last))
        last = now
    total = last - start
    long_gaps = [(t, g) for t, g in gaps if g > 0.015]
    period = 1.0 / 30.0
    windows = {int(t / period) for t, _ in long_gaps}
    return {"seconds": total, "count": len(gaps), "longest_ms": max((g for _, g in gaps), default=0.0) * 1e3,
            "lost_fraction": sum(g for _, g in gaps) / total,
            "windows_over_15ms": len(windows) / max(1.0, total / period)}


def describe_stalls(stats: Dict[str, float]) -> str:
    """One line for a benchmark's output."""
    return (f"machine stalls (clock spin {stats['seconds']:.0f} s, gaps > 1 ms): {stats['count']:.0f} gaps, "
            f"longest {stats['longest_ms']:.1f} ms, {100 * stats['lost_fraction']:.2f}% of time lost, "
            f"{100 * stats['windows_over_15ms']:.2f}% of 33 ms periods hold a gap > 15 ms")


def reference_workload(samples: int = 200) -> Dict[str, float]:
    """A fixed workload: 400 GEMVs of a 256x256 float32 matrix (numpy), timed ``samples`` times.

    Benchmarks print their CPU times as ratios to its CPU p50 from the same run, so figures from
    different (or differently loaded) machines compare."""
    rng = np.random.default_rng(0)
    w = rng.normal(size=(256, 256)).astype(np.float32)
    x = rng.normal(size=256).astype(np.float32)
    out = np.empty(256, np.float32)
    wall, cpu = [], []
    for _ in range(samples):
        c0, t0 = time.thread_time_ns(), time.perf_counter()
        for _ in range(400):
            np.dot(x, w, out=out)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time_ns() - c0) * 1e-6)
    return {"wall_p50_ms": float(np.percentile(wall, 50)), "cpu_p50_ms": float(np.percentile(cpu, 50)),
            "cpu_p99_ms": float(np.percentile(cpu, 99))}
