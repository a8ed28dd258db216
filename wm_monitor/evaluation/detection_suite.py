"""The detection suite file (config/detection_suite*.yaml) and the detector calibration file.

A suite names the model, the monitor and baseline configs, the calibration flights (used by
``calibrate``) and the scenarios (used by ``evaluate_detectors``)::

    suite:        {name, model, monitor_config, baselines_config, detector_calibration, grace_s,
                   workers, figure_horizon}
    targets:      {push_detection_rate, push_median_delay_s, other_detection_rate, rate_hours,
                   max_false_stops_per_rate_hours, confidence}     # SuiteTargets; fixed before a run
    calibration:  {seed_base, flights, holdout_seed_base, holdout_flights, episode_seconds,
                   false_alarm_target_per_hour}
    scenarios:    - {name, episodes, seed_base, episode_seconds}                       # nominal
                  - {name, fault: {type: push, ...}, start, start_jitter_s, magnitude,  # faulty
                     episodes, seed_base, episode_seconds}

Episode k of a scenario has seed ``seed_base + k``; its fault starts at ``start + u * start_jitter_s``
with u ~ U(0, 1) drawn from the seed (so faults hit the course at different phases, reproducibly).
Seeds of the calibration flights, the held-out check and every scenario must not overlap
(``SuiteError`` otherwise). Paths are relative to the repository root. Errors name the field.

The detector calibration file (JSON, written by ``calibrate``) holds, per detector, the thresholds,
persistence, score settings, normaliser and the evidence (calibration and held-out false trips),
plus the fitted linear dynamics model.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import yaml

from sim_bridge.faults import FaultSchedule
from wm_monitor.common.paths import REPO_ROOT, SHIPPED_MODEL, repo_path
from wm_monitor.common.strict_config import read_key, reject_unknown, require_mapping, strict_dataclass
from wm_monitor.monitor.baselines import LinearDynamicsModel
from wm_monitor.monitor.error_tracker import DecisionConfig, Normaliser

DEFAULT_SUITE = REPO_ROOT / "config" / "detection_suite.yaml"
QUICK_SUITE = REPO_ROOT / "config" / "detection_suite_quick.yaml"
LONG_SUITE = REPO_ROOT / "config" / "detection_suite_long.yaml"
DETECTOR_CALIBRATION_FORMAT = "wm_monitor.detector_calibration"
DETECTOR_CALIBRATION_VERSION = 1
# Stream id mixed into the seed for the fault-start jitter (independent of the sim's streams).
_JITTER_STREAM = 7
TWIN_SUFFIX = "/twin"  # job key of a scenario's fault-free twin flights (Scenario.twin)


class SuiteError(ValueError):
    """A suite file is invalid; the message names the file and the dotted field."""


@dataclass(frozen=True)
class SuiteSettings:
    """``suite:`` section."""

    name: str = "default"
    model: str = SHIPPED_MODEL
    monitor_config: str = "config/monitor.yaml"
    baselines_config: str = "config/baselines.yaml"
    detector_calibration: str = "config/detector_calibration.json"
    grace_s: float = 1.0          # a detection may come this long after a fault ended
    workers: int = 2
    figure_horizon: int = 16      # which prediction row the paper-style figures plot
    # every flight (calibration, held-out, scenarios) draws its course and start by seed from
    # config/course.yaml's envelope (task.course_envelope), as the agent issue's model is trained;
    # False: the fixed course of config/course.yaml
    course_envelope: bool = False


@dataclass(frozen=True)
class CalibrationFlights:
    """``calibration:`` section: nominal flights for calibrate, and held-out ones to check it."""

    seed_base: int = 200_000
    flights: int = 60
    holdout_seed_base: int = 300_000
    holdout_flights: int = 30
    episode_seconds: float = 60.0
    false_alarm_target_per_hour: float = 1.0
    # The consistency term's offset: this quantile of its nominal values (None: no offset); the shipped
    # design's, so that `calibrate --suite` reproduces it (calibrate --consistency-offset-quantile overrides).
    consistency_offset_quantile: Optional[float] = None

    @property
    def seeds(self) -> List[int]:
        return [self.seed_base + k for k in range(self.flights)]

    @property
    def holdout_seeds(self) -> List[int]:
        return [self.holdout_seed_base + k for k in range(self.holdout_flights)]


@dataclass(frozen=True)
class Scenario:
    """One scenario: a fault (None = nominal) flown ``episodes`` times."""

    name: str
    episodes: int
    seed_base: int
    episode_seconds: float
    fault: Optional[Dict[str, Any]] = None
    start: float = 0.0
    start_jitter_s: float = 0.0
    magnitude: str = ""
    # also fly every seed without the fault (the twin), so that the benchmark measures how far the fault
    # has pushed the vehicle when a detector alarms (drifts: "detected before the tracking error exceeds ...")
    twin: bool = False
    # > 0: the fault starts ``start`` (+ jitter) seconds after the agent reaches this corner: faults in
    # corner turns (a flight that never reaches it flies without its fault)
    start_after_corner: int = 0

    @property
    def fault_type(self) -> str:
        """The fault's type, with its profile's shape unless a step (``actuator_ramp``, ``sensor_sine``)
        and ``_turn`` when it starts after a corner: a slow, intermittent or in-turn fault is scored as a
        type of its own."""
        if self.fault is None:
            return "nominal"
        shape = (self.fault.get("profile") or {}).get("shape", "step")
        return (str(self.fault["type"]) + ("" if shape == "step" else f"_{shape}")
                + ("_turn" if self.start_after_corner else ""))

    @property
    def twin_key(self) -> str:
        """The job key of this scenario's fault-free twin flights."""
        return f"{self.name}{TWIN_SUFFIX}"

    @property
    def seeds(self) -> List[int]:
        return [self.seed_base + k for k in range(self.episodes)]

    def faults_for(self, seed: int) -> Optional[Tuple[Dict[str, Any], ...]]:
        """The fault list of the episode with ``seed`` (start jittered from the seed)."""
        if self.fault is None:
            return None
        u = float(np.random.default_rng([int(seed), _JITTER_STREAM]).uniform()) if self.start_jitter_s > 0 else 0.0
        entry = dict(self.fault)
        entry["start"] = round(self.start + u * self.start_jitter_s, 6)
        return (entry,)


