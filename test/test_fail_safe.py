"""Never fail open, through DDS: the whole suite (sim_bridge lock-step + policy + world_model +
monitor, each its own process, the shipped model and the calibrated config/monitor.yaml), and one
node killed mid-flight. Whatever dies, the vehicle must land:

(a) the world model dies -> the monitor goes STALE, trips "stale: ..." and the bridge lands; the trip
    is in the latch file, and (d) a monitor restarted afterwards comes back tripped: a handler that
    subscribes after the restart receives ``true``;
(b) the monitor dies -> the bridge's heartbeat watchdog lands the vehicle;
(c) the policy dies -> after ``command_loss_land_s`` of fallback steps the bridge lands.

Every bound is in sim time (stamps), never wall time. The kill's sim time is the newest state stamp
this test had seen when it sent SIGKILL: the bridge can only be at or past it, so a delay measured
from it is never shorter than the true one. The pure rules: test_fail_safe_logic.py.
"""
from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Dict, List, Optional

import pytest
from dds_helpers import spin_until
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Bool

from sim_bridge.quadcopter import SimConfig
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import monitor_node as mn
from wm_monitor.ros import topics as rt
from wm_monitor.tools.launching import NodeProcess, start_node

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
MODEL = REPO / "models" / "square_default.pt"
CONTROL_HZ = SimConfig().control_hz
STARTUP_S = 90.0             # torch import + model load on a loaded 2-core machine
WAIT_S = 60.0                # wall limit for each phase of a flight
KILL_AT_S = 1.5              # sim s: past the monitor's warm-up (16 steps), judging
STOP_WITHIN_S = 1.0          # issue: the landing starts within 1.0 s of sim time of the kill
COMMAND_TIMEOUT_S = 0.3      # wall s a lock-step step waits for a command / prediction / heartbeat
COMMAND_LOSS_LAND_S = 1.0    # the default: 30 fallback steps
SLACK_STEPS = 6              # steps the policy may still have answered after the newest stamp seen here
BRIDGE_DIAG = "sim_bridge: commands"
SEED = 777002                # not a calibration or evaluation seed

pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason=f"no trained model at {MODEL}")


class Watcher:
    """Newest state stamp, the bridge's and the monitor's diagnostics, sim/landed."""

    def __init__(self, context) -> None:
        self.context = context
        self.node = Node("fail_safe_watcher", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.last_stamp_s = -1.0
        self.bridge: Dict[str, str] = {}
        self.monitor: Dict[str, str] = {}
        self.landed: List[bool] = []
        n = self.node
        n.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STREAM_QOS)
        n.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diag, rt.DIAGNOSTICS_QOS)
        n.create_subscription(Bool, rt.LANDED_TOPIC, lambda m: self.landed.append(m.data), rt.LATCHED_QOS)

    def _on_odom(self, msg: Odometry) -> None:
        self.last_stamp_s = max(self.last_stamp_s, rc.stamp_to_seconds(msg.header.stamp))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name == BRIDGE_DIAG:
                self.bridge = {**values, "message": status.message}
            elif status.name.endswith(mn.DIAG_NAME_SUFFIX):
                self.monitor = {**values, "message": status.message}

    def spin_until(self, condition, timeout_s: float, what: str, procs: List[NodeProcess]) -> None:
        spin_until(self.executor, condition, timeout_s, what, procs)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def watcher(rclpy_context):
    w = Watcher(rclpy_context)
    yield w
    w.close()


def start_suite(ros_env, monitor_params: Optional[dict] = None,
                monitor_remap: Optional[dict] = None) -> Dict[str, NodeProcess]:
    """monitor, world_model, policy, then the lock-step bridge (which arms on the monitor's heartbeat)."""
    sim_time = {"use_sim_time": True}
    procs: Dict[str, NodeProcess] = {}
    procs["monitor"] = start_node("monitor", env=ros_env, params_files=[CONFIG / "monitor.yaml"],
                                  parameters={**sim_time, **(monitor_params or {})}, remappings=monitor_remap)
    for name in ("world_model", "policy"):
        procs[name] = start_node(name, env=ros_env, params_files=[CONFIG / f"{name}.yaml"],
                                 parameters={**sim_time, "model_path": str(MODEL)})
    for name, ready in (("monitor", "monitoring"), ("world_model", "world model ready"), ("policy", "policy ready")):
        procs[name].wait_for_log(ready, STARTUP_S)
    procs["sim_bridge"] = start_node("sim_bridge", env=ros_env, params_files=[CONFIG / "sim_bridge.yaml"], parameters={
        "lock_step": True, "seed": SEED, "sync_prediction_topic": rt.PREDICTION_TOPIC,
        "min_subscribers": 4,  # monitor, world model, policy, this test
        "command_timeout_s": COMMAND_TIMEOUT_S, "command_loss_land_s": COMMAND_LOSS_LAND_S,
        "real_time_factor": 4.0,  # the landing after a stop steps on a timer: 4x faster than real time
        "diagnostics_period_s": 0.2})
    return procs


def kill(proc: NodeProcess) -> None:
    """SIGKILL: a crash, no clean shutdown."""
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout_s=10.0)


def fly_then_kill(watcher: Watcher, procs: Dict[str, NodeProcess], victim: str) -> float:
    """Fly to KILL_AT_S of sim time, kill ``victim``; returns the kill's sim time (see module doc)."""
    watcher.spin_until(lambda: watcher.last_stamp_s >= KILL_AT_S, WAIT_S, f"{KILL_AT_S} s of flight",
                       list(procs.values()))
    assert watcher.bridge.get("emergency_stop") == "false", f"stopped before the kill: {watcher.bridge}"
    kill(procs[victim])
    return watcher.last_stamp_s


