"""Fault injection: physical effect of each type, ground truth, config validation.

Each physical check compares a faulted flight with the same flight (same seed, same commands)
without the fault, so drag, motor noise and control cancel out.
"""

import glob
import math
import os

import numpy as np
import pytest

from sim_bridge.faults import FaultConfigError, FaultSchedule
from sim_bridge.quadcopter import QuadcopterSim, SimConfig

CONTROL_HZ = 30
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def sim():
    simulator = QuadcopterSim(SimConfig(seed=0))
    yield simulator
    simulator.close()


def open_loop(sim, faults, steps, thrust=None, yaw_rate=0.0):
    """Fly constant commands under ``faults``; return the list of states."""
    sim.faults = FaultSchedule.from_config(faults)
    sim.reset()
    command = [0.0, 0.0, yaw_rate, sim.hover_thrust if thrust is None else thrust]
    return [sim.step(command) for _ in range(steps)]


def velocities(states):
    return np.array([s.linear_velocity for s in states])


def hover_thrust_search(sim, faults, steps=150, settle=60):
    """Hover thrust found by a vertical-speed PI loop: mean command once settled."""
    sim.faults = FaultSchedule.from_config(faults)
    state = sim.reset()
    integral = sim.hover_thrust
    commands = []
    for _ in range(steps):
        vz = state.linear_velocity[2]
        integral -= 0.05 * vz
        thrust = float(np.clip(integral - 0.1 * vz, 0.0, 1.0))
        commands.append(thrust)
        state = sim.step([0.0, 0.0, 0.0, thrust])
    return float(np.mean(commands[settle:]))


# ---------------------------------------------------------------- pushes and wind


@pytest.mark.parametrize("spec", ["delta_v", "force"])
def test_push_changes_velocity_by_impulse_over_mass(sim, spec):
    start_step, duration = 30, 0.1
    delta_v = np.array([0.6, -0.8, 0.3])
    fault = {"type": "push", "start": start_step / CONTROL_HZ, "duration": duration}
    if spec == "delta_v":
        fault["delta_v"] = delta_v.tolist()
    else:
        fault["force"] = (sim.nominal_mass * delta_v / duration).tolist()
    steps = start_step + 6  # the push lasts 3 steps; look 3 steps after it ended
    # Yawing (~1.5 rad by the push), so a force applied in the body frame would show.
    reference = velocities(open_loop(sim, [], steps, yaw_rate=1.5))
    pushed = velocities(open_loop(sim, [fault], steps, yaw_rate=1.5))
    yaw = 2 * math.atan2(sim.state.orientation[2], sim.state.orientation[3])
    assert yaw > 1.0
    np.testing.assert_array_equal(pushed[:start_step], reference[:start_step])
    change = pushed[-1] - reference[-1]
    np.testing.assert_allclose(change, delta_v, atol=0.03 * np.linalg.norm(delta_v))


def test_push_delta_v_uses_current_mass(sim):
    """With a payload on board a delta_v push still gives the requested velocity change."""
    payload = {"type": "payload", "start": 0.0, "mass_factor": 2.0}
    push = {"type": "push", "start": 1.0, "duration": 0.1, "delta_v": [1.0, 0.0, 0.0]}
    reference = velocities(open_loop(sim, [payload], 36, thrust=0.4))
    pushed = velocities(open_loop(sim, [payload, push], 36, thrust=0.4))
    assert sim.mass == pytest.approx(2 * sim.nominal_mass)
    assert (pushed - reference)[-1, 0] == pytest.approx(1.0, abs=0.03)


def test_wind_is_a_sustained_force(sim):
    force = np.array([0.0, 0.01, 0.0])  # N
    wind = {"type": "wind", "start": 0.5, "duration": 1.0, "force": force.tolist()}
    steps = 75
    reference = velocities(open_loop(sim, [], steps))
    windy = velocities(open_loop(sim, [wind], steps))
    change = windy - reference
    expected = force / sim.nominal_mass * 1.0  # impulse over mass after the whole gust
    np.testing.assert_allclose(change[45 - 1], expected, atol=0.05 * np.linalg.norm(expected))
    # Once the gust is over the velocity difference stays (no more force).
    np.testing.assert_allclose(change[-1], change[45 - 1], atol=0.05 * np.linalg.norm(expected))