@dataclass(frozen=True)
class SuiteTargets:
    """The suite's targets (``targets:``), fixed in the file before a run; ``evaluate_detectors``
    reports each as met / not met with its interval beside it (Wilson for detection rates, Poisson
    for false stops, the paired bootstrap for AUROC differences)."""

    push_detection_rate: float = 0.95
    push_median_delay_s: float = 0.2
    other_detection_rate: float = 0.90
    rate_hours: float = 10.0
    """A suite with at least this many nominal flight-hours is judged by the false-stop rate ..."""
    max_false_stops_per_rate_hours: int = 1
    """... at most this many per ``rate_hours``; a shorter suite by none at all."""
    confidence: float = 0.95
    """Of every interval reported beside a target."""
    drift_detection_rate: float = 0.90
    """A scenario with twins (slow drifts): ours alarms after the onset and before ..."""
    drift_tracking_error_m: float = 0.2
    """... the vehicle is this far from where its fault-free twin is, in at least that share of flights."""


@dataclass(frozen=True)
class Suite:
    """A parsed suite file."""

    settings: SuiteSettings
    calibration: CalibrationFlights
    scenarios: Tuple[Scenario, ...]
    path: str = ""
    targets: SuiteTargets = SuiteTargets()

    @property
    def nominal(self) -> List[Scenario]:
        return [s for s in self.scenarios if s.fault is None]

    @property
    def faulty(self) -> List[Scenario]:
        return [s for s in self.scenarios if s.fault is not None]

    @property
    def fault_types(self) -> List[str]:
        """Fault types in first-appearance order."""
        out: List[str] = []
        for s in self.faulty:
            if s.fault_type not in out:
                out.append(s.fault_type)
        return out

    def nominal_hours(self) -> float:
        return sum(s.episodes * s.episode_seconds for s in self.nominal) / 3600.0

    def evaluation_seeds(self) -> List[int]:
        return [seed for s in self.scenarios for seed in s.seeds]


