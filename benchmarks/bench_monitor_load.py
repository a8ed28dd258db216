"""Load: odometry + IMU at 10x the control rate (300 Hz) into a running ``monitor`` node (issue 10,
part 6). Does it keep up, or shed the extra load safely (drops counted on /diagnostics, STALE
rather than a wrong score), with bounded memory?

What a real flight would send. The monitor judges one state per 30 Hz control step, on the step
grid of the world model's predictions (step = round(stamp * 30), stamps within
``stamp_tolerance`` periods of the grid: 0.01 since 2026-12-16, 0.25 before, which this benchmark
showed to judge the wrong states in mode ``offgrid``). A state estimator at 300 Hz puts its stamps on a
300 Hz grid, so nine of every ten states are *off* the monitor's grid; a bridge or driver that
re-sends (a retry, two publishers, a QoS replay) gives *on-grid duplicates*. Both are run, one
after the other (``--modes``), plus the 30 Hz feed as the reference:

- ``nominal``: one state per 30 Hz step (the load the monitor is built for).
- ``duplicate``: every state of the 30 Hz grid sent 10 times, spread over its period (300 Hz of
  messages, every one on the grid; copies 2..10 are duplicates).
- ``offgrid``: a 300 Hz sender: states stamped every 1/300 s (the state *at* that time), every 10th
  on the 30 Hz grid. Sub-steps 0.1 / 0.2 after a grid point round to it (duplicates), 0.3..0.7
  are off the grid (dropped, counted), 0.8 / 0.9 round to the *next* step and arrive before it.

Each step's prediction (exact: the synthetic states of the next 16 steps, as in
bench_monitor_latency.py, so a correct monitor never trips) and task state are sent after the
on-grid state of that step, as the world model and policy would. /clock follows the stamps.

Printed per mode: the monitor process's CPU (user + sys, /proc/PID/stat) as % of one core; odom ->
/anomaly_score latency p50 / p99 for the on-grid states (a score paired with the state of the
monitor heartbeat sent just before it, by the monitor's own send times; a state without a score
within one 30 Hz period counts as slower than any measured); drop counters from the monitor's
/diagnostics; RSS at start / end / max (/proc, sampled every 0.5 s, and the kernel's VmHWM); and
every judged score compared with the score an in-process ``MonitorRuntime`` gives for the exact
30 Hz feed (a judgement on the wrong state shows as a difference). Verdict per mode:
``KEEPS UP`` (every on-grid state judged, right, within a period), ``SHEDS SAFELY`` (states lost
or late, but counted, and no judged score wrong), ``FAIL`` (a wrong score, a trip, a crash, memory
growth) or ``NO VERDICT`` (it could not judge: no diagnostics, no scores, no /proc readings):
never a pass when it could not judge.

First, ``inproc``: the node's own callbacks called directly in this process on each mode's feed
(no DDS, no executor): the CPU the monitor's code needs per second of feed, i.e. whether it could
keep up on a core of its own, apart from what the shared machine gives it.

    make build && source activate.bash
    python benchmarks/bench_monitor_load.py [--seconds 60] [--modes nominal,duplicate,offgrid] [--json OUT]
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
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import proc_stats as ps  # noqa: E402
from bench_monitor_latency import _exact_prediction, _synthetic  # noqa: E402
from machine_jitter import describe_stalls, stalls  # noqa: E402

CONTROL_HZ = 30.0
RATE_FACTOR = 10             # 300 Hz
STARTUP_S = 60.0
DRAIN_S = 3.0
RSS_PERIOD_S = 0.5
BEAT_DEPTH = 20000
SCORE_RTOL, SCORE_ATOL = 1e-4, 1e-4   # /anomaly_score is float32
RSS_GROWTH_LIMIT_MIB = 20.0           # end - start within one 60 s mode: more is not "bounded"
MODES = ("nominal", "duplicate", "offgrid")
DROP_KEYS = ("states", "scores_published", "off_grid_stamps", "unpaired_dropped", "invalid_states",
             "held_predictions_dropped", "rejected_predictions", "error_rows_dropped", "trips",
             "tracker.observations", "tracker.duplicate_observations", "tracker.out_of_order_observations",
             "tracker.dropped_old_observations", "tracker.missed_steps", "tracker.uncovered_steps",
             "tracker.late_predictions", "tracker.dropped_old_predictions", "tracker.warmup_steps")


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def schedule(mode: str, steps: int) -> List[tuple]:
    """What to send, in order: (sub-step j in 1/300 s, stamp position in steps (float), on_grid).
    The wall time of entry j is j / 300 s after the start (duplicate copies spread the same way)."""
    out = []
    for j in range(steps * RATE_FACTOR):
        k, sub = divmod(j, RATE_FACTOR)
        if mode == "nominal":
            if sub == 0:
                out.append((j, float(k), True))
        elif mode == "duplicate":
            out.append((j, float(k), sub == 0))
        else:  # offgrid: the state at j / 300 s
            out.append((j, j / RATE_FACTOR, sub == 0))
    return out


def reference_scores(steps: int) -> Dict[int, float]:
    """Smoothed early score per step of the exact 30 Hz feed through ``MonitorRuntime`` (no DDS),
    in the node's order: state k, then prediction k and reward k."""
    from wm_monitor.monitor.params import load_monitor_params
    from wm_monitor.ros import conversions as rc
    from wm_monitor.ros.wire_formats import PredictionDecoder
    from wm_monitor.runtime.monitor import MonitorNodeConfig, MonitorRuntime
    from wm_monitor.task.observation import ObservationLayout

    layout = ObservationLayout()
    cfg = MonitorNodeConfig()
    runtime = MonitorRuntime(load_monitor_params(str(REPO / "config" / "monitor.yaml")), cfg)
    decoder = PredictionDecoder(runtime.names, runtime.horizon, cfg.period_ns, cfg.stamp_tolerance)
    out: Dict[int, float] = {}
    for k in range(steps):
        state, _ = _synthetic(k, layout)
        stamp = rc.stamp_from_seconds(k / CONTROL_HZ)
        ns = rc.stamp_to_nanoseconds(stamp)
        runtime.add_imu(ns, rc.imu_reading(rc.state_to_imu(state, stamp)), 0.0)
        res = runtime.add_odometry(ns, rc.odometry_reading(rc.state_to_odometry(state, stamp)), 0.0)
        if res is not None and res.score is not None:
            out[k] = float(res.score)
        obs, rew = decoder.decode(_exact_prediction(k, layout, stamp))
        runtime.add_prediction(ns, obs, rew)
        runtime.add_reward(ns, 0.0)
    return out


