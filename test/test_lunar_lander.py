"""The LunarLander-from-pixels adapter: image observations, continuous actions, the push (real Box2D)."""
import numpy as np
import pytest

pytest.importorskip("Box2D")

from wm_monitor.envs.lunar_lander import (ACT_DIM, LanderConfig, LanderEnv, LanderPush,  # noqa: E402
                                          resize_frame)

SHORT = LanderConfig(episode_steps=30)
PUSH = LanderPush(at_step=8, impulse=(8.0, 8.0))


def test_observation_is_the_resized_render_in_unit_range():
    env = LanderEnv(SHORT)
    obs = env.reset(seed=3)
    assert obs.shape == (64 * 64 * 3,) and obs.dtype == np.float32 and env.obs_dim == obs.size
    assert 0.0 <= obs.min() and obs.max() <= 1.0 and obs.max() > 0.5  # not a blank frame
    frame = env._env.render()
    assert frame.shape[2] == 3 and frame.shape[:2] != (64, 64)
    np.testing.assert_array_equal(obs, resize_frame(frame, 64).reshape(-1))
    np.testing.assert_array_equal(LanderEnv(SHORT).reset(seed=3), obs)  # the seed fixes terrain and start
    assert not np.array_equal(LanderEnv(SHORT).reset(seed=4), obs)
    assert env.act_dim == ACT_DIM == 2 and env.dt == pytest.approx(2 / 50)
    small = LanderEnv(LanderConfig(image_size=32)).reset(seed=3)
    assert small.shape == (32 * 32 * 3,)


def test_push_acts_at_its_step_only_in_changed_episodes():
    nominal, changed = LanderEnv(SHORT), LanderEnv(SHORT, PUSH)
    actions = np.random.default_rng(0).uniform(-1, 1, (SHORT.episode_steps, 2))
    nominal.reset(seed=1)
    changed.reset(seed=1)
    for k, act in enumerate(actions):
        va = np.array(nominal.lander.linearVelocity)
        vb = np.array(changed.lander.linearVelocity)
        obs_a, _, term_a, trunc_a, info_a = nominal.step(act)
        obs_b, _, term_b, trunc_b, info_b = changed.step(act)
        assert not info_a["changed"] and info_b["changed"] == (k + 1 >= PUSH.at_step)
        if k + 1 < PUSH.at_step:
            np.testing.assert_array_equal(va, vb)
            np.testing.assert_array_equal(obs_a, obs_b)
        if k + 1 == PUSH.at_step:  # the impulse's velocity change, up and to the right
            dv = np.array(changed.lander.linearVelocity) - np.array(nominal.lander.linearVelocity)
            assert dv[0] > 1.0 and dv[1] > 1.0
            assert not np.array_equal(obs_a, obs_b)
        if term_a or term_b:
            break
    assert k + 1 > PUSH.at_step
    changed.reset(seed=1)
    nominal.reset(seed=1)
    assert not changed.changed
    for act in actions[: PUSH.at_step - 1]:  # a new episode is nominal again until the step
        np.testing.assert_array_equal(nominal.step(act)[0], changed.step(act)[0])


def test_episode_ends_at_episode_steps():
    env = LanderEnv(LanderConfig(episode_steps=5))
    env.reset(seed=0)
    done = [env.step(np.zeros(2))[3] for _ in range(5)]
    assert done == [False] * 4 + [True]


@pytest.mark.parametrize("build, message", [
    (lambda: LanderPush(at_step=0), "at_step"),
    (lambda: LanderPush(at_step=3, impulse=(1.0,)), "impulse"),
    (lambda: LanderPush(at_step=3, impulse=(1.0, float("nan"))), "impulse"),
    (lambda: LanderPush.from_dict({"at_step": 3, "force": [1, 1]}), "force"),
    (lambda: LanderConfig(image_size=0), "image_size"),
    (lambda: LanderConfig.from_dict({"continuous": False}), "continuous"),
    (lambda: LanderEnv(SHORT).step(np.zeros(3)), "action"),
    (lambda: resize_frame(np.zeros((40, 60), np.uint8), 64), "frame"),
])
def test_bad_settings_name_what_is_wrong(build, message):
    with pytest.raises(ValueError, match=message):
        build()