# ---------------------------------------------------------------- actuator


@pytest.mark.parametrize("motor", [0, 1, 2, 3])
def test_weak_motor_rolls_pitches_yaws_the_expected_way(sim, motor):
    """Expected sign from the model itself: a thrust deficit at motor position (x, y) gives the
    torque r x dF = (y dF, -x dF, 0), and less of its reaction torque about z (sign of PyFlyt's
    torque_coef). Under the same zero-rate commands the body rates must follow those signs."""
    sim.faults = FaultSchedule()
    sim.reset()
    aviary, drone = sim.aviary, sim.aviary.drones[0]
    base, _ = aviary.getBasePositionAndOrientation(drone.Id)
    link_position = np.array(aviary.getLinkState(drone.Id, drone.motors.motor_ids[motor])[0])
    x, y, _ = link_position - np.array(base)
    spin = np.sign(drone.motors.torque_coef[motor, 0])
    expected = np.sign([-y, x, -spin])  # dF < 0

    onset = 30
    weak = {"type": "actuator", "start": onset / CONTROL_HZ, "motor": motor, "factor": 0.7}
    rates = lambda states: np.array([s.angular_velocity for s in states])  # noqa: E731
    reference = rates(open_loop(sim, [], onset + 3))
    faulted = rates(open_loop(sim, [weak], onset + 3))
    np.testing.assert_array_equal(faulted[:onset], reference[:onset])
    change = faulted[-1] - reference[-1]
    assert np.all(np.abs(change) > 0.01), change
    np.testing.assert_array_equal(np.sign(change), expected)


def test_actuator_fault_ends_and_restores_the_motor(sim):
    weak = {"type": "actuator", "start": 0.5, "end": 0.6, "motor": 1, "factor": 0.5}
    open_loop(sim, [weak], 30)
    np.testing.assert_array_equal(sim.aviary.drones[0].motors.thrust_coef, sim._thrust_coef)


# ---------------------------------------------------------------- gravity and payload


@pytest.mark.parametrize(
    "fault, weight_factor",
    [
        ({"type": "gravity", "start": 0.0, "factor": 1.5}, 1.5),
        ({"type": "payload", "start": 0.0, "mass_factor": 1.3}, 1.3),
    ],
)
def test_hover_thrust_scales_with_sqrt_of_weight(sim, fault, weight_factor):
    """Thrust ~ command^2, so the hover command scales with sqrt(m g)."""
    nominal = hover_thrust_search(sim, [])
    heavier = hover_thrust_search(sim, [fault])
    assert heavier / nominal == pytest.approx(math.sqrt(weight_factor), rel=0.02)


def test_gravity_fault_changes_accelerometer_and_reverts(sim):
    fault = {"type": "gravity", "start": 0.0, "end": 1.0, "factor": 1.5}
    states = open_loop(sim, [fault], 45)
    assert sim.gravity == pytest.approx(9.81)
    # During the fault, falling at (1.5 g - thrust/m): the accelerometer still reads thrust/m.
    during = states[10]  # still airborne (1 m drop at ~5 m/s^2 takes ~19 steps)
    reference = open_loop(sim, [], 45)[10]
    assert during.position[2] > 0.1
    np.testing.assert_allclose(during.specific_force, reference.specific_force, rtol=0.02)
    assert during.linear_acceleration[2] < reference.linear_acceleration[2] - 4.0


# ---------------------------------------------------------------- sensors


