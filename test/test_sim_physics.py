"""QuadcopterSim physics core: determinism, frames, commands, collisions, emergency landing."""

import math

import numpy as np
import pytest

from sim_bridge.faults import FaultSchedule
from sim_bridge.quadcopter import QuadcopterSim, SimConfig

CONTROL_HZ = 30


@pytest.fixture(scope="module")
def sim():
    simulator = QuadcopterSim(SimConfig(seed=0))
    yield simulator
    simulator.close()


def hold_altitude_thrust(sim, state, thrust, gain=0.05):
    """One step of a vertical-speed integrator: returns the next thrust command."""
    return float(np.clip(thrust - gain * state.linear_velocity[2], 0.0, 1.0))


def fly(sim, commands, seed=None):
    """Reset and fly a list of commands; return the stacked states as an array."""
    state = sim.reset(seed)
    rows = []
    for command in commands:
        state = sim.step(command)
        rows.append(np.concatenate([state.position, state.orientation, state.linear_velocity,
                                    state.angular_velocity, state.specific_force]))
    return np.array(rows)


def wobbly_commands(n, hover):
    t = np.arange(n) / CONTROL_HZ
    return [[0.5 * math.sin(2 * x), 0.4 * math.cos(3 * x), 0.3, hover] for x in t]


def test_same_seed_same_trajectory_different_seed_differs(sim):
    commands = wobbly_commands(45, sim.hover_thrust)
    first = fly(sim, commands, seed=0)
    again = fly(sim, commands, seed=0)
    assert np.array_equal(first, again)
    default_seed = fly(sim, commands)  # cfg.seed is 0
    assert np.array_equal(first, default_seed)
    other = fly(sim, commands, seed=7)
    assert np.abs(other - first).max() > 1e-6


def test_fresh_simulator_reproduces_trajectory(sim):
    commands = wobbly_commands(30, sim.hover_thrust)
    reference = fly(sim, commands, seed=3)
    with QuadcopterSim(SimConfig(seed=3)) as fresh:
        assert np.array_equal(fly(fresh, commands), reference)


def test_reset_state_and_timing(sim):
    state = sim.reset()
    assert state.step == 0 and state.time == 0.0
    np.testing.assert_allclose(state.position, SimConfig().start_position)
    np.testing.assert_allclose(state.orientation, [0, 0, 0, 1], atol=1e-12)
    state = sim.step([0, 0, 0, sim.hover_thrust])
    assert state.step == 1
    assert state.time == pytest.approx(1 / CONTROL_HZ)
    assert sim.aviary.physics_steps == SimConfig().substeps


def test_velocity_is_world_frame_and_acceleration_is_its_derivative(sim):
    """Yaw to ~90 deg, tilt and fly: reported velocity must match d(position)/dt in the world
    frame (PyFlyt's own state[2] is body-frame, which would fail this once yawed)."""
    sim.reset()
    thrust = sim.hover_thrust
    states = []
    for step in range(60):
        yaw_rate = 1.5 if step < 30 else 0.0
        pitch_rate = 0.6 if 30 <= step < 36 else 0.0
        states.append(sim.step([0.0, pitch_rate, yaw_rate, thrust]))
    positions = np.array([s.position for s in states])
    velocities = np.array([s.linear_velocity for s in states])
    yaw = 2 * math.atan2(states[-1].orientation[2], states[-1].orientation[3])
    assert abs(yaw) > 1.0, "vehicle should be clearly yawed for this test to mean anything"
    assert np.linalg.norm(velocities[-1, :2]) > 0.2, "vehicle should move horizontally"
    midpoint_velocity = (velocities[1:] + velocities[:-1]) / 2
    np.testing.assert_allclose(np.diff(positions, axis=0) * CONTROL_HZ, midpoint_velocity, atol=0.02)
    accelerations = np.array([s.linear_acceleration for s in states])
    np.testing.assert_allclose(np.diff(velocities, axis=0) * CONTROL_HZ, accelerations[1:], atol=1e-9)


