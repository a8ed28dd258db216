"""The policy / world-model node logic without DDS (wm_monitor/runtime/): the same numbers as
the training-side loop (FlightEnv + agent), pairing, stamps, missing commands, bad input."""
import numpy as np
import pytest
import torch

from sim_bridge.quadcopter import SimConfig
from wm_monitor.ros import conversions as rc
from wm_monitor.agent import Agent, preset
from wm_monitor.task.flight_env import FlightEnv
from wm_monitor.common.paths import REPO_ROOT, SHIPPED_MODEL, resolve_model_path
from wm_monitor.runtime.node_configs import PolicyNodeConfig, WorldModelNodeConfig
from wm_monitor.runtime.policy import PolicyRuntime
from wm_monitor.runtime.stamps import StampPairer
from wm_monitor.runtime.task import CourseTracker, resolve_course_config
from wm_monitor.runtime.world_model import WorldModelRuntime
from wm_monitor.task.observation import ActionScaling, default_layout

GRAVITY = SimConfig().gravity
STEPS = 40


@pytest.fixture(scope="module")
def agent():
    torch.manual_seed(0)
    a = Agent(preset("tiny"), default_layout(), ActionScaling.from_sim_config(SimConfig()))
    for module in a.modules().values():
        module.eval()
    return a


def messages(state, stamp_ns):
    stamp = rc.stamp_from_nanoseconds(stamp_ns)
    return rc.state_to_odometry(state, stamp), rc.state_to_imu(state, stamp)


def pose(odom):
    p, o = odom.pose.pose.position, odom.pose.pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w])


def observer(layout, odom, imu):
    return lambda last_action, course: rc.observation_from_messages(layout, odom, imu, last_action,
                                                                     course, GRAVITY)


def stamp_of(step):
    return round(step * 1e9 / 30)


def test_policy_on_messages_matches_the_training_loop(agent):
    """Closed loop: the runtime flies FlightEnv from messages; a reference filter on FlightEnv's own
    observations picks the same actions, and the task state is FlightEnv's reward and waypoints."""
    env = FlightEnv(episode_seconds=STEPS / 30.0)
    runtime = PolicyRuntime(agent)
    ref_filter = agent.new_filter()
    obs, prev, env_reward = env.reset(0), np.zeros(4), 0.0
    try:
        for t in range(STEPS):
            odom, imu = messages(env.state, stamp_of(t))
            step = runtime.step(stamp_of(t), *pose(odom), observer(agent.layout, odom, imu))
            assert step.skipped is None and step.task is not None
            ref_action = agent.act(ref_filter.update(obs, prev))
            np.testing.assert_allclose(step.action, ref_action, atol=1e-4, err_msg=f"step {t}")
            assert step.task.reward == pytest.approx(env_reward, abs=1e-9), f"step {t}"
            layout = agent.layout
            np.testing.assert_allclose(step.task.waypoint_1, obs[layout.slice("waypoint_1")])
            np.testing.assert_allclose(step.task.waypoint_2, obs[layout.slice("waypoint_2")])
            np.testing.assert_allclose(step.command, agent.action_scaling.to_command(step.action))
            obs, env_reward, term, trunc, _ = env.step(step.action)
            prev = env.last_action
            if term or trunc:
                break
    finally:
        env.close()
    assert t >= 10, "the flight should last a few steps"
    assert runtime.counters.states == t + 1


