"""Fault injection for the simulated quadcopter: types, schedule, ground truth of activity.

A schedule is configured as a list of dicts (YAML under ``config/faults/``), one per fault::

    - {type: push, start: 8.0, duration: 0.1, delta_v: [0.8, 0.6, 0.0]}
    - {type: actuator, start: 5.0, end: 9.0, motor: 2, factor: 0.7}

Common fields: ``type``, ``start`` [s since reset], then ``duration`` [s] *or* ``end`` [s]
(neither: active until the end of the flight, not allowed for ``push``), an optional unique
``name`` (default ``<type>_<index>``) and an optional ``profile``: how the fault's strength s varies
over its window (the effect is the configured one scaled by s; see :class:`Profile`)::

    profile: {shape: ramp, ramp_s: 10.0}             # s from 0 to 1 over ramp_s, then 1 (a slow drift)
    profile: {shape: sine, period_s: 4.0}            # s = sin(2 pi t / period_s) (additive faults only)
    profile: {shape: bursts, on_s: 0.5, off_s: 1.5}  # intermittent: active on_s, then off_s, repeating

Every other field is type-specific; unknown fields are errors.

Faults never touch pybullet themselves. Physical faults add to a ``PhysicsEffects`` accumulator that
the simulator applies every physics sub-step; sensor faults corrupt the *reported* state only. So a
new type is a small subclass: set ``type_name``, parse its fields in ``parse_params`` and implement
``apply`` (physics) or ``corrupt`` (sensors). Registration is automatic.

Activity is the half-open window ``start <= t < end``.
"""

from __future__ import annotations

import math
from abc import ABC
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Dict, List, Mapping, Optional, Sequence, Type, Union

import numpy as np
import yaml

NUM_MOTORS = 4
"""PyFlyt QuadX motor count; indices follow PyFlyt's layout (see ``quadcopter.py``)."""

SENSOR_FIELDS = (
    "position",
    "linear_velocity",
    "angular_velocity",
    "specific_force",
)
"""``VehicleState`` fields a sensor fault may corrupt (all 3-vectors): those odometry and the IMU
report. The kinematic ``linear_acceleration`` is not among them: no sensor reports it (every
observer rebuilds it from the specific force), so a fault on it would change nothing anyone sees;
an accelerometer fault is a fault on ``specific_force``."""
UNREPORTED_FIELDS = {"linear_acceleration": "specific_force"}
"""Fields no sensor reports -> the reported field to corrupt instead (named in the error)."""

TIME_EPS = 1e-9
"""Slack [s] in window comparisons, so ``k / physics_hz`` round-off never shifts a sub-step."""

_COMMON_FIELDS = ("type", "name", "start", "duration", "end", "profile")
PROFILE_SHAPES = ("step", "ramp", "sine", "bursts")


class FaultConfigError(ValueError):
    """A fault configuration is invalid; the message names the offending field."""


@dataclass
class PhysicsEffects:
    """Combined physical effect of the faults active at one instant (identity when none)."""

    force_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """External force on the centre of mass [N], world frame."""
    accel_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """External force per unit of current vehicle mass [m/s^2]; the simulator multiplies by mass."""
    motor_scale: np.ndarray = field(default_factory=lambda: np.ones(NUM_MOTORS))
    """Per-motor factor on thrust (and, with it, reaction torque)."""
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    gravity_scale: float = 1.0


