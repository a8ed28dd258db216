"""monitor node through DDS: the node runs as its own process; a rclpy node in this test process plays
the bridge (/clock, /imu, /odom) and the world model (/world_model/prediction) on a synthetic flight
whose predictions are exact, then breaks them. Thresholds are given here in raw units (uncalibrated),
so the expected trip step follows from the persistence rule alone; the calibrated config is used by
test_end_to_end.py. Plus pure checks of the node's helpers (no DDS)."""
from __future__ import annotations

import math
import shutil
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Callable, Dict, List, Optional

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float32, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from sim_bridge.quadcopter import SimConfig
from wm_monitor.ros import monitor_node as mn
from wm_monitor.ros import wire_formats as wf
from wm_monitor.runtime import monitor as rm
from wm_monitor.runtime.stamps import step_from_stamp
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.monitor.params import Calibration, file_parameters
from wm_monitor.monitor.error_tracker import Normaliser
from wm_monitor.tools.launching import start_node
from wm_monitor.task.observation import ObservationLayout

REPO = Path(__file__).resolve().parents[1]
STARTUP_S = 30.0  # python imports on a loaded 2-core machine
WAIT_S = 10.0
DT = 1.0 / SimConfig().control_hz
N = 16
WARMUP = 16
PERSISTENCE = 3
WARN, ERROR = 0.3, 0.5
WALL_TIMEOUT_S = 0.5
DEVIATION = 10.0  # raw units: the first deviating state alone lifts the EMA (0.3 * 10) over ERROR
LAYOUT = ObservationLayout()  # what the world model sends: the full agent layout
GRAVITY = SimConfig().gravity

PARAMS = {
    "use_sim_time": True, "horizon": N,
    "monitored_groups": ["position", "velocity", "acceleration", "angular_velocity"],
    "score.ema_alpha": 0.3, "score.combine": "mean", "score.min_predictions": 1, "score.warmup_steps": WARMUP,
    "decision.warn_threshold": WARN, "decision.error_threshold": ERROR,
    "decision.persistence_steps": PERSISTENCE, "decision.state_timeout_s": 0.2, "decision.latch": True,
    "calibration.calibrated": False, "poll_period_s": 0.05, "diagnostics_period_s": 0.05,
}


def true_state(step: int) -> SimpleNamespace:
    """A smooth synthetic flight, level attitude (so the IMU's specific force is a + g)."""
    t = step * DT
    w = 1.0
    acc = np.array([-0.5 * w * w * math.sin(w * t), -0.5 * w * w * math.cos(w * t), 0.0])
    return SimpleNamespace(
        position=np.array([0.5 * math.sin(w * t), 0.5 * math.cos(w * t), 1.0]),
        orientation=np.array([0.0, 0.0, 0.0, 1.0]),
        linear_velocity=np.array([0.5 * w * math.cos(w * t), -0.5 * w * math.sin(w * t), 0.0]),
        linear_acceleration=acc,
        angular_velocity=np.array([0.1, -0.1, 0.05 * math.sin(t)]),
        specific_force=acc + np.array([0.0, 0.0, GRAVITY]),
    )


def true_reward(step: int) -> float:
    return 0.1 * math.sin(0.3 * step)


def observation(step: int) -> np.ndarray:
    s = true_state(step)
    obs = np.zeros(LAYOUT.size)
    for group, value in (("position", s.position), ("velocity", s.linear_velocity),
                         ("acceleration", s.linear_acceleration), ("angular_velocity", s.angular_velocity),
                         ("attitude", s.orientation)):
        obs[LAYOUT.slice(group)] = value
    return obs


def stamp(step: int):
    return rc.stamp_from_seconds(step * DT)


def prediction(base: int, joint_names=None, points: int = N) -> JointTrajectory:
    msg = JointTrajectory()
    msg.header.stamp = stamp(base)
    msg.joint_names = list(joint_names or (LAYOUT.names + (wf.REWARD_NAME,)))
    for i in range(1, points + 1):
        values = list(observation(base + i)) + [true_reward(base + i)]
        d = rc.stamp_from_seconds(i * DT)
        msg.points.append(JointTrajectoryPoint(positions=values[:len(msg.joint_names)],
                                               time_from_start=Duration(sec=d.sec, nanosec=d.nanosec)))
    return msg


