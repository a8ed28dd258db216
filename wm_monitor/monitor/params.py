"""config/monitor.yaml, stated once (pure logic, no rclpy).

The file is the ROS parameter file of the ``monitor`` node (``monitor: ros__parameters: ...``).
:data:`PARAMETERS` lists every key it may hold (flat dotted name, type, default or REQUIRED,
description); everything else is derived from that table:

* :func:`monitor_params_from_dict` / :func:`load_monitor_params`: read and validate a nested or
  dotted mapping into :class:`MonitorParams` (unknown keys and wrong types raise, naming the key);
* :class:`Calibration` ``.to_params`` / ``.from_params`` / ``.save`` / ``.load``: the calibration
  record written by ``calibrate`` and read back;
* :func:`file_parameters`: dotted name -> (default or None, description), what the node declares;
  :func:`declare_monitor_params` declares them through the node's declarer and reads the values.

Defaults are those of ``TrackerConfig`` / ``DecisionConfig`` (what the node has always declared);
thresholds, the calibration record, the normaliser and the consistency term have none. The
record's keys (``calibration.*``) are required only when ``calibration.calibrated`` is true, the
normaliser's only when the ``normaliser`` section is present, the consistency term's
(``monitor.consistency``) only when the ``consistency`` section is: without it the monitor judges
the world-model score alone.
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

import numpy as np
import yaml

from wm_monitor.common.strict_config import REQUIRED, read_key, reject_unknown, require_mapping
from wm_monitor.monitor.consistency import CHANNELS, ConsistencyConfig
from wm_monitor.monitor.error_tracker import DecisionConfig, Normaliser, TrackerConfig
from wm_monitor.task.observation import DEFAULT_MONITORED

SCHEMA_VERSION = 1
NODE_NAME = "monitor"
PARAMS_KEY = "ros__parameters"
CALIBRATION = "calibration"
NORMALISER = "normaliser"
CONSISTENCY = "consistency"
_CALIBRATED = f"{CALIBRATION}.calibrated"


class CalibrationError(ValueError):
    """A calibration file or input is invalid; the message names the field."""


@dataclass(frozen=True)
class Param:
    """One key of config/monitor.yaml. item: element type of a list."""

    name: str
    kind: type
    default: Any
    description: str
    item: Optional[type] = None

    @property
    def section(self) -> str:
        return self.name.rpartition(".")[0]

    @property
    def key(self) -> str:
        return self.name.rpartition(".")[2]


_T = TrackerConfig()
_D = {f.name: f.default for f in dataclasses.fields(DecisionConfig)}


def _record(key: str, kind: type, what: str, item: Optional[type] = None) -> Param:
    return Param(f"{CALIBRATION}.{key}", kind, REQUIRED, f"calibration record: {what} (written by calibrate)", item)


def _normaliser(key: str, kind: type, what: str, item: Optional[type] = None) -> Param:
    return Param(f"{NORMALISER}.{key}", kind, REQUIRED, f"early-score normaliser: {what} (written by calibrate)",
                 item)


def _consistency(key: str, kind: type, what: str, item: Optional[type] = None) -> Param:
    return Param(f"{CONSISTENCY}.{key}", kind, REQUIRED,
                 f"kinematic consistency term (monitor.consistency): {what} (written by calibrate)", item)


# In file order: calibrate writes new files in this order.
PARAMETERS: Tuple[Param, ...] = (
    Param("horizon", int, _T.horizon, "prediction steps n compared per base step (points used per prediction)"),
    Param("monitored_groups", list, list(DEFAULT_MONITORED),
          "observation groups that enter the error (from odom + imu)", str),
    Param("score.ema_alpha", float, _T.ema_alpha, "EMA weight of the newest early score"),
    Param("score.combine", str, _T.combine, "combine per-variable scores: mean or max"),
    Param("score.min_predictions", int, _T.min_predictions, "fewest covering predictions to judge a state"),
    Param("score.warmup_steps", int, _T.warmup_steps, "states after the first of a flight that are not judged"),
    Param("score.max_prediction_age", int, _T.max_prediction_age,
          "early score uses predictions made at most this many steps before (0 = all n)"),
    Param("score.accumulate", str, _T.accumulate,
          "what the decision judges: ema (EMA of the early score) or cusum (per-variable CUSUM)"),
    Param("score.cusum_allowance", float, _T.cusum_allowance,
          "per-step normalised excess the cusum ignores (accumulate: cusum)"),
    Param("decision.warn_threshold", float, REQUIRED, "WARN when the smoothed score exceeds this (calibrated)"),
    Param("decision.error_threshold", float, REQUIRED, "steps above this count towards the trip (calibrated)"),
    Param("decision.persistence_steps", int, _D["persistence_steps"],
          "consecutive judged steps above error_threshold that trip the stop"),
    Param("decision.state_timeout_s", float, _D["state_timeout_s"], "node-clock s without a state before STALE"),
    Param("decision.latch", bool, _D["latch"], "a trip stays until monitor/reset"),
    Param("decision.stale_trip_s", float, _D["stale_trip_s"],
          "STALE (no judged state) for longer than this after the first judged state trips the stop "
          "(s of state-stamp / node-clock time)"),
    Param(_CALIBRATED, bool, False, "true when the thresholds and normaliser come from calibrate"),
    _record("schema_version", int, "schema_version"),
    _record("score", str, "detector the thresholds belong to"),
    _record("control_hz", float, "control_hz"),
    _record("false_alarm_target_per_hour", float, "false_alarm_target_per_hour"),
    _record("warn_exceedance", float, "warn_exceedance"),
    _record("error_exceedance", float, "error_exceedance"),
    _record("n_flights", int, "n_flights"),
    _record("flight_hours", float, "flight_hours"),
    _record("seeds", list, "seeds", int),
    _record("false_trips", int, "false_trips"),
    _record("false_trip_rate_per_hour", float, "false_trip_rate_per_hour"),
    _record("false_trip_rate_upper_per_hour", float, "false_trip_rate_upper_per_hour"),
    _record("confidence", float, "confidence"),
    _record("target_verified", bool, "target_verified"),
    Param(f"{CALIBRATION}.model", str, "", "calibration record: the model it was made for (checkpoint model_id, "
          "<created_utc>@<git_commit>; written by calibrate; empty: not recorded, not checked)"),
    _normaliser("variables", list, "variable names", str),
    _normaliser("rows", int, "horizon rows (0: per variable only)"),
    _normaliser("center", list, "nominal |error| centre, (rows, m) row-major", float),
    _normaliser("scale", list, "nominal |error| scale, (rows, m) row-major", float),
    _consistency("window_steps", int, "steps W the residuals integrate over"),
    _consistency("gain", float, "factor putting the largest normalised residual in the score's units"),
    _consistency("center", list, "nominal |residual| centre per channel (consistency.CHANNELS)", float),
    _consistency("scale", list, "nominal |residual| scale per channel (consistency.CHANNELS)", float),
    Param(f"{CONSISTENCY}.offset", float, 0.0, "kinematic consistency term (monitor.consistency): subtracted from "
          "the largest normalised residual before the gain (written by calibrate; absent: 0)"),
)
BY_NAME: Dict[str, Param] = {p.name: p for p in PARAMETERS}
SECTIONS: Dict[str, Tuple[str, ...]] = {}
for _p in PARAMETERS:
    if _p.section:
        SECTIONS[_p.section] = SECTIONS.get(_p.section, ()) + (_p.key,)
TOP_LEVEL: Tuple[str, ...] = tuple(dict.fromkeys(p.name.split(".")[0] for p in PARAMETERS))


def file_parameters() -> Dict[str, Tuple[Any, str]]:
    """Dotted name -> (default, or None where the file must give it, description): for the node."""
    return {p.name: (None if p.default is REQUIRED else _copy(p.default), p.description) for p in PARAMETERS}


def _copy(value: Any) -> Any:
    return list(value) if isinstance(value, list) else value


# ====================================================================== reading
def unflatten(params: Mapping[str, Any]) -> Dict[str, Any]:
    """{"a.b": 1} -> {"a": {"b": 1}} (rclpy's get_parameters_by_prefix gives dotted names)."""
    out: Dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, Mapping):
            value = unflatten(value)
        parts = str(key).split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise CalibrationError(f"parameter {key!r} conflicts with a value at {part!r}")
        if isinstance(value, dict) and isinstance(node.get(parts[-1]), dict):
            _deep_update(node[parts[-1]], value)
        else:
            node[parts[-1]] = value
    return out


