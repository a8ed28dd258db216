"""benchmarks/prediction_floor.py: the twin that measures the noise floor of the predictions.

The floor is only a floor if the twin starts from the flight's exact state (replayed from its seed)
and differs from it by the motor noise alone."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import prediction_floor as pf  # noqa: E402
from wm_monitor.agent.agent import load_agent  # noqa: E402
from wm_monitor.common.paths import REPO_ROOT, SHIPPED_MODEL  # noqa: E402
from wm_monitor.evaluation.evaluate_agent import fly_episode  # noqa: E402

SEED = 941_000  # a test seed apart from the benchmark's 940000..
N = 8


@pytest.fixture(scope="module")
def flown():
    agent = load_agent(str(REPO_ROOT / SHIPPED_MODEL))
    env, twin_env = pf.make_env(2.0), pf.make_env(3.0)
    flight = fly_episode(agent, env, SEED, keep_filters_at={10, 40})
    yield agent, twin_env, flight
    env.close()
    twin_env.close()


def test_twin_with_the_flights_own_noise_is_the_flight(flown):
    agent, twin_env, flight = flown
    for t in (10, 40):
        same = pf.twin(agent, twin_env, flight, t, N, mean_noise=False)
        np.testing.assert_array_equal(same, flight["obs"][t + 1:t + 1 + N])


def test_mean_noise_twin_differs_by_the_motor_noise_only(flown):
    agent, twin_env, flight = flown
    names = list(agent.layout.names)
    t = 40
    pred = pf.twin(agent, twin_env, flight, t, N, mean_noise=True)
    err = np.abs(pred - flight["obs"][t + 1:t + 1 + N])
    acc_z, vel_z = names.index("acceleration.z"), names.index("velocity.z")
    # the common-mode thrust noise moves the vertical acceleration of the next step (0.1-0.5 m/s^2
    # per step at hover) ...
    assert 0.01 < err[0, acc_z] < 2.0
    # ... while the action of that step is the flight's own
    last_action = [names.index(n) for n in names if n.startswith("last_action.")]
    np.testing.assert_array_equal(err[0, last_action], 0.0)
    assert err[0, vel_z] < 0.1


def test_mean_noise_draws_the_mean():
    rng = pf.MeanNoise()
    assert rng.normal(4) == 4.0
    np.testing.assert_array_equal(rng.normal(1.5, 2.0, size=3), [1.5, 1.5, 1.5])
