"""Latency from an /odom message to the matching /anomaly_score, p50/p99, at 30 Hz, on one core.

Target (issue 4): end-to-end p99 <= 15 ms. Two set-ups, every process pinned to the same CPU (this
script sets its own affinity before it starts the nodes, which inherit it):

0. ``inproc``: no DDS: the monitor node's callbacks (/imu, /odom, prediction) called directly in
   this process, the node's own CPU cost per step (not a latency: the floor the others add to).
   ``relay``: the same feed into ``relay_node.py``, a no-op node that answers each /odom at once:
   the floor of any Python ROS node on this machine (DDS, executor, scheduling).
1. ``alone``: the ``monitor`` node fed by this script at 30 Hz (wall): /clock, /imu, /odom, then the
   prediction of that step (exact, so nothing trips) and the task state. Latency = receipt of the
   score here - publication of the odometry here (one clock).
2. ``pipeline`` (needs the model): sim_bridge in real time at 30 Hz + policy + world_model + monitor,
   the demo's processes (the monitor's emergency_stop remapped to a topic nobody reads, so that a
   trip cannot end the flight). This script is an independent subscriber of /odom and /anomaly_score;
   latency = receipt of the score - receipt of the odometry it answers (both here; a score is paired
   with the newest odometry before it, valid while latencies stay below one 33 ms period; odometry
   without a score before the next one is counted as unmatched).

First a 10 s clock-spin probe (``machine_jitter.stalls``) prints how often this core is taken away
from any process: a period with a stall longer than 15 ms cannot meet the target whatever the code.

The monitor judges state s against predictions made before s, so the world model's own inference
for step s is not on this path, but it runs on the same core at the same moment and competes.

    make build && source activate.bash
    python benchmarks/bench_monitor_latency.py [--seconds 20] [--cpu 0] [--only alone] [--nice -10]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import List, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from machine_jitter import describe_stalls, stalls  # noqa: E402
from wm_monitor.common.paths import SHIPPED_MODEL  # noqa: E402
from wm_monitor.tools import launching  # noqa: E402

TARGET_P99_MS = 15.0
CONTROL_HZ = 30.0
HORIZON = 16
STARTUP_S = 60.0
SETTLE_S = 2.0  # after the first score: let start-up transients (first callbacks, JIT of numpy paths) pass
DEFAULT_MODEL = REPO / SHIPPED_MODEL
UNUSED_STOP_TOPIC = "bench/emergency_stop_not_connected"


def _ms(v: float) -> str:
    return f"{v:.2f} ms" if math.isfinite(v) else f"> {1e3 / CONTROL_HZ:.0f} ms"


def percentiles(latencies_ms: List[float]) -> str:
    """Latencies of every judged state; inf = no score within one control period (censored: it
    counts in the percentiles as slower than any measured one, so misses cannot hide)."""
    a = np.asarray(latencies_ms)
    if a.size == 0:
        return "no samples"
    finite = a[np.isfinite(a)]
    q = {p: _ms(np.percentile(a, p, method='higher')) for p in (50, 90, 99)}
    return (f"n={a.size} ({a.size - finite.size} missed the period)  p50={q[50]}  p90={q[90]}  p99={q[99]}  "
            f"max of measured={finite.max() if finite.size else math.nan:.2f} ms")


def verdict(latencies_ms: List[float]) -> str:
    if not latencies_ms:
        return "NO DATA"
    p99 = float(np.percentile(latencies_ms, 99, method='higher'))
    return f"{'PASS' if p99 <= TARGET_P99_MS else 'FAIL'} (p99 {_ms(p99)} vs target <= {TARGET_P99_MS:g} ms)"


class MonitorDiagnostics:
    """Keeps the monitor's newest /diagnostics values (its own callback time per state)."""

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        from wm_monitor.ros import monitor_node as mn
        from wm_monitor.ros import topics as rt

        self.values: dict = {}
        self._suffix = mn.DIAG_NAME_SUFFIX
        node.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diag, rt.DIAGNOSTICS_QOS)

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            if status.name.endswith(self._suffix):
                self.values = {kv.key: kv.value for kv in status.values}

    def summary(self) -> str:
        v = self.values
        if not v:
            return "no monitor diagnostics received"
        return (f"monitor state callback: mean {float(v['state_callback_ms_mean']):.3f} ms, "
                f"max {float(v['state_callback_ms_max']):.3f} ms over {v['states']} states; "
                f"uncovered {v['tracker.uncovered_steps']}, late predictions {v['tracker.late_predictions']}")


