"""`replay`: a recorded flight (the MCAP bag of `record` / `make demo`) through the monitor again.

    ros2 run wm_monitor replay BAG [--model M] [--params-file F ...] [--predictions-from-bag] [--out scores.csv]
    ros2 run wm_monitor replay BAG --publish [--rate R] [--topics /odom /imu ...]

**Offline** (default; no DDS, rclpy is never initialised; messages decoded with mcap-ros2-support):
the bag's ``/odom`` + ``/imu`` (and ``/command``, ``/policy/task_state``) go through the very classes
the ``world_model`` and ``monitor`` nodes run, in the nodes' order, with their parameters
(config/world_model.yaml, config/monitor.yaml, then each ``--params-file`` on top, as the nodes
take them). Per control step s, in stamp order (the lock-step timeline)::

    MonitorRuntime.add_imu / add_odometry(x_s)      judged against P_{s-1} .. (already added)
    WorldModelRuntime.observe(x_s); add_command(command stamped s, if recorded); predict()
        -> P_s through the wire format (prediction_message -> PredictionDecoder) -> add_prediction
    MonitorRuntime.add_reward(r_s of /policy/task_state); flush_rows()

A command the bag lacks is one that never came: the world model predicts with its actor's action, as
the node does once ``command_wait_s`` ran out. ``--predictions-from-bag`` feeds the recorded
``/world_model/prediction`` messages instead (the monitor alone, no model). What can differ from the
live run: (1) the live world model predicts with its actor's action when a command comes later than
``command_wait_s`` (wall time; a loaded machine), where the replay uses the recorded command
(the summary counts the bases whose recomputed prediction differs from the recorded one); (2) the
live monitor judges what has *arrived*: once the bridge no longer waits for the prediction (after an
emergency stop it steps on its own) P_s may reach it after x_{s+1}, which then goes unjudged; the
replay judges every state; (3) the consistency term (``monitor.consistency``) integrates the last W
states each side received, so when the bag starts at another state than the live monitor did, the
two may differ by it for W states.

``--out FILE`` writes the judged steps as CSV: ``step,stamp_s,smoothed_score,raw_score,level``
(``stamp_s`` the state's stamp in seconds, ``smoothed_score`` what ``/anomaly_score`` carries and the
stop is decided on, ``raw_score`` the unsmoothed early score, ``level`` OK / WARN / ERROR / STALE).

**Publish** (``--publish``): the recorded messages, as recorded (CDR bytes, stamps unchanged), in
log-time order at ``--rate`` x the recorded pace, each with the QoS of the suite's own writer
(``ros/topics.writer_qos``), into live nodes, like ``ros2 bag play``. Default: every recorded topic
but the monitor's outputs (``/anomaly_score``, ``/monitor/*``, ``/emergency_stop``, ``/diagnostics``),
so a live ``monitor`` judges the recorded flight; for a live ``world_model`` too, leave its outputs
out (``--topics /clock /odom /imu /command /policy/task_state``).

**A tlog** (``replay flight.tlog``, the ``.tlog`` of ``mavlink_bridge`` / ``demo --vehicle mavlink``):
decoded through the bridge's own telemetry path (``wm_monitor.mavlink.tlog``: ``StepAssembler``
with the bridge's parameters, config/mavlink_bridge.yaml then each ``--params-file``'s
``mavlink_bridge:`` section; ``--clock`` as the bridge ran: ``vehicle`` for the lock-step demo)
into the states the bridge published, the commands from its SET_ATTITUDE_TARGET (matched to the
states by their time_boot_ms), and scored as a bag offline with predictions recomputed (a tlog has
no predictions, no rewards and no live monitor output).

Exit status 0; a bag that cannot be read or lacks a topic, or a bad parameter: 2, one line saying what.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple

import numpy as np

BAG_TOPICS = ("odom", "imu", "command", "task_state", "prediction", "errors", "diagnostics", "anomaly_score")
NODE_WILDCARD = "/**"
PARAMS_KEY = "ros__parameters"
ROS_ONLY_PARAMETERS = frozenset({"use_sim_time"})
"""Parameters every rclpy node has (the demo passes use_sim_time): meaningless offline, ignored."""
MONITOR_NODE, WORLD_MODEL_NODE = "monitor", "world_model"
DEFAULT_RATE = 1.0
SUBSCRIBER_WAIT_S = 5.0
"""Publish mode: wall seconds to wait for a subscriber of /odom before playing (DDS matching ~1 s)."""
MATCH_SETTLE_S = 0.5
"""Publish mode: wall seconds after the first /odom subscriber matched, for its other topics to match."""
SUBSCRIBER_POLL_S = 0.05
EXIT_USAGE = 2


class ReplayError(ValueError):
    """The bag cannot be replayed (unreadable, a topic missing); the message says what."""


def _topic(key: str) -> str:
    """The bag's name of a suite topic (``odom`` -> ``/odom``; names from ``ros/topics.py``)."""
    from wm_monitor.ros import topics as rt

    name = {"odom": rt.ODOM_TOPIC, "imu": rt.IMU_TOPIC, "command": rt.COMMAND_TOPIC,
            "task_state": rt.TASK_STATE_TOPIC, "prediction": rt.PREDICTION_TOPIC,
            "errors": rt.MONITOR_ERRORS_TOPIC, "diagnostics": rt.DIAGNOSTICS_TOPIC,
            "anomaly_score": rt.ANOMALY_SCORE_TOPIC}[key]
    return name if name.startswith("/") else "/" + name


