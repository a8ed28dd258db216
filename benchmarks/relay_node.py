"""A no-op rclpy node for bench_monitor_latency.py: subscribes like the monitor (same topics, QoS and
order) and answers every /odom with a Float32 on /anomaly_score, doing nothing else. Its latency
is the floor any Python ROS node reaches on this machine (DDS, executor, scheduling): the
monitor's own cost is the difference."""
from __future__ import annotations

import sys
from pathlib import Path

import rclpy
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float32
from trajectory_msgs.msg import JointTrajectory

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from wm_monitor import ros_common as rc  # noqa: E402


def main() -> None:
    rclpy.init()
    node = Node("latency_relay")
    pub = node.create_publisher(Float32, rc.ANOMALY_SCORE_TOPIC, rc.STREAM_QOS)
    node.create_subscription(JointTrajectory, rc.PREDICTION_TOPIC, lambda m: None, rc.STREAM_BACKLOG_QOS)
    node.create_subscription(JointState, rc.TASK_STATE_TOPIC, lambda m: None, rc.STREAM_BACKLOG_QOS)
    node.create_subscription(Imu, rc.IMU_TOPIC, lambda m: None, rc.STATE_BACKLOG_QOS)
    node.create_subscription(Odometry, rc.ODOM_TOPIC, lambda m: pub.publish(Float32(data=0.0)),
                             rc.STATE_BACKLOG_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
