"""Soak: one long nominal lock-step flight through DDS with every node (issue 10, part 7).

sim_bridge (lock-step, ``require_monitor``: arming check + heartbeat watchdog, waits for each
step's command and prediction as in the demo), policy, world_model and monitor, each its own
process, on the shipped model and the calibrated config/monitor.yaml (nothing tuned here). The
square course is flown lap after lap; the bridge's ``max_steps`` ends the flight
(``--sim-seconds`` x 30 steps; default one sim-hour = 108000 steps).

This script is an independent listener (one more process on the same cores) and reports:

- false stops: every ``emergency_stop`` true, with the monitor's trip stamp, reason and score
  (from its /diagnostics), and the bridge's own fail-safe stops (``stop_reason``); /sim/landed.
  ``--after-stop end`` (default): the monitor's stop is wired to the bridge and the policy as in a
  deployment, so the first stop lands the vehicle and ends the soak there. ``--after-stop reset``:
  the monitor's stop goes to a topic only this script reads (the bridge's own fail-safes stay
  wired), and after each trip the script calls ``monitor/reset`` so the flight goes on: every
  false stop of the whole flight is counted, and the hour of resource data is complete.
- RSS of every node (``/proc/PID/status``) and CPU (user + sys, ``/proc/PID/stat``) every
  ``--sample-sim-minutes``; growth = least-squares slope in MiB per sim-hour (first sample, taken
  after one sample period, excluded: start-up) and end - first.
- latency drift: odom -> /anomaly_score per sim-minute, p50 / p99 (a score is paired with the state
  of the monitor heartbeat just before it: the monitor publishes heartbeat(s), then score(s), from
  the same callback; a state without a score before the next heartbeat counts as missed), and the
  step rate in control steps per wall second.
- the machine's load (``/proc/loadavg``) at every sample: the machine is shared.

    make build && source activate.bash
    python benchmarks/soak_flight.py --sim-seconds 60 --json runs/soak_60s.json     # try it first
    nohup python benchmarks/soak_flight.py --after-stop reset --json runs/soak.json > runs/soak.log 2>&1 &
    python benchmarks/robustness_report.py --soak runs/soak.json   # the docs' tables from the JSON
"""
from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import random
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Dict, List, Optional

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import proc_stats as ps  # noqa: E402
from wm_monitor.common.paths import SHIPPED_MODEL  # noqa: E402

CONTROL_HZ = 30.0
STARTUP_S = 120.0            # model load + warm-up on a loaded 2-core machine
LOCK_STEP_TIMEOUT_S = 3.0    # wall s the bridge waits for a command / prediction (as the demo and tests)
DRAIN_S = 5.0
NODES = ("monitor", "world_model", "policy", "sim_bridge")
READY = {"monitor": "monitoring", "world_model": "world model ready", "policy": "policy ready"}
DETACHED_STOP_TOPIC = "soak/monitor_emergency_stop"
DEFAULT_SEED = 900000        # a nominal flight on a seed no calibration or benchmark suite flies


def _git_commit() -> str:
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
        return head + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


