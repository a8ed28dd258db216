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
from wm_monitor.ros import topics as rt  # noqa: E402


def main() -> None:
    rclpy.init()
    node = Node("latency_relay")
    pub = node.create_publisher(Float32, rt.ANOMALY_SCORE_TOPIC, rt.STREAM_QOS)
    node.create_subscription(JointTrajectory, rt.PREDICTION_TOPIC, lambda m: None, rt.STREAM_BACKLOG_QOS)
    node.create_subscription(JointState, rt.TASK_STATE_TOPIC, lambda m: None, rt.STREAM_BACKLOG_QOS)
    node.create_subscription(Imu, rt.IMU_TOPIC, lambda m: None, rt.STATE_BACKLOG_QOS)
    node.create_subscription(Odometry, rt.ODOM_TOPIC, lambda m: pub.publish(Float32(data=0.0)),
                             rt.STATE_BACKLOG_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
