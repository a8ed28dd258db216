"""Never fail open, through DDS: the whole suite (sim_bridge + policy + world_model + monitor, each its
own process, the shipped model and the calibrated config/monitor.yaml), and one node killed mid-flight.
Whatever dies, the vehicle must land:

(a) the world model dies -> the monitor goes STALE, trips "stale: ..." and the bridge lands; the trip
    is in the latch file, and (d) a monitor restarted afterwards comes back tripped: a handler that
    subscribes after the restart receives ``true``;
(b) the monitor dies -> the bridge's heartbeat watchdog lands the vehicle;
(c) the policy dies -> after ``command_loss_land_s`` of fallback steps the bridge lands;
(e) the bridge's clock stops (SIGSTOP: the sim, its states and /clock freeze) -> the monitor says
    STALE "no state for ... s of wall time" (the frozen sim cannot move, and with sim time frozen
    the node clock stands still too: no trip, by design, runtime/monitor.py ``poll``); once the
    clock runs on, as a vehicle's system clock does, it trips "stale: no state ... of node-clock
    time"; resumed (SIGCONT), the bridge finds the latched stop and lands.

(a)-(c) run twice: in lock-step (the bridge waits for every command, prediction and heartbeat:
deterministic) and in real time (a wall timer at ``real_time_factor`` 1, as on a vehicle: nobody
waits for anybody); (e) in real time only (a lock-step sim also stops when it waits).

Every bound is in sim time (stamps), never wall time, except (e)'s STALE, which is wall time by
design. The kill's sim time is the newest state stamp this test had seen when it sent the signal:
the bridge can only be at or past it, so a delay measured from it is never shorter than the true
one. The pure rules: test_fail_safe_logic.py.
"""
from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path
from typing import Dict, List, Optional

import pytest
from dds_helpers import WatcherNode
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Bool

from sim_bridge.quadcopter import SimConfig
from wm_monitor.common.paths import SHIPPED_MODEL
from wm_monitor.monitor.params import load_monitor_params
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import monitor_node as mn
from wm_monitor.ros import topics as rt
from wm_monitor.runtime.monitor import MonitorNodeConfig
from wm_monitor.tools.launching import NodeProcess, start_node

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
MODEL = REPO / SHIPPED_MODEL
CONTROL_HZ = SimConfig().control_hz
STARTUP_S = 90.0             # torch import + model load on a loaded 2-core machine
WAIT_S = 60.0                # wall limit for each phase of a flight
KILL_AT_S = 1.5              # sim s: past the monitor's warm-up (16 steps), judging
STOP_WITHIN_S = 1.0          # issue: the landing starts within 1.0 s of sim time of the kill
DDS_REPAIR_WALL_S = 3.0      # Fast DDS's default heartbeat period: a lost reliable sample is resent by then
COMMAND_TIMEOUT_S = 0.3      # wall s a lock-step step waits for a command / prediction / heartbeat
                             # (real time: the oldest command still flown)
COMMAND_LOSS_LAND_S = 1.0    # the default: 30 fallback steps
SLACK_STEPS = 6              # steps the policy may still have answered after the newest stamp seen here
BRIDGE_DIAG = "sim_bridge: commands"
SEED = 777002                # not a calibration or evaluation seed
LOCK_STEP, REAL_TIME = "lock_step", "real_time"
MODES = (LOCK_STEP, REAL_TIME)
WALL_STATE_TIMEOUT_S = MonitorNodeConfig().wall_state_timeout_s  # the monitor's default, 1.0 s
# wall s the STALE "of wall time" may come after wall_state_timeout_s: the 10 Hz poll publishes a change
# of level at once, but when the last state was already STALE (no prediction covered it) the new reason
# goes out with the next diagnostics heartbeat; plus a busy core
STALE_WALL_SLACK_S = MonitorNodeConfig().diagnostics_period_s + 0.5
REAL_TIME_FACTOR = 0.5       # real time at half speed: see start_suite
CLOCK_PERIOD_S = 0.01        # wall s between the /clock messages this test sends in (e)
WALL_STALE_RE = re.compile(r"no state for ([0-9.]+) s of wall time")

pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason=f"no trained model at {MODEL}")


class Watcher(WatcherNode):
    """Newest state stamp, the bridge's and the monitor's diagnostics, the stop, sim/landed."""

    def __init__(self, context) -> None:
        super().__init__(context, "fail_safe_watcher")
        self.last_stamp_s = -1.0
        self.bridge: Dict[str, str] = {}
        self.monitor: Dict[str, str] = {}
        self.monitor_stale: Dict[str, str] = {}  # the first STALE "of wall time" status
        self.landed: List[bool] = []
        self.stops: List[bool] = []
        n = self.node
        n.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STREAM_QOS)
        n.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diag, rt.DIAGNOSTICS_QOS)
        n.create_subscription(Bool, rt.LANDED_TOPIC, lambda m: self.landed.append(m.data), rt.LATCHED_QOS)
        n.create_subscription(Bool, rt.EMERGENCY_STOP_TOPIC, lambda m: self.stops.append(m.data),
                              rt.EMERGENCY_STOP_QOS)

    def _on_odom(self, msg: Odometry) -> None:
        self.last_stamp_s = max(self.last_stamp_s, rc.stamp_to_seconds(msg.header.stamp))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name == BRIDGE_DIAG:
                self.bridge = {**values, "message": status.message}
            elif status.name.endswith(mn.DIAG_NAME_SUFFIX):
                self.monitor = {**values, "message": status.message, "level": bytes(status.level)}
                # (a late prediction in real time gives a passing STALE of another kind: not this one)
                if (status.level == DiagnosticStatus.STALE and WALL_STALE_RE.search(status.message)
                        and not self.monitor_stale):
                    self.monitor_stale = dict(self.monitor)



@pytest.fixture
def watcher(rclpy_context):
    w = Watcher(rclpy_context)
    yield w
    w.close()


def start_suite(ros_env, monitor_params: Optional[dict] = None, monitor_remap: Optional[dict] = None,
                mode: str = LOCK_STEP, bridge_params: Optional[dict] = None) -> Dict[str, NodeProcess]:
    """monitor, world_model, policy, then the bridge (which arms on the monitor's heartbeat)."""
    sim_time = {"use_sim_time": True}
    procs: Dict[str, NodeProcess] = {}
    procs["monitor"] = start_node("monitor", env=ros_env, params_files=[CONFIG / "monitor.yaml"],
                                  parameters={**sim_time, **(monitor_params or {})}, remappings=monitor_remap)
    for name in ("world_model", "policy"):
        procs[name] = start_node(name, env=ros_env, params_files=[CONFIG / f"{name}.yaml"],
                                 parameters={**sim_time, "model_path": str(MODEL)})
    for name, ready in (("monitor", "monitoring"), ("world_model", "world model ready"), ("policy", "policy ready")):
        procs[name].wait_for_log(ready, STARTUP_S)
    bridge = {"seed": SEED, "min_subscribers": 4,  # monitor, world model, policy, this test
              "command_timeout_s": COMMAND_TIMEOUT_S, "command_loss_land_s": COMMAND_LOSS_LAND_S,
              "diagnostics_period_s": 0.2}
    if mode == LOCK_STEP:
        bridge.update(lock_step=True, sync_prediction_topic=rt.PREDICTION_TOPIC,
                      real_time_factor=4.0)  # the landing after a stop steps on a timer: 4x faster than real time
    else:
        # Real-time mode: the bridge steps on its wall timer and waits for nobody. At half speed
        # (15 steps per wall s): on the shared 2-core machine, beside other engineers' flights, the
        # world model took up to 35 ms per state, more than a 30 Hz period, and the monitor then
        # (rightly) stopped nominal flights before the kill. Every bound here is in sim time, so
        # the factor does not change them; command_timeout_s (wall) is COMMAND_TIMEOUT_S *
        # REAL_TIME_FACTOR of sim time.
        bridge.update(lock_step=False, real_time_factor=REAL_TIME_FACTOR)
    bridge.update(bridge_params or {})
    procs["sim_bridge"] = start_node("sim_bridge", env=ros_env, params_files=[CONFIG / "sim_bridge.yaml"],
                                     parameters=bridge)
    return procs


