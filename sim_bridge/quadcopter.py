"""Simulated quadcopter: PyFlyt's QuadX (Crazyflie 2.x model) on pybullet, lock-stepped.

Airframe: PyFlyt's built-in cf2x unless ``SimConfig.vehicle_file`` names a vehicle file
(``sim_bridge.airframe``, ``config/vehicles/``), whose generated model PyFlyt loads through its
``model_dir`` / ``drone_model`` options.

Frames (REP-103): world ENU, body FLU, quaternions (x, y, z, w) rotating body into world. PyFlyt's
QuadX already uses these: its URDF base link is FLU with the centre of mass at the origin. Motor
layout (PyFlyt, seen from above, x forward, y left)::

    (cw) 2   0 (ccw)      0: front-right (+x, -y), spins ccw -> reaction torque about -z
           \\//           1: back-left  (-x, +y), spins ccw -> reaction torque about -z
           //\\           2: front-left (+x, +y), spins cw  -> reaction torque about +z
    (ccw) 1   3 (cw)      3: back-right (-x, -y), spins cw  -> reaction torque about +z

Timing: pybullet steps at ``physics_hz`` (240); PyFlyt's onboard rate controller runs at
``inner_control_hz`` (120, what its gains are tuned for, as in PyFlyt's own gym envs); one
``step()`` is one outer control step at ``control_hz`` (30), i.e. 8 physics sub-steps.

Fault hook: pybullet clears external forces after every ``stepSimulation``, so fault forces must be
re-applied every physics sub-step. PyFlyt's wind-field hook only changes the air velocity seen by
its drag model (tiny for the cf2x), so it cannot express a push. Instead the drone class is a thin
QuadX subclass whose ``update_physics`` (which ``Aviary.step`` calls once per sub-step, right
before ``stepSimulation``) first applies the active faults, then runs PyFlyt's motors and drag.
"""

from __future__ import annotations

import contextlib
import enum
import io
import math
from dataclasses import dataclass
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np
from PyFlyt.core import Aviary
from PyFlyt.core.drones import QuadX

from sim_bridge.airframe import VehicleSpec, check_motor_model, load_vehicle, pyflyt_model
from sim_bridge.faults import NUM_MOTORS, FaultSchedule, PhysicsEffects
from wm_monitor.common.geometry import rotation_matrix

COMMAND_NAMES = ("roll_rate", "pitch_rate", "yaw_rate", "thrust")
"""Elements of a command (PyFlyt QuadX mode 0), in order."""

SENSOR_STREAM = 1
"""Second seed word for the sensor-fault noise generator, kept apart from the physics RNG so
adding a sensor fault never changes the physical trajectory."""

_DRONE_TYPE = "wm_quadx"


class FlightMode(enum.IntEnum):
    """The PyFlyt QuadX flight modes we use (PyFlyt numbers them with bare integers)."""

    MOTOR_PWM = -1
    """Direct per-motor command; all zero = motors off."""
    BODY_RATES_THRUST = 0
    """vp, vq, vr [rad/s, body], normalised thrust [0, 1]."""
    POSITION_HOLD = 7
    """x, y [m], yaw [rad], z [m]."""