def test_sensor_fault_corrupts_reports_only(sim):
    bias = np.array([0.3, 0.0, -0.1])
    fault = {"type": "sensor", "start": 0.5, "duration": 1.0, "field": "linear_velocity",
             "bias": bias.tolist(), "noise_std": 0.05}
    reference = open_loop(sim, [], 60)
    corrupted = open_loop(sim, [fault], 60)
    again = open_loop(sim, [fault], 60)
    for clean, dirty, repeat in zip(reference, corrupted, again):
        np.testing.assert_array_equal(clean.position, dirty.position)  # physics untouched
        np.testing.assert_array_equal(dirty.linear_velocity, repeat.linear_velocity)  # seeded
    error = np.array([d.linear_velocity - c.linear_velocity for c, d in zip(reference, corrupted)])
    # State index i is reported at t = (i + 1) / 30; the window is [0.5, 1.5).
    active = slice(14, 44)
    assert np.all(error[:14] == 0) and np.all(error[44:] == 0)
    assert np.all(error[active] != 0)
    np.testing.assert_allclose(error[active].mean(axis=0), bias, atol=0.04)
    np.testing.assert_allclose(error[active].std(axis=0), 0.05, rtol=0.4)


# ---------------------------------------------------------------- ground truth


def test_ground_truth_windows():
    schedule = FaultSchedule.from_config([
        {"type": "push", "name": "kick", "start": 8.0, "duration": 0.1, "force": [1, 0, 0]},
        {"type": "sensor", "start": 1.0, "end": 2.0, "field": "position", "bias": [0, 0, 1]},
        {"type": "gravity", "start": 3.0, "factor": 1.5},
    ])
    assert schedule.names == ["kick", "sensor_1", "gravity_2"]
    assert schedule.active(7.99) == ["gravity_2"]
    assert schedule.active(8.0) == ["kick", "gravity_2"]
    assert schedule.active(8.1) == ["gravity_2"]  # half-open window
    assert schedule.active(1.5) == ["sensor_1"]
    assert schedule.active(1e6) == ["gravity_2"]  # open-ended
    # A step over [7.9667, 8.0) has not felt the push yet; the next one has.
    assert "kick" not in schedule.active_in_step(239 / 30, 240 / 30)
    assert "kick" in schedule.active_in_step(240 / 30, 241 / 30)


def test_sim_reports_ground_truth_per_step(sim):
    paper = FaultSchedule.from_yaml(os.path.join(REPO, "config/faults/push_paper.yaml"))
    sim.faults = paper
    sim.reset()
    labels = []
    for _ in range(246):
        sim.step([0.0, 0.0, 0.0, 0.0 if sim.state.position[2] > 1.0 else 0.5])
        labels.append(sim.active_faults)
    # Step 241 (index 240) runs physics over [8.0, 8.033): the first under the push.
    assert labels[239] == []
    assert labels[240] == labels[241] == labels[242] == ["push_paper"]
    assert labels[243] == []


def test_example_configs_load():
    paths = sorted(glob.glob(os.path.join(REPO, "config/faults/*.yaml")))
    loaded = {os.path.basename(p): FaultSchedule.from_yaml(p) for p in paths}
    types = {f.type_name for schedule in loaded.values() for f in schedule.faults}
    assert types == {"push", "wind", "actuator", "payload", "gravity", "sensor"}
    paper = loaded["push_paper.yaml"].faults[0]
    assert paper.start == 8.0 and paper.start * CONTROL_HZ == 240
    for schedule in loaded.values():  # round trip
        assert FaultSchedule.from_config(schedule.to_config()).to_config() == schedule.to_config()


# ---------------------------------------------------------------- validation

