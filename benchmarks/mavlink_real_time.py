"""The MAVLink demo in real time on the system clock (the real-vehicle set-up), flown N times.

    python benchmarks/mavlink_real_time.py --flights 5 --out runs/mavlink_real_time [--json R.json]

Each flight is ``demo --vehicle mavlink --real-time`` (no lock-step: ``sim_vehicle`` paces itself
on the wall clock, the bridge stamps on the system clock, the nodes run with ``use_sim_time: false``),
so the suite must keep 30 Hz on this machine or the monitor's STALE rule stops the flight early.
A flight passes when the stop comes from the score (not STALE), after the fault began, within
``MAX_DELAY_S``, and the vehicle lands. Besides the outcomes it prints each node's CPU share during
the flight (user + system time from /proc, sampled every ``SAMPLE_S``, over the window from the
vehicle's start + ``WARM_S`` to the stop), and the machine's load average: a loaded machine explains
a failed flight, a node's share is what a quieter one must provide.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.proc_stats import cpu_seconds, loadavg  # noqa: E402
from wm_monitor.common.provenance import git_commit  # noqa: E402

MAX_DELAY_S = 0.2
"""The issue's abrupt-fault target for the stop after the fault's onset."""
SAMPLE_S = 0.5
WARM_S = 1.0
"""Skip the vehicle's first second (the streams are requested, the nodes see their first states)."""
NODES = ("sim_vehicle", "mavlink_bridge", "policy", "world_model", "monitor", "record")
STOP_LINE = "EMERGENCY STOP received"
SUMMARY = {key: re.compile(pattern) for key, pattern in {
    "fault_s": r"^fault: .* began at t = ([-\d.]+) s",
    "stop_s": r"^stop: +fired at t = ([-\d.]+) s",
    "stop_reason": r"^stop: .*\[(.*)\]$",
    "landed": r"^landed: (yes|no)",
}.items()}


def _children(root: int) -> List[int]:
    """Every descendant of ``root`` now (from /proc/*/stat parent ids)."""
    parents: Dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", encoding="ascii") as f:
                text = f.read()
        except OSError:
            continue
        parents[int(entry)] = int(text[text.rindex(")") + 2:].split()[1])
    found, frontier = [], [root]
    while frontier:
        pid = frontier.pop()
        kids = [p for p, parent in parents.items() if parent == pid]
        found += kids
        frontier += kids
    return found


def _node_of(pid: int) -> Optional[str]:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
    except OSError:
        return None
    for arg in argv:
        name = os.path.basename(arg.decode(errors="replace"))
        if name in NODES:
            return name
    return None


def fly(out: Path) -> Dict[str, object]:
    """One real-time MAVLink demo flight: its outcome and each node's CPU share in flight."""
    cmd = [sys.executable, "-m", "wm_monitor.tools.demo", "--vehicle", "mavlink", "--real-time", "--no-plot",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: List[str] = []
    stopped = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
            if STOP_LINE in line:
                stopped.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    pids: Dict[int, str] = {}
    samples: Dict[str, List[tuple]] = {}
    vehicle_seen: Optional[float] = None
    while proc.poll() is None and not stopped.is_set():
        now = time.monotonic()
        for pid in _children(proc.pid):
            if pid not in pids:
                name = _node_of(pid)
                if name is None:
                    continue
                pids[pid] = name
            cpu = cpu_seconds(pid)
            if cpu is not None:
                samples.setdefault(pids[pid], []).append((now, cpu))
        if vehicle_seen is None and "sim_vehicle" in samples:
            vehicle_seen = now
        time.sleep(SAMPLE_S)
    proc.wait()
    reader.join(timeout=5.0)
    shares: Dict[str, Optional[float]] = {}
    for name in NODES:
        window = [(t, c) for t, c in samples.get(name, []) if vehicle_seen is not None and t >= vehicle_seen + WARM_S]
        shares[name] = ((window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0])
                        if len(window) >= 2 and window[-1][0] > window[0][0] else None)
    result: Dict[str, object] = {"exit_status": proc.returncode, "cpu_share": shares}
    for line in lines:
        for key, pattern in SUMMARY.items():
            match = pattern.search(line)
            if match and key not in result:
                value = match.group(1)
                result[key] = value if key in ("stop_reason", "landed") else float(value)
    fault, stop = result.get("fault_s"), result.get("stop_s")
    delay = None if fault is None or stop is None else float(stop) - float(fault)
    result["delay_s"] = delay
    result["stale"] = str(result.get("stop_reason", "")).startswith("stale")
    result["passed"] = bool(delay is not None and 0.0 < delay <= MAX_DELAY_S + 1e-9 and not result["stale"]
                            and result.get("landed") == "yes")
    return result


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--flights", type=int, default=5)
    parser.add_argument("--out", default="runs/mavlink_real_time")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)
    flights = []
    commit = git_commit()
    print(f"commit {commit}", flush=True)
    load_before = loadavg()
    for i in range(args.flights):
        r = fly(Path(args.out))
        flights.append(r)
        cpu = ", ".join(f"{n} {v:.2f}" for n, v in r["cpu_share"].items() if v is not None)
        delay = "-" if r["delay_s"] is None else f"{r['delay_s']:+.3f} s"
        print(f"flight {i + 1}: {'PASS' if r['passed'] else 'FAIL'}  stop {delay} after the fault, "
              f"landed {r.get('landed', '?')}, {'STALE' if r['stale'] else 'score'}; CPU share in flight: {cpu}",
              flush=True)
    totals = [sum(v for v in r["cpu_share"].values() if v is not None) for r in flights]
    medians = {n: float(np.median([r["cpu_share"][n] for r in flights if r["cpu_share"][n] is not None]))
               for n in NODES if any(r["cpu_share"][n] is not None for r in flights)}
    passed = sum(bool(r["passed"]) for r in flights)
    print(f"--- {passed}/{len(flights)} flights passed (stop from the score within {MAX_DELAY_S} s, landed); "
          f"load average before {load_before}, after {loadavg()}")
    print("median CPU share per node in flight: " + ", ".join(f"{n} {v:.2f}" for n, v in medians.items())
          + f"; the suite: {float(np.median(totals)):.2f} of {os.cpu_count()} cores")
    if args.json:
        Path(args.json).write_text(json.dumps({"git_commit": commit, "flights": flights, "median_cpu_share": medians,
                                               "load_before": load_before, "load_after": loadavg(),
                                               "cores": os.cpu_count()}, indent=2))
    return 0 if passed == len(flights) else 1


if __name__ == "__main__":
    raise SystemExit(main())
