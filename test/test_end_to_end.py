"""The whole node suite through DDS, each node in its own process: sim_bridge (lock-step) + policy +
world_model + monitor on the shipped model and the calibrated config/monitor.yaml (thresholds are
not tuned here), on a sim seed the calibration did not fly. A nominal flight trips no stop; the
paper's push (config/faults/push_paper.yaml, step 240) trips it within 0.5 s of the onset, in sim
time, and the flight goes on: the monitor's own stop makes the bridge hold and land (touchdown on
/sim/landed, the stop's reason on the bridge's /diagnostics).

Timing is taken from stamps, never from wall time: the onset is the schedule's start (s since
reset, the bridge's stamps); the stop's time is ``trip_time`` on the monitor's /diagnostics, the
stamp of the state whose judgement tripped it. The bridge runs lock-step and also waits for the
world model's prediction of each step (``sync_prediction_topic``, as in the demo), so no node can
fall behind the sim: the verdict for each step is formed before the sim moves on.

Skipped, with the reason, when the shipped model (common.paths.SHIPPED_MODEL) is not there (set
WM_MONITOR_E2E_MODEL to try another checkpoint while developing; the thresholds then may not fit it).
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Dict, List, Optional

import pytest
from dds_helpers import WatcherNode
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from std_msgs.msg import Bool, Float32

from sim_bridge.faults import FaultSchedule
from sim_bridge.quadcopter import SimConfig
from wm_monitor.ros import monitor_node as mn
from wm_monitor.monitor.params import load_monitor_params
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.common.paths import SHIPPED_MODEL
from wm_monitor.tools.launching import NodeProcess, start_node

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
MODEL = Path(os.environ.get("WM_MONITOR_E2E_MODEL", REPO / SHIPPED_MODEL))
PUSH = CONFIG / "faults" / "push_paper.yaml"
MAX_DELAY_S = 0.5            # issue: the push trips the stop within 0.5 s of its onset
NOMINAL_S = 10.0             # sim seconds of the nominal flight
AFTER_ONSET_S = 1.5          # sim seconds flown after the push's onset (>> MAX_DELAY_S: a late stop shows)
LANDING_S = 10.0             # sim seconds more for the landing after a stop (hold 1 s, ~1 m at 0.3 m/s)
STOP_HANDLED_S = 0.2         # sim s from the monitor's trip stamp to the bridge's stop (DDS, a step or two)
BRIDGE_DIAG = "sim_bridge: commands"
STARTUP_S = 90.0             # torch import + model load + inference warm-up, on a loaded 2-core machine
FLIGHT_TIMEOUT_S = 120.0     # wall limit of one lock-step flight
CONTROL_HZ = SimConfig().control_hz
DRAIN_S = 5.0                # wall s for messages in flight to arrive after the flight ended



def held_out_seed() -> int:
    """A sim seed the calibration did not fly (its seeds are in config/monitor.yaml)."""
    cal = load_monitor_params(str(CONFIG / "monitor.yaml")).calibration
    return 1 + max(cal.seeds) if cal is not None else 0


pytestmark = pytest.mark.skipif(
    not MODEL.is_file(), reason=f"no trained model at {MODEL} (commit {SHIPPED_MODEL} to run)")


class Watcher(WatcherNode):
    """Test-side e-stop handler and observer: states, scores, the stop, the monitor's diagnostics."""

    def __init__(self, context) -> None:
        super().__init__(context, "e2e_watcher")
        self.last_stamp_s = -1.0
        self.stops: List[bool] = []
        self.scores: List[float] = []
        self.diag: Dict[str, str] = {}
        self.bridge: Dict[str, str] = {}
        self.landed_at: Optional[float] = None  # newest state stamp seen when /sim/landed said true
        n = self.node
        n.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STREAM_QOS)
        n.create_subscription(Bool, rt.EMERGENCY_STOP_TOPIC, lambda m: self.stops.append(m.data),
                              rt.EMERGENCY_STOP_QOS)
        # Backlog queues: this process is busy too; a stream reader that falls behind must not lose.
        self.score_sub = n.create_subscription(Float32, rt.ANOMALY_SCORE_TOPIC,
                                               lambda m: self.scores.append(m.data), rt.STREAM_BACKLOG_QOS)
        n.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diag, rt.DIAGNOSTICS_QOS)
        n.create_subscription(Bool, rt.LANDED_TOPIC, self._on_landed, rt.LATCHED_QOS)

    def _on_landed(self, msg: Bool) -> None:
        if msg.data and self.landed_at is None:
            self.landed_at = self.last_stamp_s

    def _on_odom(self, msg: Odometry) -> None:
        self.last_stamp_s = max(self.last_stamp_s, rc.stamp_to_seconds(msg.header.stamp))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.endswith(mn.DIAG_NAME_SUFFIX):
                self.diag = {kv.key: kv.value for kv in status.values}
            elif status.name == BRIDGE_DIAG:
                self.bridge = {**{kv.key: kv.value for kv in status.values}, "message": status.message}