def _deep_update(dst: Dict[str, Any], src: Mapping[str, Any]) -> None:
    for k, v in src.items():
        if isinstance(v, Mapping) and isinstance(dst.get(k), dict):
            _deep_update(dst[k], v)
        else:
            dst[k] = v


def check_keys(p: Mapping[str, Any], strict: bool) -> Dict[str, Any]:
    """Reject unknown keys inside the known sections (always) and at the top level (when strict).

    Returns the unknown top-level entries (empty when strict), e.g. topic names a node adds.
    """
    if strict:
        reject_unknown(p, TOP_LEVEL, f"{NODE_NAME}.{PARAMS_KEY}", what="monitor parameter", error=CalibrationError)
    for name, keys in SECTIONS.items():
        if name in p:
            reject_unknown(require_mapping(p[name], name, CalibrationError), keys, f"config section {name!r}",
                           error=CalibrationError)
    return {k: v for k, v in p.items() if k not in TOP_LEVEL}


def read(p: Mapping[str, Any], name: str) -> Any:
    """The value of dotted key ``name`` in nested mapping ``p``, checked against its table row."""
    param = BY_NAME[name]
    sec = p.get(param.section, {}) if param.section else p
    return read_key(sec, param.key, param.kind, param.section, param.default, item=param.item,
                    error=CalibrationError)