def test_policy_duplicate_restart_non_finite_and_stop(agent):
    runtime = PolicyRuntime(agent)
    fresh = PolicyRuntime(agent)
    env = FlightEnv()
    try:
        env.reset(0)
        s0 = env.state
        odom, imu = messages(s0, 0)
        first = runtime.step(0, *pose(odom), observer(agent.layout, odom, imu))
        assert first.task.first and first.task.reward == 0.0
        again = runtime.step(0, *pose(odom), observer(agent.layout, odom, imu))  # a re-sent state
        assert again.skipped == "duplicate" and again.task is None
        np.testing.assert_array_equal(again.command, first.command)  # answered again, filter untouched
        assert runtime.counters.states == 1
        env.step(first.action)
        odom1, imu1 = messages(env.state, stamp_of(1))
        runtime.step(stamp_of(1), *pose(odom1), observer(agent.layout, odom1, imu1))
        # An older stamp: a new flight -> same action as a fresh runtime on that state.
        again = runtime.step(0, *pose(odom), observer(agent.layout, odom, imu))
        expected = fresh.step(0, *pose(odom), observer(agent.layout, odom, imu))
        assert again.restarted and runtime.counters.restarts == 1
        np.testing.assert_array_equal(again.action, expected.action)
        # Non-finite velocity: no action, course still updated, the message names the group.
        bad, bad_imu = messages(env.state, stamp_of(2))
        bad.twist.twist.linear.y = float("nan")
        skipped = runtime.step(stamp_of(2), *pose(bad), observer(agent.layout, bad, bad_imu))
        assert skipped.action is None and skipped.task is not None
        assert "velocity" in skipped.skipped and runtime.counters.non_finite == 1
        # Non-finite position: nothing at all.
        bad.pose.pose.position.x = float("inf")
        nothing = runtime.step(stamp_of(3), *pose(bad), observer(agent.layout, bad, bad_imu))
        assert nothing.task is None and nothing.action is None and "position" in nothing.skipped
        # After the emergency stop: task state only, no commands; the stop is reported once.
        assert runtime.emergency_stop() and not runtime.emergency_stop()
        stopped = runtime.step(stamp_of(4), *pose(odom1), observer(agent.layout, odom1, imu1))
        assert stopped.command is None and stopped.task is not None
    finally:
        env.close()


def test_stamp_pairer_either_order_and_drops():
    pairer = StampPairer(depth=3)
    assert pairer.add_first(10, "o10") is None
    assert pairer.add_second(10, "i10") == (10, "o10", "i10")
    assert pairer.add_second(20, "i20") is None  # imu first this time
    assert pairer.add_second(30, "i30") is None
    assert pairer.add_first(30, "o30") == (30, "o30", "i30")
    assert pairer.counters.unmatched == 1  # i20 can no longer pair
    assert pairer.add_first(20, "o20") is None  # late odometry of a passed step: waits, evicted
    for s in (40, 50, 60):
        pairer.add_first(s, f"o{s}")
    assert pairer.counters.unmatched == 2 and pairer.counters.paired == 2


def test_course_tracker_termination_penalty():
    tracker = CourseTracker()
    level = np.array([0.0, 0.0, 0.0, 1.0])
    assert tracker.step(np.array([0.0, 0.0, 1.0]), level).reward == 0.0
    low = tracker.step(np.array([0.0, 0.0, 0.05]), level)  # below min_altitude: crash
    assert low.termination == "crash"
    approach = 10.0 * (np.linalg.norm([0.5, 0.5, 0.0]) - np.linalg.norm([0.5, 0.5, 0.95]))
    assert low.reward == pytest.approx(approach - 10.0)


def rollout_states(agent, steps):
    """States and commands of a short flight (the agent's own actions)."""
    env = FlightEnv(episode_seconds=steps / 30.0)
    policy = PolicyRuntime(agent)
    out = []
    try:
        env.reset(0)
        for t in range(steps):
            odom, imu = messages(env.state, stamp_of(t))
            step = policy.step(stamp_of(t), *pose(odom), observer(agent.layout, odom, imu))
            out.append((odom, imu, step.command))
            _, _, term, trunc, _ = env.step(step.action)
            if term or trunc:
                break
    finally:
        env.close()
    return out


