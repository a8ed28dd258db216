"""Vehicle files (sim_bridge/airframe.py): the strict reader, the generated PyFlyt model, the cf2x
file's bit-for-bit equivalence with PyFlyt's built-in cf2x, and the shipped 600 g quad's flight."""
from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from sim_bridge import airframe
from sim_bridge.airframe import VehicleFileError, load_vehicle, parse_vehicle, pyflyt_model
from sim_bridge.quadcopter import QuadcopterSim, SimConfig

REPO = Path(__file__).resolve().parents[1]
CF2X_FILE = REPO / "config" / "vehicles" / "cf2x.yaml"
QUAD_FILE = REPO / "config" / "vehicles" / "quad_600g.yaml"
G = 9.81


def _data(path: Path = QUAD_FILE) -> dict:
    return yaml.safe_load(path.read_text())


def _state_row(sim: QuadcopterSim, state) -> np.ndarray:
    return np.concatenate([state.position, state.orientation, state.linear_velocity, state.angular_velocity,
                           state.specific_force, sim.motor_throttle, [float(state.collided)]])


def _wobbly_flight(cfg: SimConfig, steps: int = 90, land_at: int = 60) -> tuple:
    """Rates and thrust that keep changing, then an emergency landing (PyFlyt's position cascade)."""
    with QuadcopterSim(cfg) as sim:
        rows = []
        for k in range(steps):
            if k == land_at:
                sim.begin_emergency_landing()
            command = [0.5 * math.sin(k / 7), 0.4 * math.cos(k / 5), 0.3 * math.sin(k / 11),
                       sim.hover_thrust + 0.05 * math.sin(k / 3)]
            rows.append(_state_row(sim, sim.step(command)))
        return np.array(rows), sim.hover_thrust, sim.mass, sim.max_total_thrust


# ------------------------------------------------------------------------------------ cf2x equivalence

def test_cf2x_file_is_pyflyts_cf2x_bit_for_bit():
    """config/vehicles/cf2x.yaml's generated model flies 3 s (rates, thrust, then the landing's
    position cascade) exactly like PyFlyt's built-in cf2x, motor noise included: every number of the
    file is the built-in model's, and the URDF + yaml written from it are read the same way."""
    builtin = _wobbly_flight(SimConfig(seed=5))
    generated = _wobbly_flight(SimConfig(seed=5, vehicle_file=str(CF2X_FILE)))
    assert np.array_equal(builtin[0], generated[0])
    assert builtin[1:] == generated[1:]


def test_cf2x_file_has_pyflyts_numbers():
    import PyFlyt

    pyflyt = yaml.safe_load((Path(PyFlyt.__file__).parent / "models/vehicles/cf2x/cf2x.yaml").read_text())
    spec = load_vehicle("cf2x")
    ours = yaml.safe_load(airframe._pyflyt_yaml(spec))
    for section in ("motor_params", "drag_params"):
        assert ours[section] == pyflyt[section]
    for name, gains in ours["control_params"].items():
        assert gains == {k: v for k, v in pyflyt["control_params"][name].items() if k != "description"}


# ------------------------------------------------------------------------------------ the reader

def _mutated(path, mutate):
    data = copy.deepcopy(_data())
    node = data
    for key in path[:-1]:
        node = node[key]
    mutate(node, path[-1])
    return data


def _set(value):
    return lambda node, key: node.__setitem__(key, value)


def _delete(node, key):
    del node[key]