def test_specific_force_is_accelerometer_reading(sim):
    """Near hover the accelerometer reads +g along body z; in general R^T (a - g)."""
    state = sim.reset()
    for step in range(60):
        # Tilt, then hold altitude: thrust ~ command^2, so the vertical share needs
        # hover / sqrt(cos(tilt)); a little damping on vertical speed on top.
        cos_tilt = 1 - 2 * (state.orientation[0] ** 2 + state.orientation[1] ** 2)
        thrust = sim.hover_thrust / math.sqrt(cos_tilt) - 0.1 * state.linear_velocity[2]
        state = sim.step([0.5 if step < 10 else 0.0, 0.0, 0.0, thrust])
    x, y, z, w = state.orientation
    rotation = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    expected = rotation.T @ (state.linear_acceleration - np.array([0, 0, -9.81]))
    np.testing.assert_allclose(state.specific_force, expected, atol=1e-9)
    # Thrust acts along body z only, so body x/y read little (drag only). Were the reading in
    # the world frame, x/y would carry sin(tilt) of it.
    tilt = math.acos(rotation[2, 2])
    assert tilt > 0.1
    assert state.specific_force[2] > 5.0
    assert np.linalg.norm(state.specific_force[:2]) < 0.3 * math.sin(tilt) * state.specific_force[2]


def test_rate_command_signs_follow_flu(sim):
    """A positive roll-rate command rolls right side down (+x rotation in FLU)."""
    state = sim.reset()
    for _ in range(6):
        state = sim.step([1.0, 0.0, 0.0, sim.hover_thrust])
    assert state.angular_velocity[0] > 0.5
    for _ in range(10):
        state = sim.step([0.0, 0.0, 0.0, sim.hover_thrust])
    assert state.linear_velocity[1] < 0.0  # tilted right: drifts to -y


@pytest.mark.parametrize(
    "command, fragment",
    [
        ([0, 0, 0, float("nan")], "command[3] (thrust): must be finite"),
        ([float("inf"), 0, 0, 0.5], "command[0] (roll_rate): must be finite"),
        ([0, 10.0, 0, 0.5], "command[1] (pitch_rate): must be within"),
        ([0, 0, -4.0, 0.5], "command[2] (yaw_rate): must be within"),
        ([0, 0, 0, 1.5], "command[3] (thrust): must be in [0, 1]"),
        ([0, 0, 0, -0.1], "command[3] (thrust): must be in [0, 1]"),
        ([0, 0, 0], "command: must have shape (4,)"),
        (["a", 0, 0, 0], "command: must be 4 numbers"),
    ],
)
def test_bad_commands_raise_naming_the_element(sim, command, fragment):
    sim.reset()
    with pytest.raises(ValueError) as error:
        sim.step(command)
    assert fragment in str(error.value)
    assert sim.state.step == 0  # nothing was stepped


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"control_hz": 25}, "control_hz"),
        ({"seed": -1}, "seed"),
        ({"max_body_rate": float("nan")}, "max_body_rate"),
        ({"start_position": (0.0, 1.0)}, "start_position"),
    ],
)
def test_bad_config_raises(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        SimConfig(**kwargs)


def test_free_fall_collides_and_hover_does_not(sim):
    state = sim.reset()
    for _ in range(15):
        state = sim.step([0, 0, 0, sim.hover_thrust])
    assert not state.collided
    hits = []
    for _ in range(45):
        state = sim.step([0, 0, 0, 0.0])
        hits.append(state.collided)
    assert any(hits), "falling 1 m onto the ground must report a collision"
    assert not hits[0]


def test_emergency_landing_holds_position_then_lands_gently(sim):
    config = sim.config
    state = sim.reset()
    thrust = sim.hover_thrust
    for step in range(45):
        thrust = hold_altitude_thrust(sim, state, thrust)
        state = sim.step([0.0, 0.3 if step < 5 else 0.0, 0.0, thrust])  # some drift
    sim.begin_emergency_landing()
    start = state.position.copy()
    hold_steps = int(config.landing_hold_s * CONTROL_HZ)
    worst_speed = 0.0
    for step in range(400):
        state = sim.step([0.0, 0.0, 0.0, 1.0])  # ignored during the landing
        assert not state.collided
        if step > hold_steps:
            worst_speed = max(worst_speed, -state.linear_velocity[2])
        if sim.landed:
            break
    assert sim.landed, "no touchdown within 400 steps"
    assert state.position[2] < 0.05
    # The drifting vehicle is caught and brought back near where the landing began.
    assert np.linalg.norm(state.position[:2] - start[:2]) < 0.3
    assert worst_speed < 2 * config.landing_descent_rate
    for _ in range(15):
        state = sim.step([0.0, 0.0, 0.0, 1.0])
    assert np.all(sim.motor_throttle < 1e-3), "motors must be off after landing"
    assert state.position[2] < 0.05 and not state.collided


def test_no_faults_means_empty_ground_truth(sim):
    sim.faults = FaultSchedule()
    sim.reset()
    sim.step([0, 0, 0, sim.hover_thrust])
    assert sim.active_faults == []
