"""The ``world_model`` node through DDS: sim_bridge, policy and world_model each in their own
process, a test-side rclpy node listening to the predictions."""
import os
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest
import torch
from ament_index_python.packages import get_package_share_directory
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry, Path as PathMsg
from sensor_msgs.msg import Imu
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from sim_bridge.quadcopter import SimConfig
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import topics as rt
from wm_monitor.agent import Agent, load_agent, preset
from wm_monitor.agent.checkpoint import model_id
from wm_monitor.monitor.params import load_monitor_params
from wm_monitor.tools.launching import start_node
from wm_monitor.runtime.world_model import WorldModelRuntime
from wm_monitor.task.observation import ActionScaling, default_layout

from test_policy_node import FLIGHT_MODEL_ENV, STARTUP_S, Listener, flight_model, ns

GRAVITY = SimConfig().gravity
DT_NS = round(1e9 / 30)
ONE_STEP_MEDIAN_M, ONE_STEP_MAX_M = 0.1, 0.3  # bounds on the shipped model's 1-step position error


def step_of(stamp) -> int:
    """Control step of a stamp (stamps are rounded to the ns: k * dt is not always exact)."""
    return round(ns(stamp) / DT_NS)


class PredictionListener(Listener):
    """The policy test's listener plus predictions and predicted paths."""

    def __init__(self, context) -> None:
        super().__init__(context)
        self.predictions: List[JointTrajectory] = []
        self.paths: List[PathMsg] = []
        deep = rt.STREAM_BACKLOG_QOS
        self.node.create_subscription(JointTrajectory, rt.PREDICTION_TOPIC, lambda m: self.record("predictions", m), deep)
        self.node.create_subscription(PathMsg, rt.PREDICTED_PATH_TOPIC, lambda m: self.record("paths", m), deep)
        self.model_ids: list = []
        self.node.create_subscription(String, rt.WORLD_MODEL_ID_TOPIC, lambda m: self.model_ids.append(m.data),
                                      rt.LATCHED_QOS)

    def counts(self) -> dict:
        return {**super().counts(), "predictions": len(self.predictions), "paths": len(self.paths)}


@pytest.fixture
def listener(rclpy_context):
    d = PredictionListener(rclpy_context)
    yield d
    d.close()


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    torch.manual_seed(1)
    agent = Agent(preset("tiny"), default_layout(), ActionScaling.from_sim_config(SimConfig()))
    return agent.save(tmp_path_factory.mktemp("wm_model") / "tiny.pt",
                      {"seed": 1, "created_utc": "2026-12-16T00:00:00Z", "git_commit": "tiny"})


def fly(ros_env, listener, model: str, steps: int, wm_params: Dict, bridge_params: Dict, params_files=()):
    """world_model and the lock-step bridge first, the policy last (the bridge steps on its first
    command: then the world model has matched the bridge and sees every state); returns the procs."""
    common = {"use_sim_time": True, **({"model_path": model} if model else {})}
    wm = start_node("world_model", env=ros_env, parameters={**common, **wm_params}, params_files=params_files[1:])
    procs = [wm]
    try:
        listener.wait_for_publishers(wm, (rt.PREDICTION_TOPIC, rt.PREDICTED_PATH_TOPIC))
        procs.append(start_node("sim_bridge", env=ros_env, parameters={"max_steps": steps, "require_monitor": False,
                                                                        **bridge_params}))
        wm.wait_for_log("first state at 0.000 s", STARTUP_S)
        policy = start_node("policy", env=ros_env, parameters=common, params_files=params_files[:1])
        procs.insert(0, policy)
        # Every state predicted: the world model may lag (lock-step runs at the policy's pace)
        # but works through its backlog.
        listener.spin_until(lambda: len(listener.odom) > steps and len(listener.predictions) > steps
                            and len(listener.paths) > steps,
                            STARTUP_S + steps / 5,
                            lambda: f"{steps + 1} states and predictions, got {listener.counts()}\n"
                                    + "\n".join(p.read_log()[-1500:] for p in procs))
    except BaseException:
        for proc in procs:
            proc.stop()
        raise
    return procs


