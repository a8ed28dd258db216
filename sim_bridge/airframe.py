"""Airframe (vehicle) files: a quadcopter's physics in one strict YAML file, for the PyFlyt sim.

A vehicle file (``config/vehicles/*.yaml``; README, "Your airframe") has one top-level mapping,
``airframe``, in SI units::

    airframe:
      name: quad_600g                 # [A-Za-z0-9_]+ (the generated PyFlyt model's folder name)
      description: "..."
      mass_kg: 0.6                    # all-up mass
      inertia_kg_m2: {ixx: ..., iyy: ..., izz: ...}   # about the centre of mass, body FLU axes
      frame:
        motor_x_m: 0.12               # each motor's distance from the CoM along body x (forward) ...
        motor_y_m: 0.12               # ... and along body y (left); motors sit at (+-x, +-y)
        collision_box_m: [0.1, 0.1, 0.12]   # the body's contact box, x y z extents
      motors:
        max_thrust_n: 6.0             # one motor's thrust at full command
        thrust_coef: 8.5e-06          # N per (speed unit)^2 (rad/s or rpm: the same unit for both)
        torque_coef: 1.4e-07          # N m per (speed unit)^2 (the reaction torque)
        time_constant_s: 0.025        # first-order lag of the motor command
        noise_ratio: 0.02             # PyFlyt's motor noise (see QuadcopterSim._mean_throttle_gain)
      drag:
        coef_xyz: 3.0                 # body drag coefficient (x, y, z alike)
        area_m2: 4.0e-4               # body reference area (x, y, z alike)
        coef_pqr: 1.0e-4              # rotational drag torque = -coef * omega^2 [N m s^2]
      controller:                     # PyFlyt QuadX's onboard cascade (see below)
        ang_vel: {kp: [3], ki: [3], kd: [3], lim: [3]}   # body rates -> normalised torque
        ang_pos: {kp: [3], ki: [3], kd: [3], lim: [3]}   # attitude -> rates
        lin_vel: {kp: [2], ki: [2], kd: [2], lim: [2]}   # velocity -> attitude
        lin_pos: {kp: [2], ki: [2], kd: [2], lim: [2]}   # position -> velocity
        z_pos: {kp: s, ki: s, kd: s, lim: s}             # height -> climb rate
        z_vel: {kp: s, ki: s, kd: s, lim: s}             # climb rate -> normalised thrust

Every key is required and unknown keys are rejected, naming the key (``VehicleFileError``).

Motor layout and spin are PyFlyt QuadX's (PX4's Quad X): motor 0 front-right and 1 back-left spin
counter-clockwise seen from above, 2 front-left and 3 back-right clockwise. What the flight depends
on is ``max_thrust_n`` and the torque-to-thrust ratio ``torque_coef / thrust_coef`` [m]: PyFlyt
computes thrust = thrust_coef * (throttle * max_speed)^2 with max_speed = sqrt(max_thrust_n /
thrust_coef), i.e. throttle^2 * max_thrust_n. The command (``COMMAND_NAMES``) is body rates and a
normalised thrust in [0, 1]; the onboard ``ang_vel`` PID turns rate errors into a normalised
differential command, so its gains are per airframe (they scale inversely with the control
authority ``8 * arm * max_thrust * hover_command / inertia``; ``rate_authority``).

``pyflyt_model(spec)`` writes the spec as a PyFlyt model folder (URDF + yaml, the layout of PyFlyt's
own ``models/vehicles/cf2x``) into a content-addressed cache folder and returns the ``model_dir``,
``drone_model`` pair that ``QuadcopterSim`` passes to PyFlyt's QuadX through ``drone_options``.
``config/vehicles/cf2x.yaml`` is PyFlyt's cf2x, number for number: the model generated from it flies
bit for bit like the built-in one (test_airframe.py).
"""
from __future__ import annotations

import hashlib
import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Tuple

import yaml

from wm_monitor.common.strict_config import read_key, reject_unknown, require_mapping

TOP_KEY = "airframe"
SHIPPED_DIR = "config/vehicles"
"""Shipped vehicle files, relative to the package (installed share/ or the source tree)."""
CACHE_ENV = "WM_MONITOR_VEHICLE_CACHE"
"""Environment variable naming the folder for generated PyFlyt models (default: the temp dir)."""
NAME_PATTERN = re.compile(r"^[A-Za-z0-9_]+$")
PID_SECTIONS: Dict[str, int] = {"ang_vel": 3, "ang_pos": 3, "lin_vel": 2, "lin_pos": 2, "z_pos": 0, "z_vel": 0}
"""PyFlyt QuadX's controller sections and their gain length (0: a scalar)."""
PID_KEYS = ("kp", "ki", "kd", "lim")
NUM_MOTORS = 4


