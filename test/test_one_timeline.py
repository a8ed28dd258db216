"""One timeline: the same seed flown through the DDS nodes (each in its own process, lock-step) and
headless (``evaluation.headless_flight.fly``, what the benchmark and calibration run) gives the same
flight and the same per-step scores, for a nominal flight and for a sensor fault on each field
odometry and the IMU report (position, velocity, specific force, angular velocity).

The nodes run the shipped model with the calibrated config/monitor.yaml, except that the decision
thresholds are raised out of reach: this test compares scores, and a trip would land the vehicle
(the headless side then flies on, in the benchmark's "continue" mode). The nodes are started once;
each flight is a fresh bridge (a new flight for every node: stamps restart at 0).

Pass rules, fixed before the first run: the flight (odometry positions vs the headless
observation's) agrees to 1e-5 m (the observation is float32); the smoothed early score (what drives
the stop) of every judged state agrees to rtol 1e-3 + atol 1e-3 (the node imagines with the numpy
kernel, one start at a time, the benchmark batches starts in torch: float32 rounding differs);
the same states are judged; each fault moves the score by more than 100 x that tolerance (else the
comparison would show nothing).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest
from dds_helpers import spin_until
import yaml
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from sim_bridge.quadcopter import SimConfig
from wm_monitor.agent.agent import load_agent
from wm_monitor.common.paths import SHIPPED_MODEL
from wm_monitor.evaluation.headless_flight import DetectorBank, fly, monitored_variables
from wm_monitor.monitor.params import load_monitor_params
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.ros.wire_formats import ERRORS_EARLY, ERRORS_SMOOTHED, errors_from_message
from wm_monitor.task.flight_env import FlightEnv
from wm_monitor.tools.launching import NodeProcess, start_node

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
MODEL = REPO / SHIPPED_MODEL
SECONDS = 4.0
ONSET_S = 1.5
CONTROL_HZ = SimConfig().control_hz
STEPS = int(round(SECONDS * CONTROL_HZ))
SEED = 777001  # not a calibration or evaluation seed (those are >= 100000 in blocks; checked below)
OUT_OF_REACH = 1e12
STARTUP_S = 90.0
FLIGHT_TIMEOUT_S = 120.0
LOCK_STEP_TIMEOUT_S = 3.0
FLIGHT_TOL_M = 1e-5
SCORE_RTOL, SCORE_ATOL = 1e-3, 1e-3
FAULT_EFFECT_MIN = 100 * SCORE_ATOL  # a fault's effect on the score, far above the tolerance

SENSOR_FAULTS = {
    "nominal": None,
    "position": {"field": "position", "bias": [0.1, 0.0, 0.0]},
    "velocity": {"field": "linear_velocity", "bias": [0.3, 0.0, 0.0]},
    "specific_force": {"field": "specific_force", "bias": [0.0, 0.0, 1.5]},
    "angular_velocity": {"field": "angular_velocity", "bias": [0.0, 0.0, 0.3]},
}

pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason=f"no trained model at {MODEL}")


def faults_of(name: str) -> List[dict]:
    spec = SENSOR_FAULTS[name]
    return [] if spec is None else [{"type": "sensor", "start": ONSET_S, **spec}]


class Listener:
    """Odometry positions and monitor error rows by step, for the flight in progress."""

    def __init__(self, context) -> None:
        self.node = Node("timeline_listener", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.positions: Dict[int, np.ndarray] = {}
        self.rows: Dict[int, Dict[str, float]] = {}
        self.node.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STATE_BACKLOG_QOS)
        self.node.create_subscription(JointState, rt.MONITOR_ERRORS_TOPIC, self._on_row, rt.STREAM_BACKLOG_QOS)

    def step_of(self, stamp) -> int:
        return int(round(rc.stamp_to_seconds(stamp) * CONTROL_HZ))

    def _on_odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self.positions[self.step_of(msg.header.stamp)] = np.array([p.x, p.y, p.z])

    def _on_row(self, msg: JointState) -> None:
        self.rows[self.step_of(msg.header.stamp)] = errors_from_message(msg)

    def clear(self) -> None:
        self.positions.clear()
        self.rows.clear()

    def spin_until(self, condition, timeout_s: float, what: str, procs: List[NodeProcess]) -> None:
        spin_until(self.executor, condition, timeout_s, what, procs, may_exit=("sim_bridge",))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture(scope="module")
def node_flights(tmp_path_factory, built_workspace):
    """Every flight of SENSOR_FAULTS through DDS: name -> (positions, rows) by step."""
    import os

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from wm_monitor.tools.launching import reserve_domain_id

    tmp = tmp_path_factory.mktemp("timeline")
    monitor_yaml = tmp / "monitor.yaml"
    doc = yaml.safe_load((CONFIG / "monitor.yaml").read_text())
    doc["monitor"]["ros__parameters"]["decision"].update(
        {"warn_threshold": OUT_OF_REACH, "error_threshold": OUT_OF_REACH})
    monitor_yaml.write_text(yaml.safe_dump(doc))
    results = {}
    patch = pytest.MonkeyPatch()
    with reserve_domain_id(os.getpid() * 7 + 5003) as domain:
        env = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        for key, value in env.items():
            patch.setenv(key, value)
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        listener = Listener(context)
        sim_time = {"use_sim_time": True}
        procs: List[NodeProcess] = []
        try:
            procs.append(start_node("monitor", env=env, params_files=[monitor_yaml], parameters=sim_time))
            for name in ("world_model", "policy"):
                # A command later than command_wait_s (wall) makes the world model imagine with its own
                # actor's action: equal to float rounding, but the filter's argmax can then flip, and the
                # flights would differ by machine load, not by timeline. Lock-step waits for both anyway.
                extra = {"command_wait_s": LOCK_STEP_TIMEOUT_S} if name == "world_model" else {}
                procs.append(start_node(name, env=env, params_files=[CONFIG / f"{name}.yaml"],
                                        parameters={**sim_time, "model_path": str(MODEL), **extra}))
            for p, ready in zip(procs, ("monitoring", "world model ready", "policy ready")):
                p.wait_for_log(ready, STARTUP_S)
            for name in SENSOR_FAULTS:
                listener.clear()
                schedule = tmp / f"{name}.yaml"
                schedule.write_text(yaml.safe_dump({"faults": faults_of(name)}))
                bridge = start_node("sim_bridge", env=env, params_files=[CONFIG / "sim_bridge.yaml"], parameters={
                    "fault_schedule_file": str(schedule) if faults_of(name) else "", "lock_step": True,
                    "seed": SEED, "sync_prediction_topic": rt.PREDICTION_TOPIC, "max_steps": STEPS,
                    "command_timeout_s": LOCK_STEP_TIMEOUT_S, "min_subscribers": 4})
                try:
                    last_row = STEPS - 16  # eq. 1 of base T - n completes with state T
                    listener.spin_until(lambda: last_row in listener.rows and STEPS in listener.positions,
                                        FLIGHT_TIMEOUT_S, f"the {name} flight", procs + [bridge])
                finally:
                    bridge.stop()
                results[name] = (dict(listener.positions), dict(listener.rows))
        finally:
            for p in reversed(procs):
                p.stop()
            listener.close()
            context.try_shutdown()
            patch.undo()
    return results


@pytest.fixture(scope="module")
def headless():
    agent = load_agent(str(MODEL))
    params = load_monitor_params(str(CONFIG / "monitor.yaml"))
    idx, names = monitored_variables(agent.layout, params.monitored_groups)
    bank = DetectorBank(idx, names, agent.layout.slice("attitude").start, detectors=("early",),
                        agent_names=agent.layout.names, monitor_params=params)
    env = FlightEnv(episode_seconds=SECONDS)
    try:
        yield lambda name: fly(agent, env, SEED, bank, faults=faults_of(name))
    finally:
        env.close()


def test_the_seed_is_no_benchmark_seed():
    from wm_monitor.evaluation.detection_suite import DEFAULT_SUITE, LONG_SUITE, QUICK_SUITE, load_suite, scenario_jobs

    for path in (DEFAULT_SUITE, QUICK_SUITE, LONG_SUITE):
        suite = load_suite(path)
        assert SEED not in {job.seed for job in scenario_jobs(suite.scenarios)}
    cal = load_monitor_params(str(CONFIG / "monitor.yaml")).calibration
    assert SEED not in set(cal.seeds)


@pytest.mark.parametrize("name", list(SENSOR_FAULTS))
def test_nodes_and_headless_fly_and_score_the_same(name, node_flights, headless):
    positions, rows = node_flights[name]
    record = headless(name)
    assert record.termination_reason is None, f"headless {name} flight ended early: {record.termination_reason}"
    position = record.obs[:, :3]
    steps = sorted(positions)
    assert steps == list(range(STEPS + 1)), "every state of the node flight was seen"
    node_pos = np.array([positions[s] for s in steps])
    np.testing.assert_allclose(node_pos, position, atol=FLIGHT_TOL_M, err_msg="the flights differ")

    bases = sorted(rows)
    node_smoothed = np.array([rows[b][ERRORS_SMOOTHED] for b in bases])
    node_raw = np.array([rows[b][ERRORS_EARLY] for b in bases])
    judged = np.isfinite(node_raw)
    assert judged.sum() >= STEPS - 2 * 16 - 2, "the nodes judged (nearly) every state after the warm-up"
    np.testing.assert_array_equal(judged, np.isfinite(record.early_raw[bases]), err_msg="same states judged")
    print(f"{name}: {judged.sum()} judged states; max |position diff| {np.abs(node_pos - position).max():.2e} m, "
          f"max |score diff| {np.abs(node_smoothed[judged] - record.early_smoothed[bases][judged]).max():.2e}")
    np.testing.assert_allclose(node_smoothed[judged], record.early_smoothed[bases][judged],
                               rtol=SCORE_RTOL, atol=SCORE_ATOL, err_msg=f"{name}: scores differ")
    if name != "nominal":
        # The fault must move the score by far more than the tolerance, or the test compares nothing:
        # the same seed without the fault is the same flight up to the onset.
        nominal = node_flights["nominal"][1]
        onset = int(round(ONSET_S * CONTROL_HZ))
        effect = max(abs(rows[b][ERRORS_SMOOTHED] - nominal[b][ERRORS_SMOOTHED]) for b in bases
                     if b > onset and b in nominal and math.isfinite(nominal[b][ERRORS_SMOOTHED]))
        print(f"{name}: the fault moved the smoothed score by up to {effect:.3g}")
        assert effect > FAULT_EFFECT_MIN, f"the {name} fault moved the score by only {effect:.3g}"