def test_predictions_shape_names_stamps_and_values(ros_env, listener, tiny_checkpoint):
    horizon, steps = 12, 60
    procs = fly(ros_env, listener, str(tiny_checkpoint), steps, {"horizon": horizon}, {"command_timeout_s": 0.0})
    for proc in reversed(procs):
        proc.stop()
    logs = "\n".join(proc.read_log()[-1500:] for proc in procs)
    wm_log = procs[1].read_log()
    assert procs[1].returncode == 0, logs
    agent = load_agent(tiny_checkpoint)
    # it announced the model it runs (latched), for the monitor's calibration check
    assert listener.model_ids == [model_id(agent.provenance)] == ["2026-12-16T00:00:00Z@tiny"]
    names = list(agent.layout.names) + ["reward"]
    state_stamps = [ns(m.header.stamp) for m in listener.odom]
    got_stamps = sorted(ns(m.header.stamp) for m in listener.predictions)
    assert got_stamps == state_stamps, f"{got_stamps}\n{listener.counts()}\n{logs}"
    for msg in listener.predictions:
        assert ns(msg.header.stamp) in state_stamps and msg.header.frame_id == "odom"
        assert list(msg.joint_names) == names
        assert len(msg.points) == horizon
        for i, point in enumerate(msg.points):
            assert ns(point.time_from_start) == (i + 1) * DT_NS
            assert len(point.positions) == len(names) and np.all(np.isfinite(point.positions))
    assert [ns(m.header.stamp) for m in listener.paths] == [ns(m.header.stamp) for m in listener.predictions]
    pos = agent.layout.slice("position")
    for path, msg in zip(listener.paths, listener.predictions):
        assert path.header.frame_id == "odom" and len(path.poses) == horizon
        got = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses])
        np.testing.assert_allclose(got, np.array([pt.positions for pt in msg.points])[:, pos])
        assert ns(path.poses[0].header.stamp) == ns(msg.header.stamp) + DT_NS

    # Values: the pure runtime on the same states and commands gives the same predictions.
    runtime = WorldModelRuntime(agent, horizon=horizon)
    imu = {ns(m.header.stamp): m for m in listener.imu}
    commands = {ns(c.header.stamp): rc.twist_to_command(c) for c in listener.commands}
    by_stamp = {ns(m.header.stamp): m for m in listener.predictions}
    odom = {ns(m.header.stamp): m for m in listener.odom}
    compared = 0
    for stamp in sorted(by_stamp):
        o, i = odom[stamp], imu[stamp]
        p, q = o.pose.pose.position, o.pose.pose.orientation
        runtime.observe(stamp, np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]),
                        lambda a, c, o=o, i=i: rc.observation_from_messages(agent.layout, o, i, a, c, GRAVITY))
        if stamp in commands:
            runtime.add_command(stamp, commands[stamp])
        expected = runtime.predict()
        got = np.array([pt.positions for pt in by_stamp[stamp].points])
        # A command the node did not wait for is replaced by its actor's action: equal to ~1e-7.
        np.testing.assert_allclose(got[:, :-1], expected.obs, rtol=1e-4, atol=1e-4, err_msg=f"stamp {stamp}")
        np.testing.assert_allclose(got[:, -1], expected.reward, rtol=1e-4, atol=1e-4)
        compared += 1
    assert compared == len(listener.predictions)
    # A re-sent first state (the bridge waits for the policy, started last) is answered again with
    # the same prediction.
    assert {ns(m.header.stamp) for m in listener.repeats.get("odom", [])} <= {0}
    for again in listener.repeats.get("predictions", []):
        first = by_stamp[ns(again.header.stamp)]
        assert [list(p.positions) for p in again.points] == [list(p.positions) for p in first.points]
    assert "world model ready" in wm_log and "horizon 12" in wm_log