GOOD = {"type": "gravity", "start": 1.0, "factor": 1.5}


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"type": "earthquake", "start": 1.0}, "faults[1].type: unknown fault type 'earthquake'"),
        ({"start": 1.0}, "faults[1].type: required field is missing"),
        ({"type": "gravity", "factor": 1.5}, "faults[1].start: required field is missing"),
        ({"type": "gravity", "start": 1.0}, "faults[1].factor: required field is missing"),
        ({"type": "gravity", "start": 1.0, "factor": -1}, "faults[1].factor: must be > 0, got -1"),
        ({"type": "gravity", "start": 1.0, "factor": 0}, "faults[1].factor: must be > 0"),
        ({"type": "gravity", "start": float("nan"), "factor": 2}, "faults[1].start: must be finite"),
        ({"type": "gravity", "start": 1.0, "duration": -0.5, "factor": 2},
         "faults[1].duration: must be > 0"),
        ({"type": "gravity", "start": 2.0, "end": 1.0, "factor": 2}, "faults[1].end: must be > start"),
        ({"type": "gravity", "start": 1.0, "duration": 1, "end": 2, "factor": 2},
         "faults[1].duration: give duration or end, not both"),
        ({"type": "gravity", "start": 1.0, "factor": 2, "magnitude": 3},
         "faults[1].magnitude: unknown field"),
        ({"type": "actuator", "start": 1.0, "motor": 4, "factor": 0.5},
         "faults[1].motor: must be in 0..3, got 4"),
        ({"type": "actuator", "start": 1.0, "motor": 1.5, "factor": 0.5},
         "faults[1].motor: must be an integer"),
        ({"type": "actuator", "start": 1.0, "motor": 0, "factor": float("nan")},
         "faults[1].factor: must be finite"),
        ({"type": "push", "start": 1.0, "force": [1, 0, 0]}, "faults[1].duration: required"),
        ({"type": "push", "start": 1.0, "duration": 0.1}, "faults[1].force: give exactly one"),
        ({"type": "push", "start": 1.0, "duration": 0.1, "force": [1, 0]},
         "faults[1].force: must be a list of 3 numbers"),
        ({"type": "wind", "start": 1.0, "force": [1, float("nan"), 0]}, "faults[1].force: must be finite"),
        ({"type": "payload", "start": 1.0, "mass_factor": 1.2, "inertia_factor": -2},
         "faults[1].inertia_factor: must be > 0"),
        ({"type": "sensor", "start": 1.0, "field": "altitude", "bias": [0, 0, 1]},
         "faults[1].field: must be one of"),
        ({"type": "sensor", "start": 1.0, "field": "position"}, "faults[1].bias: give bias and/or noise_std"),
        ({"type": "sensor", "start": 1.0, "field": "position", "noise_std": -0.1},
         "faults[1].noise_std: must be >= 0"),
        ({"type": "gravity", "name": "gravity_0", "start": 1.0, "factor": 2},
         "faults[1].name: duplicate name 'gravity_0'"),
        ("gravity", "faults[1]: must be a mapping"),
    ],
)
def test_bad_fault_config_names_the_field(bad, message):
    with pytest.raises(FaultConfigError) as error:
        FaultSchedule.from_config([GOOD, bad])
    assert message in str(error.value)


def test_bad_top_level_config():
    with pytest.raises(FaultConfigError, match="faults: must be a list"):
        FaultSchedule.from_config({"faults": "push"})
    with pytest.raises(FaultConfigError, match="fault: unknown top-level key"):
        FaultSchedule.from_config({"fault": []})
    assert len(FaultSchedule.from_config(None)) == 0
    assert len(FaultSchedule.from_config({"faults": None})) == 0


# ---------------------------------------------------------------- profiles (ramps, sines, bursts)


def test_a_ramped_sensor_bias_grows_linearly_then_holds(sim):
    bias = np.array([0.0, 0.4, 0.0])
    fault = {"type": "sensor", "start": 0.5, "field": "position", "bias": bias.tolist(),
             "profile": {"shape": "ramp", "ramp_s": 1.0}}
    reference = open_loop(sim, [], 75)
    ramped = open_loop(sim, [fault], 75)
    error = np.array([d.position - c.position for c, d in zip(reference, ramped)])
    times = (np.arange(75) + 1) / CONTROL_HZ  # state i is reported at (i + 1) / 30
    expected = np.clip((times - 0.5) / 1.0, 0.0, 1.0)[:, None] * bias
    expected[times < 0.5 - 1e-9] = 0.0
    np.testing.assert_allclose(error, expected, atol=1e-9)