def test_world_model_prediction_is_the_agents_imagination(agent):
    flight = rollout_states(agent, 20)
    wm = WorldModelRuntime(agent, horizon=8)
    ref_filter, prev = agent.new_filter(), np.zeros(4)
    ref_course = CourseTracker()
    for t, (odom, imu, command) in enumerate(flight):
        skipped, completed = wm.observe(stamp_of(t), *pose(odom), observer(agent.layout, odom, imu))
        assert skipped is None and completed is None and wm.pending is not None
        ref_course.step(*pose(odom))
        obs = rc.observation_from_messages(agent.layout, odom, imu, prev, ref_course.course, GRAVITY)
        latent = ref_filter.update(obs, prev)
        assert wm.add_command(stamp_of(t), command) is None and wm.command_ready()
        prediction = wm.predict()
        action = agent.action_scaling.to_action(command)
        expected = agent.imagine(latent, 8, first_action=action)
        assert prediction.stamp == stamp_of(t) and prediction.used_command
        np.testing.assert_allclose(prediction.obs, expected.obs, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(prediction.reward, expected.reward, rtol=1e-5, atol=1e-5)
        assert prediction.obs.shape == (8, agent.obs_dim)
        # A re-sent state (the same stamp again) is answered with the same prediction; a stamp
        # before it has none to repeat.
        assert wm.observe(stamp_of(t), *pose(odom), observer(agent.layout, odom, imu)) == ("duplicate", None)
        assert wm.repeat(stamp_of(t)) is prediction and wm.pending is None
        assert t == 0 or wm.repeat(stamp_of(t - 1)) is None
        prev = action
    assert wm.counters.commands_used == len(flight) and wm.counters.commands_missing == 0


def test_world_model_missing_and_late_commands(agent):
    flight = rollout_states(agent, 4)
    wm = WorldModelRuntime(agent, horizon=4)
    (o0, i0, c0), (o1, i1, c1), (o2, i2, _) = flight[:3]
    wm.observe(0, *pose(o0), observer(agent.layout, o0, i0))
    latent0 = wm.pending.latent
    # No command: the wait ran out -> the actor's action, counted.
    p0 = wm.predict()
    assert not p0.used_command and wm.counters.commands_missing == 1
    np.testing.assert_allclose(p0.first_action, agent.act(latent0), atol=1e-6)
    # It arrives late: counted, and used as a_0 in the next filter update.
    wm.add_command(0, c0)
    assert wm.counters.commands_late == 1
    np.testing.assert_allclose(wm._previous_action(), agent.action_scaling.to_action(c0))
    # State 1 without its command, then state 2 arrives: state 1 is completed with the actor.
    wm.observe(stamp_of(1), *pose(o1), observer(agent.layout, o1, i1))
    skipped, completed = wm.observe(stamp_of(2), *pose(o2), observer(agent.layout, o2, i2))
    assert skipped is None and completed.stamp == stamp_of(1) and not completed.used_command
    assert wm.counters.commands_missing == 2
    # A command beyond the action range is refused, named.
    problem = wm.add_command(stamp_of(2), np.array([0.0, 0.0, 0.0, 1.5]))
    assert "beyond the action range" in problem and wm.counters.commands_bad == 1


def test_world_model_never_returns_non_finite(agent, monkeypatch):
    flight = rollout_states(agent, 2)
    wm = WorldModelRuntime(agent, horizon=4)
    odom, imu, command = flight[0]
    bad = rc.Odometry()
    bad.header = odom.header
    bad.pose = odom.pose
    bad.twist.twist.angular.z = float("nan")
    skipped, _ = wm.observe(0, *pose(bad), observer(agent.layout, bad, imu))
    assert "angular_velocity" in skipped and wm.pending is None and wm.counters.non_finite == 1
    wm.observe(stamp_of(1), *pose(odom), observer(agent.layout, odom, imu))
    real = agent.imagine

    def broken(latent, n, first_action=None):
        imag = real(latent, n, first_action)
        imag.obs[2, 1] = np.nan
        return imag

    monkeypatch.setattr(agent, "imagine", broken)
    wm.add_command(stamp_of(1), command)
    assert wm.predict() is None and wm.counters.predictions_non_finite == 1


def test_configs_name_the_bad_parameter(tmp_path):
    with pytest.raises(ValueError, match="horizon"):
        WorldModelNodeConfig(horizon=0)
    with pytest.raises(ValueError, match="command_wait_s"):
        WorldModelNodeConfig(command_wait_s=-1.0)
    with pytest.raises(ValueError, match="gravity"):
        PolicyNodeConfig(gravity=float("nan"))
    with pytest.raises(ValueError, match="pairing_depth"):
        PolicyNodeConfig(pairing_depth=0)
    bad = tmp_path / "course.yaml"
    bad.write_text("course:\n  sidee: 1.0\n")
    with pytest.raises(ValueError, match=r"course file .*course.yaml: .*sidee"):
        resolve_course_config(str(bad))
    assert resolve_course_config("").side == 1.0
    assert resolve_model_path("/x/y.pt").name == "y.pt"
    shipped = resolve_model_path("")
    assert shipped.name == SHIPPED_MODEL.split("/")[-1] and shipped.parent.name == "models"
    if not shipped.is_file():
        assert shipped == REPO_ROOT / SHIPPED_MODEL