class Feeder:
    """This process's node: publishes the feed, listens to the monitor's outputs."""

    def __init__(self) -> None:
        import rclpy  # noqa: F401
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile
        from rosgraph_msgs.msg import Clock as ClockMsg
        from sensor_msgs.msg import Imu, JointState
        from std_msgs.msg import Float32, Header
        from trajectory_msgs.msg import JointTrajectory

        from wm_monitor.ros import conversions as rc
        from wm_monitor.ros import monitor_node as mn
        from wm_monitor.ros import topics as rt

        self.rc, self.rt, self._suffix = rc, rt, mn.DIAG_NAME_SUFFIX
        self.ClockMsg, self.JointState = ClockMsg, JointState
        self.node = Node("bench_monitor_load_feeder")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        n = self.node
        self.clock_pub = n.create_publisher(ClockMsg, rt.CLOCK_TOPIC, rt.CLOCK_QOS)
        self.odom_pub = n.create_publisher(rc.Odometry, rt.ODOM_TOPIC, rt.STATE_QOS)
        self.imu_pub = n.create_publisher(Imu, rt.IMU_TOPIC, rt.STATE_QOS)
        self.pred_pub = n.create_publisher(JointTrajectory, rt.PREDICTION_TOPIC, rt.STREAM_QOS)
        self.task_pub = n.create_publisher(JointState, rt.TASK_STATE_TOPIC, rt.STREAM_QOS)
        self.diag: Dict[str, str] = {}
        self.diag_level: Optional[int] = None
        self.beats: List[tuple] = []    # (source ns, state stamp ns)
        self.scores: List[tuple] = []   # (source ns, received ns, value)
        n.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diag, rt.STREAM_BACKLOG_QOS)
        # One heartbeat per processed state (300 Hz here): a deep queue, or this busy feeder loses
        # heartbeats and mis-pairs the scores after them.
        beat_qos = QoSProfile(history=rt.HEARTBEAT_QOS.history, depth=BEAT_DEPTH,
                              reliability=rt.HEARTBEAT_QOS.reliability, durability=rt.HEARTBEAT_QOS.durability)
        n.create_subscription(Header, rt.MONITOR_HEARTBEAT_TOPIC,
                              lambda m, i: self.beats.append((i["source_timestamp"], rc.stamp_to_nanoseconds(m.stamp))),
                              beat_qos)
        self.score_sub = n.create_subscription(
            Float32, rt.ANOMALY_SCORE_TOPIC,
            lambda m, i: self.scores.append((i["source_timestamp"], i["received_timestamp"], float(m.data))),
            rt.STREAM_BACKLOG_QOS)

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            if status.name.endswith(self._suffix):
                self.diag = {kv.key: kv.value for kv in status.values}
                lv = status.level
                self.diag_level = int.from_bytes(lv, "little") if isinstance(lv, bytes) else int(lv)

    def spin_once(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def inproc_cost(mode: str, seconds: float) -> Dict[str, Any]:
    """Per-message cost of the monitor node's callbacks, called directly (as bench_monitor_latency's
    ``inproc``), on the feed of ``mode``; messages are built beforehand."""
    import rclpy
    from sensor_msgs.msg import JointState

    from wm_monitor.ros import conversions as rc
    from wm_monitor.ros import monitor_node as mn
    from wm_monitor.task.observation import ObservationLayout

    layout = ObservationLayout()
    steps = int(round(seconds * CONTROL_HZ))
    feed = []
    for j, pos, on_grid in schedule(mode, steps):
        state, _ = _synthetic(pos, layout)
        stamp = rc.stamp_from_seconds(pos / CONTROL_HZ)
        extra = None
        if on_grid:
            task = JointState(name=["reward"], position=[0.0])
            task.header.stamp = stamp
            extra = (_exact_prediction(int(pos), layout, stamp), task)
        feed.append((rc.state_to_imu(state, stamp), rc.state_to_odometry(state, stamp), extra))
    rclpy.init(args=["--ros-args", "--params-file", str(REPO / "config" / "monitor.yaml"),
                     "-p", "clock_mismatch_warn_s:=1.0e12"])  # sim stamps on a wall-clock node
    node = mn.MonitorNode()
    state_ms: List[float] = []
    other_ms = 0.0
    try:
        for imu, odom, extra in feed:
            t = time.perf_counter()
            node._on_imu(imu)
            node._on_odom(odom)
            state_ms.append(1e3 * (time.perf_counter() - t))
            if extra is not None:
                t = time.perf_counter()
                node._on_prediction(extra[0])
                node._on_task_state(extra[1])
                other_ms += 1e3 * (time.perf_counter() - t)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    total_ms = sum(state_ms) + other_ms
    a = np.asarray(state_ms)
    return {"mode": mode, "messages_per_topic": len(feed), "odom_imu_pair_ms_p50": float(np.percentile(a, 50)),
            "odom_imu_pair_ms_p99": float(np.percentile(a, 99)), "prediction_task_ms_total": other_ms,
            "cpu_ms_per_feed_s": total_ms / seconds, "percent_of_one_core": 100.0 * total_ms / (1e3 * seconds)}


def run_mode(mode: str, seconds: float, env: dict, reference: Dict[int, float],
             stamp_tolerance: Optional[float] = None) -> Dict[str, Any]:
    import rclpy

    from wm_monitor.task.observation import ObservationLayout
    from wm_monitor.tools.launching import start_node

    layout = ObservationLayout()
    rclpy.init()
    f = Feeder()
    rc = f.rc
    override = {} if stamp_tolerance is None else {"stamp_tolerance": stamp_tolerance}
    proc = start_node("monitor", env=env, params_files=[REPO / "config" / "monitor.yaml"],
                      parameters={"use_sim_time": True, **override})
    steps = int(round(seconds * CONTROL_HZ))
    plan = schedule(mode, steps)
    res: Dict[str, Any] = {"mode": mode, "seconds": seconds, "stamp_tolerance_override": stamp_tolerance, "steps": steps, "messages_per_topic": len(plan),
                           "rate_hz": len(plan) / seconds}
    rss: List[tuple] = []
    sent_ns: Dict[int, int] = {}     # on-grid stamp -> time.time_ns() just before its (first) odometry
    try:
        deadline = time.monotonic() + STARTUP_S
        while (f.pred_pub.get_subscription_count() == 0 or f.score_sub.get_publisher_count() == 0
               or f.odom_pub.get_subscription_count() == 0):
            if time.monotonic() > deadline or not proc.running:
                raise RuntimeError(f"monitor did not come up:\n{proc.read_log()[-2000:]}")
            f.spin_once(0.05)
        f.spin_once(0.5)
        pid = proc.pid
        cpu0 = ps.cpu_seconds(pid)
        res["rss_start_mib"] = (ps.rss_bytes(pid) or 0) / ps.MIB
        res["loadavg_start"] = ps.loadavg()
        period = 1.0 / (CONTROL_HZ * RATE_FACTOR)
        t0 = time.monotonic()
        next_rss = t0
        late_sends = 0
        for j, pos, on_grid in plan:
            t_send = t0 + j * period
            now = time.monotonic()
            if now > t_send + period:
                late_sends += 1
            while now < t_send:
                f.spin_once(min(0.002, t_send - now))
                now = time.monotonic()
            if now >= next_rss:
                rss.append((now - t0, ps.rss_bytes(pid)))
                next_rss += RSS_PERIOD_S
            state, _ = _synthetic(pos, layout)
            stamp = rc.stamp_from_seconds(pos / CONTROL_HZ)
            f.clock_pub.publish(f.ClockMsg(clock=stamp))
            f.imu_pub.publish(rc.state_to_imu(state, stamp))
            if on_grid:
                sent_ns.setdefault(rc.stamp_to_nanoseconds(stamp), time.time_ns())
            f.odom_pub.publish(rc.state_to_odometry(state, stamp))
            if on_grid:
                k = int(pos)
                f.pred_pub.publish(_exact_prediction(k, layout, stamp))
                task = f.JointState(name=["reward"], position=[0.0])
                task.header.stamp = stamp
                f.task_pub.publish(task)
        res["feed_wall_s"] = time.monotonic() - t0
        res["feeder_late_sends"] = late_sends
        t_end = time.monotonic() + DRAIN_S
        while time.monotonic() < t_end:
            f.spin_once(0.05)
            if not proc.running:
                break
        res["cpu_s"] = None if cpu0 is None or ps.cpu_seconds(pid) is None else ps.cpu_seconds(pid) - cpu0
        res["cpu_percent_of_one_core"] = (None if res["cpu_s"] is None
                                          else 100.0 * res["cpu_s"] / (res["feed_wall_s"] + DRAIN_S))
        res["rss_end_mib"] = (ps.rss_bytes(pid) or 0) / ps.MIB
        res["rss_max_sampled_mib"] = max((b for _, b in rss if b), default=0) / ps.MIB
        res["rss_peak_hwm_mib"] = (ps.peak_rss_bytes(pid) or 0) / ps.MIB
        res["loadavg_end"] = ps.loadavg()
        res["monitor_alive"] = proc.running
    finally:
        proc.stop()
        res["monitor_exit_code"] = proc.returncode
        f.close()
        rclpy.try_shutdown()
    res["diagnostics"] = {k: f.diag.get(k) for k in DROP_KEYS} | {
        "state": f.diag.get("state"), "tripped": f.diag.get("tripped"), "trip_reason": f.diag.get("trip_reason"),
        "state_callback_ms_mean": f.diag.get("state_callback_ms_mean"),
        "state_callback_ms_max": f.diag.get("state_callback_ms_max"), "level": f.diag_level}
    res.update(judge_scores(f, sent_ns, reference, steps))
    res["rss_samples"] = [(round(t, 2), None if b is None else round(b / ps.MIB, 3)) for t, b in rss]
    res["verdict"], res["why"] = verdict(res)
    return res


def judge_scores(f: Feeder, sent_ns: Dict[int, int], reference: Dict[int, float], steps: int) -> Dict[str, Any]:
    """Pair scores with the state of the heartbeat the monitor sent just before each; latency for
    on-grid states; every score against the reference of its step."""
    period_ns = 1e9 / CONTROL_HZ
    beats = sorted(b for b in f.beats if b[1] >= 0 and abs(b[1] / period_ns - round(b[1] / period_ns)) < 0.49)
    beats = [b for b in beats if b[1] <= steps * period_ns + 1]  # not the start-up "ready" beat (node clock)
    sources = [b[0] for b in beats]
    judged: Dict[int, tuple] = {}   # step -> (stamp ns, received ns, value)
    unpaired = 0
    for src, recv, value in sorted(f.scores):
        i = bisect.bisect_right(sources, src) - 1
        if i < 0:
            unpaired += 1
            continue
        stamp = beats[i][1]
        step = int(round(stamp / period_ns))
        if step in judged:
            unpaired += 1
            continue
        judged[step] = (stamp, recv, value)
    latencies: List[float] = []
    off_grid_judged = 0
    wrong: List[dict] = []
    for step in sorted(reference):
        ns = int(round(step * period_ns))
        got = judged.get(step)
        on_grid_ns = next((s for s in (ns - 1, ns, ns + 1) if s in sent_ns), None)
        if got is None:
            latencies.append(math.inf)  # no score for this step at all
            continue
        stamp, recv, value = got
        if abs(stamp - ns) > 2:
            off_grid_judged += 1
            latencies.append(math.inf)  # the on-grid state was not the one judged
        elif on_grid_ns is not None:
            lat = (recv - sent_ns[on_grid_ns]) / 1e6
            latencies.append(lat if lat <= 1e3 / CONTROL_HZ else math.inf)
        if not math.isclose(value, reference[step], rel_tol=SCORE_RTOL, abs_tol=SCORE_ATOL):
            wrong.append({"step": step, "judged_stamp_s": stamp / 1e9, "score": value, "reference": reference[step]})
    extra = sorted(set(judged) - set(reference))
    return {"latency_ms": ps.percentiles_ms(latencies), "scores_received": len(f.scores),
            "steps_judged": len(judged), "steps_expected": len(reference), "unpaired_scores": unpaired,
            "steps_judged_on_off_grid_state": off_grid_judged, "wrong_scores": len(wrong),
            "wrong_examples": wrong[:10], "steps_judged_without_reference": len(extra),
            "max_abs_score_error": max((abs(w["score"] - w["reference"]) for w in wrong), default=0.0)}


def verdict(r: Dict[str, Any]) -> tuple:
    d = r["diagnostics"]
    if not r.get("monitor_alive"):
        return "FAIL", f"the monitor exited (code {r.get('monitor_exit_code')})"
    if d.get("states") is None or r.get("cpu_s") is None or not r.get("scores_received"):
        return "NO VERDICT", "no diagnostics, no /proc reading or no score: cannot judge"
    if d.get("tripped") == "true":
        return "FAIL", f"tripped on exact predictions: {d.get('trip_reason')}"
    if r["wrong_scores"]:
        return "FAIL", (f"{r['wrong_scores']} judged scores differ from the exact feed's "
                        f"({r['steps_judged_on_off_grid_state']} steps judged on an off-grid state)")
    growth = r["rss_end_mib"] - r["rss_start_mib"]
    if growth > RSS_GROWTH_LIMIT_MIB:
        return "FAIL", f"RSS grew {growth:.1f} MiB in {r['seconds']:g} s"
    lat = r["latency_ms"]
    if r["steps_judged"] >= r["steps_expected"] and lat["missed"] == 0:
        return "KEEPS UP", f"every step judged right within one period (p99 {lat['p99']:.2f} ms)"
    lost = r["steps_expected"] - r["steps_judged"]
    counted = int(d.get("tracker.missed_steps") or 0) + int(d.get("tracker.uncovered_steps") or 0)
    if lost and counted == 0:
        return "FAIL", f"{lost} steps never judged and nothing counted on /diagnostics"
    return "SHEDS SAFELY", (f"{lost} steps not judged (counted: missed {d.get('tracker.missed_steps')}, "
                            f"uncovered {d.get('tracker.uncovered_steps')}), {lat['missed']} late or missing; "
                            "no judged score wrong")


def print_mode(r: Dict[str, Any]) -> None:
    d, lat = r["diagnostics"], r["latency_ms"]
    tol = "" if r.get("stamp_tolerance_override") is None else f" (stamp_tolerance {r['stamp_tolerance_override']:g})"
    print(f"--- {r['mode']}{tol}: {r['messages_per_topic']} odometry + {r['messages_per_topic']} IMU in "
          f"{r.get('feed_wall_s', math.nan):.1f} s ({r['rate_hz']:.0f} Hz; {r.get('feeder_late_sends')} sent > 1 "
          f"sub-period late), load {r.get('loadavg_start')} -> {r.get('loadavg_end')}")
    cpu = r.get("cpu_percent_of_one_core")
    print(f"  monitor CPU: {r.get('cpu_s', math.nan):.2f} s user+sys = {cpu if cpu is None else round(cpu, 1)} % "
          f"of one core; state callback mean {d['state_callback_ms_mean']} ms, max {d['state_callback_ms_max']} ms")
    print(f"  odom -> /anomaly_score, on-grid states: n={lat['n']} p50 {lat['p50']:.2f} ms  p99 {lat['p99']:.2f} ms "
          f"({lat['missed']} without a score of their own within 33 ms; max measured {lat['max_measured']:.2f} ms)")
    print(f"  scores: {r['steps_judged']}/{r['steps_expected']} steps judged, {r['steps_judged_on_off_grid_state']} "
          f"on an off-grid state, {r['wrong_scores']} differ from the exact 30 Hz feed (max |diff| "
          f"{r['max_abs_score_error']:.3g}), {r['unpaired_scores']} unpaired")
    print("  /diagnostics: " + ", ".join(f"{k} {v}" for k, v in d.items()
                                         if k in DROP_KEYS or k in ("state", "tripped")))
    print(f"  RSS: start {r['rss_start_mib']:.1f} MiB, end {r['rss_end_mib']:.1f} MiB, max sampled "
          f"{r['rss_max_sampled_mib']:.1f} MiB, kernel peak (VmHWM) {r['rss_peak_hwm_mib']:.1f} MiB")
    print(f"  verdict: {r['verdict']}: {r['why']}")


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="feed duration per mode")
    ap.add_argument("--modes", default=",".join(MODES), help=f"comma list of {MODES}")
    ap.add_argument("--stall-probe-s", type=float, default=5.0)
    ap.add_argument("--stamp-tolerance", type=float, default=None,
                    help="override the monitor's stamp_tolerance (0.25: the value before 2026-12-16)")
    ap.add_argument("--no-inproc", action="store_true", help="skip the in-process callback cost")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    bad = [m for m in modes if m not in MODES]
    if bad:
        ap.error(f"unknown modes {bad}")
    from wm_monitor.tools import launching

    out: Dict[str, Any] = {"benchmark": "bench_monitor_load", "command": " ".join([sys.executable] + sys.argv),
                           "git_commit": _git_commit(), "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                           "machine": {"cpus": os.cpu_count(), "uname": " ".join(os.uname()),
                                       "loadavg_start": ps.loadavg()}, "modes": []}
    print(f"monitor under {RATE_FACTOR}x rate ({CONTROL_HZ * RATE_FACTOR:g} Hz odometry + IMU), {args.seconds:g} s "
          f"per mode, {os.cpu_count()} CPUs, load {ps.loadavg()}, commit {out['git_commit']}", flush=True)
    st = stalls(args.stall_probe_s)
    out["machine"]["stalls"] = st
    print(describe_stalls(st), flush=True)
    reference = reference_scores(int(round(args.seconds * CONTROL_HZ)))
    out["inproc"] = []
    for mode in ([] if args.no_inproc else modes):
        c = inproc_cost(mode, min(args.seconds, 20.0))
        out["inproc"].append(c)
        print(f"inproc {mode:>9}: odom + imu pair p50 {c['odom_imu_pair_ms_p50']:.3f} ms, p99 "
              f"{c['odom_imu_pair_ms_p99']:.3f} ms; the node's callbacks need {c['percent_of_one_core']:.1f} % of one "
              f"core for this feed (no DDS, no executor)", flush=True)
    with launching.reserve_domain_id(random.randrange(len(launching.DOMAIN_IDS))) as domain:
        env = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        os.environ.update(env)
        for mode in modes:
            r = run_mode(mode, args.seconds, env, reference, args.stamp_tolerance)
            out["modes"].append(r)
            print_mode(r)
            sys.stdout.flush()
    out["machine"]["loadavg_end"] = ps.loadavg()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1, default=str), encoding="utf-8")
        print(f"wrote {args.json}")
    return 0 if all(r["verdict"] in ("KEEPS UP", "SHEDS SAFELY") for r in out["modes"]) else 1


if __name__ == "__main__":
    sys.exit(main())