def kill(proc: NodeProcess) -> None:
    """SIGKILL: a crash, no clean shutdown."""
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout_s=10.0)


def fly_to_kill_time(watcher: Watcher, procs: Dict[str, NodeProcess]) -> None:
    watcher.spin_until(lambda: watcher.last_stamp_s >= KILL_AT_S, WAIT_S, f"{KILL_AT_S} s of flight",
                       list(procs.values()))
    assert watcher.bridge.get("emergency_stop") == "false", f"stopped before the kill: {watcher.bridge}"


def fly_then_kill(watcher: Watcher, procs: Dict[str, NodeProcess], victim: str) -> float:
    """Fly to KILL_AT_S of sim time, kill ``victim``; returns the kill's sim time (see module doc)."""
    fly_to_kill_time(watcher, procs)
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


def wait_for_touchdown(watcher: Watcher, procs: Dict[str, NodeProcess], victim: str) -> None:
    alive = [p for n, p in procs.items() if n != victim]
    watcher.spin_until(lambda: True in watcher.landed, WAIT_S, "/sim/landed", alive)


def stop_all(procs: Dict[str, NodeProcess]) -> None:
    for p in reversed(list(procs.values())):
        if p.running:
            os.kill(p.pid, signal.SIGCONT)  # a process left stopped (e) would not see the SIGINT
        p.stop()


@pytest.mark.parametrize("mode", MODES)
def test_dead_world_model_trips_stale_and_the_latch_survives_a_monitor_restart(ros_env, watcher, tmp_path, mode):
    latch = tmp_path / "monitor_latch.yaml"
    procs = start_suite(ros_env, {"latch_file": str(latch)}, mode=mode)
    try:
        killed_at = fly_then_kill(watcher, procs, "world_model")
        stop_time = wait_for_landing(watcher, procs, "world_model")
        m, b = watcher.monitor, watcher.bridge
        watcher.spin_until(lambda: watcher.monitor.get("tripped") == "true", WAIT_S, "the monitor's diagnostics",
                           [procs["monitor"]])
        m = watcher.monitor
        trip_time = float(m["trip_time"])
        print(f"[{mode}] world model killed at {killed_at:.3f} s; monitor trip at {trip_time:.3f} s "
              f"(+{trip_time - killed_at:.3f} s), bridge stop at {stop_time:.3f} s (+{stop_time - killed_at:.3f} s); "
              f"{m['trip_reason']}")
        assert m["trip_reason"].startswith("stale: no prediction covers the state"), m["trip_reason"]
        assert b["stop_reason"] == "emergency_stop received"
        assert b["mode"] == mode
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


@pytest.mark.parametrize("mode", MODES)
def test_dead_monitor_lands_the_vehicle_by_the_bridge_watchdog(ros_env, watcher, mode):
    procs = start_suite(ros_env, mode=mode)
    try:
        killed_at = fly_then_kill(watcher, procs, "monitor")
        stop_time = wait_for_landing(watcher, procs, "monitor")
        reason = watcher.bridge["stop_reason"]
        print(f"[{mode}] monitor killed at {killed_at:.3f} s; bridge stop at {stop_time:.3f} s "
              f"(+{stop_time - killed_at:.3f} s): {reason}")
        assert reason.startswith("monitor watchdog: no heartbeat for"), reason
        assert watcher.bridge["mode"] == mode
        assert killed_at < stop_time <= killed_at + STOP_WITHIN_S
        assert "fail-safe: monitor watchdog" in procs["sim_bridge"].read_log()
        wait_for_touchdown(watcher, procs, "monitor")
    finally:
        stop_all(procs)