class _Fields:
    """Typed, validated access to one fault's config dict; errors name ``faults[i].field``."""

    def __init__(self, raw: Mapping[str, Any], where: str) -> None:
        self.raw = raw
        self.where = where
        self.used = set()

    def error(self, key: str, message: str) -> FaultConfigError:
        return FaultConfigError(f"{self.where}.{key}: {message}")

    def has(self, key: str) -> bool:
        return key in self.raw and self.raw[key] is not None

    def number(
        self,
        key: str,
        default: Optional[float] = None,
        *,
        minimum: Optional[float] = None,
        above: Optional[float] = None,
        allow_inf: bool = False,
    ) -> float:
        """A real number; ``minimum`` is inclusive, ``above`` exclusive."""
        self.used.add(key)
        if not self.has(key):
            if default is None:
                raise self.error(key, "required field is missing")
            return default
        value = self.raw[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"must be a number, got {value!r}")
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            raise self.error(key, f"must be finite, got {value}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum:g}, got {value:g}")
        if above is not None and value <= above:
            raise self.error(key, f"must be > {above:g}, got {value:g}")
        return value

    def integer(self, key: str, low: int, high: int) -> int:
        """An integer in ``[low, high]``."""
        self.used.add(key)
        if not self.has(key):
            raise self.error(key, "required field is missing")
        value = self.raw[key]
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise self.error(key, f"must be an integer, got {value!r}")
        if not low <= value <= high:
            raise self.error(key, f"must be in {low}..{high}, got {value}")
        return int(value)

    def vector3(self, key: str, *, required: bool = True) -> Optional[np.ndarray]:
        """A finite 3-vector, or None when absent and not required."""
        self.used.add(key)
        if not self.has(key):
            if required:
                raise self.error(key, "required field is missing")
            return None
        value = self.raw[key]
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise self.error(key, f"must be a list of 3 numbers, got {value!r}") from None
        if array.shape != (3,):
            raise self.error(key, f"must be a list of 3 numbers, got {value!r}")
        if not np.all(np.isfinite(array)):
            raise self.error(key, f"must be finite, got {value!r}")
        return array

    def choice(self, key: str, options: Sequence[str]) -> str:
        self.used.add(key)
        if not self.has(key):
            raise self.error(key, "required field is missing")
        value = self.raw[key]
        if value not in options:
            raise self.error(key, f"must be one of {', '.join(options)}, got {value!r}")
        return str(value)

    def check_all_used(self) -> None:
        unknown = sorted(set(self.raw) - self.used - set(_COMMON_FIELDS))
        if unknown:
            raise self.error(unknown[0], "unknown field for this fault type")


@dataclass(frozen=True)
class Profile:
    """A fault's strength over its window, as a function of ``dt`` = time since its start [s].

    ``step`` (default): 1. ``ramp``: dt / ramp_s up to 1. ``sine``: sin(2 pi dt / period_s), signed
    (for additive faults: a force or a bias that swings both ways). ``bursts``: 1 while
    dt mod (on_s + off_s) < on_s, and the fault is *inactive* in between (ground truth included).
    """

    shape: str = "step"
    ramp_s: float = 0.0
    period_s: float = 0.0
    on_s: float = 0.0
    off_s: float = 0.0

    @classmethod
    def parse(cls, raw: Any, where: str) -> "Profile":
        """From a fault's ``profile`` mapping; errors name ``where.profile.field``."""
        if not isinstance(raw, Mapping):
            raise FaultConfigError(f"{where}.profile: must be a mapping with a shape, got {raw!r}")
        fields = _Fields(raw, f"{where}.profile")
        shape = fields.choice("shape", PROFILE_SHAPES)
        needed = {"step": (), "ramp": ("ramp_s",), "sine": ("period_s",), "bursts": ("on_s", "off_s")}[shape]
        values = {key: fields.number(key, above=0.0) for key in needed}
        unknown = sorted(set(raw) - fields.used)
        if unknown:
            raise fields.error(unknown[0], f"unknown field for a {shape} profile")
        return cls(shape, **values)

    def strength(self, dt: float) -> float:
        """The factor on the configured effect at ``dt`` s after the start."""
        if self.shape == "ramp":
            return min(1.0, max(0.0, dt) / self.ramp_s)
        if self.shape == "sine":
            return math.sin(2.0 * math.pi * dt / self.period_s)
        return 1.0

    def on(self, dt: float) -> bool:
        """Whether the fault acts at ``dt`` (False only between bursts)."""
        if self.shape != "bursts":
            return True
        return (dt + TIME_EPS) % (self.on_s + self.off_s) < self.on_s

    def on_during(self, d0: float, d1: float) -> bool:
        """Whether some burst meets ``[d0, d1)`` (always True for the other shapes)."""
        if self.shape != "bursts":
            return True
        period = self.on_s + self.off_s
        k = math.floor((d0 + TIME_EPS) / period)  # the burst at or before d0, then the next
        return any(b < d1 - TIME_EPS and b + self.on_s > d0 + TIME_EPS for b in (k * period, (k + 1) * period))

    def to_config(self) -> Dict[str, Any]:
        out: Dict[str, Any] = {"shape": self.shape}
        for key in ("ramp_s", "period_s", "on_s", "off_s"):
            if getattr(self, key):
                out[key] = getattr(self, key)
        return out


STEP = Profile()


