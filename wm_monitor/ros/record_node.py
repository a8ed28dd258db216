"""ROS node `record`: writes every topic (or a chosen list) to an MCAP bag, like `ros2 bag record`.

Glue only: topic discovery, QoS matching and raw (already CDR-serialised) subscriptions; the file
format lives in `wm_monitor.ros.mcap_writer`. QoS is matched to the publishers as rosbag2 does, so a latched
(TRANSIENT_LOCAL) topic such as /emergency_stop is recorded even if it was published before we joined,
and a BEST_EFFORT publisher is not missed by a RELIABLE subscription. The suite's own topics
(``topics.SUITE_TOPIC_TYPES``) are subscribed at start-up with their writers' QoS, before any
publisher exists, so that discovery does not add its delay; DDS may still match a writer only after
the flight began (demo bags lost 22 to 54 first steps of /command, /policy/task_state and
/world_model/prediction before, and 51 once since, under heavy load): a start gate on the
recorder's matches is still to do.
"""
from __future__ import annotations

from typing import Dict, List

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from wm_monitor.ros.mcap_writer import McapRecorder, RecordingError, message_class
from wm_monitor.ros import topics as rt
from wm_monitor.ros.node_main import run_node
from wm_monitor.ros.node_params import declare_parameter

# Topics every node has that carry nothing about the flight.
IGNORED_TOPICS = frozenset({"/parameter_events", "/rosout"})
RECORD_DEPTH = 100


class RecorderNode(Node):
    """Subscribes raw to discovered topics and appends every message to the bag."""

    def __init__(self) -> None:
        super().__init__("recorder")
        output = declare_parameter(self, "output", "flight.mcap", "MCAP file to write")
        topics = declare_parameter(self, "topics", [""], "topics to record; empty list or [''] records every topic")
        period = declare_parameter(self, "discovery_period", 0.2, "seconds between topic discovery passes")
        self._wanted: List[str] = [t for t in topics if t]
        self._recorder = McapRecorder(output)
        self._recorded: Dict[str, object] = {}
        self._system_clock = Clock(clock_type=ClockType.SYSTEM_TIME)
        suite = declare_parameter(self, "subscribe_suite_topics", True,
                                  "subscribe to the suite's topics at start-up, before their publishers exist "
                                  "(discovery would miss a flight's first messages); others as discovered")
        if suite:
            for topic, datatype in rt.SUITE_TOPIC_TYPES.items():
                self._subscribe(self.resolve_topic_name(topic), datatype, rt.writer_qos(topic))
        # Discovery runs on the steady clock: with use_sim_time a ROS-time timer would wait for a /clock
        # that may only start once every subscriber (this one included) is there.
        self.create_timer(float(period), self._discover,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"recording {'all topics' if not self._wanted else self._wanted} to {output}")

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or not self._wanted_topic(topic):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # wait until a publisher exists so that its QoS can be matched
            self._subscribe(topic, types[0], _matching_qos([p.qos_profile for p in publishers]))

    def _subscribe(self, topic: str, datatype: str, qos: QoSProfile) -> None:
        """Record ``topic`` (absolute name) from now on."""
        if not self._wanted_topic(topic):
            return
        try:
            cls = message_class(datatype)
            self._recorder.add_topic(topic, datatype)
        except RecordingError as exc:
            self.get_logger().warning(f"cannot record {topic} ({datatype}): {exc}")
            self._recorded[topic] = None  # don't retry every pass
            return
        profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH, reliability=qos.reliability,
                             durability=qos.durability, liveliness=qos.liveliness,
                             liveliness_lease_duration=qos.liveliness_lease_duration)
        self._recorded[topic] = self.create_subscription(
            cls, topic, lambda data, t=topic: self._write(t, data), profile, raw=True
        )
        self.get_logger().info(f"recording {topic} [{datatype}]")

    def _wanted_topic(self, topic: str) -> bool:
        return topic not in IGNORED_TOPICS and (not self._wanted or topic in self._wanted
                                                or topic.lstrip("/") in self._wanted)

    def _write(self, topic: str, data: bytes) -> None:
        # Log time is receive time on the system clock, as rosbag2 does; flight time is in the stamps.
        self._recorder.write(topic, data, self._system_clock.now().nanoseconds)

    def close(self) -> None:
        self._recorder.close()
        self.get_logger().info(
            f"wrote {self._recorder.message_count} messages on {len(self._recorder.topics)} topics "
            f"to {self._recorder.path}"
        )

    def destroy_node(self) -> None:
        self.close()  # the bag is only valid once its summary is written
        super().destroy_node()


def _matching_qos(offered: list) -> QoSProfile:
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=RECORD_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def main(args: list = None) -> None:
    # the suite's one entry shape: a stop that races a wait set exits 0, as every other node's does
    run_node(RecorderNode, "recorder", args=args)


if __name__ == "__main__":
    main()
