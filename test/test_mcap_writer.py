"""MCAP recording: schema text, round trip through the mcap-ros2 decoder, clear errors."""
import os

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from std_msgs.msg import Bool

from wm_monitor.ros.mcap_writer import McapRecorder, RecordingError, message_definition



def share_dir(package: str) -> str:
    """Message packages of the venv underlay (independent of AMENT_PREFIX_PATH in this test)."""
    import sys

    path = os.path.join(sys.prefix, "share", package)
    if not os.path.isdir(path):
        raise LookupError(package)
    return path


def test_definition_appends_nested_types_once():
    text = message_definition("nav_msgs/msg/Odometry", share_dir)
    assert text.startswith("# This represents an estimate") or "child_frame_id" in text.split("=" * 80)[0]
    sections = [s.splitlines()[1] for s in text.split("=" * 80)[1:]]
    assert "MSG: std_msgs/Header" in sections
    assert "MSG: geometry_msgs/PoseWithCovariance" in sections
    assert "MSG: builtin_interfaces/Time" in sections
    assert len(sections) == len(set(sections))


def test_round_trip_decodes_with_mcap_ros2(tmp_path):
    odom = Odometry()
    odom.header.frame_id = "odom"
    odom.pose.pose.position.x = 1.25
    path = tmp_path / "bag.mcap"
    with McapRecorder(str(path), share_dir) as rec:
        rec.add_topic("/odom", "nav_msgs/msg/Odometry")
        rec.add_topic("/emergency_stop", "std_msgs/msg/Bool")
        rec.write("/odom", serialize_message(odom), 100)
        rec.write("/emergency_stop", serialize_message(Bool(data=True)), 200)
    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        decoded = [(c.topic, s.name, m) for s, c, _, m in reader.iter_decoded_messages()]
    assert decoded[0][:2] == ("/odom", "nav_msgs/msg/Odometry")
    assert decoded[0][2].pose.pose.position.x == 1.25
    assert decoded[0][2].header.frame_id == "odom"
    assert decoded[1][2].data is True


def test_errors_name_the_problem(tmp_path):
    with pytest.raises(RecordingError, match="pkg/msg/Type"):
        message_definition("nav_msgs/Odometry", share_dir)
    with pytest.raises(RecordingError, match="no_such_pkg"):
        message_definition("no_such_pkg/msg/Foo", share_dir)
    with pytest.raises(RecordingError, match="NoSuchType"):
        message_definition("std_msgs/msg/NoSuchType", share_dir)
    rec = McapRecorder(str(tmp_path / "b.mcap"), share_dir)
    with pytest.raises(RecordingError, match="not registered"):
        rec.write("/nope", b"", 0)
    rec.close()
    with pytest.raises(RecordingError, match="closed"):
        rec.add_topic("/odom", "nav_msgs/msg/Odometry")


def test_record_node_writes_every_topic_incl_latched_through_dds(tmp_path, ros_env, rclpy_context):
    """`record` as its own process (ament index): a latched stop published BEFORE it started is in
    the bag, and so is a stream; the bag is valid after SIGINT."""
    import time

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from wm_monitor.ros import topics as rt
    from wm_monitor.tools.launching import start_node

    node = Node("record_test", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    stop_pub = node.create_publisher(Bool, rt.EMERGENCY_STOP_TOPIC, rt.EMERGENCY_STOP_QOS)
    odom_pub = node.create_publisher(Odometry, rt.ODOM_TOPIC, rt.STATE_QOS)
    stop_pub.publish(Bool(data=True))
    bag = tmp_path / "rec.mcap"
    proc = start_node("record", env=ros_env, parameters={"output": str(bag), "discovery_period": 0.1,
                                                          "use_sim_time": True})  # no /clock here
    try:
        proc.wait_for_log(r"recording /emergency_stop", 30.0)
        proc.wait_for_log(r"recording /odom", 10.0)
        deadline = time.monotonic() + 30.0  # subscribed at start-up: wait until DDS matched it
        while odom_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for i in range(5):
            msg = Odometry()
            msg.pose.pose.position.z = float(i)
            odom_pub.publish(msg)
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.5)
    finally:
        assert proc.stop() == 0, proc.read_log()[-3000:]
        executor.shutdown()
        node.destroy_node()
    with open(bag, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        got = [(c.topic, m) for _, c, _, m in reader.iter_decoded_messages()]
    assert ("/emergency_stop", True) in [(t, m.data) for t, m in got if t == "/emergency_stop"]
    assert [m.pose.pose.position.z for t, m in got if t == "/odom"] == [0.0, 1.0, 2.0, 3.0, 4.0]