class Fault(ABC):
    """One scheduled fault. Subclasses set ``type_name`` and override ``parse_params`` and
    ``apply`` (physical faults) or ``corrupt`` (sensor faults)."""

    type_name: ClassVar[str] = ""
    acts_on_physics: ClassVar[bool] = True
    """False for faults that only corrupt reports (their activity is judged at report time)."""
    needs_end: ClassVar[bool] = False
    """True where an open-ended window makes no sense (a push must be brief)."""
    additive: ClassVar[bool] = False
    """True where the effect adds (a force, a bias): a signed (sine) strength is meaningful. A factor
    (thrust, mass, gravity) scaled by a negative strength would flip sign, so sine is refused there."""

    _registry: ClassVar[Dict[str, Type["Fault"]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.type_name:
            Fault._registry[cls.type_name] = cls

    def __init__(self, name: str, start: float, end: float, profile: Profile = STEP, **params: Any) -> None:
        self.name = name
        self.start = start
        self.end = end
        self.profile = profile
        for key, value in params.items():
            setattr(self, key, value)
        self._params = params

    @classmethod
    def parse_params(cls, fields: _Fields) -> Dict[str, Any]:
        """Read and validate the type-specific fields; return them as constructor kwargs."""
        return {}

    @property
    def duration(self) -> float:
        return self.end - self.start

    def is_active(self, t: float) -> bool:
        """Whether the fault acts at time ``t`` (s since reset): ``start <= t < end``, and in a
        burst for a ``bursts`` profile."""
        return self.start - TIME_EPS <= t < self.end - TIME_EPS and self.profile.on(t - self.start)

    def overlaps(self, t0: float, t1: float) -> bool:
        """Whether the fault acts at some time of the interval ``[t0, t1)``."""
        if not (self.start - TIME_EPS < t1 - TIME_EPS and self.end - TIME_EPS > t0 - TIME_EPS):
            return False
        return self.profile.on_during(max(t0, self.start) - self.start, min(t1, self.end) - self.start)

    def strength(self, t: float) -> float:
        """The factor on the configured effect at time ``t`` (1 for a step profile)."""
        return self.profile.strength(t - self.start)

    def apply(self, effects: PhysicsEffects, strength: float = 1.0) -> None:
        """Add this fault's physical effect at ``strength`` (called only while active)."""

    def corrupt(self, fields: Dict[str, np.ndarray], rng: np.random.Generator, strength: float = 1.0) -> None:
        """Corrupt reported state fields in place at ``strength`` (called only while active)."""

    def to_config(self) -> Dict[str, Any]:
        """The fault as a config dict (round-trips through ``FaultSchedule.from_config``)."""
        out: Dict[str, Any] = {"type": self.type_name, "name": self.name, "start": self.start}
        if math.isfinite(self.end):
            out["end"] = self.end
        if self.profile != STEP:
            out["profile"] = self.profile.to_config()
        for key, value in self._params.items():
            if value is not None:
                out[key] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.to_config()})"


class Push(Fault):
    """Brief external force: ``force`` [N, world] or the ``delta_v`` [m/s, world] it should cause
    (converted with the vehicle's current mass over the duration)."""

    type_name = "push"
    needs_end = True
    additive = True

    @classmethod
    def parse_params(cls, fields: _Fields) -> Dict[str, Any]:
        force = fields.vector3("force", required=False)
        delta_v = fields.vector3("delta_v", required=False)
        if (force is None) == (delta_v is None):
            raise fields.error("force", "give exactly one of force [N] or delta_v [m/s]")
        return {"force": force, "delta_v": delta_v}

    def apply(self, effects: PhysicsEffects, strength: float = 1.0) -> None:
        if self.force is not None:
            effects.force_world += strength * self.force
        else:
            effects.accel_world += strength * self.delta_v / self.duration


class Wind(Fault):
    """Sustained external force ``force`` [N, world] (e.g. steady wind load)."""

    type_name = "wind"
    additive = True

    @classmethod
    def parse_params(cls, fields: _Fields) -> Dict[str, Any]:
        return {"force": fields.vector3("force")}

    def apply(self, effects: PhysicsEffects, strength: float = 1.0) -> None:
        effects.force_world += strength * self.force


class Actuator(Fault):
    """Motor ``motor`` (PyFlyt index 0..3) produces ``factor`` times its thrust and torque."""

    type_name = "actuator"

    @classmethod
    def parse_params(cls, fields: _Fields) -> Dict[str, Any]:
        return {
            "motor": fields.integer("motor", 0, NUM_MOTORS - 1),
            "factor": fields.number("factor", above=0.0),
        }

    def apply(self, effects: PhysicsEffects, strength: float = 1.0) -> None:
        effects.motor_scale[self.motor] *= _scaled(self.factor, strength)