# ------------------------------------------------------------------------------------ the bag
@dataclass
class BagStep:
    """The messages of one stamp (decoded; None: not in the bag)."""

    odom: Any = None
    imu: Any = None
    command: Any = None
    task_state: Any = None
    prediction: Any = None


@dataclass
class LiveRecord:
    """What the live monitor published, as recorded.

    errors: step -> (smoothed, raw early score) from ``/monitor/errors`` (judged bases only);
    anomaly_score: ``/anomaly_score`` in recorded order (one per judged state, float32, no stamp);
    trip_step / trip_time / trip_reason: from the monitor's ``/diagnostics`` once it said tripped.
    """

    errors: Dict[int, Tuple[float, float]] = field(default_factory=dict)
    anomaly_score: List[float] = field(default_factory=list)
    trip_step: Optional[int] = None
    trip_time: Optional[float] = None
    trip_reason: str = ""


@dataclass
class RecordedBag:
    """One flight of a bag: messages by stamp (ns), the topics present, the live monitor's output."""

    path: str
    steps: Dict[int, BagStep]
    topics: Dict[str, int]  # topic -> message count
    live: LiveRecord


def _open_reader(path: str) -> Any:
    try:
        return open(path, "rb")
    except OSError as exc:
        raise ReplayError(f"cannot open bag {path!r}: {exc.strerror or exc}") from None