# A scenario's keys are Scenario's fields (its seeds are derived from them).
SCENARIO_KEYS = tuple(f.name for f in fields(Scenario))


def _scenario(raw: Any, k: int, default_seconds: float) -> Scenario:
    where = f"scenarios[{k}]"
    require_mapping(raw, where, SuiteError)
    reject_unknown(raw, SCENARIO_KEYS, f"config section {where!r}", error=SuiteError)
    name = read_key(raw, "name", str, where, error=SuiteError)
    if not name:
        raise SuiteError(f"{where}.name must be a non-empty string")
    counts = {key: read_key(raw, key, int, where, error=SuiteError) for key in ("episodes", "seed_base")}
    for key, low in (("episodes", 1), ("seed_base", 0)):
        if counts[key] < low:
            raise SuiteError(f"{where}.{key} must be an int >= {low}, got {counts[key]!r}")
    floats = {}
    for key, default in (("episode_seconds", default_seconds), ("start", 0.0), ("start_jitter_s", 0.0)):
        floats[key] = read_key(raw, key, float, where, default, finite=True, error=SuiteError)
        if floats[key] < 0:
            raise SuiteError(f"{where}.{key} must be a finite number >= 0, got {floats[key]!r}")
    if floats["episode_seconds"] <= 0:
        raise SuiteError(f"{where}.episode_seconds must be > 0")
    fault = raw.get("fault")
    if fault is not None:
        if not isinstance(fault, Mapping):
            raise SuiteError(f"{where}.fault must be a mapping (one fault as in config/faults/*.yaml)")
        if "start" in fault or "end" in fault:
            raise SuiteError(f"{where}.fault: give the start as {where}.start (and start_jitter_s) and the "
                             f"length as fault.duration (no fault.start / fault.end)")
        fault = dict(fault)
        try:  # the sim's own parser: every fault field checked once, here
            FaultSchedule.from_config([dict(fault, start=floats["start"])])
        except ValueError as exc:
            raise SuiteError(f"{where}.fault: {exc}") from None
        latest = floats["start"] + floats["start_jitter_s"]
        if latest >= floats["episode_seconds"]:
            raise SuiteError(f"{where}: the fault may start at {latest} s, not before the episode ends "
                             f"({floats['episode_seconds']} s)")
    elif "start" in raw or "start_jitter_s" in raw:
        raise SuiteError(f"{where}: start / start_jitter_s given without a fault")
    magnitude = read_key(raw, "magnitude", str, where, "", error=SuiteError)
    twin = read_key(raw, "twin", bool, where, False, error=SuiteError)
    after_corner = read_key(raw, "start_after_corner", int, where, 0, error=SuiteError)
    if after_corner < 0 or (after_corner and fault is None):
        raise SuiteError(f"{where}.start_after_corner must be an int >= 0, and only with a fault")
    if twin and fault is None:
        raise SuiteError(f"{where}.twin: a nominal scenario has no fault to fly without")
    return Scenario(name=name, fault=fault, magnitude=magnitude, twin=twin, start_after_corner=after_corner,
                    **counts, **floats)