class Payload(Fault):
    """Vehicle mass scaled by ``mass_factor``, inertia by ``inertia_factor`` (default: same)."""

    type_name = "payload"

    @classmethod
    def parse_params(cls, fields: _Fields) -> Dict[str, Any]:
        mass_factor = fields.number("mass_factor", above=0.0)
        return {
            "mass_factor": mass_factor,
            "inertia_factor": fields.number("inertia_factor", mass_factor, above=0.0),
        }

    def apply(self, effects: PhysicsEffects, strength: float = 1.0) -> None:
        effects.mass_scale *= _scaled(self.mass_factor, strength)
        effects.inertia_scale *= _scaled(self.inertia_factor, strength)


class Gravity(Fault):
    """Gravity scaled by ``factor`` (1.5 = the paper's +50 %)."""

    type_name = "gravity"

    @classmethod
    def parse_params(cls, fields: _Fields) -> Dict[str, Any]:
        return {"factor": fields.number("factor", above=0.0)}

    def apply(self, effects: PhysicsEffects, strength: float = 1.0) -> None:
        effects.gravity_scale *= _scaled(self.factor, strength)


class Sensor(Fault):
    """Reported ``field`` gets ``bias`` (3-vector) and/or gaussian noise of std ``noise_std``
    (scalar or 3-vector) added. Physics is untouched."""

    type_name = "sensor"
    acts_on_physics = False
    additive = True

    @classmethod
    def parse_params(cls, fields: _Fields) -> Dict[str, Any]:
        raw_field = fields.raw.get("field")
        if isinstance(raw_field, str) and raw_field in UNREPORTED_FIELDS:
            fields.used.add("field")
            raise fields.error("field", f"{raw_field!r} is not reported by odometry or the IMU, so a fault on "
                               f"it is invisible; corrupt {UNREPORTED_FIELDS[raw_field]!r} instead")
        target = fields.choice("field", SENSOR_FIELDS)
        bias = fields.vector3("bias", required=False)
        noise_std: Optional[np.ndarray] = None
        fields.used.add("noise_std")
        if fields.has("noise_std"):
            raw = fields.raw["noise_std"]
            if isinstance(raw, (int, float)) and not isinstance(raw, bool):
                std = fields.number("noise_std", minimum=0.0)
                noise_std = np.full(3, std)
            else:
                noise_std = fields.vector3("noise_std")
                if np.any(noise_std < 0.0):
                    raise fields.error("noise_std", f"must be >= 0, got {raw!r}")
        if bias is None and noise_std is None:
            raise fields.error("bias", "give bias and/or noise_std")
        return {"field": target, "bias": bias, "noise_std": noise_std}

    def corrupt(self, fields: Dict[str, np.ndarray], rng: np.random.Generator, strength: float = 1.0) -> None:
        value = fields[self.field]
        if self.bias is not None:
            value = value + strength * self.bias
        if self.noise_std is not None:  # the noise's std follows |strength| (a signed std means nothing)
            value = value + rng.normal(0.0, 1.0, 3) * (abs(strength) * self.noise_std)
        fields[self.field] = value


def _scaled(factor: float, strength: float) -> float:
    """A multiplicative effect at ``strength`` in [0, 1]: 1 at 0, ``factor`` at 1."""
    return 1.0 + strength * (factor - 1.0)


FaultConfig = Union[Sequence[Mapping[str, Any]], Mapping[str, Any]]


