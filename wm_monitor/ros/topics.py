"""Topic names and QoS profiles of the node suite (defined once; both ends of every topic use them).

Topic names are relative (``"odom"``), so a node in the root namespace uses ``/odom`` and a
namespaced or remapped node follows its namespace; only ``/clock`` is absolute, as ROS requires.

QoS, and why:

    profile        reliability  durability       depth  topics
    STATE_QOS      RELIABLE     TRANSIENT_LOCAL  10     odom, imu, sim/fault_state (per-step sim output)
    STREAM_QOS     RELIABLE     VOLATILE         10     command, the node-suite streams
    LATCHED_QOS    RELIABLE     TRANSIENT_LOCAL  1      emergency_stop, sim/landed, world_model/model
    CLOCK_QOS      RELIABLE     VOLATILE         1      /clock (rclpy's TimeSource reads BEST_EFFORT, compatible)
    HEARTBEAT_QOS  RELIABLE     TRANSIENT_LOCAL  1      monitor/heartbeat (+ AUTOMATIC liveliness, lease 1 s)

The vehicle state is TRANSIENT_LOCAL because the lock-step bridge publishes the first state once
and then waits for the command that answers it: a policy that subscribes late still receives it
(from the writer's history) instead of deadlocking. A subscriber may use VOLATILE (no history);
it may not ask for TRANSIENT_LOCAL from a VOLATILE publisher (incompatible, nothing arrives), so
publishers of these topics use these profiles too.
"""
from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

# ---------------------------------------------------------------------------------------- topics
ODOM_TOPIC = "odom"
IMU_TOPIC = "imu"
COMMAND_TOPIC = "command"
CLOCK_TOPIC = "/clock"
EMERGENCY_STOP_TOPIC = "emergency_stop"
FAULT_STATE_TOPIC = "sim/fault_state"
LANDED_TOPIC = "sim/landed"
DIAGNOSTICS_TOPIC = "/diagnostics"  # absolute, as diagnostic_aggregator expects
TASK_STATE_TOPIC = "policy/task_state"
PREDICTION_TOPIC = "world_model/prediction"
PREDICTED_PATH_TOPIC = "world_model/predicted_path"
WORLD_MODEL_ID_TOPIC = "world_model/model"  # std_msgs/String, latched: checkpoint.model_id of the model run
ANOMALY_SCORE_TOPIC = "anomaly_score"
MONITOR_ERRORS_TOPIC = "monitor/errors"
MONITOR_RESET_SERVICE = "monitor/reset"
MONITOR_HEARTBEAT_TOPIC = "monitor/heartbeat"  # std_msgs/Header: stamp of the state just judged

ODOM_FRAME = "odom"
BASE_FRAME = "base_link"

# ------------------------------------------------------------------------------------------- QoS
STREAM_DEPTH = 10
"""History per stream: room for a subscriber that is a few steps behind in real-time mode."""

STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=STREAM_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=STREAM_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
EMERGENCY_STOP_QOS = LATCHED_QOS
"""Both ends of ``emergency_stop`` must use this: a stop sent before the handler started still
reaches it (a VOLATILE end on either side silently loses it)."""
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
DIAGNOSTICS_QOS = STREAM_QOS

BACKLOG_DEPTH = 100
"""Reader-side history of a node outside the lock-step loop (the monitor): the bridge waits for the
command and the prediction, never for it, so a monitor stalled for a while (a busy core) must find
the states it missed queued, not overwritten. 100 messages = 3.3 s at 30 Hz (why depth 10 was too
short: docs/ARCHITECTURE.md, "Monitor node")."""
STATE_BACKLOG_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=BACKLOG_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""Subscriber side of ``odom`` / ``imu`` for such a node (compatible with STATE_QOS writers)."""
STREAM_BACKLOG_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=BACKLOG_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Subscriber side of the node-suite streams (predictions, task state) for such a node."""

HEARTBEAT_LEASE_S = 1.0
"""DDS liveliness lease of the heartbeat writer (wall s): the subscriber's liveliness event says
when the monitor's process is gone. Informational only (logged and counted by the bridge): DDS
asserts AUTOMATIC liveliness from its own threads, so a stalled judging path stays "alive", and
deadline QoS is wall time, which a lock-step sim does not follow. The decision is the bridge's
stamp rule (``sim_bridge.failsafe.MonitorWatchdog``)."""
HEARTBEAT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    liveliness=LivelinessPolicy.AUTOMATIC,
    liveliness_lease_duration=Duration(seconds=HEARTBEAT_LEASE_S),
)
"""Both ends of ``monitor/heartbeat`` (a finite lease requested by the reader is incompatible with
the default infinite one offered). TRANSIENT_LOCAL: a bridge started after the monitor still sees
its start-up ("ready") heartbeat and arms."""

_WRITER_QOS = {
    ODOM_TOPIC: STATE_QOS,
    IMU_TOPIC: STATE_QOS,
    FAULT_STATE_TOPIC: STATE_QOS,
    CLOCK_TOPIC: CLOCK_QOS,
    EMERGENCY_STOP_TOPIC: LATCHED_QOS,
    LANDED_TOPIC: LATCHED_QOS,
    WORLD_MODEL_ID_TOPIC: LATCHED_QOS,
    MONITOR_HEARTBEAT_TOPIC: HEARTBEAT_QOS,
}


SUITE_TOPIC_TYPES = {
    CLOCK_TOPIC: "rosgraph_msgs/msg/Clock",
    ODOM_TOPIC: "nav_msgs/msg/Odometry",
    IMU_TOPIC: "sensor_msgs/msg/Imu",
    FAULT_STATE_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
    LANDED_TOPIC: "std_msgs/msg/Bool",
    DIAGNOSTICS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
    COMMAND_TOPIC: "geometry_msgs/msg/TwistStamped",
    TASK_STATE_TOPIC: "sensor_msgs/msg/JointState",
    PREDICTION_TOPIC: "trajectory_msgs/msg/JointTrajectory",
    PREDICTED_PATH_TOPIC: "nav_msgs/msg/Path",
    WORLD_MODEL_ID_TOPIC: "std_msgs/msg/String",
    ANOMALY_SCORE_TOPIC: "std_msgs/msg/Float32",
    MONITOR_ERRORS_TOPIC: "sensor_msgs/msg/JointState",
    EMERGENCY_STOP_TOPIC: "std_msgs/msg/Bool",
    MONITOR_HEARTBEAT_TOPIC: "std_msgs/msg/Header",
}
"""Message type of every topic the suite's nodes publish: a recorder subscribes to them before their
publishers exist, so that the first messages of a flight are in the bag (test_demo checks the types
against the nodes')."""


def writer_qos(topic: str) -> QoSProfile:
    """The profile the suite's own writer of ``topic`` uses (``/odom`` or ``odom``); STREAM_QOS for
    every other stream. For a process that republishes recorded topics (``replay --publish``)."""
    bare = topic.lstrip("/")
    for name, profile in _WRITER_QOS.items():
        if name.lstrip("/") == bare:
            return profile
    return STREAM_QOS