def suite_from_dict(doc: Mapping[str, Any], path: str = "") -> Suite:
    """Validate a suite document (see module docstring)."""
    require_mapping(doc, "top level", SuiteError)
    reject_unknown(doc, ("suite", "targets", "calibration", "scenarios"), "the suite's top level", error=SuiteError)
    settings = strict_dataclass(SuiteSettings, doc.get("suite", {}) or {}, "suite", finite=True, error=SuiteError)
    if settings.workers < 1:
        raise SuiteError("suite.workers must be >= 1")
    if not settings.grace_s >= 0:
        raise SuiteError("suite.grace_s must be >= 0")
    if settings.figure_horizon < 1:
        raise SuiteError("suite.figure_horizon must be >= 1")
    cal = strict_dataclass(CalibrationFlights, doc.get("calibration", {}) or {}, "calibration", finite=True,
                           error=SuiteError)
    if cal.flights < 1 or cal.holdout_flights < 0 or cal.episode_seconds <= 0:
        raise SuiteError("calibration: flights >= 1, holdout_flights >= 0 and episode_seconds > 0 are required")
    if cal.false_alarm_target_per_hour < 0:
        raise SuiteError("calibration.false_alarm_target_per_hour must be >= 0")
    q = cal.consistency_offset_quantile
    if q is not None and not 0.0 < q < 1.0:
        raise SuiteError(f"calibration.consistency_offset_quantile must be in (0, 1) or null, got {q}")
    raw_scen = doc.get("scenarios", []) or []
    if not isinstance(raw_scen, list):
        raise SuiteError("scenarios must be a list")
    scenarios = tuple(_scenario(r, k, cal.episode_seconds) for k, r in enumerate(raw_scen))
    names = [s.name for s in scenarios]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SuiteError(f"scenarios: duplicate name(s) {dup}")
    # Seeds: calibration, held-out check and every scenario are disjoint sets.
    owners: Dict[int, str] = {}
    sets = [("calibration (seed_base)", cal.seeds), ("calibration (holdout_seed_base)", cal.holdout_seeds)]
    sets += [(f"scenario {s.name!r}", s.seeds) for s in scenarios]
    for label, seeds in sets:
        for seed in seeds:
            if seed in owners:
                raise SuiteError(f"seed {seed} is used by {owners[seed]} and {label}: seed sets must be disjoint")
            owners[seed] = label
    targets = strict_dataclass(SuiteTargets, doc.get("targets", {}) or {}, "targets", finite=True, error=SuiteError)
    for name in ("push_detection_rate", "other_detection_rate", "drift_detection_rate"):
        if not 0.0 <= getattr(targets, name) <= 1.0:
            raise SuiteError(f"targets.{name} must be in [0, 1], got {getattr(targets, name)}")
    if not targets.drift_tracking_error_m > 0:
        raise SuiteError(f"targets.drift_tracking_error_m must be > 0, got {targets.drift_tracking_error_m}")
    if not 0.0 < targets.confidence < 1.0 or targets.rate_hours <= 0 or targets.max_false_stops_per_rate_hours < 0:
        raise SuiteError("targets: confidence in (0, 1), rate_hours > 0 and max_false_stops_per_rate_hours >= 0")
    return Suite(settings, cal, scenarios, str(path), targets)


