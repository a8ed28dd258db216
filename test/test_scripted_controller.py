"""Scripted controller: pure-function checks by hand, and closed-loop square completion in the sim."""
import math

import numpy as np
import pytest

from wm_monitor.task.observation import ActionScaling, ObservationLayout
from wm_monitor.task.scripted_controller import ControllerParams, ScriptedController, evaluate_completion

LAYOUT = ObservationLayout()
SCALING = ActionScaling(max_body_rate=math.pi)


def _obs(position, velocity=(0.0, 0.0, 0.0), quat=(0.0, 0.0, 0.0, 1.0), target=(0.0, 0.0, 1.0)):
    obs = np.zeros(LAYOUT.size)
    obs[LAYOUT.slice("position")] = position
    obs[LAYOUT.slice("velocity")] = velocity
    obs[LAYOUT.slice("attitude")] = quat
    obs[LAYOUT.slice("waypoint_1")] = target
    obs[LAYOUT.slice("waypoint_2")] = target
    return obs


def test_at_target_it_hovers():
    params = ControllerParams()
    ctrl = ScriptedController(SCALING, params)
    cmd = ctrl.command(_obs([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(cmd[:3], 0.0, atol=1e-12)
    assert cmd[3] == pytest.approx(params.hover_thrust)


def test_tilts_towards_target_and_climbs_when_low():
    ctrl = ScriptedController(SCALING)
    # Target to the east (+x): pitch rate > 0 (FLU: positive pitch tilts thrust to +x).
    east = ctrl.command(_obs([0.0, 0.0, 1.0], target=(1.0, 0.0, 1.0)))
    assert east[1] > 0.0 and abs(east[0]) < 1e-9
    # Target to the north (+y): roll rate < 0 (positive roll tilts thrust to -y).
    ctrl.reset()
    north = ctrl.command(_obs([0.0, 0.0, 1.0], target=(0.0, 1.0, 1.0)))
    assert north[0] < 0.0 and abs(north[1]) < 1e-9
    ctrl.reset()
    low = ctrl.command(_obs([0.0, 0.0, 0.5]))
    assert low[3] > ControllerParams().hover_thrust
    # Yawed by +0.3 rad: commands a negative yaw rate to hold yaw at 0.
    ctrl.reset()
    yawed = ctrl.command(_obs([0.0, 0.0, 1.0], quat=(0.0, 0.0, math.sin(0.15), math.cos(0.15))))
    assert yawed[2] < 0.0


def test_actions_bounded_and_smooth_in_the_error():
    ctrl = ScriptedController(SCALING)
    previous = None
    for dx in np.linspace(-5.0, 5.0, 1001):  # far beyond the limits: saturation must stay smooth
        ctrl.reset()
        action = ctrl.act(_obs([dx, 0.0, 1.0]))
        assert np.all(np.abs(action) <= 1.0)
        if previous is not None:
            assert np.max(np.abs(action - previous)) < 0.02  # slope ~1.3 per m at 0.01 m steps
        previous = action


def test_noise_is_reproducible_and_bounded():
    params = ControllerParams(noise_std=0.2, thrust_noise_std=0.05)
    runs = []
    for _ in range(2):
        ctrl = ScriptedController(SCALING, params, seed=3)
        runs.append(np.array([ctrl.act(_obs([0.3, 0.0, 1.0])) for _ in range(20)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.all(np.abs(runs[0]) <= 1.0)
    noiseless = ScriptedController(SCALING).act(_obs([0.3, 0.0, 1.0]))
    assert np.std(runs[0] - noiseless, axis=0).min() > 0.02


def test_rejects_bad_obs_and_params():
    ctrl = ScriptedController(SCALING)
    bad = _obs([0.0, 0.0, 1.0])
    bad[LAYOUT.index("velocity.y")] = np.nan
    with pytest.raises(ValueError, match="velocity.y"):
        ctrl.act(bad)
    with pytest.raises(ValueError, match="shape"):
        ctrl.act(np.zeros(5))
    with pytest.raises(ValueError, match="max_tilt"):
        ControllerParams(max_tilt=2.0)
    with pytest.raises(ValueError, match="kp_pos"):
        ControllerParams.from_dict({"kp_pos": 1.0})
    with pytest.raises(ValueError, match="waypoint_1"):
        ScriptedController(SCALING, layout=ObservationLayout(groups=("position", "velocity", "attitude"), monitored=("position",)))


def test_completes_the_square_in_the_sim():
    report = evaluate_completion(seeds=[0, 7], episode_seconds=20.0)
    assert report.termination_reasons == [None, None]
    assert all(report.completed), report.corners_reached
    assert report.completion_rate == 1.0