@pytest.mark.parametrize("mode", MODES)
def test_dead_policy_lands_after_command_loss_land_s(ros_env, watcher, mode):
    # The monitor's own stop goes nowhere here (remapped): this test is about the bridge's rule
    # alone, and a hover fallback can look like a fault to the monitor. Its heartbeat still arms
    # the bridge and feeds the watchdog.
    # The monitor watchdog has its own test (above); here its limit is above the rule under test, so
    # that a monitor lagging under a full run's load cannot land the vehicle first (seen once: no
    # heartbeat for 0.53 s of sim time right after the kill; not reproduced in isolation).
    procs = start_suite(ros_env, monitor_remap={rt.EMERGENCY_STOP_TOPIC: "unused_emergency_stop"}, mode=mode,
                        bridge_params={"monitor_timeout_s": 2 * COMMAND_LOSS_LAND_S})
    try:
        killed_at = fly_then_kill(watcher, procs, "policy")
        stop_time = wait_for_landing(watcher, procs, "policy")
        reason = watcher.bridge["stop_reason"]
        print(f"[{mode}] policy killed at {killed_at:.3f} s; bridge stop at {stop_time:.3f} s "
              f"(+{stop_time - killed_at:.3f} s): {reason}")
        steps = int(round(COMMAND_LOSS_LAND_S * CONTROL_HZ))
        assert reason.startswith(f"command loss: {steps} consecutive fallback steps"), reason
        assert watcher.bridge["mode"] == mode
        # Lock-step: every missing command is a fallback step at once (after its wall wait). Real
        # time: the last command is flown while it is younger than command_timeout_s (wall = sim
        # time here), the hover fallback after that ("holding" within COMMAND_TIMEOUT_S of the kill).
        first_fallback_by = 0.0 if mode == LOCK_STEP else COMMAND_TIMEOUT_S * REAL_TIME_FACTOR
        loss = stop_time - killed_at
        assert COMMAND_LOSS_LAND_S - 1e-6 <= loss <= first_fallback_by + COMMAND_LOSS_LAND_S + SLACK_STEPS / CONTROL_HZ
        assert "fail-safe: command loss" in procs["sim_bridge"].read_log()
    finally:
        stop_all(procs)