def _synthetic(step: int, layout):
    """A hovering circle (level attitude): state for the messages and its full observation vector."""
    from types import SimpleNamespace

    from sim_bridge.quadcopter import SimConfig

    g = SimConfig().gravity
    t = step / CONTROL_HZ
    acc = np.array([-0.5 * math.sin(t), -0.5 * math.cos(t), 0.0])
    s = SimpleNamespace(position=np.array([0.5 * math.sin(t), 0.5 * math.cos(t), 1.0]),
                        orientation=np.array([0.0, 0.0, 0.0, 1.0]),
                        linear_velocity=np.array([0.5 * math.cos(t), -0.5 * math.sin(t), 0.0]),
                        linear_acceleration=acc, angular_velocity=np.array([0.1, -0.1, 0.0]),
                        specific_force=acc + np.array([0.0, 0.0, g]))
    obs = np.zeros(layout.size)
    for group, value in (("position", s.position), ("velocity", s.linear_velocity), ("acceleration", acc),
                         ("angular_velocity", s.angular_velocity), ("attitude", s.orientation)):
        obs[layout.slice(group)] = value
    return s, obs


def _exact_prediction(step: int, layout, stamp):
    """The prediction of ``step`` as the world model publishes it, exactly right (nothing trips):
    the synthetic states of step+1 .. step+n and reward 0."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from wm_monitor.ros import conversions as rc


    pred = JointTrajectory(joint_names=list(layout.names) + ["reward"])
    pred.header.stamp = stamp
    for i in range(1, HORIZON + 1):
        _, obs = _synthetic(step + i, layout)
        d = rc.stamp_from_seconds(i * (1.0 / CONTROL_HZ))
        pred.points.append(JointTrajectoryPoint(positions=list(obs) + [0.0],
                                                time_from_start=Duration(sec=d.sec, nanosec=d.nanosec)))
    return pred


def bench_alone(seconds: float, env: dict, relay: bool = False) -> List[float]:
    """``relay``: feed ``relay_node.py`` (a no-op node) instead of the monitor: the floor."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock as ClockMsg
    from sensor_msgs.msg import Imu, JointState
    from std_msgs.msg import Float32
    from trajectory_msgs.msg import JointTrajectory

    from wm_monitor.ros import conversions as rc

    from wm_monitor.ros import topics as rt
    from wm_monitor.tools.launching import NodeProcess, start_node
    from wm_monitor.task.observation import ObservationLayout

    layout = ObservationLayout()
    rclpy.init()
    node = Node("bench_monitor_feeder")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    clock_pub = node.create_publisher(ClockMsg, rt.CLOCK_TOPIC, rt.CLOCK_QOS)
    odom_pub = node.create_publisher(rc.Odometry, rt.ODOM_TOPIC, rt.STATE_QOS)
    imu_pub = node.create_publisher(Imu, rt.IMU_TOPIC, rt.STATE_QOS)
    pred_pub = node.create_publisher(JointTrajectory, rt.PREDICTION_TOPIC, rt.STREAM_QOS)
    task_pub = node.create_publisher(JointState, rt.TASK_STATE_TOPIC, rt.STREAM_QOS)
    diagnostics = MonitorDiagnostics(node)
    received: List[int] = []
    node.create_subscription(Float32, rt.ANOMALY_SCORE_TOPIC, lambda m: received.append(time.perf_counter_ns()),
                             rt.STREAM_BACKLOG_QOS)
    if relay:
        proc = NodeProcess([sys.executable, str(Path(__file__).with_name("relay_node.py"))], env=env).start()
    else:
        proc = start_node("monitor", env=env, params_files=[REPO / "config" / "monitor.yaml"],
                          parameters={"use_sim_time": True})
    label = "relay" if relay else "alone"
    latencies: List[float] = []
    try:
        deadline = time.monotonic() + STARTUP_S
        while pred_pub.get_subscription_count() == 0 or node.count_publishers(rt.ANOMALY_SCORE_TOPIC) == 0:
            if time.monotonic() > deadline or not proc.running:
                raise RuntimeError(f"monitor did not come up:\n{proc.read_log()[-2000:]}")
            executor.spin_once(timeout_sec=0.05)
        period = 1.0 / CONTROL_HZ
        total = int(seconds * CONTROL_HZ) + HORIZON + int(SETTLE_S * CONTROL_HZ)
        first_judged = HORIZON + int(SETTLE_S * CONTROL_HZ)  # after warm-up and settling
        unmatched = 0
        t_next = time.monotonic()
        for k in range(total):
            state, _ = _synthetic(k, layout)
            stamp = rc.stamp_from_seconds(k * period)
            pred = _exact_prediction(k, layout, stamp)
            imu = rc.state_to_imu(state, stamp)
            odom = rc.state_to_odometry(state, stamp)
            task = JointState(name=["reward"], position=[0.0])
            task.header.stamp = stamp
            while time.monotonic() < t_next:  # wait for the 30 Hz tick, serving callbacks
                executor.spin_once(timeout_sec=max(0.0, t_next - time.monotonic()))
            n_before = len(received)
            clock_pub.publish(ClockMsg(clock=stamp))
            imu_pub.publish(imu)
            sent = time.perf_counter_ns()
            odom_pub.publish(odom)
            pred_pub.publish(pred)
            task_pub.publish(task)
            t_next += period
            while len(received) == n_before and time.monotonic() < t_next:
                executor.spin_once(timeout_sec=max(0.0, min(0.002, t_next - time.monotonic())))
            if k >= first_judged:
                if len(received) > n_before:
                    latencies.append((received[n_before] - sent) / 1e6)
                else:
                    unmatched += 1
                    latencies.append(math.inf)
        executor.spin_once(timeout_sec=0.2)
        print(f"  {label}: {total} steps sent, {len(latencies) - unmatched} matched, "
              f"{unmatched} without a score within one period")
        if not relay:
            print(f"  {label}: {diagnostics.summary()}")
    finally:
        proc.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return latencies