class Probe:
    """The script's listener node: states, heartbeats, scores, stops, diagnostics, landed."""

    def __init__(self, stop_topic: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile
        from std_msgs.msg import Bool, Float32, Header
        from std_srvs.srv import Trigger

        from wm_monitor.ros import conversions as rc
        from wm_monitor.ros import monitor_node as mn
        from wm_monitor.ros import topics as rt

        self._rc, self._suffix = rc, mn.DIAG_NAME_SUFFIX
        self.node = Node("soak_probe")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.odom_recv: Dict[int, int] = {}       # state stamp ns -> received_timestamp ns (here)
        self.newest_stamp_ns = -1
        self.beats: List[tuple] = []                # (source_timestamp ns, state stamp ns)
        self.score_events: List[tuple] = []         # (source_timestamp ns, received_timestamp ns, value)
        self.stops: List[Dict[str, Any]] = []
        self.stop_values: List[bool] = []
        self.monitor_diag: Dict[str, str] = {}
        self.bridge_diag: Dict[str, str] = {}
        self.landed: Optional[float] = None
        n = self.node
        n.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STATE_BACKLOG_QOS)
        beat_qos = QoSProfile(history=rt.HEARTBEAT_QOS.history, depth=rt.BACKLOG_DEPTH,
                              reliability=rt.HEARTBEAT_QOS.reliability, durability=rt.HEARTBEAT_QOS.durability)
        n.create_subscription(Header, rt.MONITOR_HEARTBEAT_TOPIC, self._on_beat, beat_qos)
        self.score_sub = n.create_subscription(Float32, rt.ANOMALY_SCORE_TOPIC, self._on_score,
                                               rt.STREAM_BACKLOG_QOS)
        n.create_subscription(Bool, stop_topic, self._on_stop, rt.EMERGENCY_STOP_QOS)
        n.create_subscription(Bool, rt.LANDED_TOPIC, self._on_landed, rt.LATCHED_QOS)
        n.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diag, rt.STREAM_BACKLOG_QOS)
        self.reset_client = n.create_client(Trigger, rt.MONITOR_RESET_SERVICE)
        self._trigger = Trigger

    def spin_once(self, timeout_s: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def _minute(self, stamp_ns: int) -> int:
        return int(stamp_ns // (60 * 1_000_000_000))

    # Two-argument callbacks: rclpy passes the message info (DDS source / received timestamps, ns,
    # system clock), so latencies do not include this process's own executor delay.
    def _on_odom(self, msg, info) -> None:
        stamp = self._rc.stamp_to_nanoseconds(msg.header.stamp)
        self.odom_recv.setdefault(stamp, info["received_timestamp"])
        self.newest_stamp_ns = max(self.newest_stamp_ns, stamp)

    def _on_beat(self, msg, info) -> None:
        if msg.frame_id == "monitor":
            self.beats.append((info["source_timestamp"], self._rc.stamp_to_nanoseconds(msg.stamp)))

    def _on_score(self, msg, info) -> None:
        self.score_events.append((info["source_timestamp"], info["received_timestamp"], float(msg.data)))

    def pair_scores(self, minutes: int) -> Dict[str, Any]:
        """Each score belongs to the state of the newest heartbeat the monitor sent before it (it
        publishes heartbeat(s), then score(s), in one callback): matched by the monitor's own send
        times, so the order in which this process took them off the two topics does not matter.
        Latency = receipt of the score here - receipt of that state's odometry here."""
        beats = sorted(b for b in self.beats if b[1] in self.odom_recv)  # not the start-up "ready" beat
        sources = [b[0] for b in beats]
        latencies: Dict[int, List[float]] = defaultdict(list)
        max_score: Dict[int, float] = {}
        scored = set()
        unpaired = 0
        for src, recv, value in sorted(self.score_events):
            i = bisect.bisect_right(sources, src) - 1
            if i < 0 or beats[i][1] in scored:
                unpaired += 1
                continue
            stamp = beats[i][1]
            scored.add(stamp)
            minute = min(int(stamp // 60_000_000_000), minutes - 1)  # the last state (t = end) joins the last minute
            latencies[minute].append((recv - self.odom_recv[stamp]) / 1e6)
            max_score[minute] = max(max_score.get(minute, -math.inf), value)
        first = min(scored) if scored else None
        unscored = sorted(s for s in {b[1] for b in beats} if first is not None and s > first and s not in scored)
        return {"latency_ms_by_minute": {str(m): v for m, v in sorted(latencies.items())},
                "max_score_by_minute": {str(m): v for m, v in sorted(max_score.items())},
                "scores_received": len(self.score_events), "heartbeats_received": len(beats),
                "unpaired_scores": unpaired, "unscored_states_after_first_score": len(unscored),
                "unscored_examples_s": [s / 1e9 for s in unscored[:20]]}

    def _on_stop(self, msg) -> None:
        self.stop_values.append(bool(msg.data))
        if msg.data:
            self.stops.append({"received_at_state_s": self.newest_stamp_ns / 1e9, "wall": time.time()})

    def _on_landed(self, msg) -> None:
        if msg.data and self.landed is None:
            self.landed = self.newest_stamp_ns / 1e9

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name.endswith(self._suffix):
                self.monitor_diag = values
                if values.get("tripped") == "true":
                    for stop in self.stops:
                        if "trip_time" not in stop:
                            stop.update(trip_time=values.get("trip_time"), trip_step=values.get("trip_step"),
                                        reason=values.get("trip_reason"), score=values.get("score"),
                                        raw_score=values.get("raw_score"), level=int.from_bytes(status.level, "little")
                                        if isinstance(status.level, bytes) else int(status.level))
            elif status.name == "sim_bridge: commands":
                self.bridge_diag = values

    def reset_monitor(self) -> str:
        """Call monitor/reset (the flight goes on); returns its message."""
        if not self.reset_client.wait_for_service(timeout_sec=5.0):
            return "monitor/reset not available"
        future = self.reset_client.call_async(self._trigger.Request())
        deadline = time.monotonic() + 10.0
        while not future.done() and time.monotonic() < deadline:
            self.spin_once(0.05)
        return future.result().message if future.done() else "monitor/reset timed out"

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def _sample(procs: Dict[str, Any], probe: Probe, wall0: float) -> Dict[str, Any]:
    return {"sim_s": probe.newest_stamp_ns / 1e9, "wall_s": time.perf_counter() - wall0,
            "loadavg": ps.loadavg(),
            "nodes": {name: ps.ProcessSample.read(p.pid).to_dict() for name, p in procs.items()},
            "probe": ps.ProcessSample.read(os.getpid()).to_dict()}


def _summarise(result: Dict[str, Any]) -> Dict[str, Any]:
    """RSS growth and CPU per node, latency and step rate per sim-minute, from the raw samples."""
    samples = result["samples"]
    later = samples[1:] if len(samples) > 2 else samples  # the first sample (first state): start-up, not fitted
    nodes: Dict[str, Any] = {}
    flight_wall = samples[-1]["wall_s"] - samples[0]["wall_s"] if len(samples) > 1 else math.nan
    for name in list(samples[0]["nodes"]) + ["probe"]:
        def read(s, key, name=name):
            v = s["probe"] if name == "probe" else s["nodes"].get(name, {})
            return v.get(key) if v else None
        rss = [(s["sim_s"], read(s, "rss_mib")) for s in samples if read(s, "rss_mib") is not None]
        fit = [(t, v) for t, v in rss if t >= later[0]["sim_s"]]
        cpu = [read(s, "cpu_s") for s in samples]
        cpu_flight = (cpu[-1] - cpu[0]) if None not in (cpu[0], cpu[-1]) else math.nan
        nodes[name] = {
            "rss_first_mib": rss[0][1] if rss else math.nan,
            "rss_fit_start_mib": fit[0][1] if fit else math.nan,
            "rss_end_mib": rss[-1][1] if rss else math.nan,
            "rss_max_mib": max(v for _, v in rss) if rss else math.nan,
            "peak_rss_mib": max((read(s, "peak_rss_mib") or 0.0) for s in samples),
            "rss_growth_mib_per_sim_hour": ps.slope_per_hour([t for t, _ in fit], [v for _, v in fit]),
            "cpu_s_total": cpu[-1],
            "cpu_s_flight": cpu_flight,
            "cpu_percent_of_one_core_flight": 100.0 * cpu_flight / flight_wall if flight_wall else math.nan,
        }
    minutes = []
    for m in sorted(result["latency_ms_by_minute"], key=int):  # keys are str (JSON): "10" after "9"
        lat = result["latency_ms_by_minute"][m]
        minutes.append({"sim_minute": int(m), **ps.percentiles_ms(lat), "max_score": result["max_score_by_minute"].get(m)})
    rates = result["step_rate_by_minute"]
    for row in minutes:
        row["steps_per_wall_s"] = rates.get(str(row["sim_minute"]), math.nan)
    return {"nodes": nodes, "minutes": minutes}


def run(args: argparse.Namespace, domain: int) -> Dict[str, Any]:
    import rclpy

    from wm_monitor.ros import topics as rt
    from wm_monitor.tools.launching import start_node

    env = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    os.environ.update(env)
    log_dir = Path(args.log_dir or (REPO / "runs" / "soak" / time.strftime("%Y%m%d-%H%M%S")))
    log_dir.mkdir(parents=True, exist_ok=True)
    config = REPO / "config"
    sim_time = {"use_sim_time": True}
    model = {"model_path": str(args.model)}
    max_steps = int(round(args.sim_seconds * CONTROL_HZ))
    detached = args.after_stop == "reset"
    stop_topic = DETACHED_STOP_TOPIC if detached else rt.EMERGENCY_STOP_TOPIC
    result: Dict[str, Any] = {
        "benchmark": "soak_flight", "command": " ".join([sys.executable] + sys.argv), "git_commit": _git_commit(),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "machine": {
            "cpus": os.cpu_count(), "affinity": sorted(os.sched_getaffinity(0)), "uname": " ".join(os.uname()),
            "loadavg_start": ps.loadavg()},
        "config": {"sim_seconds": args.sim_seconds, "max_steps": max_steps, "seed": args.seed,
                   "after_stop": args.after_stop, "faults": str(args.faults or ""), "sample_sim_minutes": args.sample_sim_minutes,
                   "command_timeout_s": LOCK_STEP_TIMEOUT_S, "model": str(args.model), "domain_id": domain,
                   "log_dir": str(log_dir)},
    }
    rclpy.init()
    probe = Probe(stop_topic)
    procs: Dict[str, Any] = {}
    samples: List[Dict[str, Any]] = []
    events: List[str] = []
    resets: List[str] = []
    outcome = "running"
    try:
        remap = {rt.EMERGENCY_STOP_TOPIC: DETACHED_STOP_TOPIC} if detached else None
        procs["monitor"] = start_node("monitor", env=env, params_files=[config / "monitor.yaml"], parameters=sim_time,
                                      remappings=remap, log_path=log_dir / "monitor.log")
        for name in ("world_model", "policy"):
            procs[name] = start_node(name, env=env, params_files=[config / f"{name}.yaml"],
                                     parameters={**sim_time, **model}, log_path=log_dir / f"{name}.log")
        for name, ready in READY.items():
            procs[name].wait_for_log(ready, STARTUP_S)
        deadline = time.monotonic() + STARTUP_S
        while probe.stop_values != [False] or probe.score_sub.get_publisher_count() == 0:
            if time.monotonic() > deadline:
                raise RuntimeError(f"no start-up false / score publisher from the monitor: {probe.stop_values}")
            probe.spin_once()
        bridge = {"lock_step": True, "require_monitor": True, "seed": args.seed, "max_steps": max_steps,
                  "fault_schedule_file": str(args.faults.resolve()) if args.faults else "",
                  "sync_prediction_topic": rt.PREDICTION_TOPIC, "command_timeout_s": LOCK_STEP_TIMEOUT_S}
        procs["sim_bridge"] = start_node("sim_bridge", env=env, params_files=[config / "sim_bridge.yaml"],
                                         parameters=bridge, log_path=log_dir / "sim_bridge.log")
        wall0 = time.perf_counter()
        deadline = time.monotonic() + STARTUP_S
        while probe.newest_stamp_ns < 0:  # the first state: every node is up and flying
            if time.monotonic() > deadline or not procs["sim_bridge"].running:
                raise RuntimeError(f"no first state from the bridge:\n{procs['sim_bridge'].read_log()[-2000:]}")
            probe.spin_once(0.05)
        samples.append(_sample(procs, probe, wall0))
        period_ns = int(round(args.sample_sim_minutes * 60e9))
        next_sample_ns = period_ns
        wall_limit = args.wall_limit_s
        end_ns = int(round(max_steps / CONTROL_HZ * 1e9))
        n_stops_handled = 0
        last_print = time.monotonic()
        while True:
            probe.spin_once(0.05)
            dead = [n for n, p in procs.items() if not p.running]
            if dead:
                outcome = f"node(s) exited: {dead}"
                events.append(outcome)
                break
            if probe.newest_stamp_ns >= next_sample_ns:
                samples.append(_sample(procs, probe, wall0))
                next_sample_ns += period_ns
            if len(probe.stops) > n_stops_handled:
                n_stops_handled = len(probe.stops)
                events.append(f"emergency_stop true at state {probe.stops[-1]['received_at_state_s']:.3f} s")
                print(f"[soak] {events[-1]}", flush=True)
                if detached:
                    t_end = time.monotonic() + 3.0  # let the trip's diagnostics (stamp, reason) arrive
                    while time.monotonic() < t_end and "trip_time" not in probe.stops[-1]:
                        probe.spin_once(0.05)
                    resets.append(probe.reset_monitor())
                    print(f"[soak] monitor/reset: {resets[-1]}", flush=True)
            if probe.landed is not None:
                outcome = f"landed at state {probe.landed:.3f} s"
                break
            if probe.bridge_diag.get("emergency_stop") == "true" and not detached and probe.landed is None:
                pass  # landing in progress: wait for touchdown
            if probe.newest_stamp_ns >= end_ns and probe.monitor_diag.get("last_state_step") == str(max_steps):
                outcome = f"max_steps {max_steps} reached"
                break
            if wall_limit and time.perf_counter() - wall0 > wall_limit:
                outcome = f"wall limit {wall_limit:g} s reached"
                break
            if time.monotonic() - last_print > 60.0:
                last_print = time.monotonic()
                elapsed = time.perf_counter() - wall0
                sim = probe.newest_stamp_ns / 1e9
                print(f"[soak] sim {sim:8.1f} s / {args.sim_seconds:g} s, wall {elapsed:7.0f} s, "
                      f"{sim * CONTROL_HZ / max(elapsed, 1e-9):.1f} steps/s, stops {len(probe.stops)}, "
                      f"load {ps.loadavg()}", flush=True)
        t_end = time.monotonic() + DRAIN_S
        while time.monotonic() < t_end:
            probe.spin_once(0.05)
        if probe.newest_stamp_ns > samples[-1]["sim_s"] * 1e9:
            samples.append(_sample(procs, probe, wall0))
        result["flight_wall_s"] = time.perf_counter() - wall0
    finally:
        for name in reversed(list(procs)):
            procs[name].stop()
        result["exit_codes"] = {name: p.returncode for name, p in procs.items()}
        probe.close()
        rclpy.try_shutdown()
    # Step rate per sim-minute from the receipt times of the states (received_timestamp, ns).
    stamps = sorted(probe.odom_recv)
    rate: Dict[str, float] = {}
    per_minute: Dict[int, List[int]] = defaultdict(list)
    n_minutes = max(1, math.ceil(args.sim_seconds / 60.0))
    for s in stamps:
        per_minute[min(int(s // 60_000_000_000), n_minutes - 1)].append(probe.odom_recv[s])
    for m, recvs in per_minute.items():
        if len(recvs) > 1:
            rate[str(m)] = (len(recvs) - 1) / ((max(recvs) - min(recvs)) / 1e9)
    span_s = (probe.odom_recv[stamps[-1]] - probe.odom_recv[stamps[0]]) / 1e9 if len(stamps) > 1 else math.nan
    bridge_log = (log_dir / "sim_bridge.log").read_text(errors="replace") if (log_dir / "sim_bridge.log").exists() else ""
    result.update({
        "outcome": outcome, "events": events, "resets": resets,
        "states_received": len(stamps), "last_state_s": probe.newest_stamp_ns / 1e9,
        "steps_per_wall_s": (len(stamps) - 1) / span_s if len(stamps) > 1 else math.nan,
        "false_stops": probe.stops, "landed_at_state_s": probe.landed,
        "monitor_diagnostics": probe.monitor_diag, "bridge_diagnostics": probe.bridge_diag,
        "samples": samples, "loadavg_end": ps.loadavg(),
        **probe.pair_scores(n_minutes),
        "step_rate_by_minute": rate,
        "bridge_fallback_lines": [ln for ln in bridge_log.splitlines() if "timeout" in ln or "fail-safe" in ln][-20:],
    })
    result["summary"] = _summarise(result)
    return result


def _fmt(v: Any, spec: str = ".1f") -> str:
    return format(v, spec) if isinstance(v, (int, float)) and math.isfinite(v) else str(v)


def print_report(r: Dict[str, Any]) -> None:
    d, b = r["monitor_diagnostics"], r["bridge_diagnostics"]
    print(f"--- soak: {r['config']['sim_seconds']:g} sim s requested, reached {r['last_state_s']:.3f} s "
          f"({r['states_received']} states) in {_fmt(r.get('flight_wall_s'))} wall s: {r['outcome']}")
    print(f"step rate: {_fmt(r['steps_per_wall_s'])} control steps per wall second "
          f"({_fmt(r['steps_per_wall_s'] / CONTROL_HZ, '.2f')} x real time); load {r['loadavg_end']}")
    print(f"false stops: {len(r['false_stops'])}" + "".join(
        f"\n  state {s['received_at_state_s']:.3f} s: trip_time {s.get('trip_time')} step {s.get('trip_step')}, "
        f"score {s.get('score')}: {s.get('reason')}" for s in r["false_stops"]))
    print(f"bridge: emergency_stop {b.get('emergency_stop')} ({b.get('stop_reason') or 'no stop'}), "
          f"landed {b.get('landed')}, timeouts {b.get('timeouts')}, prediction sync timeouts "
          f"{b.get('prediction_sync_timeouts')}, collisions {b.get('collisions')}; /sim/landed at "
          f"{r['landed_at_state_s']}")
    print(f"monitor: states {d.get('states')}, scores published {d.get('scores_published')} (received "
          f"{r['scores_received']}), uncovered {d.get('tracker.uncovered_steps')}, missed steps "
          f"{d.get('tracker.missed_steps')}, late predictions {d.get('tracker.late_predictions')}, trips {d.get('trips')}")
    print(f"probe: {r['heartbeats_received']} heartbeats, {r['unpaired_scores']} scores without a state, "
          f"{r['unscored_states_after_first_score']} states after the first score without one")
    print("per node: RSS first / end / max MiB, growth MiB per sim-hour (fit after the first sample), CPU")
    for name, n in r["summary"]["nodes"].items():
        print(f"  {name:>11}: {_fmt(n['rss_first_mib'])} / {_fmt(n['rss_end_mib'])} / {_fmt(n['rss_max_mib'])}"
              f" (kernel peak {_fmt(n['peak_rss_mib'])}), {_fmt(n['rss_growth_mib_per_sim_hour'], '+.2f')} MiB/h; "
              f"CPU {_fmt(n['cpu_s_flight'])} s in the flight = {_fmt(n['cpu_percent_of_one_core_flight'])} % of a core")
    print("per sim-minute: odom -> /anomaly_score p50 / p99 ms (missed), steps per wall s, max score")
    for m in r["summary"]["minutes"]:
        print(f"  {m['sim_minute']:3d}: {_fmt(m['p50'], '.2f')} / {_fmt(m['p99'], '.2f')} ({m['missed']}/{m['n']}), "
              f"{_fmt(m['steps_per_wall_s'])} steps/s, max score {_fmt(m['max_score'], '.3f')}")


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=3600.0, help="sim seconds to fly (default one hour)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="sim seed (nominal flight)")
    ap.add_argument("--sample-sim-minutes", type=float, default=1.0, help="RSS / CPU sampling period, sim minutes")
    ap.add_argument("--after-stop", choices=("end", "reset"), default="end",
                    help="end: the stop lands the vehicle (the soak ends); reset: the monitor's stop is "
                         "detached from the bridge, counted, and reset, so the flight goes on")
    ap.add_argument("--model", type=Path, default=REPO / SHIPPED_MODEL)
    ap.add_argument("--faults", type=Path, default=None,
                    help="fault schedule (only to check this script's stop handling; a soak is nominal)")
    ap.add_argument("--json", type=Path, default=None, help="write every number here")
    ap.add_argument("--log-dir", type=Path, default=None, help="node logs (default runs/soak/<time>)")
    ap.add_argument("--wall-limit-s", type=float, default=0.0, help="give up after this many wall s (0: never)")
    ap.add_argument("--domain-id", type=int, default=None)
    args = ap.parse_args(argv)
    from wm_monitor.tools import launching

    print(f"soak: {args.sim_seconds:g} sim s lock-step, seed {args.seed}, after a stop: {args.after_stop}, "
          f"commit {_git_commit()}, load {ps.loadavg()}", flush=True)
    explicit = args.domain_id if args.domain_id is not None else os.environ.get("ROS_DOMAIN_ID")
    if explicit not in (None, ""):
        result = run(args, int(explicit))
    else:
        with launching.reserve_domain_id(random.randrange(len(launching.DOMAIN_IDS))) as domain:
            result = run(args, domain)
    print_report(result)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=str), encoding="utf-8")
        print(f"wrote {args.json}")
    ok = not result["false_stops"] and result["outcome"].startswith("max_steps")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
