"""plot_flight: a synthetic bag of the node suite's topics becomes the paper's figure."""
import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from wm_monitor.ros import conversions as rc
from wm_monitor.task.observation import ObservationLayout
from wm_monitor.tools.plot_flight import BagError, flight_trace, load_flight, main
from wm_monitor.ros.mcap_writer import McapRecorder

HZ = 30.0
N = 4


def share_dir(package):
    import os
    import sys

    return os.path.join(sys.prefix, "share", package)


def write_bag(path, steps=40, fault=(20, 23), stop_after=25):
    names = list(ObservationLayout().names) + ["reward"]
    with McapRecorder(str(path), share_dir) as rec:
        for topic, kind in [("/odom", "nav_msgs/msg/Odometry"), ("/imu", "sensor_msgs/msg/Imu"),
                            ("/world_model/prediction", "trajectory_msgs/msg/JointTrajectory"),
                            ("/monitor/errors", "sensor_msgs/msg/JointState"),
                            ("/sim/fault_state", "diagnostic_msgs/msg/DiagnosticArray"),
                            ("/emergency_stop", "std_msgs/msg/Bool")]:
            rec.add_topic(topic, kind)
        log = 0
        for t in range(steps):
            stamp = rc.stamp_from_seconds(t / HZ)
            odom = Odometry()
            odom.header.stamp = stamp
            odom.pose.pose.position.x = 0.1 * t
            odom.pose.pose.orientation.w = 1.0
            imu = Imu()
            imu.header.stamp = stamp
            imu.linear_acceleration.z = 9.81
            log += 1
            rec.write("/odom", serialize_message(odom), log)
            rec.write("/imu", serialize_message(imu), log)
            pred = JointTrajectory()
            pred.header.stamp = stamp
            pred.joint_names = names
            for i in range(1, N + 1):
                values = np.zeros(len(names))
                values[names.index("position.x")] = 0.1 * (t + i) + 0.5  # offset: visibly predicted
                pred.points.append(JointTrajectoryPoint(
                    positions=values.tolist(), time_from_start=Duration(sec=0, nanosec=int(i / HZ * 1e9))))
            rec.write("/world_model/prediction", serialize_message(pred), log)
            err = JointState()
            err.header.stamp = stamp
            err.name = ["obs_error", "early_score"]
            err.position = [0.1, float(t)]
            rec.write("/monitor/errors", serialize_message(err), log)
            active = fault[0] <= t < fault[1]
            faults = DiagnosticArray()
            faults.header.stamp = stamp
            faults.status = [DiagnosticStatus(values=[KeyValue(key="active", value="push_0" if active else "")])]
            rec.write("/sim/fault_state", serialize_message(faults), log)
            if t == stop_after:
                rec.write("/emergency_stop", serialize_message(Bool(data=True)), log)


def test_bag_to_trace_lines_everything_up(tmp_path):
    bag = tmp_path / "f.mcap"
    write_bag(bag)
    flight = load_flight(str(bag))
    assert flight.control_hz == pytest.approx(HZ)
    assert flight.fault_steps == [20, 21, 22]
    assert flight.stop_step == 25
    trace = flight_trace(flight, horizon=2)
    col = trace.names.index("position.x")
    assert trace.measured[10, col] == pytest.approx(1.0)
    # the prediction shown at step 10 is the one made at step 8 for 2 steps ahead
    assert trace.predicted[10, col] == pytest.approx(1.5)
    assert np.isnan(trace.predicted[1, col])
    assert trace.measured[10, trace.names.index("acceleration.z")] == pytest.approx(0.0, abs=1e-9)
    assert trace.fault_intervals == [(pytest.approx(20 / HZ), pytest.approx(23 / HZ))]
    assert trace.stop_time == pytest.approx(25 / HZ)
    assert trace.score[7] == 7.0


def test_cli_writes_png_and_reports_bad_bags(tmp_path, capsys):
    bag = tmp_path / "f.mcap"
    write_bag(bag)
    assert main([str(bag), "--out", str(tmp_path / "f.png"), "--horizon", "4"]) == 0
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
    (tmp_path / "junk.mcap").write_bytes(b"not a bag")
    assert main([str(tmp_path / "junk.mcap")]) == 2
    assert "not a readable MCAP" in capsys.readouterr().err
    with pytest.raises(BagError, match="cannot open"):
        load_flight(str(tmp_path / "missing.mcap"))


def test_a_fault_window_the_bag_does_not_carry_is_marked(tmp_path, capsys, monkeypatch):
    from wm_monitor.tools import plot_flight

    bag = tmp_path / "f.mcap"
    write_bag(bag)
    drawn = []
    monkeypatch.setattr(plot_flight, "draw_flight_figure", lambda trace, *a, **k: drawn.append(trace))
    assert main([str(bag), "--out", str(tmp_path / "f.png"), "--horizon", "4", "--fault", "0.5", "0.6"]) == 0
    assert drawn[0].fault_intervals[-1] == (0.5, 0.6)
    assert main([str(bag), "--fault", "0.6", "0.5"]) == 2
    assert "--fault: START <= END" in capsys.readouterr().err