BAD_FILES = [
    (("airframe", "motors", "thrust_cof"), _set(1e-6), "airframe.motors", "thrust_cof"),
    (("airframe", "mass_kg"), _delete, "airframe.mass_kg", "missing"),
    (("airframe", "mass_kg"), _set("heavy"), "airframe.mass_kg", "number"),
    (("airframe", "mass_kg"), _set(-0.6), "airframe.mass_kg", "> 0"),
    (("airframe", "inertia_kg_m2", "izz"), _set(float("nan")), "airframe.inertia_kg_m2.izz", "finite"),
    (("airframe", "inertia_kg_m2", "izz"), _set(1.0), "airframe.inertia_kg_m2", "not a physical inertia"),
    (("airframe", "frame", "collision_box_m"), _set([0.1, 0.1]), "airframe.frame.collision_box_m", "3 positive"),
    (("airframe", "frame", "motor_y_m"), _set(0), "airframe.frame.motor_y_m", "> 0"),
    (("airframe", "motors", "max_thrust_n"), _set(1.0), "airframe.motors.max_thrust_n", "cannot lift"),
    (("airframe", "controller", "ang_vel", "kp"), _set([0.2, 0.2]), "airframe.controller.ang_vel.kp", "3 numbers"),
    (("airframe", "controller", "z_vel", "lim"), _set(0.0), "airframe.controller.z_vel.lim", "> 0"),
    (("airframe", "controller", "yaw"), _set({}), "airframe.controller", "yaw"),
    (("airframe", "controller", "z_pos"), _delete, "airframe.controller.z_pos", "missing"),
    (("airframe", "name"), _set("my quad"), "airframe.name", "must match"),
    (("airframe", "drag"), _set([1, 2, 3]), "airframe.drag", "mapping"),
    (("vehicle",), _set({}), "top level", "vehicle"),
]


@pytest.mark.parametrize("path, mutate, where, what", BAD_FILES, ids=[".".join(b[0]) + ":" + b[3] for b in BAD_FILES])
def test_reader_rejects_a_bad_file_naming_the_key(tmp_path, path, mutate, where, what):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_mutated(path, mutate)))
    with pytest.raises(VehicleFileError) as info:
        load_vehicle(str(bad))
    message = str(info.value)
    assert str(bad) in message and where in message and what in message, message


def test_reader_names_an_unreadable_or_unknown_file(tmp_path):
    with pytest.raises(VehicleFileError, match="no_such_quad"):
        load_vehicle("no_such_quad")
    broken = tmp_path / "broken.yaml"
    broken.write_text("airframe: [unclosed")
    with pytest.raises(VehicleFileError, match="not YAML"):
        load_vehicle(str(broken))


def test_a_bad_vehicle_file_stops_the_sim_before_pybullet(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_mutated(("airframe", "motors", "tau"), _set(0.02))))
    with pytest.raises(VehicleFileError, match=r"airframe\.motors.*tau"):
        QuadcopterSim(SimConfig(vehicle_file=str(bad)))


def test_motor_model_that_would_run_away_is_rejected(tmp_path):
    """PyFlyt's motor noise has mean 4 * noise_ratio: with a slow motor the throttle runs away."""
    slow = tmp_path / "slow.yaml"
    slow.write_text(yaml.safe_dump(_mutated(("airframe", "motors", "time_constant_s"), _set(0.08))))
    with pytest.raises(VehicleFileError, match="time_constant_s < 0.0"):
        QuadcopterSim(SimConfig(vehicle_file=str(slow)))
    quiet = _mutated(("airframe", "motors", "time_constant_s"), _set(0.08))
    quiet["airframe"]["motors"]["noise_ratio"] = 0.0
    airframe.check_motor_model(parse_vehicle(quiet), 240)  # without the noise it settles


def test_shipped_names_resolve_and_generated_models_are_content_addressed(tmp_path):
    assert {"cf2x", "quad_600g"} <= set(airframe.shipped_vehicles())
    spec = load_vehicle("quad_600g")
    assert spec.name == "quad_600g" and Path(spec.source).name == "quad_600g.yaml"
    first = pyflyt_model(spec, tmp_path)
    assert pyflyt_model(spec, tmp_path) == first
    model_dir, name = first
    assert (Path(model_dir) / name / f"{name}.urdf").is_file() and (Path(model_dir) / name / f"{name}.yaml").is_file()
    heavier = dataclasses.replace(spec, mass_kg=0.7)
    assert pyflyt_model(heavier, tmp_path)[0] != model_dir


# ------------------------------------------------------------------------------------ the 600 g quad

