"""Per-process resource readings from /proc (Linux), for the load and soak benchmarks.

``cpu_seconds(pid)``: user + system CPU time the process has used (``/proc/PID/stat`` fields 14 and
15, in clock ticks); ``rss_bytes(pid)``: its resident set now (``/proc/PID/status`` VmRSS; VmHWM is
the kernel's own peak); ``loadavg()``: ``/proc/loadavg`` (the machine is shared: a benchmark that
reports its numbers without the load they were taken under cannot be compared).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
MIB = 1024.0 * 1024.0


def cpu_seconds(pid: int) -> Optional[float]:
    """user + sys CPU seconds of ``pid`` (its own, not its children's); None once it has exited."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            text = f.read()
    except OSError:
        return None
    # The command name (field 2) is in parentheses and may hold spaces: split after its last ')'.
    fields = text[text.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # fields 14 and 15 of the whole line


def _status_kb(pid: int, key: str) -> Optional[int]:
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def rss_bytes(pid: int) -> Optional[int]:
    """Resident set size of ``pid`` now (VmRSS); None once it has exited."""
    kb = _status_kb(pid, "VmRSS")
    return None if kb is None else kb * 1024


def peak_rss_bytes(pid: int) -> Optional[int]:
    """The kernel's high-water mark of the resident set (VmHWM), between our samples too."""
    kb = _status_kb(pid, "VmHWM")
    return None if kb is None else kb * 1024


def loadavg() -> List[float]:
    """1, 5 and 15 minute load averages of the machine."""
    with open("/proc/loadavg", encoding="ascii") as f:
        return [float(v) for v in f.read().split()[:3]]


def percentiles_ms(values_ms: Sequence[float], ps: Sequence[float] = (50, 90, 99)) -> Dict[str, float]:
    """``{"n", "p50", ...}`` of latencies in ms; inf (no answer within the window) counts as slower
    than any measured one, so misses cannot hide; NaN when there are no samples."""
    a = np.asarray(values_ms, dtype=float)
    out: Dict[str, float] = {"n": int(a.size), "missed": int(np.sum(~np.isfinite(a)))}
    for p in ps:
        out[f"p{p:g}"] = float(np.percentile(a, p, method="higher")) if a.size else float("nan")
    finite = a[np.isfinite(a)]
    out["max_measured"] = float(finite.max()) if finite.size else float("nan")
    return out


def slope_per_hour(times_s: Sequence[float], values: Sequence[float]) -> float:
    """Least-squares slope of ``values`` against ``times_s``, per 3600 s (NaN with < 2 samples)."""
    t = np.asarray(times_s, dtype=float)
    v = np.asarray(values, dtype=float)
    if t.size < 2 or np.ptp(t) == 0:
        return float("nan")
    return float(np.polyfit(t, v, 1)[0] * 3600.0)


@dataclass
class ProcessSample:
    """One reading of one process."""

    cpu_s: Optional[float]
    rss: Optional[int]
    peak_rss: Optional[int]

    @classmethod
    def read(cls, pid: int) -> "ProcessSample":
        return cls(cpu_seconds(pid), rss_bytes(pid), peak_rss_bytes(pid))

    def to_dict(self) -> dict:
        return {"cpu_s": self.cpu_s, "rss_mib": None if self.rss is None else self.rss / MIB,
                "peak_rss_mib": None if self.peak_rss is None else self.peak_rss / MIB}
