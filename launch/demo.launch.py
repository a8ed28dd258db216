"""Stock ROS 2 Jazzy launch file: the same start-up as `make demo` (wm_monitor.tools.demo).

    ros2 launch wm_monitor demo.launch.py                       # the paper's push at step 240
    ros2 launch wm_monitor demo.launch.py faults:=<file.yaml> record:=false

Starts sim_bridge (lock-step, owns /clock), policy, world_model and monitor as separate processes with
the parameter files from share/wm_monitor/config, and `record` writing every topic to an MCAP bag.
(`make demo` does the same through the ament index without the launch package, and also prints the
timeline and draws the figure; here use `ros2 run wm_monitor plot_flight <bag>` afterwards.)
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from wm_monitor.common.paths import SHIPPED_MODEL


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory("wm_monitor")
    config = os.path.join(share, "config")
    args = [
        DeclareLaunchArgument("namespace", default_value="", description="namespace of every node"),
        DeclareLaunchArgument("use_sim_time", default_value="true", description="follow /clock of the sim"),
        DeclareLaunchArgument(
            "model", default_value=os.path.join(share, SHIPPED_MODEL), description="checkpoint"
        ),
        DeclareLaunchArgument(
            "faults", default_value=os.path.join(config, "faults", "push_paper.yaml"), description="fault schedule"
        ),
        DeclareLaunchArgument("record", default_value="true", description="record every topic to MCAP"),
        DeclareLaunchArgument("bag", default_value="wm_monitor_demo.mcap", description="bag file to write"),
    ]
    namespace = LaunchConfiguration("namespace")
    sim_time = {"use_sim_time": LaunchConfiguration("use_sim_time")}
    model = {"model_path": LaunchConfiguration("model")}

    def node(executable: str, params: list) -> Node:
        return Node(
            package="wm_monitor", executable=executable, namespace=namespace, output="screen", parameters=params
        )

    # require_monitor (default true): the bridge publishes no state before the monitor's heartbeat
    # (arming check), and lands when it lapses; the start order here does not matter.
    nodes = [
        node("sim_bridge", [os.path.join(config, "sim_bridge.yaml"),
                            {"fault_schedule_file": LaunchConfiguration("faults"),
                             "sync_prediction_topic": "world_model/prediction"}]),
        node("policy", [os.path.join(config, "policy.yaml"), model, sim_time]),
        node("world_model", [os.path.join(config, "world_model.yaml"), model, sim_time]),
        node("monitor", [os.path.join(config, "monitor.yaml"), sim_time]),
        Node(
            package="wm_monitor",
            executable="record",
            namespace=namespace,
            output="screen",
            parameters=[{"output": LaunchConfiguration("bag")}],
            condition=IfCondition(LaunchConfiguration("record")),
        ),
    ]
    return LaunchDescription(args + nodes)