def _hover(vehicle_file: str, thrust=None, steps: int = 150) -> dict:
    with QuadcopterSim(SimConfig(seed=2, vehicle_file=vehicle_file, start_position=(0.0, 0.0, 4.0))) as sim:
        command = [0.0, 0.0, 0.0, sim.hover_thrust if thrust is None else thrust]
        states, throttles = [], []
        for _ in range(steps):
            states.append(sim.step(command))
            throttles.append(sim.motor_throttle)
        settled = slice(30, None)  # after the motors spun up from rest
        throttle = np.array(throttles)[settled]
        vz = np.array([s.linear_velocity[2] for s in states])
        return {"hover_thrust": sim.hover_thrust, "mass": sim.mass, "max_thrust": sim.max_total_thrust,
                "thrust_to_weight": sim.max_total_thrust * float(np.mean(throttle ** 2)) / (sim.mass * G),
                "mean_accel_z": (vz[-1] - vz[30]) / ((steps - 31) / 30.0), "final": states[-1],
                "airframe": sim.airframe}


def test_600g_quad_hovers_under_its_hover_command():
    """Thrust equals weight at the sim's hover command (thrust ~ throttle^2 of 24 N for 0.6 kg) and
    the vehicle neither climbs nor falls away (within 3 % of g), level. (``hover_thrust`` is the
    model's estimate: in PyFlyt's noisy motor model the thrust comes out 1.6 % short on this quad,
    0.8 % on the cf2x; a controller's integrator takes up the rest.)"""
    quad = _hover("quad_600g")
    assert quad["airframe"] == "quad_600g"
    assert quad["mass"] == pytest.approx(0.6) and quad["max_thrust"] == pytest.approx(4 * 6.003)
    assert quad["thrust_to_weight"] == pytest.approx(1.0, abs=0.03)
    assert abs(quad["mean_accel_z"]) < 0.03 * G
    final = quad["final"]
    assert final.position[2] > 0.5 and not final.collided
    assert np.linalg.norm(final.position[:2]) < 0.05 and abs(final.orientation[3]) > 0.999


def test_600g_quad_hover_thrust_differs_from_the_cf2x_as_expected():
    """hover command = sqrt(m g / max thrust) / PyFlyt's throttle gain (its motor lag and biased
    noise, a function of the time constant): 0.3191 for the 600 g quad, 0.2992 for the cf2x. The
    cf2x's hover command does not hold the 600 g quad: it sinks (why a cf2x-trained policy needs
    retraining, README 'Your airframe')."""
    spec, cf2x = load_vehicle("quad_600g"), load_vehicle("cf2x")
    quad = _hover("quad_600g", steps=60)
    small = _hover("", steps=60)
    for s, flown in ((spec, quad), (cf2x, small)):
        expected = math.sqrt(s.mass_kg * G / s.max_total_thrust_n) / s.throttle_gain(240)
        assert flown["hover_thrust"] == pytest.approx(expected, rel=1e-9)
    assert quad["hover_thrust"] == pytest.approx(0.3191, abs=1e-4)
    assert small["hover_thrust"] == pytest.approx(0.2992, abs=1e-4)
    sinking = _hover("quad_600g", thrust=small["hover_thrust"], steps=60)
    assert sinking["mean_accel_z"] < -0.05 * G  # thrust (0.2992 / 0.3191)^2 = 0.88 of the weight
    assert sinking["final"].position[2] < quad["final"].position[2] - 0.5


def test_600g_quad_tracks_a_rate_step_and_lands():
    with QuadcopterSim(SimConfig(seed=1, vehicle_file="quad_600g", start_position=(0.0, 0.0, 3.0))) as sim:
        rates = [sim.step([1.0, 0.0, 0.0, sim.hover_thrust]).angular_velocity[0] for _ in range(15)]
        assert np.mean(rates[5:]) == pytest.approx(1.0, abs=0.08)
        for _ in range(15):
            state = sim.step([0.0, 0.0, 0.0, sim.hover_thrust])
        assert abs(state.angular_velocity[0]) < 0.05
        sim.begin_emergency_landing()
        collided = False
        for _ in range(450):
            state = sim.step([0.0, 0.0, 0.0, 0.5])
            collided = collided or state.collided
            if sim.landed:
                break
        assert sim.landed and not collided