@pytest.fixture
def watcher(rclpy_context):
    w = Watcher(rclpy_context)
    yield w
    w.close()


LOCK_STEP_TIMEOUT_S = 3.0


def fly(ros_env, watcher: Watcher, seconds: float, faults: Optional[Path], stop_when_tripped: bool,
        until_landed: bool = False) -> str:
    """Start monitor, world_model, policy, then the bridge; fly ``seconds`` of sim time (lock-step).
    ``stop_when_tripped``: end the flight at the monitor's trip; ``until_landed``: fly on after it,
    until the bridge's landing touched down and it stopped stepping (up to LANDING_S more).
    Returns the nodes' fallback warnings (a late command or prediction changes what is predicted)."""
    sim_time = {"use_sim_time": True}
    model = {"model_path": str(MODEL)}
    procs: List[NodeProcess] = []
    try:
        procs.append(start_node("monitor", env=ros_env, params_files=[CONFIG / "monitor.yaml"],
                                parameters=sim_time))
        for name in ("world_model", "policy"):
            procs.append(start_node(name, env=ros_env, params_files=[CONFIG / f"{name}.yaml"],
                                    parameters={**sim_time, **model}))
        for p, ready in zip(procs, ("monitoring", "world model ready", "policy ready")):
            p.wait_for_log(ready, STARTUP_S)
        watcher.spin_until(lambda: watcher.stops == [False], STARTUP_S, "the monitor's start-up false", procs)
        # /anomaly_score is VOLATILE: scores sent before discovery matched this reader are not replayed.
        watcher.spin_until(lambda: watcher.score_sub.get_publisher_count() > 0, STARTUP_S,
                           "the monitor's /anomaly_score publisher", procs)
        steps = int(round((seconds + (LANDING_S if until_landed else 0.0)) * CONTROL_HZ))
        bridge = {"fault_schedule_file": str(faults) if faults else "", "lock_step": True, "seed": held_out_seed(),
                  "sync_prediction_topic": rt.PREDICTION_TOPIC, "max_steps": steps,
                  "real_time_factor": 4.0,  # the landing after a stop steps on a timer: 4x real time
                  "diagnostics_period_s": 0.2,
                  # Lock-step waits this long (wall) for a command or prediction before a fallback; on a
                  # loaded 2-core machine a node can stall for over the default 0.5 s, and a hover
                  # fallback changes the flight. The test is about the monitor, not the fallback.
                  "command_timeout_s": LOCK_STEP_TIMEOUT_S}
        procs.append(start_node("sim_bridge", env=ros_env, params_files=[CONFIG / "sim_bridge.yaml"],
                                parameters=bridge))
        end = bridge["max_steps"] / CONTROL_HZ

        def done() -> bool:
            if stop_when_tripped and watcher.diag.get("tripped") == "true":
                return True
            if until_landed and watcher.landed_at is not None and watcher.bridge.get("finished") == "true":
                return True
            last = watcher.diag.get("last_state_step")
            return watcher.last_stamp_s >= end - 1e-6 and last == str(bridge["max_steps"])

        watcher.spin_until(done, FLIGHT_TIMEOUT_S, f"a {seconds:g} s flight", procs)
        watcher.spin_until(lambda: len(watcher.scores) >= int(watcher.diag.get("scores_published", "0")),
                           DRAIN_S, "the published scores", procs)
    finally:
        for p in reversed(procs):
            p.stop()
    fallbacks = [f"{p.name}: {line.strip()}" for p in procs for line in p.read_log().splitlines()
                 if "no command within" in line or "sync timeout" in line or "no prediction for" in line]
    return "\n".join(fallbacks[-10:]) or "no fallbacks logged"