def test_a_ramped_motor_loss_loses_thrust_gradually(sim):
    step = {"type": "actuator", "start": 0.2, "motor": 0, "factor": 0.5}
    ramp = dict(step, profile={"shape": "ramp", "ramp_s": 2.0})
    sched = FaultSchedule.from_config([ramp])
    for t, scale in ((0.2, 1.0), (1.2, 0.75), (2.2, 0.5), (5.0, 0.5)):
        assert sched.physics_effects(t).motor_scale[0] == pytest.approx(scale)
    # 0.3 s after the onset the ramped loss has spun the vehicle up far less than the step loss
    rate = lambda states: float(np.linalg.norm(states[-1].angular_velocity[:2]))  # noqa: E731
    assert rate(open_loop(sim, [ramp], 15)) < 0.5 * rate(open_loop(sim, [step], 15))


def test_bursts_are_intermittent_in_effect_and_in_ground_truth():
    sched = FaultSchedule.from_config([{"type": "wind", "name": "gust", "start": 1.0, "end": 5.0,
                                        "force": [0.1, 0, 0], "profile": {"shape": "bursts", "on_s": 0.5,
                                                                          "off_s": 1.0}}])
    for t, on in ((0.99, False), (1.0, True), (1.49, True), (1.5, False), (2.49, False), (2.5, True),
                  (2.99, True), (3.0, False), (4.0, True), (4.6, False), (5.0, False)):
        assert (sched.active(t) == ["gust"]) is on, t
        assert sched.physics_effects(t).force_world[0] == pytest.approx(0.1 if on else 0.0), t
    # a control step over [t0, t1) is faulty when any burst meets it
    assert sched.active_in_step(1.45, 1.55) == ["gust"]
    assert sched.active_in_step(1.6, 2.4) == []
    assert sched.active_in_step(2.4, 2.6) == ["gust"]
    assert sched.active_in_step(1.5, 2.5) == []  # half-open at both bursts' edges


def test_a_sine_drift_swings_an_additive_fault_both_ways():
    sched = FaultSchedule.from_config([{"type": "wind", "start": 2.0, "force": [0.2, 0.0, 0.0],
                                        "profile": {"shape": "sine", "period_s": 4.0}}])
    for t, f in ((2.0, 0.0), (3.0, 0.2), (4.0, 0.0), (5.0, -0.2), (6.0, 0.0)):
        assert sched.physics_effects(t).force_world[0] == pytest.approx(f, abs=1e-12), t


def test_profiles_round_trip_and_bad_ones_name_the_field():
    config = [{"type": "sensor", "name": "drift", "start": 1.0, "field": "linear_velocity", "bias": [0.1, 0, 0],
               "profile": {"shape": "ramp", "ramp_s": 10.0}},
              {"type": "actuator", "name": "flaky", "start": 2.0, "end": 9.0, "motor": 1, "factor": 0.6,
               "profile": {"shape": "bursts", "on_s": 0.3, "off_s": 0.7}}]
    sched = FaultSchedule.from_config(config)
    assert FaultSchedule.from_config(sched.to_config()).to_config() == sched.to_config()
    assert sched.to_config()[0]["profile"] == {"shape": "ramp", "ramp_s": 10.0}
    assert "profile" not in FaultSchedule.from_config([{"type": "wind", "start": 0, "force": [1, 0, 0]}]).to_config()[0]
    bad = [
        ({"profile": {"shape": "zigzag"}}, r"faults\[0\]\.profile\.shape: must be one of"),
        ({"profile": {"shape": "ramp"}}, r"faults\[0\]\.profile\.ramp_s: required"),
        ({"profile": {"shape": "ramp", "ramp_s": 0}}, r"profile\.ramp_s: must be > 0"),
        ({"profile": {"shape": "ramp", "ramp_s": 1, "period_s": 2}}, r"profile\.period_s: unknown field"),
        ({"profile": "ramp"}, r"faults\[0\]\.profile: must be a mapping"),
        ({"profile": {"shape": "sine", "period_s": 2}}, r"faults\[0\]\.profile: a sine profile .* actuator"),
    ]
    for change, message in bad:
        with pytest.raises(FaultConfigError, match=message):
            FaultSchedule.from_config([{"type": "actuator", "start": 1.0, "motor": 0, "factor": 0.7, **change}])