class VehicleFileError(ValueError):
    """A vehicle file that cannot be read; the message names the file and the key."""


@dataclass(frozen=True)
class MotorSpec:
    max_thrust_n: float
    thrust_coef: float
    torque_coef: float
    time_constant_s: float
    noise_ratio: float

    @property
    def torque_per_thrust_m(self) -> float:
        """Reaction torque per newton of thrust [m]."""
        return self.torque_coef / self.thrust_coef


@dataclass(frozen=True)
class DragSpec:
    coef_xyz: float
    area_m2: float
    coef_pqr: float


@dataclass(frozen=True)
class VehicleSpec:
    """One airframe, as a vehicle file gives it (SI units)."""

    name: str
    description: str
    mass_kg: float
    inertia_kg_m2: Tuple[float, float, float]
    motor_x_m: float
    motor_y_m: float
    collision_box_m: Tuple[float, float, float]
    motors: MotorSpec
    drag: DragSpec
    controller: Mapping[str, Mapping[str, Any]]
    """PyFlyt's ``control_params``: section -> kp, ki, kd, lim (lists, or scalars for z_*)."""
    source: str = ""
    """The file it was read from."""

    @property
    def max_total_thrust_n(self) -> float:
        return NUM_MOTORS * self.motors.max_thrust_n

    def thrust_to_weight(self, gravity: float = 9.81) -> float:
        return self.max_total_thrust_n / (self.mass_kg * gravity)

    def hover_throttle(self, gravity: float = 9.81) -> float:
        """Motor throttle that holds the weight (thrust ~ throttle^2), before PyFlyt's motor-noise
        gain (``QuadcopterSim.hover_thrust`` is the command, with it)."""
        return math.sqrt(self.mass_kg * gravity / self.max_total_thrust_n)

    def throttle_gain(self, physics_hz: float = 240.0) -> float:
        """Mean steady-state throttle / command of PyFlyt's motor model (lag + its biased noise;
        the formula of ``QuadcopterSim._mean_throttle_gain``)."""
        a = 1.0 / (physics_hz * self.motors.time_constant_s)
        b = NUM_MOTORS * self.motors.noise_ratio
        return a * (1.0 + b) / (1.0 - (1.0 - a) * (1.0 + b))

    def rate_authority(self, gravity: float = 9.81, physics_hz: float = 240.0) -> Tuple[float, float, float]:
        """Body angular acceleration [rad/s^2] per unit of the rate controller's normalised output
        about x, y, z, at hover, linearised: thrust = max_thrust (gain command)^2, so d thrust /
        d command = 2 max_thrust throttle gain. Keeping ``ang_vel`` gain * authority equal between
        airframes keeps the rate loop's gain (README, "Your airframe")."""
        ix, iy, iz = self.inertia_kg_m2
        per_motor = 2.0 * self.motors.max_thrust_n * self.hover_throttle(gravity) * self.throttle_gain(physics_hz)
        return (NUM_MOTORS * self.motor_y_m * per_motor / ix,
                NUM_MOTORS * self.motor_x_m * per_motor / iy,
                NUM_MOTORS * self.motors.torque_per_thrust_m * per_motor / iz)

    def digest(self) -> str:
        """Content hash of what the generated model depends on (its cache folder's name)."""
        return hashlib.sha256((_urdf(self) + _pyflyt_yaml(self)).encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------- reading

def _positive(data: Mapping[str, Any], key: str, where: str, *, allow_zero: bool = False) -> float:
    value = read_key(data, key, float, where, finite=True, error=VehicleFileError)
    if value < 0.0 or (value == 0.0 and not allow_zero):
        raise VehicleFileError(f"{where}.{key} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return value


def _section(data: Mapping[str, Any], key: str, where: str, known: Tuple[str, ...]) -> Mapping[str, Any]:
    section = require_mapping(read_key(data, key, dict, where, error=VehicleFileError), f"{where}.{key}",
                              VehicleFileError)
    reject_unknown(section, known, f"{where}.{key}", error=VehicleFileError)
    return section


def _pid(section: Mapping[str, Any], where: str, length: int) -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for key in PID_KEYS:
        label = f"{where}.{key}"
        if length == 0:
            value = read_key(section, key, float, where, finite=True, error=VehicleFileError)
        else:
            value = read_key(section, key, list, where, item=float, finite=True, error=VehicleFileError)
            if len(value) != length:
                raise VehicleFileError(f"{label} must have {length} numbers, got {len(value)}")
        values = [value] if length == 0 else value
        if any(v < 0.0 for v in values) or (key == "lim" and any(v == 0.0 for v in values)):
            raise VehicleFileError(f"{label} must be {'> 0' if key == 'lim' else '>= 0'}, got {value!r}")
        out[key] = value
    return out


def parse_vehicle(data: Any, source: str = "<vehicle>") -> VehicleSpec:
    """A ``VehicleSpec`` from a vehicle file's loaded YAML; ``VehicleFileError`` naming the key."""
    top = require_mapping(data, source, VehicleFileError)
    reject_unknown(top, (TOP_KEY,), f"{source} (top level)", error=VehicleFileError)
    w = TOP_KEY
    try:
        a = _section(top, TOP_KEY, "", ("name", "description", "mass_kg", "inertia_kg_m2", "frame", "motors", "drag",
                                        "controller"))
        name = read_key(a, "name", str, w, error=VehicleFileError)
        if not NAME_PATTERN.match(name):
            raise VehicleFileError(f"{w}.name must match {NAME_PATTERN.pattern}, got {name!r}")
        description = read_key(a, "description", str, w, error=VehicleFileError)
        mass = _positive(a, "mass_kg", w)
        inertia = _section(a, "inertia_kg_m2", w, ("ixx", "iyy", "izz"))
        ixx, iyy, izz = (_positive(inertia, k, f"{w}.inertia_kg_m2") for k in ("ixx", "iyy", "izz"))
        if not (ixx + iyy >= izz and iyy + izz >= ixx and izz + ixx >= iyy):
            raise VehicleFileError(f"{w}.inertia_kg_m2: not a physical inertia (each of ixx, iyy, izz must be "
                                   f"<= the sum of the other two), got {ixx}, {iyy}, {izz}")
        fw = f"{w}.frame"
        frame = _section(a, "frame", w, ("motor_x_m", "motor_y_m", "collision_box_m"))
        motor_x, motor_y = _positive(frame, "motor_x_m", fw), _positive(frame, "motor_y_m", fw)
        box = read_key(frame, "collision_box_m", list, fw, item=float, finite=True, error=VehicleFileError)
        if len(box) != 3 or any(v <= 0.0 for v in box):
            raise VehicleFileError(f"{fw}.collision_box_m must be 3 positive numbers (x, y, z), got {box!r}")
        mw = f"{w}.motors"
        m = _section(a, "motors", w, ("max_thrust_n", "thrust_coef", "torque_coef", "time_constant_s", "noise_ratio"))
        motors = MotorSpec(_positive(m, "max_thrust_n", mw), _positive(m, "thrust_coef", mw),
                           _positive(m, "torque_coef", mw), _positive(m, "time_constant_s", mw),
                           _positive(m, "noise_ratio", mw, allow_zero=True))
        dw = f"{w}.drag"
        d = _section(a, "drag", w, ("coef_xyz", "area_m2", "coef_pqr"))
        drag = DragSpec(_positive(d, "coef_xyz", dw, allow_zero=True), _positive(d, "area_m2", dw, allow_zero=True),
                        _positive(d, "coef_pqr", dw, allow_zero=True))
        cw = f"{w}.controller"
        c = _section(a, "controller", w, tuple(PID_SECTIONS))
        controller = {key: _pid(_section(c, key, cw, PID_KEYS), f"{cw}.{key}", n) for key, n in PID_SECTIONS.items()}
    except VehicleFileError as exc:
        raise VehicleFileError(f"{source}: {exc}") from None
    if motors.max_thrust_n * NUM_MOTORS <= mass * 9.81:
        raise VehicleFileError(f"{source}: {w}.motors.max_thrust_n: 4 x {motors.max_thrust_n} N cannot lift "
                               f"{mass} kg (thrust to weight must be > 1)")
    return VehicleSpec(name=name, description=description, mass_kg=mass, inertia_kg_m2=(ixx, iyy, izz),
                       motor_x_m=motor_x, motor_y_m=motor_y, collision_box_m=tuple(box), motors=motors,
                       drag=drag, controller=controller, source=source)


def check_motor_model(spec: VehicleSpec, physics_hz: float) -> None:
    """``VehicleFileError`` when PyFlyt's motor model would not settle at this physics rate.

    PyFlyt steps ``throttle += (dt / tau) (command - throttle)`` and then multiplies the throttle by
    ``1 + noise_ratio * n`` with n ~ N(4, 1) (its noise has mean 4): the throttle settles only while
    ``(1 - dt / tau) (1 + 4 noise_ratio) < 1``; a slow motor with noise runs away. And ``dt / tau``
    must be <= 1 (a time constant shorter than the physics step overshoots).
    """
    a = 1.0 / (physics_hz * spec.motors.time_constant_s)
    b = NUM_MOTORS * spec.motors.noise_ratio
    where = f"{spec.source}: {TOP_KEY}.motors"
    if a > 1.0:
        raise VehicleFileError(f"{where}.time_constant_s: {spec.motors.time_constant_s} s is shorter than the physics "
                               f"step 1/{physics_hz:g} s")
    if (1.0 - a) * (1.0 + b) >= 0.95:
        limit = (1.0 / (1.0 - 0.95 / (1.0 + b))) / physics_hz
        raise VehicleFileError(
            f"{where}.noise_ratio: PyFlyt's biased motor noise ({spec.motors.noise_ratio}) with time_constant_s "
            f"{spec.motors.time_constant_s} s makes the throttle run away (or nearly) at {physics_hz:g} Hz; "
            f"use time_constant_s < {limit:.4f} s or a smaller noise_ratio")


def resolve_vehicle_file(name_or_path: str) -> Path:
    """A path as given (``~`` expanded), or a shipped vehicle's name (``quad_600g`` ->
    ``config/vehicles/quad_600g.yaml``, installed or in the source tree)."""
    if NAME_PATTERN.match(name_or_path):
        from wm_monitor.common.paths import package_file

        path = package_file(f"{SHIPPED_DIR}/{name_or_path}.yaml")
        if path.is_file():
            return path
    return Path(name_or_path).expanduser()


def load_vehicle(name_or_path: "str | os.PathLike[str]") -> VehicleSpec:
    """Read and check a vehicle file (a path or a shipped vehicle's name)."""
    path = resolve_vehicle_file(str(name_or_path))
    try:
        with open(path, encoding="utf-8") as handle:
            data = yaml.safe_load(handle)
    except OSError as exc:
        raise VehicleFileError(f"vehicle file {str(name_or_path)!r}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        raise VehicleFileError(f"vehicle file {str(path)!r}: not YAML: {exc}") from None
    return parse_vehicle(data, str(path))


BUILT_IN_AIRFRAME = "cf2x"
"""PyFlyt's built-in model: what an empty vehicle file flies and what a model without an
``airframe`` in its provenance was trained on."""


def airframe_id(vehicle_file: str) -> str:
    """``name@digest`` of a vehicle file (as ``train`` records it in a model's provenance and
    ``calibrate`` in its summary), ``cf2x`` for PyFlyt's built-in one (an empty ``vehicle_file``)."""
    if not vehicle_file:
        return BUILT_IN_AIRFRAME
    spec = load_vehicle(vehicle_file)
    return f"{spec.name}@{spec.digest()}"


def trained_airframe(provenance: Mapping[str, Any]) -> str:
    """The :func:`airframe_id` a checkpoint's provenance records (``train`` writes it; older models,
    trained before vehicle files existed, flew the built-in cf2x)."""
    return str(provenance.get("airframe", BUILT_IN_AIRFRAME))


def airframe_mismatch(trained_on: str, flown: str) -> Optional[str]:
    """A warning when a model trained on ``trained_on`` flies (or is calibrated on) ``flown``, both
    :func:`airframe_id` strings; None when they are the same airframe."""
    if trained_on == flown:
        return None
    return (f"the model was trained on {trained_on}, this flies {flown}: its prediction errors here are not "
            "the nominal ones, and the monitor may stop the vehicle for that alone (README 'Your airframe')")


def shipped_vehicles() -> Tuple[str, ...]:
    """Names of the shipped vehicle files."""
    from wm_monitor.common.paths import REPO_ROOT

    return tuple(sorted(p.stem for p in (REPO_ROOT / SHIPPED_DIR).glob("*.yaml")))


# ---------------------------------------------------------------------------------------- writing

def _num(value: float) -> str:
    """Shortest text that reads back as the same double (URDF attributes)."""
    return repr(float(value))


def _urdf(spec: VehicleSpec) -> str:
    """PyFlyt's cf2x URDF structure: base link with the mass and inertia, four massless motor links
    whose inertial origin is the motor position (pybullet's link frame is the inertial frame; PyFlyt
    applies each motor's thrust there), a centre-of-mass link and a body link (link 4 is PyFlyt's
    drag body). No visual mesh: the sim never renders."""
    ixx, iyy, izz = spec.inertia_kg_m2
    x, y = spec.motor_x_m, spec.motor_y_m
    bx, by, bz = spec.collision_box_m
    motors = [(x, -y), (-x, y), (x, y), (-x, -y)]  # PyFlyt order: FR, BL, FL, BR
    empty = '<mass value="0"/>\n      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>'
    links = []
    for i, (mx, my) in enumerate(motors, start=1):
        links.append(f"""
  <link name="prop{i}_link">
    <inertial>
      <origin rpy="0 0 0" xyz="{_num(mx)} {_num(my)} 0"/>
      {empty}
    </inertial>
  </link>
  <joint name="prop{i}_joint" type="fixed">
    <parent link="base_link"/>
    <child link="prop{i}_link"/>
  </joint>
""")
    return f"""<?xml version="1.0" ?>
<!-- generated by wm_monitor (sim_bridge/airframe.py) from {os.path.basename(spec.source) or spec.name}:
     {spec.name}. Do not edit: edit the vehicle file. -->
<robot name="{spec.name}">

  <link name="base_link">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="{_num(spec.mass_kg)}"/>
      <inertia ixx="{_num(ixx)}" ixy="0.0" ixz="0.0" iyy="{_num(iyy)}" iyz="0.0" izz="{_num(izz)}"/>
    </inertial>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry>
        <box size="{_num(bx)} {_num(by)} {_num(bz)}"/>
      </geometry>
    </collision>
  </link>
{''.join(links)}
  <link name="center_of_mass_link">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      {empty}
    </inertial>
  </link>
  <joint name="center_of_mass_joint" type="fixed">
    <parent link="base_link"/>
    <child link="center_of_mass_link"/>
  </joint>

  <link name="body">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      {empty}
    </inertial>
  </link>
  <joint name="body_link" type="fixed">
    <parent link="base_link"/>
    <child link="body"/>
    <origin xyz="0 0 0"/>
    <axis xyz="0 0 0"/>
  </joint>

</robot>
"""


def _pyflyt_yaml(spec: VehicleSpec) -> str:
    """PyFlyt QuadX's parameter file (``motor_params``, ``drag_params``, ``control_params``)."""
    m, d = spec.motors, spec.drag
    params = {
        "motor_params": {"total_thrust": NUM_MOTORS * m.max_thrust_n, "thrust_coef": m.thrust_coef,
                         "torque_coef": m.torque_coef, "noise_ratio": m.noise_ratio, "tau": m.time_constant_s},
        "drag_params": {"drag_coef_xyz": d.coef_xyz, "drag_area_xyz": d.area_m2, "drag_coef_pqr": d.coef_pqr},
        "control_params": {k: dict(v) for k, v in spec.controller.items()},
    }
    return "# generated by wm_monitor (sim_bridge/airframe.py); edit the vehicle file instead\n" + yaml.safe_dump(
        params, sort_keys=False)


def cache_root() -> Path:
    """Where generated PyFlyt models go: ``$WM_MONITOR_VEHICLE_CACHE``, else a per-user temp folder."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"wm_monitor-vehicles-{uid}"


def _write_atomic(path: Path, text: str) -> None:
    if path.is_file() and path.read_text(encoding="utf-8") == text:
        return
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def pyflyt_model(spec: VehicleSpec, root: "str | os.PathLike[str] | None" = None) -> Tuple[str, str]:
    """Write ``spec`` as a PyFlyt model folder; returns ``(model_dir, drone_model)`` for QuadX.

    The folder is ``<root>/<digest>/<name>/`` (``<name>.urdf``, ``<name>.yaml``): content-addressed,
    so processes flying the same airframe share it and a changed file never reuses a stale model.
    PyFlyt reads both files again at every ``Aviary.reset``, so they stay (a few kB each).
    """
    base = Path(root) if root is not None else cache_root()
    model_dir = base / spec.digest()
    folder = model_dir / spec.name
    folder.mkdir(parents=True, exist_ok=True)
    _write_atomic(folder / f"{spec.name}.urdf", _urdf(spec))
    _write_atomic(folder / f"{spec.name}.yaml", _pyflyt_yaml(spec))
    return str(model_dir), spec.name


__all__ = ["DragSpec", "check_motor_model", "MotorSpec", "VehicleFileError", "VehicleSpec", "cache_root", "load_vehicle",
           "parse_vehicle", "pyflyt_model", "resolve_vehicle_file", "shipped_vehicles"]
