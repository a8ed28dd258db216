"""`plot_flight`: the paper's figure from a recorded flight (MCAP bag of the node suite).

    ros2 run wm_monitor plot_flight flight.mcap --out flight.png [--horizon 16] [--variables ...]

Reads the bag back with rclpy's deserialiser (the same message classes the nodes used), lines every
topic up on the flight's own clock (header stamps; the emergency stop, which has no stamp, is placed
by the odometry received just before it) and draws `wm_monitor.evaluation.flight_figure`.
"""
from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.ros import conversions as rc

from wm_monitor.ros import topics as rt
from wm_monitor.evaluation.flight_figure import FlightFigureData, aligned_predictions, draw_flight_figure
from wm_monitor.task.observation import ObservationLayout

MONITORED_GROUPS = ("position", "velocity", "acceleration", "angular_velocity")
DEFAULT_VARIABLES = ("position.x", "position.y", "position.z", "velocity.x", "velocity.y", "velocity.z")
DEFAULT_GRAVITY = 9.81


class BagError(ValueError):
    """The bag cannot be read or lacks what the figure needs; the message says what."""


def read_bag(path: str) -> Iterator[Tuple[str, int, object]]:
    """(topic, log_time_ns, message) for every message of a ros2-profile MCAP file."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from wm_monitor.ros.mcap_writer import RecordingError, message_class

    classes: Dict[str, type] = {}
    try:
        handle = open(path, "rb")
    except OSError as exc:
        raise BagError(f"cannot open bag {path!r}: {exc}") from None
    with handle:
        try:
            for schema, channel, message in make_reader(handle).iter_messages():
                if schema is None or schema.encoding != "ros2msg" or channel.message_encoding != "cdr":
                    continue
                if schema.name not in classes:
                    try:
                        classes[schema.name] = message_class(schema.name)
                    except RecordingError:
                        continue  # a type this install lacks is not needed by the figure
                yield channel.topic, message.log_time, deserialize_message(message.data, classes[schema.name])
        except McapError as exc:
            raise BagError(f"bag {path!r} is not a readable MCAP file: {exc}") from None


@dataclass
class RecordedFlight:
    """The topics of one bag, indexed by step (step = round(stamp * control_hz))."""

    control_hz: float
    names: List[str]  # monitored variable names
    steps: np.ndarray  # (T,) steps that have a measured state
    measured: np.ndarray  # (T, m)
    prediction_bases: np.ndarray  # (M,)
    predictions: np.ndarray  # (M, n, m) monitored variables only
    errors: Dict[str, Dict[int, float]] = field(default_factory=dict)  # /monitor/errors name -> step -> value
    fault_steps: List[int] = field(default_factory=list)
    stop_step: Optional[int] = None


def load_flight(path: str, gravity: float = DEFAULT_GRAVITY, topics: Optional[Dict[str, str]] = None) -> RecordedFlight:
    """Collect the figure's data from a bag (topic names default to the node suite's)."""
    names_map = {
        "odom": "/" + rt.ODOM_TOPIC,
        "imu": "/" + rt.IMU_TOPIC,
        "prediction": "/" + rt.PREDICTION_TOPIC,
        "errors": "/" + rt.MONITOR_ERRORS_TOPIC,
        "faults": "/" + rt.FAULT_STATE_TOPIC,
        "stop": "/" + rt.EMERGENCY_STOP_TOPIC,
    }
    names_map.update(topics or {})
    layout = ObservationLayout(groups=MONITORED_GROUPS)
    odoms: Dict[int, object] = {}
    imus: Dict[int, object] = {}
    predictions: List[Tuple[int, object]] = []
    error_msgs: List[object] = []
    fault_msgs: List[object] = []
    odom_log: List[Tuple[int, int]] = []  # (log_time, stamp_ns): to place the unstamped stop
    stop_log: Optional[int] = None
    for topic, log_time, msg in read_bag(path):
        if topic == names_map["odom"]:
            stamp = rc.stamp_to_nanoseconds(msg.header.stamp)
            odoms[stamp] = msg
            odom_log.append((log_time, stamp))
        elif topic == names_map["imu"]:
            imus[rc.stamp_to_nanoseconds(msg.header.stamp)] = msg
        elif topic == names_map["prediction"]:
            predictions.append((rc.stamp_to_nanoseconds(msg.header.stamp), msg))
        elif topic == names_map["errors"]:
            error_msgs.append(msg)
        elif topic == names_map["faults"]:
            fault_msgs.append(msg)
        elif topic == names_map["stop"] and msg.data and stop_log is None:
            stop_log = log_time
    paired = sorted(set(odoms) & set(imus))
    if not paired:
        raise BagError(f"bag {path!r} has no odometry with a matching IMU message on "
                       f"{names_map['odom']} / {names_map['imu']}")
    if not predictions:
        raise BagError(f"bag {path!r} has no predictions on {names_map['prediction']}")
    first = predictions[0][1]
    if not first.points:
        raise BagError(f"{names_map['prediction']}: prediction without points")
    offset = first.points[0].time_from_start
    dt = offset.sec + offset.nanosec * 1e-9
    if not dt > 0:
        raise BagError(f"{names_map['prediction']}: time_from_start of the first point must be > 0")
    control_hz = 1.0 / dt

    def step_of(stamp_ns: int) -> int:
        return int(round(stamp_ns * 1e-9 * control_hz))

    steps = np.array([step_of(s) for s in paired])
    measured = np.stack([layout.build(rc.state_from_messages(odoms[s], imus[s], gravity), None, None)
                         for s in paired])
    columns = [list(first.joint_names).index(n) if n in first.joint_names else -1 for n in layout.names]
    if min(columns) < 0:
        missing = [n for n, c in zip(layout.names, columns) if c < 0]
        raise BagError(f"{names_map['prediction']}: joint_names lack {missing}")
    bases = np.array([step_of(s) for s, _ in predictions])
    preds = np.stack([np.array([np.asarray(p.positions)[columns] for p in m.points]) for _, m in predictions])
    errors: Dict[str, Dict[int, float]] = defaultdict(dict)
    for msg in error_msgs:
        step = step_of(rc.stamp_to_nanoseconds(msg.header.stamp))
        for name, value in zip(msg.name, msg.position):
            errors[name][step] = float(value)
    fault_steps = sorted(
        step_of(rc.stamp_to_nanoseconds(m.header.stamp))
        for m in fault_msgs
        if m.status and any(kv.key == "active" and kv.value for kv in m.status[0].values)
    )
    stop_step = None
    if stop_log is not None:
        before = [stamp for log_time, stamp in odom_log if log_time <= stop_log]
        stop_step = step_of(before[-1]) if before else None
    return RecordedFlight(control_hz, list(layout.names), steps, measured, bases, preds,
                          dict(errors), fault_steps, stop_step)


def _intervals(steps: Sequence[int]) -> List[Tuple[int, int]]:
    """Runs of consecutive steps -> [(first, last + 1)]."""
    runs: List[Tuple[int, int]] = []
    for s in steps:
        if runs and s == runs[-1][1]:
            runs[-1] = (runs[-1][0], s + 1)
        else:
            runs.append((s, s + 1))
    return runs


def flight_trace(flight: RecordedFlight, horizon: int) -> FlightFigureData:
    """A `FlightFigureData` on a dense step axis from the first to the last measured step."""
    first, last = int(flight.steps.min()), int(flight.steps.max())
    count = last - first + 1
    measured = np.full((count, len(flight.names)), np.nan)
    measured[flight.steps - first] = flight.measured
    predicted = aligned_predictions(flight.prediction_bases - first, flight.predictions, count, horizon)

    def series(name: str) -> Optional[np.ndarray]:
        if name not in flight.errors:
            return None
        out = np.full(count, np.nan)
        for step, value in flight.errors[name].items():
            if first <= step <= last:
                out[step - first] = value
        return out

    dt = 1.0 / flight.control_hz
    return FlightFigureData(
        time=(np.arange(count) + first) * dt,
        names=flight.names,
        measured=measured,
        predicted=predicted,
        obs_error=series("obs_error"),
        reward_error=series("reward_error"),
        score=series("early_score"),
        fault_intervals=[(a * dt, b * dt) for a, b in _intervals(flight.fault_steps)],
        stop_time=None if flight.stop_step is None else flight.stop_step * dt,
        horizon_label=f"({horizon} steps ahead)",
    )


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="plot_flight", description=__doc__.split("\n")[0])
    parser.add_argument("bag", help="MCAP bag written by `record` (or `make demo`)")
    parser.add_argument("--out", default=None, help="PNG to write (default: next to the bag)")
    parser.add_argument("--horizon", type=int, default=16, help="plot the prediction made this many steps earlier")
    parser.add_argument("--variables", nargs="+", default=list(DEFAULT_VARIABLES), help="state rows to draw")
    parser.add_argument("--gravity", type=float, default=DEFAULT_GRAVITY, help="nominal g to undo the IMU's")
    parser.add_argument("--title", default="", help="figure title")
    parser.add_argument("--fault", nargs=2, type=float, action="append", default=[], metavar=("START", "END"),
                        help="mark a fault window (flight s) the bag does not carry (a MAVLink vehicle sends no "
                             "fault state); repeatable")
    args = parser.parse_args(argv)
    out = args.out or (args.bag.rsplit(".", 1)[0] + ".png")
    try:
        bad = [w for w in args.fault if not (np.all(np.isfinite(w)) and w[0] <= w[1])]
        if bad:
            raise ValueError(f"--fault: START <= END, both finite, got {bad[0]}")
        flight = load_flight(args.bag, args.gravity)
        trace = flight_trace(flight, args.horizon)
        trace.fault_intervals += [tuple(w) for w in args.fault]
        draw_flight_figure(trace, out, args.variables, args.title)
    except (BagError, ValueError) as exc:
        print(f"plot_flight: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
