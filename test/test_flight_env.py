"""FlightEnv: reset/step contract, info, truncation, termination, bad input; rollout arrays."""
import numpy as np
import pytest

from wm_monitor.task.flight_env import FlightEnv, rollout
from wm_monitor.task.scripted_controller import make_controller


@pytest.fixture(scope="module")
def env():
    environment = FlightEnv(episode_seconds=1.0)
    yield environment
    environment.close()


def test_reset_and_step_contract(env):
    assert env.max_steps == 30 and env.obs_dim == 26
    obs = env.reset(seed=0)
    assert obs.shape == (26,) and obs.dtype == np.float32
    parts = env.layout.split(obs)
    np.testing.assert_allclose(parts["position"], [0.0, 0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(parts["last_action"], 0.0)
    np.testing.assert_allclose(parts["waypoint_1"], env.course.corners[0])
    action = np.array([0.1, 0.0, 0.0, -0.4])
    obs, reward, terminated, truncated, info = env.step(action)
    assert np.isfinite(reward) and not terminated and not truncated
    np.testing.assert_allclose(env.layout.split(obs)["last_action"], action, rtol=1e-6)
    assert set(info) >= {"state", "progress", "termination_reason", "active_faults", "command"}
    assert info["termination_reason"] is None and info["active_faults"] == []
    np.testing.assert_allclose(info["command"], env.scaling.to_command(action))
    assert info["state"].step == 1


def test_truncates_at_episode_length_and_refuses_to_go_on(env):
    ctrl = make_controller(env)
    result = rollout(env, ctrl, seed=1)
    assert len(result) == env.max_steps
    assert result.truncations[-1] and not result.truncations[:-1].any()
    assert not result.terminations.any() and result.termination_reason is None
    assert result.obs.shape == (env.max_steps + 1, 26) and result.actions.shape == (env.max_steps, 4)
    assert result.rewards.shape == result.fault_active.shape == (env.max_steps,)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4))


def test_cutting_thrust_crashes_with_penalty():
    env = FlightEnv(episode_seconds=5.0)
    try:
        result = rollout(env, lambda obs: np.array([0.0, 0.0, 0.0, -1.0]), seed=0)
        assert result.termination_reason == "crash" and result.terminations[-1]
        assert len(result) < env.max_steps
        assert result.rewards[-1] < -0.5 * env.course.config.termination_penalty
    finally:
        env.close()


def test_bad_actions_name_the_element(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"\[3\]"):
        env.step(np.array([0.0, 0.0, 0.0, 1.5]))


def test_same_seed_same_episode(env):
    ctrl = make_controller(env)
    ctrl.reset()
    a = rollout(env, ctrl, seed=4, max_steps=10)
    ctrl.reset()
    b = rollout(env, ctrl, seed=4, max_steps=10)
    np.testing.assert_array_equal(a.obs, b.obs)


def test_fault_active_flags_follow_the_schedule():
    from sim_bridge.faults import FaultSchedule

    # Active in [0.5, 0.6) s: control steps ending at 16/30 .. 18/30 s overlap it (half-open window).
    faults = FaultSchedule.from_config([{"type": "push", "start": 0.5, "duration": 0.1, "delta_v": [0.5, 0.0, 0.0]}])
    env = FlightEnv(faults=faults, episode_seconds=1.0)
    try:
        ctrl = make_controller(env)
        result = rollout(env, ctrl, seed=0)
        active = np.flatnonzero(result.fault_active)
        assert active.size >= 3 and active[0] >= 14 and active[-1] <= 18, active
        assert result.termination_reason is None
    finally:
        env.close()