def bench_inproc(steps: int) -> List[float]:
    """The monitor node's own cost per state without DDS: its /imu + /odom callbacks called
    directly in this process (conversion, tracker, decision, publishing), then the prediction."""
    import rclpy

    from wm_monitor.ros import monitor_node as mn
    from wm_monitor.ros import conversions as rc
    from wm_monitor.task.observation import ObservationLayout

    layout = ObservationLayout()
    # Synthetic sim stamps on a wall-clock node: silence the (correct) clock-mismatch warning.
    rclpy.init(args=["--ros-args", "--params-file", str(REPO / "config" / "monitor.yaml"),
                     "-p", "clock_mismatch_warn_s:=1.0e12"])
    node = mn.MonitorNode()
    costs: List[float] = []
    try:
        period = 1.0 / CONTROL_HZ
        for k in range(steps):
            state, _ = _synthetic(k, layout)
            stamp = rc.stamp_from_seconds(k * period)
            pred = _exact_prediction(k, layout, stamp)
            imu, odom = rc.state_to_imu(state, stamp), rc.state_to_odometry(state, stamp)
            started = time.perf_counter_ns()
            node._on_imu(imu)
            node._on_odom(odom)
            node._on_prediction(pred)
            if k >= HORIZON:
                costs.append((time.perf_counter_ns() - started) / 1e6)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return costs