def _read_into(cls: type, p: Mapping[str, Any], names: List[str], **extra: Any) -> Any:
    """``cls`` built from table keys ``names`` (each named like a field of it; lists become tuples,
    as the frozen configs hold them); its ValueError becomes CalibrationError."""
    kwargs = {BY_NAME[n].key: read(p, n) for n in names}
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}
    try:
        return cls(**kwargs, **extra)
    except CalibrationError:
        raise
    except ValueError as exc:
        raise CalibrationError(str(exc)) from exc


def _keys_for(cls: type, sections: Tuple[str, ...]) -> List[str]:
    """Table keys, in sections ``sections`` ("" = top level), named like a field of dataclass ``cls``."""
    fields = {f.name for f in dataclasses.fields(cls)}
    return [p.name for p in PARAMETERS if p.section in sections and p.key in fields]


_TRACKER_KEYS = _keys_for(TrackerConfig, ("", "score"))
_DECISION_KEYS = _keys_for(DecisionConfig, ("decision",))


def normaliser_from_params(nz: Mapping[str, Any]) -> Normaliser:
    """Normaliser from its flat ROS-parameter form (variables, rows, center, scale)."""
    p = {NORMALISER: nz}
    check_keys(p, strict=False)
    names = read(p, f"{NORMALISER}.variables")
    rows = read(p, f"{NORMALISER}.rows")
    center = np.asarray(read(p, f"{NORMALISER}.center"), dtype=np.float64)
    scale = np.asarray(read(p, f"{NORMALISER}.scale"), dtype=np.float64)
    m = len(names)
    expected = (rows if rows > 0 else 1) * m
    for label, arr in (("center", center), ("scale", scale)):
        if arr.size != expected:
            raise CalibrationError(
                f"normaliser.{label} has {arr.size} values; rows={rows} x {m} variables needs {expected}")
    if rows > 0:
        center, scale = center.reshape(rows, m), scale.reshape(rows, m)
    try:
        return Normaliser(tuple(names), center, scale)
    except ValueError as exc:
        raise CalibrationError(str(exc)) from exc


def normaliser_to_params(nz: Normaliser) -> Dict[str, Any]:
    """The ``normaliser`` section: ROS parameters hold flat arrays only, so (n, m) is stored
    row-major with its row count (0: one row per variable)."""
    return {"variables": list(nz.variables), "rows": int(nz.horizon or 0),
            "center": [float(v) for v in nz.center.reshape(-1)],
            "scale": [float(v) for v in nz.scale.reshape(-1)]}