class LandingPhase(enum.Enum):
    """Emergency-landing progress."""

    FLYING = "flying"
    HOLDING = "holding"
    DESCENDING = "descending"
    LANDED = "landed"


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings. All rates in Hz, times in s, speeds in m/s."""

    physics_hz: int = 240
    control_hz: int = 30
    inner_control_hz: int = 120
    """PyFlyt's onboard controller rate; its gains are tuned for 120 Hz."""
    seed: int = 0
    start_position: Tuple[float, float, float] = (0.0, 0.0, 1.0)
    start_rpy: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Start attitude as roll, pitch, yaw [rad]."""
    drone_model: str = "cf2x"
    """PyFlyt's built-in model flown when ``vehicle_file`` is empty."""
    vehicle_file: str = ""
    """Airframe file (``sim_bridge.airframe``: a path, or a shipped name such as ``quad_600g``);
    empty: PyFlyt's built-in ``drone_model`` (the cf2x, = ``config/vehicles/cf2x.yaml``)."""
    gravity: float = 9.81
    """Nominal gravitational acceleration [m/s^2] (PyFlyt's value; a gravity fault scales it)."""
    max_body_rate: float = math.pi
    """Limit on each commanded body rate [rad/s] (PyFlyt's QuadX envs use pi)."""
    landing_hold_s: float = 1.0
    """Emergency landing: hold position this long before descending."""
    landing_descent_rate: float = 0.3
    """Emergency landing: downward speed of the height setpoint."""
    landing_max_touchdown_speed: float = 1.0
    """A landing touchdown faster than this counts as a collision."""

    def __post_init__(self) -> None:
        for name in ("drone_model", "vehicle_file"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"SimConfig.{name}: must be a string, got {getattr(self, name)!r}")
        for name in ("physics_hz", "control_hz", "inner_control_hz"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"SimConfig.{name}: must be a positive integer, got {value!r}")
        if self.physics_hz % self.inner_control_hz or self.inner_control_hz % self.control_hz:
            raise ValueError(
                "SimConfig.control_hz: physics_hz must be a multiple of inner_control_hz and that "
                f"of control_hz, got {self.physics_hz}, {self.inner_control_hz}, {self.control_hz}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"SimConfig.seed: must be a non-negative integer, got {self.seed!r}")
        for name in ("start_position", "start_rpy"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise ValueError(f"SimConfig.{name}: must be 3 finite numbers, got {value!r}")
        for name in (
            "max_body_rate",
            "gravity",
            "landing_hold_s",
            "landing_descent_rate",
            "landing_max_touchdown_speed",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0) or (name != "landing_hold_s" and value == 0):
                raise ValueError(f"SimConfig.{name}: must be a finite positive number, got {value!r}")

    @property
    def control_period(self) -> float:
        return 1.0 / self.control_hz

    @property
    def substeps(self) -> int:
        """Physics sub-steps per control step."""
        return self.physics_hz // self.control_hz


@dataclass(frozen=True)
class VehicleState:
    """What the vehicle reports after a reset or control step (REP-103, SI)."""

    time: float
    """Seconds since reset."""
    step: int
    """Control steps since reset."""
    position: np.ndarray
    """(3,) world [m]."""
    orientation: np.ndarray
    """(4,) quaternion x, y, z, w (body -> world)."""
    linear_velocity: np.ndarray
    """(3,) world [m/s]."""
    linear_acceleration: np.ndarray
    """(3,) world [m/s^2], d(velocity)/dt over the last control step, gravity not included."""
    angular_velocity: np.ndarray
    """(3,) body [rad/s]."""
    specific_force: np.ndarray
    """(3,) body [m/s^2], accelerometer reading R^T (a - g)."""
    collided: bool
    """Touched the ground or anything during the last step after take-off (a gentle touchdown
    of the emergency landing does not count)."""


class _HookedQuadX(QuadX):
    """QuadX that calls ``physics_hook(drone)`` every physics sub-step before its own physics."""

    def __init__(self, *args, physics_hook: Callable[["_HookedQuadX"], None], **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._physics_hook = physics_hook

    def update_physics(self) -> None:
        self._physics_hook(self)
        super().update_physics()


class QuadcopterSim:
    """Lock-stepped quadcopter simulator with optional fault schedule.

    Deterministic for a seed: the aviary RNG (motor noise) and the sensor-fault RNG are reseeded
    on every ``reset``.
    """

    def __init__(self, config: Optional[SimConfig] = None, faults: Optional[FaultSchedule] = None) -> None:
        self.config = config if config is not None else SimConfig()
        self.faults = faults if faults is not None else FaultSchedule()
        cfg = self.config
        self.vehicle: Optional[VehicleSpec] = None
        """The airframe read from ``config.vehicle_file`` (None: PyFlyt's built-in model)."""
        self._model_options = {"drone_model": cfg.drone_model}
        if cfg.vehicle_file:
            self.vehicle = load_vehicle(cfg.vehicle_file)
            check_motor_model(self.vehicle, cfg.physics_hz)
            model_dir, drone_model = pyflyt_model(self.vehicle)
            self._model_options = {"drone_model": drone_model, "model_dir": model_dir}
        # Passing our own generator (never Aviary's `seed=`) because Aviary treats seed 0 as
        # "no seed"; reset() replaces it anyway. Aviary prints a terminal escape sequence on
        # construction; keep it out of our stdout (node logs, benchmark output).
        with contextlib.redirect_stdout(io.StringIO()):
            self._aviary = self._make_aviary()
        self._aviary_steps_per_step = cfg.inner_control_hz // cfg.control_hz
        self._state: Optional[VehicleState] = None
        self._active: List[str] = []
        self.reset()

    def _make_aviary(self) -> Aviary:
        cfg = self.config
        return Aviary(
            start_pos=np.array([cfg.start_position], dtype=np.float64),
            start_orn=np.array([cfg.start_rpy], dtype=np.float64),
            drone_type=_DRONE_TYPE,
            drone_type_mappings={_DRONE_TYPE: _HookedQuadX},
            drone_options={
                "control_hz": cfg.inner_control_hz,
                **self._model_options,
                "physics_hook": self._apply_faults,
            },
            render=False,
            physics_hz=cfg.physics_hz,
            np_random=np.random.default_rng(cfg.seed),
        )

    # ------------------------------------------------------------------ lifecycle

    def reset(self, seed: Optional[int] = None,
              start_position: Optional[Sequence[float]] = None) -> VehicleState:
        """Restart the flight at the configured start pose, or hovering at ``start_position``
        (world ENU, m: a course drawn from an envelope starts near its first corner); ``seed=None``
        uses ``config.seed``."""
        seed = self.config.seed if seed is None else seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
        aviary = self._aviary
        start = self.config.start_position if start_position is None else start_position
        start = np.asarray(start, dtype=np.float64)
        if start.shape != (3,) or not np.all(np.isfinite(start)):
            raise ValueError(f"start_position: must be 3 finite numbers (x, y, z), got {start_position!r}")
        aviary.start_pos = start.reshape(1, 3)
        aviary.np_random = np.random.default_rng(seed)
        self._sensor_rng = np.random.default_rng([seed, SENSOR_STREAM])
        # Fault state must be known before aviary.reset() builds the drone (the hook may run).
        self._applied = PhysicsEffects()
        aviary.reset()  # resetSimulation: also undoes any mass/gravity change of a fault
        aviary.setGravity(0.0, 0.0, -self.config.gravity)  # Aviary.reset hard-codes 9.81
        aviary.set_mode(int(FlightMode.BODY_RATES_THRUST))
        self._drone: _HookedQuadX = aviary.drones[0]
        drone = self._drone
        self._nominal_gravity = float(self.config.gravity)
        link_ids = range(-1, aviary.getNumJoints(drone.Id))
        self._link_mass = {i: float(aviary.getDynamicsInfo(drone.Id, i)[0]) for i in link_ids}
        self._base_inertia = np.array(aviary.getDynamicsInfo(drone.Id, -1)[2], dtype=np.float64)
        self._nominal_mass = sum(self._link_mass.values())
        self._mass = self._nominal_mass
        self._gravity = self._nominal_gravity
        self._thrust_coef = drone.motors.thrust_coef.copy()
        self._torque_coef = drone.motors.torque_coef.copy()
        max_total_thrust = float(np.sum(drone.motors.thrust_coef[:, 0] * drone.motors.max_rpm**2))
        # thrust = max_thrust * throttle^2 (PyFlyt motors), and throttle = gain * command on
        # average, so hover needs sqrt(m g / max) / gain.
        self._hover_thrust = math.sqrt(
            self._nominal_mass * self._nominal_gravity / max_total_thrust
        ) / self._mean_throttle_gain(drone)
        self._max_total_thrust = max_total_thrust

        self._phase = LandingPhase.FLYING
        self._terminated = False
        self._landing_timer = 0.0
        self._airborne = False
        self._prev_velocity = np.zeros(3)
        self._active = []
        self._state = self._make_state(step=0, collided=False, velocity_change=np.zeros(3))
        self._airborne = not self._in_contact_now()
        return self._state

    def close(self) -> None:
        """Disconnect pybullet; the object is unusable afterwards."""
        if self._aviary is not None:
            self._aviary.disconnect()
            self._aviary = None

    def __enter__(self) -> "QuadcopterSim":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ stepping

    def validate_command(self, command: Sequence[float]) -> np.ndarray:
        """Check a command (roll, pitch, yaw rate [rad/s]; thrust [0, 1]); return it as float64.
        Raises ValueError naming the bad element."""
        try:
            array = np.asarray(command, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"command: must be 4 numbers, got {command!r}") from None
        if array.shape != (len(COMMAND_NAMES),):
            raise ValueError(f"command: must have shape (4,), got {array.shape}")
        limit = self.config.max_body_rate
        for index, (name, value) in enumerate(zip(COMMAND_NAMES, array)):
            if not math.isfinite(value):
                raise ValueError(f"command[{index}] ({name}): must be finite, got {value}")
            if name == "thrust":
                if not 0.0 <= value <= 1.0:
                    raise ValueError(f"command[{index}] ({name}): must be in [0, 1], got {value}")
            elif abs(value) > limit:
                raise ValueError(
                    f"command[{index}] ({name}): must be within +-{limit:g} rad/s, got {value}"
                )
        return array

    def step(self, command: Sequence[float]) -> VehicleState:
        """Advance one control step under ``command`` (ignored, but still validated, once an
        emergency landing has begun)."""
        if self._aviary is None:
            raise RuntimeError("QuadcopterSim.step: simulator is closed")
        array = self.validate_command(command)
        aviary = self._aviary
        if self._terminated:
            aviary.set_setpoint(0, np.zeros(NUM_MOTORS))
        elif self._phase is LandingPhase.FLYING:
            aviary.set_setpoint(0, array)
        else:
            self._update_landing_setpoint()
        t0 = self._state.time
        contact = False
        for _ in range(self._aviary_steps_per_step):
            aviary.step()
            contact = contact or bool(aviary.contact_array[self._drone.Id].any())
        collided = contact and self._airborne
        if self._phase in (LandingPhase.HOLDING, LandingPhase.DESCENDING) and contact:
            collided = self._touch_down()
        elif self._phase is LandingPhase.LANDED:
            collided = False
        if not contact:
            self._airborne = True
        velocity = self._world_velocity()
        state = self._make_state(
            step=self._state.step + 1, collided=collided, velocity_change=velocity - self._prev_velocity
        )
        self._active = self.faults.active_in_step(t0, state.time)
        self._state = state
        return state

    # ------------------------------------------------------------------ emergency landing

    def begin_emergency_landing(self) -> None:
        """Hold the current position, then descend gently; motors stop at touchdown.
        Later commands are ignored. Calling it again has no further effect."""
        if self._phase is not LandingPhase.FLYING:
            return
        drone = self._drone
        aviary = self._aviary
        aviary.set_mode(int(FlightMode.POSITION_HOLD))  # setpoint = current x, y, yaw, z
        # Bumpless transfer: PyFlyt's vertical-speed PID starts with a zero integrator, which
        # would let the vehicle sag until it winds up; preload it with the nominal hover thrust.
        z_velocity_pid = drone.z_PIDs[0]
        z_velocity_pid._integral = np.array([self._hover_thrust])
        self._phase = LandingPhase.HOLDING
        self._landing_timer = 0.0

    def terminate(self) -> None:
        """Flight termination: all motors off from now on, whatever the phase (the vehicle falls).
        Commands are still validated and ignored; ``terminated`` says it."""
        self._terminated = True
        self._aviary.set_mode(int(FlightMode.MOTOR_PWM))
        self._aviary.set_setpoint(0, np.zeros(NUM_MOTORS))

    @property
    def terminated(self) -> bool:
        return self._terminated

    def _update_landing_setpoint(self) -> None:
        dt = self.config.control_period
        if self._phase is LandingPhase.HOLDING:
            self._landing_timer += dt
            if self._landing_timer >= self.config.landing_hold_s - 1e-9:
                self._phase = LandingPhase.DESCENDING
        if self._phase is LandingPhase.DESCENDING:
            setpoint = np.array(self._drone.setpoint, dtype=np.float64)
            setpoint[3] -= self.config.landing_descent_rate * dt
            self._aviary.set_setpoint(0, setpoint)

    def _touch_down(self) -> bool:
        """Ground contact while landing: motors off. Returns whether it was a collision."""
        speed = float(np.linalg.norm(self._world_velocity()))
        self._aviary.set_mode(int(FlightMode.MOTOR_PWM))
        self._aviary.set_setpoint(0, np.zeros(NUM_MOTORS))
        self._phase = LandingPhase.LANDED
        return speed > self.config.landing_max_touchdown_speed

    # ------------------------------------------------------------------ properties

    @property
    def state(self) -> VehicleState:
        """The last reported state."""
        return self._state

    @property
    def true_position(self) -> np.ndarray:
        """Where the vehicle is (world ENU, m), whatever a sensor fault makes it report: the
        ground truth for how far a fault has pushed it."""
        position, _ = self._aviary.getBasePositionAndOrientation(self._drone.Id)
        return np.array(position, dtype=np.float64)

    @property
    def landed(self) -> bool:
        """True once an emergency landing has touched down and the motors are off."""
        return self._phase is LandingPhase.LANDED

    @property
    def airborne(self) -> bool:
        """True once the vehicle has left the ground (it starts in the air) and until an emergency
        landing has touched down: what the bridge's fail-safes watch."""
        return self._airborne and not self.landed

    @property
    def landing_phase(self) -> LandingPhase:
        return self._phase

    @property
    def active_faults(self) -> List[str]:
        """Names of the faults that acted during the last step (ground truth)."""
        return list(self._active)

    @property
    def mass(self) -> float:
        """Current total vehicle mass [kg] (payload faults included)."""
        return self._mass

    @property
    def nominal_mass(self) -> float:
        return self._nominal_mass

    @property
    def gravity(self) -> float:
        """Current gravitational acceleration magnitude [m/s^2] (gravity faults included)."""
        return self._gravity

    @property
    def airframe(self) -> str:
        """The airframe's name: the vehicle file's ``name``, else PyFlyt's ``drone_model``."""
        return self.vehicle.name if self.vehicle is not None else self.config.drone_model

    @property
    def hover_thrust(self) -> float:
        """Normalised thrust command that balances nominal weight (thrust ~ command^2)."""
        return self._hover_thrust

    @property
    def max_total_thrust(self) -> float:
        """Total thrust of all motors at full command [N]."""
        return self._max_total_thrust

    @property
    def motor_throttle(self) -> np.ndarray:
        """Current per-motor throttle in PyFlyt order (after motor lag)."""
        return np.array(self._drone.motors.throttle, dtype=np.float64).copy()

    @property
    def aviary(self) -> Aviary:
        """The underlying PyFlyt aviary (for tests and diagnostics; do not step it)."""
        return self._aviary

    # ------------------------------------------------------------------ internals

    def _apply_faults(self, drone: _HookedQuadX) -> None:
        """Physics hook, once per sub-step before motors and drag: apply the active faults."""
        if not self.faults.has_physical:
            return
        aviary = self._aviary
        t = aviary.physics_steps / aviary.physics_hz
        effects = self.faults.physics_effects(t)
        applied = self._applied
        if not np.array_equal(effects.motor_scale, applied.motor_scale):
            drone.motors.thrust_coef = self._thrust_coef * effects.motor_scale[:, None]
            drone.motors.torque_coef = self._torque_coef * effects.motor_scale[:, None]
        if effects.mass_scale != applied.mass_scale or effects.inertia_scale != applied.inertia_scale:
            base_mass = self._link_mass[-1] * effects.mass_scale
            aviary.changeDynamics(
                drone.Id,
                -1,
                mass=base_mass,
                localInertiaDiagonal=(self._base_inertia * effects.inertia_scale).tolist(),
            )
            self._mass = self._nominal_mass - self._link_mass[-1] + base_mass
        if effects.gravity_scale != applied.gravity_scale:
            self._gravity = self._nominal_gravity * effects.gravity_scale
            aviary.setGravity(0.0, 0.0, -self._gravity)
        self._applied = effects
        force = effects.force_world + self._mass * effects.accel_world
        if np.any(force != 0.0):
            position, _ = aviary.getBasePositionAndOrientation(drone.Id)
            aviary.applyExternalForce(drone.Id, -1, force.tolist(), position, aviary.WORLD_FRAME)

    @staticmethod
    def _mean_throttle_gain(drone: QuadX) -> float:
        """Mean steady-state throttle / command ratio of PyFlyt's motor model.

        PyFlyt 0.29 draws its motor noise as ``rng.normal(*throttle.shape)``, i.e. ``normal(4)``:
        one scalar with mean 4 and std 1 shared by all motors, times ``throttle * noise_ratio``.
        So the "noise" is a common-mode thrust gain with a positive mean (~ +20 % for the cf2x),
        on top of the first-order lag ``throttle += a (command - throttle)``. At steady state
        ``g = a (1 + b) / (1 - (1 - a)(1 + b))`` with ``a = dt / tau`` and ``b = 4 noise_ratio``.
        We keep PyFlyt's model as it is (it is what PyFlyt users fly) and account for it here.
        """
        motors = drone.motors
        noise_mean = float(len(motors.throttle))  # loc of normal(*shape) for a 1-D shape
        a = float(np.mean(motors.physics_period / motors.tau))
        b = noise_mean * float(np.mean(motors.noise_ratio))
        return a * (1.0 + b) / (1.0 - (1.0 - a) * (1.0 + b))

    def _world_velocity(self) -> np.ndarray:
        velocity, _ = self._aviary.getBaseVelocity(self._drone.Id)
        return np.array(velocity, dtype=np.float64)

    def _in_contact_now(self) -> bool:
        return len(self._aviary.getContactPoints(bodyA=self._drone.Id)) > 0

    def _make_state(self, step: int, collided: bool, velocity_change: np.ndarray) -> VehicleState:
        aviary = self._aviary
        position, orientation = aviary.getBasePositionAndOrientation(self._drone.Id)
        velocity = self._world_velocity()
        orientation = np.array(orientation, dtype=np.float64)
        rotation = rotation_matrix(orientation)
        acceleration = velocity_change * self.config.control_hz
        gravity = np.array([0.0, 0.0, -self._gravity])
        fields = {
            "position": np.array(position, dtype=np.float64),
            "linear_velocity": velocity,
            "linear_acceleration": acceleration,
            # PyFlyt's state[0] is the body-frame angular velocity, refreshed every sub-step.
            "angular_velocity": np.array(self._drone.state[0], dtype=np.float64),
            "specific_force": rotation.T @ (acceleration - gravity),
        }
        self._prev_velocity = velocity
        t = step / self.config.control_hz
        self.faults.corrupt(t, fields, self._sensor_rng)
        return VehicleState(
            time=t,
            step=step,
            orientation=orientation,
            collided=bool(collided),
            **fields,
        )