def load_suite(path: str | os.PathLike) -> Suite:
    """Read and validate a suite YAML file; SuiteError names the file and field."""
    p = repo_path(path)
    try:
        with open(p, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except OSError as exc:
        raise SuiteError(f"cannot read {p}: {exc}") from None
    except yaml.YAMLError as exc:
        raise SuiteError(f"{p} is not valid YAML: {exc}") from None
    try:
        return suite_from_dict(doc, str(p))
    except SuiteError as exc:
        raise SuiteError(f"{p}: {exc}") from None


# ====================================================================== detector calibration file
@dataclass(frozen=True)
class DetectorThresholds:
    """One detector's calibrated decision and the evidence for it (one entry of the JSON file)."""

    name: str
    warn_threshold: float
    error_threshold: float
    persistence_steps: int
    normaliser: Optional[Normaliser] = None
    evidence: Dict[str, Any] = field(default_factory=dict)

    def decision_config(self) -> DecisionConfig:
        return DecisionConfig(warn_threshold=self.warn_threshold, error_threshold=self.error_threshold,
                              persistence_steps=self.persistence_steps)

    def to_dict(self) -> Dict[str, Any]:
        d: Dict[str, Any] = {"warn_threshold": float(self.warn_threshold),
                             "error_threshold": float(self.error_threshold),
                             "persistence_steps": int(self.persistence_steps), "evidence": self.evidence}
        if self.normaliser is not None:
            nz = self.normaliser
            d["normaliser"] = {"variables": list(nz.variables), "center": nz.center.tolist(),
                               "scale": nz.scale.tolist()}
        return d

    @classmethod
    def from_dict(cls, name: str, d: Mapping[str, Any], where: str) -> "DetectorThresholds":
        try:
            nz = d.get("normaliser")
            normaliser = None if nz is None else Normaliser(tuple(nz["variables"]), np.asarray(nz["center"]),
                                                            np.asarray(nz["scale"]))
            out = cls(name, float(d["warn_threshold"]), float(d["error_threshold"]), int(d["persistence_steps"]),
                      normaliser, dict(d.get("evidence", {})))
            out.decision_config()
            return out
        except (KeyError, TypeError, ValueError) as exc:
            raise SuiteError(f"{where}.detectors.{name}: {exc!r}") from None


@dataclass(frozen=True)
class DetectorCalibration:
    """Contents of config/detector_calibration.json."""

    detectors: Dict[str, DetectorThresholds]
    linear_model: Optional[LinearDynamicsModel]
    info: Dict[str, Any] = field(default_factory=dict)

    def save(self, path: str | os.PathLike) -> Path:
        p = repo_path(path)
        doc = {"format": DETECTOR_CALIBRATION_FORMAT, "version": DETECTOR_CALIBRATION_VERSION,
               "info": self.info, "detectors": {k: v.to_dict() for k, v in self.detectors.items()}}
        if self.linear_model is not None:
            lm = self.linear_model
            doc["linear_model"] = {"A": lm.A.tolist(), "B": lm.B.tolist(), "c": lm.c.tolist()}
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(p.suffix + ".tmp")
        tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, p)
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> "DetectorCalibration":
        p = repo_path(path)
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise SuiteError(f"cannot read detector calibration {p}: {exc} (run `calibrate` first)") from None
        except json.JSONDecodeError as exc:
            raise SuiteError(f"{p} is not valid JSON: {exc}") from None
        if doc.get("format") != DETECTOR_CALIBRATION_FORMAT or doc.get("version") != DETECTOR_CALIBRATION_VERSION:
            raise SuiteError(f"{p}: format/version must be {DETECTOR_CALIBRATION_FORMAT!r} "
                             f"{DETECTOR_CALIBRATION_VERSION}, got {doc.get('format')!r} {doc.get('version')!r}")
        dets = {k: DetectorThresholds.from_dict(k, v, str(p)) for k, v in (doc.get("detectors") or {}).items()}
        lm = None
        if doc.get("linear_model") is not None:
            try:
                raw = doc["linear_model"]
                lm = LinearDynamicsModel(np.asarray(raw["A"]), np.asarray(raw["B"]), np.asarray(raw["c"]))
            except (KeyError, ValueError) as exc:
                raise SuiteError(f"{p}.linear_model: {exc!r}") from None
        return cls(dets, lm, dict(doc.get("info", {})))


def jsonable(value: Any) -> Any:
    """numpy scalars / arrays and non-finite floats -> plain JSON values (NaN, inf -> None)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def scenario_jobs(scenarios: Sequence[Scenario]) -> List[Any]:
    """FlightJobs of scenarios, longest flights first (better balance over workers)."""
    from wm_monitor.evaluation.headless_flight import FlightJob

    jobs = [FlightJob(s.name, k, seed, s.faults_for(seed), s.episode_seconds, s.start_after_corner)
            for s in scenarios for k, seed in enumerate(s.seeds)]
    jobs += [FlightJob(s.twin_key, k, seed, None, s.episode_seconds)
             for s in scenarios if s.twin for k, seed in enumerate(s.seeds)]
    return sorted(jobs, key=lambda j: -j.episode_seconds)