@pytest.mark.skipif(not flight_model().is_file(), reason="the shipped model is not trained yet")
def test_shipped_model_one_step_prediction_is_close(ros_env, listener):
    steps = 120
    share = Path(get_package_share_directory("wm_monitor")) / "config"
    model = str(flight_model()) if os.environ.get(FLIGHT_MODEL_ENV) else ""  # "": the params file's default
    procs = fly(ros_env, listener, model, steps, {}, {},
                params_files=(share / "policy.yaml", share / "world_model.yaml"))
    for proc in reversed(procs):
        proc.stop()
    agent = load_agent(flight_model())
    pos = agent.layout.slice("position")
    odom = {step_of(m.header.stamp): m for m in listener.odom}
    errors, moved = [], []
    for msg in listener.predictions:
        following = odom.get(step_of(msg.header.stamp) + 1)
        if following is None:
            continue
        p = following.pose.pose.position
        q = odom[step_of(msg.header.stamp)].pose.pose.position
        moved.append(np.linalg.norm([p.x - q.x, p.y - q.y, p.z - q.z]))
        errors.append(np.linalg.norm(np.array(msg.points[0].positions)[pos] - [p.x, p.y, p.z]))
    assert len(errors) == steps
    errors = np.array(errors)
    # The maximum is bounded over the states the monitor judges: its first warmup_steps states
    # (config/monitor.yaml) are predictions of a filter that has seen few observations (the
    # envelope models' first one, at take-off, is ~0.5 m off) and are never scored.
    warmup = load_monitor_params(str(share / "monitor.yaml")).tracker.warmup_steps
    judged = errors[warmup:]
    print(f"1-step position error: median {np.median(errors):.4f} m, p90 {np.percentile(errors, 90):.4f} m, "
          f"max {errors.max():.4f} m (after the {warmup}-state warm-up {judged.max():.4f} m); "
          f"step length median {np.median(moved):.4f} m")
    # Loose on purpose: this checks the node (frame, units, stamps, step alignment; the exact
    # numbers are checked against the pure runtime above), not the model's accuracy, which
    # evaluate_agent reports (a run-6 checkpoint at 14:25 had a median of 5 cm at 2 cm per step).
    assert np.median(errors) < ONE_STEP_MEDIAN_M and judged.max() < ONE_STEP_MAX_M, (np.median(errors), judged.max())

    # The bounds above also pass a prediction of "stay where you are" (one step is ~2 cm). At the
    # last horizon point (n steps, ~0.5 s: ~0.3 m of flight) that hold-position predictor's error is
    # the distance flown: the model must be well below it (at most half) and point where the
    # vehicle went (median cosine of predicted vs actual displacement > 0.9, i.e. within ~25 deg),
    # which a zero-motion prediction fails (no displacement to point with).
    n = len(listener.predictions[0].points)
    model_err, hold_err, cosines = [], [], []
    for msg in listener.predictions:
        s = step_of(msg.header.stamp)
        if s + n not in odom:
            continue
        q, p = odom[s].pose.pose.position, odom[s + n].pose.pose.position
        now, later = np.array([q.x, q.y, q.z]), np.array([p.x, p.y, p.z])
        predicted = np.array(msg.points[n - 1].positions)[pos]
        model_err.append(np.linalg.norm(predicted - later))
        hold_err.append(np.linalg.norm(later - now))
        d_pred, d_true = predicted - now, later - now
        cosines.append(d_pred @ d_true / max(np.linalg.norm(d_pred) * np.linalg.norm(d_true), 1e-12))
    assert len(model_err) == steps + 1 - n
    print(f"{n}-step position error: median {np.median(model_err):.4f} m; hold-position "
          f"{np.median(hold_err):.4f} m; displacement cosine median {np.median(cosines):.3f}")
    assert np.median(model_err) < 0.5 * np.median(hold_err), (np.median(model_err), np.median(hold_err))
    assert np.median(cosines) > 0.9, np.median(cosines)


@pytest.mark.parametrize("problem", ["missing", "corrupt"])
def test_bad_model_path_exits_non_zero_naming_the_file(ros_env, tmp_path, problem):
    path = tmp_path / "wm.pt"
    if problem == "corrupt":
        path.write_bytes(b"\x00" * 64)
    wm = start_node("world_model", env=ros_env, parameters={"model_path": str(path)})
    code = wm.wait(STARTUP_S)
    log = wm.read_log()
    assert code == 2, log
    lines = [line for line in log.splitlines() if "cannot start" in line]
    assert len(lines) == 1 and str(path) in lines[0], log
    assert ("no such file" if problem == "missing" else "not a wm_monitor checkpoint") in lines[0], log
    assert "Traceback" not in log