def test_scripted_teacher_flies_the_square_on_the_600g_quad():
    """The training teacher (the scripted controller, hover thrust from the sim) flies a lap on the
    600 g quad: what training on it starts from."""
    from wm_monitor.task.flight_env import FlightEnv
    from wm_monitor.task.scripted_controller import make_controller

    env = FlightEnv(SimConfig(vehicle_file="quad_600g"), episode_seconds=10.0)
    try:
        teacher = make_controller(env)
        obs, done = env.reset(seed=3), False
        while not done:
            obs, _, terminated, truncated, info = env.step(teacher(obs))
            done = terminated or truncated
        assert info["termination_reason"] is None and info["progress"]["corners_reached"] >= 4
        assert env.sim.airframe == "quad_600g"
    finally:
        env.close()


# ------------------------------------------------------------------------------------ the tools take it

def test_train_takes_the_vehicle(tmp_path):
    from wm_monitor.tools import train

    cfg = train.TrainConfig.from_dict({"vehicle_file": "quad_600g"})
    env = train.default_env_factory(cfg)()
    try:
        assert env.sim.airframe == "quad_600g"
    finally:
        env.close()
    with pytest.raises(ValueError, match="train.vehicle_file"):
        train.TrainConfig.from_dict({"vehicle_file": 600})
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_mutated(("airframe", "mass_kg"), _delete)))
    with pytest.raises(VehicleFileError, match="airframe.mass_kg"):
        train.main(["--vehicle", str(bad)])


def test_calibration_workers_fly_the_vehicle():
    from wm_monitor.evaluation.headless_flight import WorkerSetup, _Worker
    from sim_bridge.airframe import airframe_id, airframe_mismatch

    worker = object.__new__(_Worker)  # without loading a model
    worker.setup, worker.envs = WorkerSetup(model="", monitored_groups=(), vehicle_file="quad_600g"), {}
    try:
        assert worker.env(1.0).sim.airframe == "quad_600g"
    finally:
        worker.close()
    assert airframe_id("") == "cf2x"
    assert airframe_id("quad_600g").startswith("quad_600g@")
    assert airframe_mismatch(airframe_id("quad_600g"), airframe_id("quad_600g")) is None
    assert "trained on cf2x" in airframe_mismatch("cf2x", airframe_id("quad_600g"))


def test_demo_and_sim_vehicle_pass_the_vehicle(tmp_path):
    from sim_bridge import mavlink_vehicle
    from wm_monitor.tools import demo

    args = demo._parse(["--vehicle-file", "/x/quad_600g.yaml"])
    assert demo._node_parameters(args, "m.pt", "f.yaml", "b.mcap")["sim_bridge"]["vehicle_file"] == "/x/quad_600g.yaml"
    assert demo._parse([]).vehicle_file == ""
    config = tmp_path / "sim_vehicle.yaml"
    config.write_text(yaml.safe_dump({"sim": {"vehicle_file": "quad_600g"}}))
    assert mavlink_vehicle.load_config(str(config))[1].vehicle_file == "quad_600g"


def test_shipped_configs_default_to_the_builtin_cf2x():
    """Unchanged behaviour: the bridge and sim_vehicle configs leave vehicle_file empty."""
    bridge = yaml.safe_load((REPO / "config" / "sim_bridge.yaml").read_text())["sim_bridge"]["ros__parameters"]
    vehicle = yaml.safe_load((REPO / "config" / "sim_vehicle.yaml").read_text())["sim"]
    assert bridge["vehicle_file"] == "" and vehicle["vehicle_file"] == ""
    assert SimConfig().vehicle_file == ""
    with pytest.raises(ValueError, match="SimConfig.vehicle_file"):
        SimConfig(vehicle_file=None)