def _has_consistency(p: Mapping[str, Any]) -> bool:
    """Whether ``p`` has the consistency term: its section holds a key without a default, or one set
    to another value than its default. A node declares every parameter that has a default, so a
    section of defaults alone (``offset: 0.0``) is no term; ``offset`` alone set is an incomplete one."""
    section = p.get(CONSISTENCY)
    if not isinstance(section, Mapping):
        return section is not None  # not a mapping: consistency_from_params names what is wrong
    for key, value in section.items():
        param = BY_NAME.get(f"{CONSISTENCY}.{key}")
        if param is None or param.default is REQUIRED or value != param.default:
            return True
    return False


def consistency_from_params(cs: Mapping[str, Any]) -> ConsistencyConfig:
    """ConsistencyConfig from its ROS-parameter form (window_steps, gain, center, scale per channel)."""
    p = {CONSISTENCY: cs}
    check_keys(p, strict=False)
    values = {k: read(p, f"{CONSISTENCY}.{k}") for k in ("window_steps", "gain", "center", "scale", "offset")}
    try:
        normaliser = Normaliser(CHANNELS, np.asarray(values["center"], np.float64),
                                np.asarray(values["scale"], np.float64))
        return ConsistencyConfig(values["window_steps"], values["gain"], normaliser, values["offset"])
    except ValueError as exc:
        raise CalibrationError(f"{CONSISTENCY}: {exc}") from exc


def consistency_to_params(cs: ConsistencyConfig) -> Dict[str, Any]:
    """The ``consistency`` section (the channels are ``consistency.CHANNELS``, in that order)."""
    out = {"window_steps": int(cs.window_steps), "gain": float(cs.gain),
           "center": [float(v) for v in cs.normaliser.center], "scale": [float(v) for v in cs.normaliser.scale]}
    if cs.offset:  # only when set: a file calibrated without an offset round-trips as it was written
        out["offset"] = float(cs.offset)
    return out


def _plain(value: Any, param: Param) -> Any:
    """``value`` as the YAML-safe type of its table row (numpy scalars and tuples are not)."""
    if param.kind is list:
        return [param.item(v) if param.item else v for v in value]
    return param.kind(value)


def _nest(flat: Mapping[str, Any]) -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for name, value in flat.items():
        param = BY_NAME[name]
        (out.setdefault(param.section, {}) if param.section else out)[param.key] = _plain(value, param)
    return out