def test_bad_horizon_parameter_exits_naming_it(ros_env, tiny_checkpoint):
    wm = start_node("world_model", env=ros_env, parameters={"model_path": str(tiny_checkpoint), "horizon": 0})
    assert wm.wait(STARTUP_S) == 2
    assert "cannot start: parameter horizon: must be an integer >= 1" in wm.read_log()


def test_non_finite_state_is_skipped_with_a_warning_and_no_nan_published(ros_env, listener, tiny_checkpoint):
    """This test plays bridge and policy itself: states of a pure-sim flight and their commands,
    one state with a NaN in the IMU."""
    from wm_monitor.task.flight_env import FlightEnv

    steps, bad_step = 12, 5
    env = FlightEnv()
    try:
        env.reset(0)
        states = [env.state]
        for _ in range(steps - 1):
            env.step(np.zeros(4))
            states.append(env.state)
        hover = env.scaling.to_command(np.zeros(4))
    finally:
        env.close()
    wm = start_node("world_model", env=ros_env, parameters={"model_path": str(tiny_checkpoint), "horizon": 4})
    node = listener.node
    odom_pub = node.create_publisher(Odometry, rt.ODOM_TOPIC, rt.STATE_QOS)
    imu_pub = node.create_publisher(Imu, rt.IMU_TOPIC, rt.STATE_QOS)
    command_pub = node.create_publisher(TwistStamped, rt.COMMAND_TOPIC, rt.STREAM_QOS)
    try:
        listener.wait_for_publishers(wm, (rt.PREDICTION_TOPIC,))
        listener.spin_until(lambda: node.count_subscribers(rt.COMMAND_TOPIC) > 0, STARTUP_S, "world model subscribed")
        for k, state in enumerate(states):
            stamp = rc.stamp_from_nanoseconds(k * DT_NS)
            imu = rc.state_to_imu(state, stamp)
            if k == bad_step:
                imu.linear_acceleration.y = float("nan")
            imu_pub.publish(imu)
            odom_pub.publish(rc.state_to_odometry(state, stamp))
            listener.spin_until(lambda k=k: len(listener.odom) > k, 5.0, f"state {k} looped back")
            command_pub.publish(rc.command_to_twist(hover, stamp))
            listener.spin_for(0.1)
        listener.spin_until(lambda: len(listener.predictions) >= steps - 1, 10.0,
                            lambda: f"{steps - 1} predictions, got {listener.counts()}\n{wm.read_log()[-2000:]}")
        listener.spin_for(0.3)
    finally:
        wm.stop()
    stamps = [ns(m.header.stamp) for m in listener.predictions]
    assert stamps == [k * DT_NS for k in range(steps) if k != bad_step]
    assert all(np.all(np.isfinite(p.positions)) for m in listener.predictions for p in m.points)
    log = wm.read_log()
    assert "skipped state at 0.167 s: imu.specific_force has non-finite" in log, log[-2000:]
    assert "non-finite states 1" in log and "commands used 11" in log, log[-2000:]


@pytest.mark.parametrize("backend", ["jit_fp32", "numpy"])
def test_world_model_node_runs_the_configured_inference_backend(ros_env, tiny_checkpoint, backend):
    wm = start_node("world_model", env=ros_env,
                    parameters={"model_path": str(tiny_checkpoint), "inference_backend": backend})
    try:
        wm.wait_for_log(f"inference {backend},", STARTUP_S + 30)  # a first numba compile takes seconds
    finally:
        wm.stop()


def test_unknown_inference_backend_exits_naming_the_parameter(ros_env, tiny_checkpoint):
    wm = start_node("world_model", env=ros_env,
                    parameters={"model_path": str(tiny_checkpoint), "inference_backend": "fp8"})
    assert wm.wait(STARTUP_S) == 2
    assert "parameter inference_backend: must be empty or one of" in wm.read_log()