class FakeFlight:
    """Test-side nodes: the 'bridge + world model + policy' publisher, an independent score listener,
    a diagnostics listener and e-stop handlers (created on demand, e.g. after the stop)."""

    def __init__(self, context) -> None:
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.node = Node("monitor_test_flight", context=context)
        self.executor.add_node(self.node)
        n = self.node
        self.clock_pub = n.create_publisher(ClockMsg, rt.CLOCK_TOPIC, rt.CLOCK_QOS)
        self.odom_pub = n.create_publisher(rc.Odometry, rt.ODOM_TOPIC, rt.STATE_QOS)
        self.imu_pub = n.create_publisher(Imu, rt.IMU_TOPIC, rt.STATE_QOS)
        self.pred_pub = n.create_publisher(JointTrajectory, rt.PREDICTION_TOPIC, rt.STREAM_QOS)
        self.task_pub = n.create_publisher(JointState, rt.TASK_STATE_TOPIC, rt.STREAM_QOS)
        self.reset_client = n.create_client(Trigger, rt.MONITOR_RESET_SERVICE)
        self.diagnostics: List[DiagnosticStatus] = []
        self.errors: List[JointState] = []
        n.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diag, rt.DIAGNOSTICS_QOS)
        n.create_subscription(JointState, rt.MONITOR_ERRORS_TOPIC, self.errors.append, rt.STREAM_QOS)
        # `ros2 topic echo /anomaly_score`: its own node, default QoS (reliable, volatile, depth 10).
        self.echo = Node("monitor_test_echo", context=context)
        self.executor.add_node(self.echo)
        self.scores: List[float] = []
        self.echo.create_subscription(Float32, rt.ANOMALY_SCORE_TOPIC, lambda m: self.scores.append(m.data), 10)
        self.handlers: List[Node] = []
        self.step = 0

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.diagnostics += [s for s in msg.status if s.name.endswith(mn.DIAG_NAME_SUFFIX)]

    def add_handler(self, name: str) -> List[bool]:
        """A new e-stop handler node (latched QoS, as handlers must use); returns what it receives."""
        received: List[bool] = []
        node = Node(name, context=self.context)
        node.create_subscription(Bool, rt.EMERGENCY_STOP_TOPIC, lambda m: received.append(m.data),
                                 rt.EMERGENCY_STOP_QOS)
        self.executor.add_node(node)
        self.handlers.append(node)
        return received

    def diag(self) -> Dict[str, str]:
        return {kv.key: kv.value for kv in self.diagnostics[-1].values} if self.diagnostics else {}

    def level(self) -> Optional[bytes]:
        return self.diagnostics[-1].level if self.diagnostics else None

    def spin_until(self, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def wait_for_monitor(self) -> None:
        self.spin_until(lambda: self.pred_pub.get_subscription_count() > 0
                        and self.odom_pub.get_subscription_count() > 0
                        and self.task_pub.get_subscription_count() > 0, STARTUP_S, "the monitor's subscriptions")

    def fly(self, steps: int, predict: bool = True, offset: float = 0.0) -> None:
        """Publish ``steps`` control steps at ~30 Hz: clock, imu, odom (state + offset on every
        monitored variable: a fault the predictions do not know), then prediction and reward."""
        for _ in range(steps):
            k = self.step
            s = true_state(k)
            if offset:
                s = SimpleNamespace(**{**vars(s), "position": s.position + offset,
                                       "linear_velocity": s.linear_velocity + offset,
                                       "specific_force": s.specific_force + offset,
                                       "angular_velocity": s.angular_velocity + offset})
            self.clock_pub.publish(ClockMsg(clock=stamp(k)))
            self.imu_pub.publish(rc.state_to_imu(s, stamp(k)))
            self.odom_pub.publish(rc.state_to_odometry(s, stamp(k)))
            if predict:
                self.pred_pub.publish(prediction(k))
            task = JointState(name=[wf.REWARD_NAME], position=[true_reward(k)])
            task.header.stamp = stamp(k)
            self.task_pub.publish(task)
            self.step += 1
            self.spin_for(DT)

    def advance_clock(self, seconds: float) -> None:
        """Sim time goes on with no state (a bridge that stopped publishing states)."""
        t = self.step * DT
        for _ in range(int(round(seconds / DT))):
            t += DT
            self.clock_pub.publish(ClockMsg(clock=rc.stamp_from_seconds(t)))
            self.spin_for(DT)

    def close(self) -> None:
        self.executor.shutdown()
        for node in [self.node, self.echo] + self.handlers:
            node.destroy_node()


@pytest.fixture
def flight(rclpy_context):
    f = FakeFlight(rclpy_context)
    yield f
    f.close()


def monitor(ros_env, **overrides):
    return start_node("monitor", env=ros_env, parameters={**PARAMS, **overrides})


def test_nominal_flight_is_ok_scores_reach_a_listener_and_stale_when_inputs_stop(ros_env, flight):
    early_handler = flight.add_handler("monitor_test_handler")
    # The STALE level, not the stale trip (decision.stale_trip_s: test_fail_safe*.py): out of reach here.
    proc = monitor(ros_env, **{"decision.stale_trip_s": 60.0})
    try:
        flight.wait_for_monitor()
        flight.spin_until(lambda: early_handler == [False], WAIT_S, "the start-up 'not tripped'")
        # Two malformed predictions: a missing monitored variable, too few points -> counted, dropped.
        flight.pred_pub.publish(prediction(0, joint_names=[n for n in LAYOUT.names if n != "velocity.z"]))
        flight.pred_pub.publish(prediction(0, points=N - 1))
        steps = 40
        flight.fly(steps)
        judged = steps - WARMUP
        flight.spin_until(lambda: len(flight.scores) >= judged, WAIT_S, f"{judged} anomaly scores")
        flight.spin_until(lambda: flight.diag().get("last_state_step") == str(steps - 1), WAIT_S, "diagnostics")
        assert len(flight.scores) == judged, "one /anomaly_score per judged state, none in the warm-up"
        assert max(flight.scores) < 1e-5, "exact predictions score ~0"
        assert flight.level() == DiagnosticStatus.OK, flight.diagnostics[-1].message
        d = flight.diag()
        assert d["rejected_predictions"] == "2" and d["tripped"] == "false"
        assert d["calibrated"] == "false" and float(d["error_threshold"]) == ERROR
        assert early_handler == [False]
        assert "rejected prediction" in proc.read_log()

        # /monitor/errors: eq. 1/2 of base t, stamped t, once t + n (+ grace for the reward) arrived.
        last_base = steps - 1 - N  # completed by state and reward of step t + n
        flight.spin_until(lambda: len(flight.errors) > last_base, WAIT_S, "error rows")
        rows = {rc.stamp_to_nanoseconds(m.header.stamp): dict(zip(m.name, m.position)) for m in flight.errors}
        assert sorted(rows) == [rc.stamp_to_nanoseconds(stamp(b)) for b in range(last_base + 1)]
        row = rows[rc.stamp_to_nanoseconds(stamp(last_base))]
        assert row[wf.ERRORS_OBS] < 1e-5 and row[wf.ERRORS_REWARD] < 1e-9
        assert row[wf.ERRORS_STEPS_USED] == N and row[wf.ERRORS_N_PREDICTIONS] == N
        assert row[wf.ERRORS_SMOOTHED] < 1e-5 and row[wf.ERRORS_OBS_PREFIX + "velocity.z"] < 1e-5
        assert math.isnan(rows[0][wf.ERRORS_EARLY]), "state 0 is in the warm-up: not judged"

        # Predictions stop, states go on: once the last prediction no longer covers a state -> STALE.
        flight.fly(N + 4, predict=False)
        flight.spin_until(lambda: flight.level() == DiagnosticStatus.STALE, WAIT_S, "STALE")
        assert "no prediction covers" in flight.diagnostics[-1].message
        assert flight.diag()["tripped"] == "false" and early_handler == [False]
        # States stop while sim time goes on: the timer's poll says STALE for want of states.
        flight.advance_clock(0.5)
        flight.spin_until(lambda: "no state for" in flight.diagnostics[-1].message, WAIT_S, "no-state STALE")
        assert flight.level() == DiagnosticStatus.STALE
        # A new flight (the bridge restarted: stamps from 0 again): trackers reset, judged again after
        # the warm-up, with predictions.
        flight.step = 0
        flight.fly(WARMUP + 4)
        flight.spin_until(lambda: flight.level() == DiagnosticStatus.OK, WAIT_S, "OK on the new flight")
        assert flight.diag()["new_flights"] == "1" and "new flight" in proc.read_log()
    finally:
        proc.stop()


def test_deviation_trips_latched_stop_that_a_late_handler_gets_and_reset_clears(ros_env, flight):
    early_handler = flight.add_handler("monitor_test_handler")
    proc = monitor(ros_env, wall_state_timeout_s=WALL_TIMEOUT_S)
    try:
        flight.wait_for_monitor()
        flight.spin_until(lambda: early_handler == [False], WAIT_S, "the start-up 'not tripped'")
        flight.fly(30)
        flight.spin_until(lambda: flight.level() == DiagnosticStatus.OK, WAIT_S, "OK")
        onset = flight.step
        flight.fly(PERSISTENCE + 5, offset=DEVIATION)
        flight.spin_until(lambda: True in early_handler, WAIT_S, "the emergency stop")
        flight.spin_until(lambda: flight.level() == DiagnosticStatus.ERROR, WAIT_S, "ERROR diagnostics")
        d = flight.diag()
        # Judged from the first deviating state: k consecutive steps above ERROR -> the k-th trips.
        assert int(d["trip_step"]) == onset + PERSISTENCE - 1
        assert float(d["trip_time"]) == pytest.approx((onset + PERSISTENCE - 1) * DT, abs=1e-9)
        assert d["tripped"] == "true" and f"tripped at step {onset + PERSISTENCE - 1}" in d["trip_reason"]

        late_handler = flight.add_handler("monitor_test_late_handler")
        flight.spin_until(lambda: late_handler == [True], WAIT_S, "the latched stop at a late handler")

        # Back to nominal: the latch holds until reset; the EMA decays meanwhile.
        flight.fly(15)
        assert flight.level() == DiagnosticStatus.ERROR and early_handler.count(True) == 1
        assert flight.reset_client.wait_for_service(timeout_sec=WAIT_S)
        future = flight.reset_client.call_async(Trigger.Request())
        flight.spin_until(future.done, WAIT_S, "the reset service")
        assert future.result().success and str(onset + PERSISTENCE - 1) in future.result().message
        flight.spin_until(lambda: early_handler[-1] is False and late_handler[-1] is False, WAIT_S,
                          "false after reset")
        flight.fly(10)
        flight.spin_until(lambda: flight.level() == DiagnosticStatus.OK, WAIT_S, "OK after reset")
        assert early_handler.count(True) == 1 and early_handler[-1] is False
        assert flight.diag()["resets"] == "1" and flight.diag()["trip_step"] == "none"
        # Everything stops, /clock too (a dead bridge): sim time stands still, the wall watchdog says STALE.
        flight.spin_until(lambda: flight.level() == DiagnosticStatus.STALE, 3 * WALL_TIMEOUT_S + WAIT_S, "wall STALE")
        assert "wall time" in flight.diagnostics[-1].message
    finally:
        proc.stop()


def test_bad_parameters_exit_2_naming_the_field(ros_env):
    proc = monitor(ros_env, **{"decision.error_threshold": "high"})
    assert proc.wait(STARTUP_S) == 2
    assert "decision.error_threshold must be a number" in proc.read_log()
    proc = monitor(ros_env, monitored_groups=["position", "waypoint_1"])
    assert proc.wait(STARTUP_S) == 2
    assert "monitored_groups" in proc.read_log() and "waypoint_1" in proc.read_log()


def calibration(error_threshold: float = 2.0, model: str = "") -> Calibration:
    """A calibration record as `calibrate` writes it (values made up, shapes real)."""
    names = ObservationLayout().monitored_names
    return Calibration(
        warn_threshold=1.0, error_threshold=error_threshold, persistence_steps=3, ema_alpha=0.3,
        combine="mean", horizon=N, control_hz=SimConfig().control_hz, false_alarm_target_per_hour=1.0,
        warn_exceedance=0.01, error_exceedance=0.001, n_flights=1, flight_hours=0.1, seeds=(0,),
        false_trips=0, false_trip_rate_per_hour=0.0, false_trip_rate_upper_per_hour=30.0, confidence=0.95,
        target_verified=False, warmup_steps=WARMUP, model=model,
        normaliser=Normaliser(names, np.zeros((N, 12)), np.ones((N, 12))))


def test_a_file_written_by_calibrate_is_accepted_and_its_control_rate_enforced(ros_env, flight, tmp_path):
    path = tmp_path / "monitor.yaml"
    shutil.copy(REPO / "config" / "monitor.yaml", path)
    calibration(error_threshold=7.5).save(str(path))
    proc = start_node("monitor", env=ros_env, params_files=[path], parameters={"use_sim_time": True})
    try:
        flight.spin_until(lambda: flight.diag().get("calibrated") == "true", STARTUP_S, "calibrated diagnostics")
        assert float(flight.diag()["error_threshold"]) == 7.5
    finally:
        proc.stop()
    proc = start_node("monitor", env=ros_env, params_files=[path], parameters={"control_hz": 60.0})
    assert proc.wait(STARTUP_S) == 2
    assert "calibration.control_hz" in proc.read_log()


# ------------------------------------------------------------------------------- pure helpers
def test_node_defaults_agree_with_the_sim_and_file_parameters_cover_the_calibration():
    cfg = rm.MonitorNodeConfig()
    assert cfg.control_hz == SimConfig().control_hz and cfg.gravity == SimConfig().gravity
    cal = calibration()

    def dotted(d, prefix=""):
        for k, v in d.items():
            yield from dotted(v, f"{prefix}{k}.") if isinstance(v, dict) else [prefix + k]

    assert set(dotted(cal.to_params())) <= set(file_parameters()), "every key calibrate writes is declared"


def test_step_from_stamp_and_prediction_decoder_by_name():
    cfg = rm.MonitorNodeConfig()
    for k in (0, 1, 240, 10 ** 6):
        assert step_from_stamp(rc.stamp_to_nanoseconds(stamp(k)), cfg.period_ns, cfg.stamp_tolerance) == k
    assert step_from_stamp(int(0.5 * DT * 1e9), cfg.period_ns, cfg.stamp_tolerance) is None, "half a period off the grid"
    layout = rm.monitor_layout(["angular_velocity", "position", "velocity", "acceleration"])
    assert layout.monitored_names == ObservationLayout().monitored_names, "standard order, not the file's"
    decoder = wf.PredictionDecoder(layout.monitored_names, N, cfg.period_ns, cfg.stamp_tolerance)
    msg = prediction(5)
    perm = np.random.default_rng(0).permutation(len(msg.joint_names))
    shuffled = JointTrajectory(header=msg.header, joint_names=[msg.joint_names[i] for i in perm])
    for p in msg.points:
        shuffled.points.append(JointTrajectoryPoint(positions=[p.positions[i] for i in perm],
                                                    time_from_start=p.time_from_start))
    obs, reward = decoder.decode(shuffled)
    expected = np.array([observation(5 + i)[ObservationLayout().monitored_indices] for i in range(1, N + 1)])
    np.testing.assert_array_equal(obs, expected)
    np.testing.assert_array_equal(reward, [true_reward(5 + i) for i in range(1, N + 1)])
    with pytest.raises(wf.PredictionError, match="points has 3"):
        decoder.decode(prediction(5, points=3))
    bad = prediction(5)
    bad.points[2].time_from_start = Duration(sec=1)
    with pytest.raises(wf.PredictionError, match=r"points\[2\].time_from_start"):
        decoder.decode(bad)
    with pytest.raises(ValueError, match="cannot be checked from odom"):
        rm.monitor_layout(["position", "last_action"])


def test_a_world_model_announcing_another_model_than_the_calibrated_one_stops_the_vehicle(ros_env, flight, tmp_path):
    path = tmp_path / "monitor.yaml"
    shutil.copy(REPO / "config" / "monitor.yaml", path)
    calibration(model="2026-12-16T08:00:00Z@calibrated").save(str(path))
    handler = flight.add_handler("model_check_handler")
    announce = flight.node.create_publisher(String, rt.WORLD_MODEL_ID_TOPIC, rt.LATCHED_QOS)
    announce.publish(String(data="2026-12-12T14:55:16Z@another"))  # latched: before the monitor starts
    proc = start_node("monitor", env=ros_env, params_files=[path], parameters={"use_sim_time": True})
    try:
        flight.spin_until(lambda: True in handler, STARTUP_S, "the emergency stop")
        flight.spin_until(lambda: "model mismatch" in flight.diag().get("trip_reason", ""), WAIT_S, "the reason")
        d = flight.diag()
        assert d["calibrated_model"] == "2026-12-16T08:00:00Z@calibrated"
        assert d["world_model_model"] == "2026-12-12T14:55:16Z@another"
        assert "the calibration is for 2026-12-16T08:00:00Z@calibrated" in d["trip_reason"]
    finally:
        proc.stop()