def test_frozen_bridge_says_stale_by_wall_time_trips_once_the_clock_runs_and_lands_on_resume(ros_env, watcher):
    """(e) "Stop the bridge's clock": SIGSTOP freezes the sim, its states and /clock (real time)."""
    stale_trip_s = load_monitor_params(str(CONFIG / "monitor.yaml")).decision.stale_trip_s
    procs = start_suite(ros_env, mode=REAL_TIME)
    bridge = procs["sim_bridge"]
    others = [p for n, p in procs.items() if n != "sim_bridge"]
    try:
        fly_to_kill_time(watcher, procs)
        os.kill(bridge.pid, signal.SIGSTOP)
        frozen_wall = time.monotonic()

        # 1. The sim's case: sim time (the monitor's node clock) stands still with the vehicle.
        # The monitor cannot judge and says so by wall time, but does not trip: a frozen sim is a
        # frozen vehicle (runtime/monitor.py, poll).
        watcher.spin_until(lambda: watcher.monitor_stale, WAIT_S, "the monitor's STALE by wall time", others)
        stale_after_wall_s = time.monotonic() - frozen_wall
        m = watcher.monitor_stale
        frozen_at = max(watcher.last_stamp_s, int(m["last_state_step"]) / CONTROL_HZ)  # the bridge's last state
        age = float(WALL_STALE_RE.search(m["message"]).group(1))
        print(f"bridge frozen at {frozen_at:.3f} s; monitor STALE after {stale_after_wall_s:.3f} s of wall time "
              f"(seen here): {m['message']}")
        assert WALL_STATE_TIMEOUT_S <= age <= WALL_STATE_TIMEOUT_S + STALE_WALL_SLACK_S, m["message"]  # (age: ms)
        assert m["tripped"] == "false", m

        # 2. A vehicle's clock runs on when its state source dies (the system clock): this test
        # takes over /clock from the frozen sim time, at the sim's pace. The poll path trips.
        clock_from = time.monotonic()
        clock_pub = watcher.node.create_publisher(ClockMsg, rt.CLOCK_TOPIC, rt.CLOCK_QOS)
        tick = watcher.node.create_timer(CLOCK_PERIOD_S, lambda: clock_pub.publish(ClockMsg(clock=rc.stamp_from_seconds(
            frozen_at + REAL_TIME_FACTOR * (time.monotonic() - clock_from)))))
        watcher.spin_until(lambda: watcher.monitor.get("tripped") == "true", WAIT_S, "the monitor's trip", others)
        watcher.node.destroy_timer(tick)
        watcher.node.destroy_publisher(clock_pub)
        m = watcher.monitor
        trip_time = float(m["trip_time"])
        print(f"clock running from {frozen_at:.3f} s: monitor trip at {trip_time:.3f} s "
              f"(+{trip_time - frozen_at:.3f} s of node-clock time); {m['trip_reason']}")
        match = re.match(r"stale: no state for ([0-9.]+) s of node-clock time", m["trip_reason"])
        assert match and float(match.group(1)) > stale_trip_s, m["trip_reason"]
        assert m["level"] == DiagnosticStatus.ERROR
        # (the monitor counts from the node clock when its last state arrived: at or before frozen_at)
        assert frozen_at < trip_time <= frozen_at + STOP_WITHIN_S
        watcher.spin_until(lambda: True in watcher.stops, WAIT_S, "the latched stop", others)

        # 3. Resumed, the bridge lands. Either the latched stop reaches it at once, or - when DDS
        # lost the sample sent while the bridge was stopped - only with the writer's next periodic
        # heartbeat (Fast DDS default 3 s of wall time; seen in about half of the runs here). Then the
        # policy, which did get the stop and no longer commands, makes the bridge land by command
        # loss: COMMAND_LOSS_LAND_S of hover fallback from the first step (after the freeze the
        # newest command is older than command_timeout_s of wall time).
        # The monitor's heartbeat flows again at once (no gap to repair): never the watchdog.
        os.kill(bridge.pid, signal.SIGCONT)
        stop_time = wait_for_landing(watcher, procs, "none")
        b = watcher.bridge
        print(f"bridge resumed: stop at {stop_time:.3f} s (+{stop_time - frozen_at:.3f} s of its sim time after "
              f"the freeze): {b['stop_reason']}")
        assert b["mode"] == REAL_TIME
        # The policy's own copy of the stop may also come only with that repair (up to the 3 s
        # heartbeat period of wall time): it may command for that long after the resume (seen: 7
        # steps, and 1.5 s of sim time under a full test run's load), so the fallback count starts later.
        by_command_loss = COMMAND_LOSS_LAND_S + DDS_REPAIR_WALL_S * REAL_TIME_FACTOR + SLACK_STEPS / CONTROL_HZ
        if b["stop_reason"] == "emergency_stop received":  # at once, or with the DDS repair (seen: +1.53 s)
            assert frozen_at <= stop_time <= frozen_at + STOP_WITHIN_S + DDS_REPAIR_WALL_S * REAL_TIME_FACTOR
        else:
            steps = int(round(COMMAND_LOSS_LAND_S * CONTROL_HZ))
            assert b["stop_reason"].startswith(f"command loss: {steps} consecutive fallback steps"), (
                f"{b}\n--- sim_bridge log\n{bridge.read_log()[-3000:]}")
            assert "EMERGENCY STOP: no more commands" in procs["policy"].read_log()
            assert frozen_at + COMMAND_LOSS_LAND_S - 1e-6 <= stop_time <= frozen_at + by_command_loss
        wait_for_touchdown(watcher, procs, "none")
    finally:
        stop_all(procs)