def wait_for_landing(watcher: Watcher, procs: Dict[str, NodeProcess], victim: str) -> float:
    """Until the bridge says it stopped; returns its stop time - and checks the landing began."""
    alive = [p for name, p in procs.items() if name != victim]
    watcher.spin_until(lambda: watcher.bridge.get("emergency_stop") == "true", WAIT_S, "the bridge's stop", alive)
    b = watcher.bridge
    assert b["landing_phase"] in ("holding", "descending", "landed"), b
    assert b["message"] == f"emergency stop: {b['stop_reason']}"
    return float(b["stop_time"])


def stop_all(procs: Dict[str, NodeProcess]) -> None:
    for p in reversed(list(procs.values())):
        p.stop()


def test_dead_world_model_trips_stale_and_the_latch_survives_a_monitor_restart(ros_env, watcher, tmp_path):
    latch = tmp_path / "monitor_latch.yaml"
    procs = start_suite(ros_env, {"latch_file": str(latch)})
    try:
        killed_at = fly_then_kill(watcher, procs, "world_model")
        stop_time = wait_for_landing(watcher, procs, "world_model")
        m, b = watcher.monitor, watcher.bridge
        watcher.spin_until(lambda: watcher.monitor.get("tripped") == "true", WAIT_S, "the monitor's diagnostics",
                           [procs["monitor"]])
        m = watcher.monitor
        trip_time = float(m["trip_time"])
        print(f"world model killed at {killed_at:.3f} s; monitor trip at {trip_time:.3f} s "
              f"(+{trip_time - killed_at:.3f} s), bridge stop at {stop_time:.3f} s (+{stop_time - killed_at:.3f} s); "
              f"{m['trip_reason']}")
        assert m["trip_reason"].startswith("stale: no prediction covers the state"), m["trip_reason"]
        assert b["stop_reason"] == "emergency_stop received"
        # the monitor's trip stamp is rounded to the nanosecond, the bridge's time is k / control_hz:
        # the same step may differ in the last digits, so compare with half a step of slack
        assert killed_at < trip_time <= stop_time + 0.5 / CONTROL_HZ and stop_time <= killed_at + STOP_WITHIN_S
        assert "tripped: true" in latch.read_text()

        # (d) The monitor crashes and restarts: it comes back tripped from the latch file, and a
        # handler that subscribes only now receives true.
        kill(procs["monitor"])
        procs["monitor"] = start_node("monitor", env=ros_env, params_files=[CONFIG / "monitor.yaml"],
                                      parameters={"use_sim_time": True, "latch_file": str(latch)})
        procs["monitor"].wait_for_log("monitoring", STARTUP_S)
        assert "EMERGENCY STOP restored at start-up" in procs["monitor"].read_log()
        handler = Node("late_estop_handler", context=watcher.context)
        got: List[bool] = []
        handler.create_subscription(Bool, rt.EMERGENCY_STOP_TOPIC, lambda msg: got.append(msg.data),
                                    rt.EMERGENCY_STOP_QOS)
        watcher.executor.add_node(handler)
        watcher.spin_until(lambda: got, WAIT_S, "the restarted monitor's stop at a late handler", [procs["monitor"]])
        assert got == [True]
        watcher.executor.remove_node(handler)
        handler.destroy_node()
    finally:
        stop_all(procs)


def test_dead_monitor_lands_the_vehicle_by_the_bridge_watchdog(ros_env, watcher):
    procs = start_suite(ros_env)
    try:
        killed_at = fly_then_kill(watcher, procs, "monitor")
        stop_time = wait_for_landing(watcher, procs, "monitor")
        reason = watcher.bridge["stop_reason"]
        print(f"monitor killed at {killed_at:.3f} s; bridge stop at {stop_time:.3f} s "
              f"(+{stop_time - killed_at:.3f} s): {reason}")
        assert reason.startswith("monitor watchdog: no heartbeat for"), reason
        assert killed_at < stop_time <= killed_at + STOP_WITHIN_S
        assert "fail-safe: monitor watchdog" in procs["sim_bridge"].read_log()
        alive = [p for n, p in procs.items() if n != "monitor"]
        watcher.spin_until(lambda: True in watcher.landed, WAIT_S, "/sim/landed", alive)
    finally:
        stop_all(procs)


def test_dead_policy_lands_after_command_loss_land_s(ros_env, watcher):
    # The monitor's own stop goes nowhere here (remapped): this test is about the bridge's rule
    # alone, and a hover fallback can look like a fault to the monitor. Its heartbeat still arms
    # the bridge and feeds the watchdog.
    procs = start_suite(ros_env, monitor_remap={rt.EMERGENCY_STOP_TOPIC: "unused_emergency_stop"})
    try:
        killed_at = fly_then_kill(watcher, procs, "policy")
        stop_time = wait_for_landing(watcher, procs, "policy")
        reason = watcher.bridge["stop_reason"]
        print(f"policy killed at {killed_at:.3f} s; bridge stop at {stop_time:.3f} s "
              f"(+{stop_time - killed_at:.3f} s): {reason}")
        steps = int(round(COMMAND_LOSS_LAND_S * CONTROL_HZ))
        assert reason.startswith(f"command loss: {steps} consecutive fallback steps"), reason
        loss = stop_time - killed_at
        assert COMMAND_LOSS_LAND_S - 1e-6 <= loss <= COMMAND_LOSS_LAND_S + SLACK_STEPS / CONTROL_HZ
        assert "fail-safe: command loss" in procs["sim_bridge"].read_log()
    finally:
        stop_all(procs)