# ====================================================================== the Calibration record
@dataclass(frozen=True)
class Calibration:
    """A calibration: thresholds, the settings they hold for, and the evidence behind them.

    score names the detector the thresholds belong to ("early" drives the monitor's stop).
    normaliser is None for detectors scored in raw units.
    """

    warn_threshold: float
    error_threshold: float
    persistence_steps: int
    ema_alpha: float
    combine: str
    horizon: int
    control_hz: float
    false_alarm_target_per_hour: float
    warn_exceedance: float
    error_exceedance: float
    n_flights: int
    flight_hours: float
    seeds: Tuple[int, ...]
    false_trips: int
    false_trip_rate_per_hour: float
    false_trip_rate_upper_per_hour: float
    confidence: float
    target_verified: bool
    score: str = "early"
    normaliser: Optional[Normaliser] = None
    consistency: Optional[ConsistencyConfig] = None
    warmup_steps: int = 0
    max_prediction_age: int = 0
    accumulate: str = "ema"
    cusum_allowance: float = 1.0
    schema_version: int = SCHEMA_VERSION
    model: str = ""
    """The model the thresholds belong to (``agent.checkpoint.model_id``); "" when not recorded."""

    def __post_init__(self) -> None:
        # Reuse the config classes' checks so a loaded file fails with the same clear messages.
        try:
            self.decision_config()
            self.tracker_config()
        except ValueError as exc:
            raise CalibrationError(str(exc)) from exc
        if self.n_flights < 1 or len(self.seeds) != self.n_flights:
            raise CalibrationError(
                f"calibration.seeds must list one seed per flight: {len(self.seeds)} seeds, "
                f"n_flights={self.n_flights}")
        if self.normaliser is not None and self.normaliser.horizon not in (None, self.horizon):
            raise CalibrationError(
                f"normaliser.rows={self.normaliser.horizon} differs from horizon={self.horizon}")
        if self.schema_version != SCHEMA_VERSION:
            raise CalibrationError(
                f"calibration.schema_version {self.schema_version} is not supported (expected {SCHEMA_VERSION})")

    def decision_config(self, state_timeout_s: Optional[float] = None) -> DecisionConfig:
        """The DecisionConfig these thresholds were calibrated for."""
        kwargs: Dict[str, Any] = {}
        if state_timeout_s is not None:
            kwargs["state_timeout_s"] = state_timeout_s
        return DecisionConfig(warn_threshold=self.warn_threshold, error_threshold=self.error_threshold,
                              persistence_steps=self.persistence_steps, **kwargs)

    def tracker_config(self, **overrides: Any) -> TrackerConfig:
        """The TrackerConfig (horizon, smoothing, combine) the scores were computed with."""
        kwargs = dict(horizon=self.horizon, ema_alpha=self.ema_alpha, combine=self.combine,
                      warmup_steps=self.warmup_steps, max_prediction_age=self.max_prediction_age,
                      accumulate=self.accumulate, cusum_allowance=self.cusum_allowance)
        kwargs.update(overrides)
        return TrackerConfig(**kwargs)

    # ---------------------------------------------------------------- YAML (ROS params)
    def to_params(self) -> Dict[str, Any]:
        """Nested dict of the parameters it sets under ``monitor.ros__parameters``."""
        flat = {p.name: True if p.name == _CALIBRATED else getattr(self, p.key)
                for p in PARAMETERS if p.name in _RECORD_KEYS or p.name == _CALIBRATED}
        params = _nest(flat)
        if self.normaliser is not None:
            params[NORMALISER] = normaliser_to_params(self.normaliser)
        if self.consistency is not None:
            params[CONSISTENCY] = consistency_to_params(self.consistency)
        return params

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "Calibration":
        """Inverse of to_params; accepts nested or dotted ("decision.warn_threshold") keys."""
        p = unflatten(params)
        if CALIBRATION not in p:
            raise CalibrationError(f"missing section {CALIBRATION!r}")
        check_keys(p, strict=False)
        if not read(p, _CALIBRATED):
            raise CalibrationError("calibration.calibrated is false: this file holds no calibration")
        normaliser = normaliser_from_params(p[NORMALISER]) if NORMALISER in p else None
        consistency = consistency_from_params(p[CONSISTENCY]) if _has_consistency(p) else None
        return _read_into(cls, p, _RECORD_KEYS, normaliser=normaliser, consistency=consistency)

    def save(self, path: str, node: str = NODE_NAME) -> None:
        """Write into a ROS params YAML file, keeping every other key already there.

        Written to a temporary file and renamed, so a reader never sees half a file. (PyYAML keeps
        no comments: document parameters in docs/ARCHITECTURE.md, not in the file.)
        """
        doc: Dict[str, Any] = {}
        if os.path.exists(path):
            doc = _read_yaml(path)
        params = doc.setdefault(node, {}).setdefault(PARAMS_KEY, {})
        if not isinstance(params, dict):
            raise CalibrationError(f"{path}: {node}.{PARAMS_KEY} is not a mapping")
        # The consistency section is this calibration's whole (or absent): neither an old term nor an
        # old offset beside a gain calibrated without one may stay.
        params.pop(CONSISTENCY, None)
        _deep_update(params, self.to_params())
        if self.normaliser is None:
            params.pop(NORMALISER, None)
        folder = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".monitor-", suffix=".yaml")
        try:
            with os.fdopen(fd, "w") as fh:
                yaml.safe_dump(doc, fh, sort_keys=False, default_flow_style=None)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path: str, node: str = NODE_NAME) -> "Calibration":
        """Read the calibration of ``node`` from a ROS params YAML file (CalibrationError if invalid)."""
        return _from_file(path, node, cls.from_params)


# The record's keys: table keys (outside the normaliser) named like a Calibration field.
_RECORD_KEYS = _keys_for(Calibration, ("", "score", "decision", CALIBRATION))


# ====================================================================== MonitorParams
@dataclass(frozen=True)
class MonitorParams:
    """Everything the monitor node reads from config/monitor.yaml, validated."""

    tracker: TrackerConfig
    decision: DecisionConfig
    monitored_groups: Tuple[str, ...]
    normaliser: Optional[Normaliser] = None
    calibration: Optional[Calibration] = None
    extra: Dict[str, Any] = field(default_factory=dict)
    consistency: Optional[ConsistencyConfig] = None