def test_nominal_flight_trips_no_stop(ros_env, watcher):
    fallbacks = fly(ros_env, watcher, NOMINAL_S, None, stop_when_tripped=True)
    d = watcher.diag
    assert d["calibrated"] == "true", "config/monitor.yaml must be calibrated (run `calibrate`)"
    assert d["tripped"] == "false" and True not in watcher.stops, (
        f"false stop at step {d.get('trip_step')} (t = {d.get('trip_time')} s): {d.get('trip_reason')}; "
        f"late predictions {d.get('tracker.late_predictions')}, node fallbacks:\n{fallbacks}")
    states = int(round(NOMINAL_S * CONTROL_HZ)) + 1
    # (a first state the lock-step bridge re-sent while the policy started is a counted duplicate)
    assert int(d["states"]) - int(d["tracker.duplicate_observations"]) == states and d["tracker.missed_steps"] == "0", \
        "every state reached the monitor"
    judged = states - int(d["tracker.warmup_steps"])
    assert d["scores_published"] == str(judged) and d["tracker.uncovered_steps"] == "0", "every state judged"
    assert len(watcher.scores) == judged and all(math.isfinite(s) for s in watcher.scores)


def test_paper_push_trips_the_stop_within_half_a_second_and_the_stop_lands_the_vehicle(ros_env, watcher):
    onset = min(f.start for f in FaultSchedule.from_yaml(str(PUSH)).faults)
    fly(ros_env, watcher, onset + AFTER_ONSET_S, PUSH, stop_when_tripped=False, until_landed=True)
    d = watcher.diag
    assert d["calibrated"] == "true", "config/monitor.yaml must be calibrated (run `calibrate`)"
    assert d["tripped"] == "true", (
        f"no stop within {AFTER_ONSET_S} s of the push at {onset} s (score now {d.get('score')})")
    trip_time = float(d["trip_time"])
    assert trip_time >= onset, f"stop at {trip_time} s, before the push at {onset} s: a false alarm"
    delay = trip_time - onset
    print(f"push at {onset:.3f} s, stop at {trip_time:.3f} s (step {d['trip_step']}): delay {delay:.3f} s; "
          f"{d['trip_reason']}")
    assert delay <= MAX_DELAY_S, f"stop {delay:.3f} s after the onset (limit {MAX_DELAY_S} s)"
    assert d["trip_reason"].startswith("smoothed early score"), d["trip_reason"]  # the score, not a stale trip
    assert True in watcher.stops

    # The monitor's own stop lands the vehicle: the bridge takes it, holds, descends and touches down.
    b = watcher.bridge
    assert watcher.landed_at is not None and b.get("landed") == "true", f"no touchdown: {b}"
    assert b["emergency_stop"] == "true" and b["stop_reason"] == "emergency_stop received", b
    assert b["message"] == "emergency stop: emergency_stop received" and b["landing_phase"] == "landed", b
    stop_time = float(b["stop_time"])
    print(f"bridge stop at {stop_time:.3f} s (+{stop_time - trip_time:.3f} s after the trip stamp), "
          f"touchdown by {watcher.landed_at:.3f} s, collisions {b['collisions']}")
    # trip stamp (ns-rounded) and step time may differ in the last digits at the same step
    assert trip_time - 0.5 / CONTROL_HZ <= stop_time <= trip_time + STOP_HANDLED_S
    assert stop_time < watcher.landed_at <= stop_time + LANDING_S
    assert b["collisions"] == "0", "touchdown counted as a crash"
