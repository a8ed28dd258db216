"""Bad input through DDS (issue 10, part 5): a sample of the kinds test_bad_input.py fuzzes, sent to
a running ``monitor`` node during a synthetic flight whose predictions are exact (test_monitor_node's
``FakeFlight``). Each kind is counted on /diagnostics; the node stays up, every /anomaly_score is
finite, nothing trips, and once the bad input stops the verdict is OK again."""
from __future__ import annotations

import math

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from test_monitor_node import LAYOUT, N, WAIT_S, WARMUP, FakeFlight, monitor, prediction, stamp, true_state
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import wire_formats as wf

FAR_S = 1000.0    # a stamp this far from the stream: a jump, never confirmed here
OLD_STEP = 40     # a wildly old state: 1.3 s into the flight, far (> 1 s) from the start of time
STEPS_BEFORE = 110  # 3.7 s of nominal flight first: OLD_STEP is then > 1 s old too


@pytest.fixture
def flight(rclpy_context):
    f = FakeFlight(rclpy_context)
    yield f
    f.close()


def _odom(step: int, stamp_msg=None, **fields):
    msg = rc.state_to_odometry(true_state(step), stamp_msg or stamp(step))
    for name, value in fields.items():
        setattr(msg, name, value) if name == "child_frame_id" else setattr(msg.header, name, value)
    return msg


def test_a_sample_of_bad_input_is_counted_dropped_and_never_trips(ros_env, flight):
    proc = monitor(ros_env, **{"decision.stale_trip_s": 60.0})  # the STALE level, not the stale trip
    try:
        flight.wait_for_monitor()
        flight.fly(STEPS_BEFORE)
        flight.spin_until(lambda: flight.level() == DiagnosticStatus.OK, WAIT_S, "OK before the bad input")
        sent = {}

        def after(kind: str, publish) -> None:
            """One step of the nominal flight, then the bad message (its stamp: this step's unless
            the kind is about stamps)."""
            flight.fly(1)
            publish(flight.step - 1)
            sent[kind] = sent.get(kind, 0) + 1

        for _ in range(2):
            after("odometry NaN", lambda k: flight.odom_pub.publish(
                _set(_odom(k + 1), "pose.pose.position.x", math.nan)))
            after("odometry wrong frame", lambda k: flight.odom_pub.publish(_odom(k + 1, frame_id="map")))
            after("odometry wrong child frame", lambda k: flight.odom_pub.publish(_odom(k + 1, child_frame_id="imu")))
            after("imu wrong frame", lambda k: flight.imu_pub.publish(_imu(k + 1, frame_id="imu_link")))
            after("state future stamp", lambda k: _state(flight, k, rc.stamp_from_seconds(k * flight_dt() + FAR_S)))
            after("state wildly old stamp", lambda k: _state(flight, OLD_STEP, stamp(OLD_STEP)))
            after("state duplicate", lambda k: _state(flight, k, stamp(k)))
            after("prediction NaN", lambda k: flight.pred_pub.publish(_set(prediction(k), "points[3].positions[0]",
                                                                          math.nan)))
            after("prediction missing joint", lambda k: flight.pred_pub.publish(
                prediction(k, joint_names=[n for n in LAYOUT.names if n != "position.z"])))
            after("prediction too few points", lambda k: flight.pred_pub.publish(prediction(k, points=N - 2)))
            after("task state NaN reward", lambda k: flight.task_pub.publish(_task(k, math.nan)))
        flight.fly(WARMUP + 10)  # nominal again
        flight.spin_until(lambda: flight.diag().get("last_state_step") == str(flight.step - 1), WAIT_S,
                          "diagnostics of the last state")
        flight.spin_until(lambda: flight.level() == DiagnosticStatus.OK, WAIT_S, "OK after the bad input")
        assert proc.running, "the monitor must survive bad input:\n" + proc.read_log()[-3000:]
        d = flight.diag()
        print("\nDDS bad-input sample sent per kind:", sent)
        print("monitor counters:", {k: d[k] for k in ("invalid_states", "suspect_stamps", "rejected_predictions",
                                                       "rejected_task_states", "tracker.duplicate_observations")})
        assert int(d["invalid_states"]) >= 8, d  # NaN, 3 wrong frames, x2 (a NaN half may pair first)
        assert int(d["suspect_stamps"]) == 4, d  # future and wildly old, x2: dropped, never adopted
        assert int(d["rejected_predictions"]) == 6, d
        assert int(d["rejected_task_states"]) == 2, d
        assert int(d["tracker.duplicate_observations"]) >= 2, d
        assert d["tripped"] == "false" and d["new_flights"] == "0", d
        assert flight.scores and all(math.isfinite(s) for s in flight.scores)
        assert max(flight.scores) < 1e-5, "exact predictions: bad input never moved the score"
        # (the log's tail may still be in the node's output buffer: only its first warning is checked)
        assert "invalid state stamped" in proc.read_log()
    finally:
        proc.stop()


def flight_dt() -> float:
    return rc.stamp_to_seconds(stamp(1))


def _set(msg, path: str, value):
    """Set a nested field given as ``a.b[2].c`` (the test's bad value) and return the message."""
    target = msg
    parts = path.replace("]", "").split(".")
    for part in parts[:-1]:
        name, _, index = part.partition("[")
        target = getattr(target, name)
        if index:
            target = target[int(index)]
    name, _, index = parts[-1].partition("[")
    if index:
        values = list(getattr(target, name))
        values[int(index)] = value
        setattr(target, name, values)
    else:
        setattr(target, name, value)
    return msg


def _imu(step: int, frame_id: str = "base_link"):
    return rc.state_to_imu(true_state(step), stamp(step), frame_id=frame_id)


def _state(fake, step: int, stamp_msg) -> None:
    """A well-formed state of ``step``'s values with the stamp given (both halves)."""
    fake.clock_pub.publish(ClockMsg(clock=stamp(fake.step - 1)))  # the clock stays with the stream
    fake.imu_pub.publish(rc.state_to_imu(true_state(step), stamp_msg))
    fake.odom_pub.publish(rc.state_to_odometry(true_state(step), stamp_msg))


def _task(step: int, reward: float) -> JointState:
    msg = JointState(name=[wf.REWARD_NAME], position=[reward])
    msg.header.stamp = stamp(step)
    return msg