def monitor_params_from_dict(params: Mapping[str, Any], strict: bool = True) -> MonitorParams:
    """Validate ``monitor.ros__parameters`` (nested or dotted keys). Unknown keys raise when strict;
    otherwise unknown top-level keys are returned in ``extra`` (e.g. topic names the node adds)."""
    p = unflatten(params)
    extra = check_keys(p, strict)
    groups = read(p, "monitored_groups")
    if not groups:
        raise CalibrationError(f"monitored_groups must be a non-empty list of names, got {groups!r}")
    tracker = _read_into(TrackerConfig, p, _TRACKER_KEYS)
    decision = _read_into(DecisionConfig, p, _DECISION_KEYS)
    calibration = None
    if read(p, _CALIBRATED):
        calibration = Calibration.from_params(p)
    normaliser = normaliser_from_params(p[NORMALISER]) if NORMALISER in p else None
    if normaliser is not None and normaliser.horizon not in (None, tracker.horizon):
        raise CalibrationError(f"normaliser.rows={normaliser.horizon} differs from horizon={tracker.horizon}")
    consistency = consistency_from_params(p[CONSISTENCY]) if _has_consistency(p) else None
    return MonitorParams(tracker, decision, tuple(groups), normaliser, calibration, extra, consistency)


def monitor_params_to_params(mp: MonitorParams) -> Dict[str, Any]:
    """Nested ``monitor.ros__parameters`` mapping of ``mp`` (inverse of monitor_params_from_dict)."""
    flat: Dict[str, Any] = {"monitored_groups": mp.monitored_groups}
    flat.update({n: getattr(mp.tracker, BY_NAME[n].key) for n in _TRACKER_KEYS})
    flat.update({n: getattr(mp.decision, BY_NAME[n].key) for n in _DECISION_KEYS})
    params = _nest(flat)
    if mp.calibration is not None:
        params[CALIBRATION] = mp.calibration.to_params()[CALIBRATION]
    else:
        params[CALIBRATION] = {"calibrated": False}
    if mp.normaliser is not None:
        params[NORMALISER] = normaliser_to_params(mp.normaliser)
    if mp.consistency is not None:
        params[CONSISTENCY] = consistency_to_params(mp.consistency)
    params.update(mp.extra)
    return params


def declare_monitor_params(declare: Callable[[str, Any, str], Any]) -> MonitorParams:
    """Declare every file parameter through ``declare(name, default, description)`` (the node's
    ROS declarer, which returns the value or None when neither default nor file gives one) and
    validate what comes back; CalibrationError names the key."""
    given = {}
    for name, (default, description) in file_parameters().items():
        value = declare(name, default, description)
        if value is not None:
            given[name] = value
    try:
        return monitor_params_from_dict(given, strict=True)
    except CalibrationError as exc:
        raise CalibrationError(f"parameters: {exc} (pass config/monitor.yaml with --params-file)") from None


def load_monitor_params(path: str, node: str = NODE_NAME, strict: bool = True) -> MonitorParams:
    """Read and validate config/monitor.yaml; CalibrationError names the file and field."""
    return _from_file(path, node, lambda params: monitor_params_from_dict(params, strict=strict))


# ====================================================================== files
def _read_yaml(path: str) -> Dict[str, Any]:
    try:
        with open(path) as fh:
            doc = yaml.safe_load(fh)
    except OSError as exc:
        raise CalibrationError(f"cannot read {path}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{path} is not valid YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise CalibrationError(f"{path}: top level must be a mapping")
    return doc


def _from_file(path: str, node: str, parse: Any) -> Any:
    """``parse`` applied to ``node``'s parameters in the file; errors are prefixed with the path."""
    doc = _read_yaml(path)
    try:
        params = doc[node][PARAMS_KEY]
    except (KeyError, TypeError):
        raise CalibrationError(f"{path}: no '{node}: {PARAMS_KEY}:' section") from None
    try:
        return parse(params)
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}") from exc


__all__ = ["PARAMETERS", "Calibration", "CalibrationError", "MonitorParams", "Param", "declare_monitor_params",
           "file_parameters",
           "load_monitor_params", "monitor_params_from_dict", "monitor_params_to_params",
           "consistency_from_params", "consistency_to_params",
           "normaliser_from_params", "normaliser_to_params", "unflatten"]