def bench_pipeline(seconds: float, env: dict, model: Path) -> List[float]:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Float32


    from wm_monitor.ros import topics as rt
    from wm_monitor.tools.launching import start_node

    config = REPO / "config"
    sim_time = {"use_sim_time": True}

    def files(name: str) -> list:
        path = config / name
        return [path] if path.is_file() else []

    rclpy.init()
    node = Node("bench_latency_probe")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    diagnostics = MonitorDiagnostics(node)
    events: List[tuple] = []  # (perf_counter_ns, "odom" | "score")
    # Backlog queues: a probe that falls behind must not lose events (it would mis-pair them).
    node.create_subscription(Odometry, rt.ODOM_TOPIC, lambda m: events.append((time.perf_counter_ns(), "odom")),
                             rt.STREAM_BACKLOG_QOS)
    node.create_subscription(Float32, rt.ANOMALY_SCORE_TOPIC,
                             lambda m: events.append((time.perf_counter_ns(), "score")), rt.STREAM_BACKLOG_QOS)
    procs = []
    try:
        # The monitor's stop goes to a topic nobody reads: a trip (e.g. a model the thresholds were
        # not calibrated for) must not end the flight or silence the policy; the score path is unchanged.
        procs.append(start_node("monitor", env=env, params_files=files("monitor.yaml"), parameters=sim_time,
                                remappings={rt.EMERGENCY_STOP_TOPIC: UNUSED_STOP_TOPIC}))
        for name in ("world_model", "policy"):
            procs.append(start_node(name, env=env, params_files=files(f"{name}.yaml"),
                                    parameters={**sim_time, "model_path": str(model)}))
        for p, ready in zip(procs, ("monitoring", "world model ready", "policy ready")):
            p.wait_for_log(ready, STARTUP_S)  # the bridge must not fly while the model loads
        # Real time (not lock-step): the bridge publishes at 30 Hz wall whatever the others do.
        steps = int((seconds + SETTLE_S) * CONTROL_HZ) + HORIZON
        procs.append(start_node("sim_bridge", env=env, params_files=files("sim_bridge.yaml"),
                                parameters={"lock_step": False, "real_time_factor": 1.0, "max_steps": steps}))
        deadline = time.monotonic() + 2 * (seconds + SETTLE_S) + STARTUP_S
        n_states = 0
        while n_states < steps:
            if time.monotonic() > deadline:
                break
            for p in procs:
                if not p.running:
                    raise RuntimeError(f"{p.name} exited:\n{p.read_log()[-2000:]}")
            executor.spin_once(timeout_sec=0.05)
            n_states = sum(1 for _, kind in events if kind == "odom")
        executor.spin_once(timeout_sec=0.2)
    finally:
        for p in reversed(procs):
            p.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    latencies: List[float] = []
    unmatched = 0
    last_odom: Optional[int] = None
    first_score = next((t for t, kind in events if kind == "score"), None)
    settle_ns = int(SETTLE_S * 1e9)
    for t, kind in events:
        if kind == "odom":
            if last_odom is not None and first_score is not None and last_odom > first_score + settle_ns:
                unmatched += 1
                latencies.append(math.inf)
            last_odom = t
        elif last_odom is not None:
            if t > first_score + settle_ns:
                latencies.append((t - last_odom) / 1e6)
            last_odom = None
    print(f"  pipeline: {sum(1 for _, k in events if k == 'odom')} states, {len(latencies) - unmatched} matched scores "
          f"after settling, {unmatched} states without a score before the next state")
    print(f"  pipeline: {diagnostics.summary()}")
    return latencies


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measured flight time per set-up")
    ap.add_argument("--cpu", type=int, default=None, help="CPU to pin everything to (default: lowest allowed)")
    ap.add_argument("--only", choices=("inproc", "relay", "alone", "pipeline"), default=None)
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--nice", type=int, default=0,
                    help="niceness increment for this script and the nodes (e.g. -10: priority over "
                         "background batch work, as a safety monitor would be deployed; needs privileges)")
    ap.add_argument("--stall-probe-s", type=float, default=10.0,
                    help="seconds of clock spinning first, to measure the machine's own stalls")
    args = ap.parse_args()
    cpu = args.cpu if args.cpu is not None else min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})  # children (the nodes) inherit it: one core for everything
    if args.nice:
        os.nice(args.nice)  # inherited too
    explicit = os.environ.get("ROS_DOMAIN_ID")
    if explicit:
        return _run(args, cpu, explicit)
    # Hold a domain no test, demo or soak on this machine holds (an unreserved one cross-talked
    # with a soak flight once: its nodes judged the other flight's states).
    with launching.reserve_domain_id(os.getpid()) as domain:
        return _run(args, cpu, str(domain))


def _run(args: argparse.Namespace, cpu: int, domain: str) -> int:
    env = {"ROS_DOMAIN_ID": domain, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    os.environ.update(env)
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"odom -> /anomaly_score latency at {CONTROL_HZ:g} Hz, all processes on CPU {cpu} "
          f"(of {os.cpu_count()}; load average {load}), niceness {os.nice(0)}, ROS_DOMAIN_ID {domain}, "
          f"{args.seconds:g} s per set-up")
    # The machine's own floor: periods in which any process on this core is not run (see machine_jitter)
    print(describe_stalls(stalls(args.stall_probe_s)))
    results = {}
    if args.only in (None, "inproc"):
        results["inproc"] = bench_inproc(int(args.seconds * CONTROL_HZ) + HORIZON)
    if args.only in (None, "relay"):
        results["relay"] = bench_alone(args.seconds, env, relay=True)
    if args.only in (None, "alone"):
        results["alone"] = bench_alone(args.seconds, env)
    if args.only in (None, "pipeline"):
        if args.model.is_file():
            results["pipeline"] = bench_pipeline(args.seconds, env, args.model)
        else:
            print(f"  pipeline: skipped, no model at {args.model}")
    for name, lat in results.items():
        tail = "(CPU cost per step, not a latency)" if name == "inproc" else f"-> {verdict(lat)}"
        print(f"{name:>9}: {percentiles(lat)}  {tail}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