def read_decoded(path: str, topics: Optional[Sequence[str]] = None) -> Iterator[Tuple[str, int, Any]]:
    """(topic, log_time_ns, decoded message) of a ros2-profile MCAP file, in log-time order; the
    messages are decoded from the schemas the bag carries (mcap-ros2-support, no rclpy)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with _open_reader(path) as handle:
        try:
            reader = make_reader(handle, decoder_factories=[DecoderFactory()])
            for _, channel, message, decoded in reader.iter_decoded_messages(topics=topics, log_time_order=True):
                yield channel.topic, message.log_time, decoded
        except (McapError, ValueError, EOFError, struct.error) as exc:  # truncated, not MCAP, undecodable
            raise ReplayError(f"bag {path!r} is not a readable ros2 MCAP file: {exc}") from None


def load_bag(path: str) -> RecordedBag:
    """Read what the replay needs. ReplayError: unreadable bag, no /odom or /imu, or more than one
    flight (stamps that restart)."""
    from wm_monitor.ros import conversions as rc
    from wm_monitor.ros.wire_formats import ERRORS_EARLY, ERRORS_SMOOTHED, errors_from_message

    if not Path(path).is_file():
        raise ReplayError(f"no bag at {path!r}")
    names = {key: _topic(key) for key in BAG_TOPICS}
    by_topic = {v: k for k, v in names.items()}
    steps: Dict[int, BagStep] = {}
    counts: Dict[str, int] = {}
    live = LiveRecord()
    diag_suffix = _monitor_diagnostics_suffix()
    newest_odom: Optional[int] = None
    for topic, _, msg in read_decoded(path, list(names.values())):
        key = by_topic[topic]
        counts[topic] = counts.get(topic, 0) + 1
        if key == "anomaly_score":
            live.anomaly_score.append(float(msg.data))
            continue
        if key == "diagnostics":
            _read_trip(msg, diag_suffix, live)
            continue
        stamp = rc.stamp_to_nanoseconds(msg.header.stamp)
        if key == "errors":
            values = errors_from_message(msg)
            if math.isfinite(values.get(ERRORS_SMOOTHED, math.nan)):
                live.errors[stamp] = (values[ERRORS_SMOOTHED], values.get(ERRORS_EARLY, math.nan))
            continue
        if key == "odom":
            if newest_odom is not None and stamp <= newest_odom and stamp in steps and steps[stamp].odom is not None:
                raise ReplayError(f"bag {path!r}: /odom stamp {stamp / 1e9:.3f} s repeats after "
                                  f"{newest_odom / 1e9:.3f} s: it holds more than one flight (replay takes one)")
            newest_odom = stamp if newest_odom is None else max(newest_odom, stamp)
        setattr(steps.setdefault(stamp, BagStep()), key, msg)
    missing = [names[k] for k in ("odom", "imu") if names[k] not in counts]
    if missing:
        raise ReplayError(f"bag {path!r} has no {' and no '.join(missing)} (topics in it: "
                          f"{sorted(counts) or 'none of the suite'}); replay needs the vehicle state")
    return RecordedBag(path, steps, counts, live)


TLOG_SUFFIX = ".tlog"
BRIDGE_NODE = "mavlink_bridge"


def bridge_config(params_files: Sequence[str] = (), clock: Optional[str] = None) -> Any:
    """``MavlinkBridgeConfig`` of config/mavlink_bridge.yaml + ``params_files`` (their
    ``mavlink_bridge:`` / ``/**:`` sections; keys the core does not take, e.g. ``ladder.*``, are the
    node's), ``clock`` on top."""

    from wm_monitor.common.paths import package_file
    from wm_monitor.mavlink.bridge import MavlinkBridgeConfig

    names = {f.name for f in dataclasses.fields(MavlinkBridgeConfig)}
    values: Dict[str, Any] = {}
    for path in [str(package_file("config/mavlink_bridge.yaml")), *params_files]:
        doc = _read_params_file(path)
        for section in _node_sections(doc, BRIDGE_NODE, path):
            values.update({k: v for k, v in section.items() if k in names})
    if clock is not None:
        values["clock"] = clock
    return MavlinkBridgeConfig(**values)


def load_tlog(path: str, params_files: Sequence[str] = (), clock: Optional[str] = None) -> RecordedBag:
    """A tlog as a :class:`RecordedBag` (module docstring): the states as the bridge's messages
    (``conversions.odometry_message`` / ``imu_message``, as the node publishes them), each
    state's command as the ``/command`` it answered. ReplayError: unreadable, no state."""
    from wm_monitor.mavlink.telemetry import StepAssembler
    from wm_monitor.mavlink.tlog import TlogError, read_flight
    from wm_monitor.ros import conversions as rc

    cfg = bridge_config(params_files, clock)
    assembler = StepAssembler(cfg.control_hz, cfg.pose_source, cfg.imu_source, cfg.clock_resync_s,
                              cfg.clock_drift_ppm, cfg.max_pending_steps)
    try:
        flight = read_flight(path, assembler, cfg.clock, (cfg.target_system, cfg.target_component))
    except TlogError as exc:
        raise ReplayError(str(exc)) from None
    steps: Dict[int, BagStep] = {}
    for state in flight.states:
        stamp = rc.stamp_from_nanoseconds(state.stamp_ns)
        step = steps.setdefault(state.stamp_ns, BagStep())
        step.odom = rc.odometry_message(state.odometry, stamp)
        step.imu = rc.imu_message(state.imu, stamp)
    for stamp_ns, command in flight.commands.items():
        steps[stamp_ns].command = rc.command_to_twist(command, rc.stamp_from_nanoseconds(stamp_ns))
    topics = {_topic("odom"): len(flight.states), _topic("imu"): len(flight.states)}
    if flight.commands:
        topics[_topic("command")] = len(flight.commands)
    return RecordedBag(path, steps, topics, LiveRecord())


def load_recording(path: str, params_files: Sequence[str] = (), clock: Optional[str] = None) -> RecordedBag:
    """A ``.tlog`` (:func:`load_tlog`) or an MCAP bag (:func:`load_bag`)."""
    if str(path).endswith(TLOG_SUFFIX):
        return load_tlog(path, params_files, clock)
    return load_bag(path)


def _monitor_diagnostics_suffix() -> str:
    from wm_monitor.ros.monitor_node import DIAG_NAME_SUFFIX

    return DIAG_NAME_SUFFIX


def _read_trip(msg: Any, suffix: str, live: LiveRecord) -> None:
    """The first monitor status that says tripped (trip_step / trip_time / trip_reason values)."""
    if live.trip_step is not None:
        return
    for status in msg.status:
        if not status.name.endswith(suffix):
            continue
        values = {kv.key: kv.value for kv in status.values}
        if values.get("tripped") != "true":
            continue
        try:
            live.trip_step = int(values["trip_step"])
            live.trip_time = float(values["trip_time"])
        except (KeyError, ValueError):
            continue
        live.trip_reason = values.get("trip_reason", "")
        return


# ------------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class ReplayConfig:
    """The parameters the live nodes ran with: monitor file + node-only settings, world model's."""

    monitor_params: Any  # MonitorParams
    monitor_config: Any  # MonitorNodeConfig (latch_file always off: a replay must not touch it)
    world_model: Any  # WorldModelNodeConfig
    model_path: Path


def _read_params_file(path: str) -> Any:
    """A ROS params file's YAML document; ReplayError naming the file when it cannot be read."""
    import yaml

    try:
        with open(path) as handle:
            return yaml.safe_load(handle)
    except OSError as exc:
        raise ReplayError(f"cannot read params file {path}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ReplayError(f"params file {path} is not valid YAML: {exc}") from None


def _node_sections(doc: Any, node: str, path: str) -> List[Mapping[str, Any]]:
    """``ros__parameters`` of ``node`` in a ROS params file (``node:``, ``/node:`` or ``/**:``)."""
    if not isinstance(doc, Mapping):
        raise ReplayError(f"params file {path}: top level must be a mapping")
    sections = []
    for key in (NODE_WILDCARD, node, "/" + node):
        entry = doc.get(key)
        if entry is None:
            continue
        params = entry.get(PARAMS_KEY) if isinstance(entry, Mapping) else None
        if not isinstance(params, Mapping):
            raise ReplayError(f"params file {path}: '{key}' has no '{PARAMS_KEY}:' mapping")
        sections.append(params)
    return sections


def _merge(dst: Dict[str, Any], src: Mapping[str, Any]) -> None:
    """Nested update: a file that sets ``decision.error_threshold`` keeps the other decision keys."""
    for key, value in src.items():
        if isinstance(value, Mapping) and isinstance(dst.get(key), dict):
            _merge(dst[key], value)
        else:
            dst[key] = dict(value) if isinstance(value, Mapping) else value


def load_replay_config(params_files: Sequence[str] = (), model: Optional[str] = None) -> ReplayConfig:
    """config/monitor.yaml + config/world_model.yaml (installed, else the repo's), then each file of
    ``params_files`` on top (ROS params format, as the nodes' ``--params-file``); ``model``
    overrides ``model_path``. ValueError (CalibrationError, ReplayError) naming file and key."""

    from wm_monitor.common.paths import package_file, resolve_model_path
    from wm_monitor.common.strict_config import strict_dataclass
    from wm_monitor.monitor.params import monitor_params_from_dict, unflatten
    from wm_monitor.runtime.monitor import MonitorNodeConfig
    from wm_monitor.runtime.node_configs import WorldModelNodeConfig

    files = [str(package_file("config/monitor.yaml")), str(package_file("config/world_model.yaml")),
             *params_files]
    monitor: Dict[str, Any] = {}
    world: Dict[str, Any] = {}
    for path in files:
        doc = _read_params_file(path)
        for section in _node_sections(doc, MONITOR_NODE, path):
            _merge(monitor, unflatten(section))
        for section in _node_sections(doc, WORLD_MODEL_NODE, path):
            world.update(section)
    params = monitor_params_from_dict({k: v for k, v in monitor.items() if k not in ROS_ONLY_PARAMETERS},
                                      strict=False)
    node_only = {k: v for k, v in params.extra.items() if k not in ROS_ONLY_PARAMETERS}
    monitor_config = strict_dataclass(MonitorNodeConfig, {**node_only, "latch_file": ""}, MONITOR_NODE)
    world_config = strict_dataclass(WorldModelNodeConfig,
                                    {k: v for k, v in world.items() if k not in ROS_ONLY_PARAMETERS},
                                    WORLD_MODEL_NODE)
    model_path = Path(model) if model else resolve_model_path(world_config.model_path)
    return ReplayConfig(params, monitor_config, world_config, model_path)


# ----------------------------------------------------------------------------------- offline
@dataclass(frozen=True)
class ScoreRow:
    """One judged step: its stamp, the smoothed early score (/anomaly_score), the raw one, the level."""

    step: int
    stamp_ns: int
    smoothed: float
    raw: float
    level: str


@dataclass
class ReplayResult:
    """What the offline replay found. ``prediction_diff``: base stamp -> max |recomputed - recorded|
    over the monitored variables and the reward (recomputed predictions only, where the bag has one)."""

    rows: List[ScoreRow]
    states: int
    trip_step: Optional[int] = None
    trip_time: Optional[float] = None
    trip_reason: str = ""
    world_model_counters: Any = None
    prediction_diff: Dict[int, float] = field(default_factory=dict)
    log: List[str] = field(default_factory=list)

    @property
    def judged(self) -> int:
        return len(self.rows)

    def max_score(self) -> Optional[ScoreRow]:
        return max(self.rows, key=lambda r: r.smoothed) if self.rows else None


def required_topics(predictions_from_bag: bool) -> Tuple[str, ...]:
    """Topics an offline replay cannot do without (besides /odom and /imu)."""
    return (_topic("prediction"),) if predictions_from_bag else (_topic("command"),)


def replay_offline(bag: RecordedBag, config: ReplayConfig, predictions_from_bag: bool = False,
                   agent: Any = None) -> ReplayResult:
    """Run the bag's flight through ``WorldModelRuntime`` (unless ``predictions_from_bag``) and
    ``MonitorRuntime`` in the nodes' order (module docstring). ``agent``: a loaded agent (else
    ``config.model_path`` is loaded). ReplayError: a required topic is missing."""
    from wm_monitor.ros import conversions as rc
    from wm_monitor.ros.wire_formats import (PredictionDecoder, WireFormatError, prediction_message,
                                             reward_from_task_state)
    from wm_monitor.runtime.monitor import MonitorRuntime, StateResult

    missing = [t for t in required_topics(predictions_from_bag) if t not in bag.topics]
    if missing:
        how = "--predictions-from-bag scores them" if predictions_from_bag else "the world model's filter needs them"
        raise ReplayError(f"bag {bag.path!r} has no {', '.join(missing)} ({how}); topics in it: {sorted(bag.topics)}")
    # Fed in stamp order, nothing in flight: a prediction missing from the bag never comes, so no
    # state waits for it (prediction_wait_s 0; the live node waits only for the transport).
    monitor = MonitorRuntime(config.monitor_params, dataclasses.replace(config.monitor_config, prediction_wait_s=0.0))
    mcfg = config.monitor_config
    decoder = PredictionDecoder(monitor.names, monitor.horizon, mcfg.period_ns, mcfg.stamp_tolerance)
    world = None if predictions_from_bag else _world_model(config, agent)
    result = ReplayResult(rows=[], states=0)
    result.log += [str(e.text) for e in monitor.startup_events]

    def judged(outcome: Optional[StateResult]) -> None:
        if outcome is None:
            return
        result.log += [e.text for e in outcome.logs if e.level != "info"]
        if outcome.stop and result.trip_step is None:
            result.trip_step, result.trip_time = outcome.verdict.trip_step, outcome.verdict.trip_time
            result.trip_reason = monitor.trip_reason
        if outcome.score is not None:
            raw = outcome.update.score
            result.rows.append(ScoreRow(outcome.step, outcome.stamp_ns, float(outcome.score),
                                        math.nan if raw is None else float(raw), outcome.verdict.state.name))

    def to_monitor(stamp: int, msg: Any) -> None:
        try:
            obs, reward = decoder.decode(msg)
        except WireFormatError as exc:
            result.log += [e.text for e in monitor.reject_prediction(stamp, exc)]
            return
        result.log += [e.text for e in monitor.add_prediction(stamp, obs, reward)]

    def recomputed(prediction: Any, recorded: Any) -> None:
        if prediction is None:
            return
        msg = prediction_message(prediction.obs, prediction.reward, world.names,
                                 rc.stamp_from_nanoseconds(prediction.stamp), "", world.dt_ns)
        if recorded is not None:
            result.prediction_diff[prediction.stamp] = _prediction_diff(decoder, msg, recorded)
        to_monitor(prediction.stamp, msg)

    for stamp in sorted(bag.steps):
        step = bag.steps[stamp]
        wall_s = stamp / rc.NANOSECONDS_PER_SECOND  # the wall-STALE check needs a clock; offline: the stamps
        # 1. the state, as the monitor judges it (against the predictions of earlier bases)
        if step.imu is not None:
            judged(monitor.add_imu(stamp, rc.imu_reading(step.imu), wall_s))
        if step.odom is not None:
            judged(monitor.add_odometry(stamp, rc.odometry_reading(step.odom), wall_s))
        # 2. the prediction of base s: recomputed (world model node's order) or as recorded
        if world is not None:
            world.step(stamp, step, lambda p: recomputed(p, bag.steps.get(p.stamp, BagStep()).prediction))
        elif step.prediction is not None:
            to_monitor(stamp, step.prediction)
        # 3. the reward of reaching x_s (the policy's task state)
        if step.task_state is not None:
            try:
                reward = reward_from_task_state(step.task_state)
            except WireFormatError as exc:
                result.log += [e.text for e in monitor.reject_task_state(stamp, str(exc))]
            else:
                result.log += [e.text for e in monitor.add_reward(stamp, reward)]
        monitor.flush_rows()
    result.states = monitor.counters.states
    result.world_model_counters = None if world is None else world.runtime.counters
    return result


def _prediction_diff(decoder: Any, recomputed: Any, recorded: Any) -> float:
    """Max |difference| of two prediction messages over the monitored columns and the reward."""
    try:
        obs_a, rew_a = decoder.decode(recomputed)
        obs_b, rew_b = decoder.decode(recorded)
    except ValueError:
        return math.inf
    diff = float(np.max(np.abs(obs_a - obs_b)))
    if rew_a is not None and rew_b is not None:
        diff = max(diff, float(np.max(np.abs(rew_a - rew_b))))
    return diff


class _WorldModel:
    """The ``world_model`` node's calls on ``WorldModelRuntime`` for one recorded step."""

    def __init__(self, config: ReplayConfig, agent: Any) -> None:
        from wm_monitor.runtime.task import resolve_course_config
        from wm_monitor.runtime.world_model import WorldModelRuntime
        from wm_monitor.common.units import NANOSECONDS_PER_SECOND

        cfg = config.world_model
        self.config = cfg
        self.agent = agent
        self.names = tuple(agent.layout.names)
        self.dt_ns = int(round(NANOSECONDS_PER_SECOND / cfg.control_hz))
        self.runtime = WorldModelRuntime(agent, resolve_course_config(cfg.course_file), cfg.horizon, cfg.pairing_depth)

    def step(self, stamp: int, step: BagStep, publish: Any) -> None:
        """State s (when both halves are in the bag), its command if recorded, then the prediction:
        with the command, else with the actor's action (the node's command wait ran out)."""
        from wm_monitor.ros import conversions as rc

        runtime = self.runtime
        if step.odom is not None and step.imu is not None:
            odom, imu = step.odom, step.imu
            p, o = odom.pose.pose.position, odom.pose.pose.orientation

            def observe(last_action: np.ndarray, course: Any) -> np.ndarray:
                return rc.observation_from_messages(self.agent.layout, odom, imu, last_action, course,
                                                    self.config.gravity)

            _, completed = runtime.observe(stamp, np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]), observe)
            if completed is not None:
                publish(completed)
        if step.command is not None:
            try:
                runtime.add_command(stamp, rc.twist_to_command(step.command))
            except rc.CommandError:
                runtime.counters.commands_bad += 1
        if runtime.pending is not None:
            publish(runtime.predict())


def _world_model(config: ReplayConfig, agent: Any) -> _WorldModel:
    if agent is None:
        from wm_monitor.agent import load_agent

        if not config.model_path.is_file():
            raise ReplayError(f"model {config.model_path} does not exist")
        agent = load_agent(config.model_path)
        agent.warm_up(config.world_model.horizon)  # as the node does before its first state
    return _WorldModel(config, agent)


def write_scores(path: str, rows: Sequence[ScoreRow]) -> None:
    """The CSV of ``--out`` (module docstring)."""
    from wm_monitor.common.units import NANOSECONDS_PER_SECOND

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["step", "stamp_s", "smoothed_score", "raw_score", "level"])
        for r in rows:
            sec, nsec = divmod(r.stamp_ns, NANOSECONDS_PER_SECOND)
            writer.writerow([r.step, f"{sec}.{nsec:09d}", repr(r.smoothed), repr(r.raw), r.level])


@dataclass(frozen=True)
class LiveAgreement:
    """The replay against the live monitor's ``/monitor/errors`` (up to its last row).

    common: steps both judged; replay_only / live_only: steps only one judged (the live monitor
    leaves a state unjudged when its prediction arrives after it); raw_max_diff / smoothed_max_diff:
    max |replay - live| of the raw and the smoothed early score over the common steps;
    same_history: common steps before the first that only one judged (there the EMA must agree too).
    """

    common: int
    replay_only: int
    live_only: int
    raw_max_diff: float
    smoothed_max_diff: float
    same_history: int


def live_agreement(result: ReplayResult, live: LiveRecord) -> LiveAgreement:
    """Compare the replay's judged steps with the live ones (see :class:`LiveAgreement`)."""
    rows = {r.stamp_ns: r for r in result.rows}
    last = max(live.errors, default=-1)
    stamps = sorted(s for s in set(rows) | set(live.errors) if s <= last)
    common = replay_only = live_only = same = 0
    raw_diff = smoothed_diff = 0.0
    diverged = False
    for stamp in stamps:
        mine, theirs = rows.get(stamp), live.errors.get(stamp)
        if mine is None or theirs is None:
            replay_only += theirs is None
            live_only += mine is None
            diverged = True
            continue
        common += 1
        same += not diverged
        raw_diff = max(raw_diff, abs(mine.raw - theirs[1]))
        smoothed_diff = max(smoothed_diff, abs(mine.smoothed - theirs[0]))
    return LiveAgreement(common, replay_only, live_only, raw_diff, smoothed_diff, same)


def print_summary(bag: RecordedBag, config: ReplayConfig, result: ReplayResult, predictions_from_bag: bool) -> None:
    source = ("recorded /world_model/prediction" if predictions_from_bag
              else f"recomputed by the world model ({config.model_path})")
    print(f"replay: {bag.path}: predictions {source}")
    steps = [r.step for r in result.rows]
    print(f"states: {result.states}; judged {result.judged}"
          + (f" (steps {min(steps)} .. {max(steps)})" if steps else ""))
    best = result.max_score()
    if best is not None:
        print(f"max score: {best.smoothed:.6g} (smoothed early score) at step {best.step} "
              f"(stamp {best.stamp_ns / 1e9:.3f} s)")
    if result.trip_step is None:
        print("stop:   did not trip")
    else:
        print(f"stop:   {result.trip_reason}")  # names the trip step and stamp
    c = result.world_model_counters
    if c is not None:
        line = (f"world model: states {c.states}, predictions {c.predictions}, commands used {c.commands_used} / "
                f"missing {c.commands_missing} / bad {c.commands_bad}")
        if result.prediction_diff:
            differ = sum(d > 0 for d in result.prediction_diff.values())
            line += (f"; vs the bag's predictions: {differ} of {len(result.prediction_diff)} bases differ, "
                     f"max |diff| {max(result.prediction_diff.values()):.3g}")
        print(line)
    live = bag.live
    if live.trip_step is not None or live.errors:
        a = live_agreement(result, live)
        trip = ("did not trip" if live.trip_step is None
                else f"tripped at step {live.trip_step} (stamp {live.trip_time:.3f} s)")
        print(f"live monitor (bag): {trip}; {a.common} steps judged by both (raw score max |diff| "
              f"{a.raw_max_diff:.3g}, smoothed {a.smoothed_max_diff:.3g}; {a.same_history} before the judged "
              f"steps first differ), {a.replay_only} judged only here, {a.live_only} only live")


def run_offline(args: argparse.Namespace) -> int:
    if args.bag.endswith(TLOG_SUFFIX) and args.predictions_from_bag:
        raise ReplayError("a tlog holds no predictions: --predictions-from-bag needs an MCAP bag")
    bag = load_recording(args.bag, args.params_file or (), args.clock)
    config = load_replay_config(args.params_file or (), args.model)
    result = replay_offline(bag, config, args.predictions_from_bag)
    print_summary(bag, config, result, args.predictions_from_bag)
    if args.out:
        write_scores(args.out, result.rows)
        print(f"scores: {args.out} ({result.judged} judged steps)")
    return 0


# ----------------------------------------------------------------------------------- publish
def monitor_outputs() -> Tuple[str, ...]:
    """What the monitor publishes (names of ``ros/topics.py``): not republished by default, a live
    monitor publishes them itself (``/diagnostics`` also carries the bridge's: left out as well)."""
    from wm_monitor.ros import topics as rt

    return (rt.ANOMALY_SCORE_TOPIC, rt.MONITOR_ERRORS_TOPIC, rt.MONITOR_HEARTBEAT_TOPIC, rt.EMERGENCY_STOP_TOPIC,
            rt.DIAGNOSTICS_TOPIC)


def _default_publish_topic(topic: str) -> bool:
    return topic.lstrip("/") not in {t.lstrip("/") for t in monitor_outputs()}


def raw_messages(path: str, topics: Optional[Sequence[str]]) -> Tuple[Dict[str, str], List[Tuple[str, int, bytes]]]:
    """(topic -> type, [(topic, log_time_ns, CDR bytes)] in log-time order) of the chosen topics
    (None: every topic but the monitor's outputs)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    types: Dict[str, str] = {}
    messages: List[Tuple[str, int, bytes]] = []
    with _open_reader(path) as handle:
        try:
            reader = make_reader(handle)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                topic = channel.topic
                if (topics is not None and topic not in topics) or (topics is None and not _default_publish_topic(topic)):
                    continue
                if schema is None or channel.message_encoding != "cdr":
                    continue
                types[topic] = schema.name
                messages.append((topic, message.log_time, bytes(message.data)))
        except (McapError, ValueError, EOFError, struct.error) as exc:
            raise ReplayError(f"bag {path!r} is not a readable ros2 MCAP file: {exc}") from None
    missing = [t for t in topics or () if t not in types]
    if missing:
        raise ReplayError(f"bag {path!r} has no {', '.join(missing)} (topics in it: see `ros2 bag info`)")
    if not messages:
        raise ReplayError(f"bag {path!r} has no messages to publish")
    return types, messages


def run_publish(args: argparse.Namespace) -> int:
    """Publish mode (module docstring); rclpy only here."""
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise ReplayError(f"--rate must be a finite number > 0, got {args.rate}")
    if not Path(args.bag).is_file():
        raise ReplayError(f"no bag at {args.bag!r}")
    types, messages = raw_messages(args.bag, args.topics)
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from wm_monitor.ros import topics as rt
    from wm_monitor.ros.mcap_writer import message_class

    rclpy.init()
    node = rclpy.create_node("replay")
    try:
        publishers = {t: node.create_publisher(message_class(ty), t, rt.writer_qos(t)) for t, ty in types.items()}
        odom = _topic("odom")
        if odom in publishers:
            deadline = time.monotonic() + args.wait
            while publishers[odom].get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(SUBSCRIBER_POLL_S)
            if publishers[odom].get_subscription_count() == 0:
                print(f"replay: no subscriber on {odom} after {args.wait:g} s; publishing anyway", file=sys.stderr)
            else:
                time.sleep(MATCH_SETTLE_S)
        print(f"replay: publishing {len(messages)} messages on {len(publishers)} topics at {args.rate:g} x "
              f"the recorded rate: {' '.join(sorted(publishers))}", flush=True)
        start_wall, start_log = time.monotonic(), messages[0][1]
        for topic, log_time, data in messages:
            due = start_wall + (log_time - start_log) / 1e9 / args.rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            publishers[topic].publish(data)
        print(f"replay: done, {time.monotonic() - start_wall:.2f} s", flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        print("replay: interrupted", file=sys.stderr)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# ------------------------------------------------------------------------------------ main
def _parse(argv: Optional[List[str]]) -> argparse.Namespace:
    from wm_monitor.common.paths import SHIPPED_MODEL

    parser = argparse.ArgumentParser(prog="replay", description=__doc__.split("\n")[0])
    parser.add_argument("bag", help="MCAP bag written by `record` (or `make demo`: runs/demo/<time>/flight.mcap), "
                        "or a .tlog of mavlink_bridge (`demo --vehicle mavlink`: runs/demo/<time>/flight.tlog)")
    parser.add_argument("--model", default=None, help="checkpoint for the world model (default: model_path of "
                        f"config/world_model.yaml, i.e. the shipped {SHIPPED_MODEL})")
    parser.add_argument("--params-file", action="append", default=None, metavar="FILE",
                        help="ROS params file on top of config/monitor.yaml + config/world_model.yaml "
                        "(sections monitor:, world_model: or /**:); repeatable")
    parser.add_argument("--predictions-from-bag", action="store_true",
                        help="score the recorded /world_model/prediction instead of recomputing them")
    parser.add_argument("--out", default=None, help="CSV of the judged steps: step,stamp_s,smoothed_score,raw_score,level")
    parser.add_argument("--clock", choices=("system", "vehicle"), default=None,
                        help="tlog: the mavlink bridge's clock when it flew (default: its params; the lock-step "
                        "`demo --vehicle mavlink` ran on vehicle)")
    parser.add_argument("--publish", action="store_true", help="publish the bag into live nodes instead")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE, help="publish: x the recorded pace")
    parser.add_argument("--topics", nargs="+", default=None,
                        help="publish: these topics (default: all but the monitor's outputs)")
    parser.add_argument("--wait", type=float, default=SUBSCRIBER_WAIT_S,
                        help="publish: wall s to wait for a subscriber of /odom before playing")
    return parser.parse_args(argv)


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point ``replay``: exit 0, or 2 with one line naming what is wrong."""
    args = _parse(argv)
    try:
        return run_publish(args) if args.publish else run_offline(args)
    except (ValueError, OSError) as exc:  # ReplayError, CalibrationError, CheckpointError name it
        print(f"replay: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