def parse_fault(raw: Mapping[str, Any], index: int) -> Fault:
    """Build one fault from its config dict; ``index`` is its place in the list (for messages)."""
    where = f"faults[{index}]"
    if not isinstance(raw, Mapping):
        raise FaultConfigError(f"{where}: must be a mapping, got {raw!r}")
    fields = _Fields(raw, where)
    if "type" not in raw:
        raise fields.error("type", "required field is missing")
    type_name = raw["type"]
    cls = Fault._registry.get(type_name) if isinstance(type_name, str) else None
    if cls is None:
        known = ", ".join(sorted(Fault._registry))
        raise fields.error("type", f"unknown fault type {type_name!r} (known: {known})")
    name = raw.get("name", f"{type_name}_{index}")
    if not isinstance(name, str) or not name:
        raise fields.error("name", f"must be a non-empty string, got {name!r}")
    start = fields.number("start", minimum=0.0)
    if fields.has("duration") and fields.has("end"):
        raise fields.error("duration", "give duration or end, not both")
    if fields.has("duration"):
        end = start + fields.number("duration", above=0.0, allow_inf=not cls.needs_end)
    elif fields.has("end"):
        end = fields.number("end", allow_inf=not cls.needs_end)
        if end <= start:
            raise fields.error("end", f"must be > start ({start:g}), got {end:g}")
    elif cls.needs_end:
        raise fields.error("duration", f"required for a {type_name} fault (or give end)")
    else:
        end = math.inf
    profile = STEP
    if fields.has("profile"):
        profile = Profile.parse(raw["profile"], where)
        if profile.shape == "sine" and not cls.additive:
            raise fields.error("profile", f"a sine profile would turn a {type_name} fault's factor past 1 the "
                               "other way; use ramp or bursts (sine is for additive faults: push, wind, sensor)")
    params = cls.parse_params(fields)
    fields.check_all_used()
    return cls(name, start, end, profile=profile, **params)


class FaultSchedule:
    """An ordered set of faults with ground truth of when each is active."""

    def __init__(self, faults: Sequence[Fault] = ()) -> None:
        names = [f.name for f in faults]
        for index, name in enumerate(names):
            if name in names[:index]:
                raise FaultConfigError(f"faults[{index}].name: duplicate name {name!r}")
        self._faults: List[Fault] = list(faults)
        self._physical = [f for f in self._faults if f.acts_on_physics]
        self._sensor = [f for f in self._faults if not f.acts_on_physics]

    @classmethod
    def from_config(cls, config: Optional[FaultConfig]) -> "FaultSchedule":
        """From a list of fault dicts, or a mapping with key ``faults`` holding one (YAML file
        layout). ``None`` or an empty list gives an empty schedule."""
        if config is None:
            return cls()
        if isinstance(config, Mapping):
            unknown = sorted(set(config) - {"faults"})
            if unknown:
                raise FaultConfigError(f"{unknown[0]}: unknown top-level key (expected 'faults')")
            config = config.get("faults") or []
        if isinstance(config, (str, bytes)) or not isinstance(config, Sequence):
            raise FaultConfigError(f"faults: must be a list of fault mappings, got {config!r}")
        return cls([parse_fault(raw, i) for i, raw in enumerate(config)])

    @classmethod
    def from_yaml(cls, path: Union[str, Path]) -> "FaultSchedule":
        """Load a schedule file (top-level key ``faults``)."""
        with open(path, "r", encoding="utf-8") as stream:
            try:
                return cls.from_config(yaml.safe_load(stream))
            except FaultConfigError as error:
                raise FaultConfigError(f"{path}: {error}") from None

    @property
    def faults(self) -> List[Fault]:
        return list(self._faults)

    @property
    def names(self) -> List[str]:
        return [f.name for f in self._faults]

    @property
    def has_physical(self) -> bool:
        return bool(self._physical)

    def __len__(self) -> int:
        return len(self._faults)

    def active(self, t: float) -> List[str]:
        """Names of the faults active at time ``t`` [s since reset]."""
        return [f.name for f in self._faults if f.is_active(t)]

    def active_in_step(self, t0: float, t1: float) -> List[str]:
        """Ground truth for a control step that ran physics over ``[t0, t1)`` and reported at
        ``t1``: physical faults acting at any time in the interval, sensor faults active at
        ``t1``."""
        return [
            f.name
            for f in self._faults
            if (f.overlaps(t0, t1) if f.acts_on_physics else f.is_active(t1))
        ]

    def physics_effects(self, t: float) -> PhysicsEffects:
        """Combined effect of the physical faults active at ``t`` (identity when none)."""
        effects = PhysicsEffects()
        for fault in self._physical:
            if fault.is_active(t):
                fault.apply(effects, fault.strength(t))
        return effects

    def corrupt(self, t: float, fields: Dict[str, np.ndarray], rng: np.random.Generator) -> None:
        """Apply the sensor faults active at report time ``t`` to ``fields`` in place."""
        for fault in self._sensor:
            if fault.is_active(t):
                fault.corrupt(fields, rng, fault.strength(t))

    def to_config(self) -> List[Dict[str, Any]]:
        return [f.to_config() for f in self._faults]
