"""The README's main job: a demo flight with an injected fault, on the shipped model.

    make demo                     # = python -m wm_monitor.tools.demo (after set-up)
    ros2 run wm_monitor demo --faults <schedule.yaml> --duration 20 --real-time

Starts `record`, `monitor`, `world_model`, `policy` and `sim_bridge` as separate processes, found
through the ament index exactly as `ros2 run` finds them, on one ROS domain. The drone flies the square
on the shipped model; the paper's push hits it at step 240 (8 s). This process only watches, like any
e-stop handler would: it prints when the fault began, when the monitor's emergency stop fired and when
the drone had landed, then stops the nodes, closes the MCAP bag (every topic) and draws the paper's
figure from the bag. Exit status 0 only if the stop fired after the fault began and the drone landed.

``--vehicle mavlink``: the same flight through MAVLink: ``sim_vehicle`` (the same sim, seed and
fault file) on a UDP port of loopback, ``mavlink_bridge`` in place of ``sim_bridge`` (its tlog,
``flight.tlog``, beside the bag). Lock-step (default): the vehicle's clock stands at state 0 until the
bridge takes it into OFFBOARD, then each step waits for the setpoint answering the newest state;
the bridge runs on the vehicle's clock (``clock: vehicle``: stamps = vehicle time, ``/clock`` from
it, the other nodes with ``use_sim_time: true``) and holds each setpoint until the world model's
prediction of its state (``sync_prediction``), as the lock-step sim bridge waits for it: so the
flight is the ROS-bridge demo's, step for step, whatever the machine's load. ``--real-time``: the
vehicle flies on the wall clock and the bridge stamps on the system clock (``clock: system``, the
other nodes with ``use_sim_time: false``): a real vehicle's set-up, which needs a machine that
keeps up with 30 Hz. The vehicle starts last, once the bridge has the monitor's heartbeat and every
listener is on ``/odom``. Times printed are flight times (stamp - the stamp of state 0). The fault
is read from the vehicle's log, the landing from the bridge's e-stop ladder (``/diagnostics``).
"""
from __future__ import annotations

import argparse
import math
import os
import random
import re
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from wm_monitor.common.paths import SHIPPED_MODEL
from wm_monitor.tools import launching

VEHICLES = ("sim", "mavlink")
NODE_ORDER = ("record", "monitor", "world_model", "policy", "sim_bridge")
"""Start order: the recorder first (it must see everything), the bridge last (its first state is
latched, so nodes that start later still get it, but nothing should miss the start)."""
ODOM_LISTENERS = ("record", "monitor", "world_model", "policy", "demo watcher")
"""Subscribers of /odom the bridge waits for before its first state (its start gate)."""
WALL_TIMEOUT_S = 600.0
LOCK_STEP_TIMEOUT_S = 3.0
"""Wall seconds the lock-step bridge waits for a command / prediction before its fallback."""
LANDED_GRACE_S = 1.0
"""Wall seconds the recorder keeps going after touchdown (the last states and diagnostics)."""
MAVLINK_NODE_ORDER = ("record", "monitor", "world_model", "policy", "mavlink_bridge", "sim_vehicle")
"""--vehicle mavlink: sim_vehicle last, once the bridge is ready (``_vehicle_may_start``)."""
MAVLINK_SETTLE_S = 1.0
"""Wall seconds between "everyone is on /odom and the bridge has the monitor's heartbeat" and the
vehicle's start: DDS matching of the bridge's writers with the readers seen in the graph."""
BRIDGE_READY = "armed for an emergency stop"
"""The mavlink bridge's e-stop status once the monitor's heartbeat arrived (setpoints may go out)."""
LADDER_STATUS, LADDER_LANDED = "mavlink_bridge: emergency stop", "landed"
VEHICLE_FAULT_LINE = r"\] fault (\S+) began"


@dataclass
class Timeline:
    """What the watcher saw, in sim seconds (flight clock) and steps."""

    control_hz: float = 30.0
    sim_time: float = 0.0
    fault_onset: Optional[float] = None
    fault_names: List[str] = field(default_factory=list)
    stop_time: Optional[float] = None
    trip_reason: str = ""
    landed_time: Optional[float] = None
    last_score: Optional[float] = None
    max_score: float = 0.0
    origin_from_first_state: bool = False
    """MAVLink: stamps are on the system clock; flight time = stamp - ``origin`` (state 0's stamp)."""
    origin: Optional[float] = None
    bridge_ready: bool = False
    vehicle_to_stamp_ns: Optional[int] = None
    """MAVLink: stamp - vehicle time of the bridge's states (its /diagnostics); 0 on the vehicle's clock."""

    def step(self, seconds: float) -> int:
        return int(round(seconds * self.control_hz))

    def flight_time(self, stamp_s: float) -> float:
        if self.origin is None:
            self.origin = stamp_s if self.origin_from_first_state else 0.0
        return stamp_s - self.origin


def _share(*parts: str) -> str:
    from ament_index_python.packages import get_package_share_directory

    return os.path.join(get_package_share_directory(launching.PACKAGE), *parts)


def _parse(argv: Optional[List[str]]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="demo", description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=None, help=f"checkpoint (default: the shipped {SHIPPED_MODEL})")
    parser.add_argument("--faults", default=None, help="fault schedule YAML (default: config/faults/push_paper.yaml)")
    parser.add_argument("--duration", type=float, default=20.0, help="sim seconds to fly if no stop fires")
    parser.add_argument("--out", default="runs/demo", help="folder for the bag, logs and figure")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else a free one in 1..100 that no "
                             "test or other demo on this machine holds)")
    parser.add_argument("--real-time", action="store_true", help="step on a wall timer instead of lock-step")
    parser.add_argument("--no-plot", action="store_true", help="skip the figure")
    parser.add_argument("--vehicle", choices=VEHICLES, default="sim",
                        help="sim: sim_bridge on ROS topics; mavlink: sim_vehicle + mavlink_bridge over MAVLink "
                             "(UDP loopback), with a tlog beside the bag")
    parser.add_argument("--vehicle-file", default="",
                        help="airframe the sim flies: a vehicle file or a shipped name (quad_600g); default: "
                             "PyFlyt's cf2x, the shipped model's (README 'Your airframe')")
    parser.add_argument("--monitor-config", default=None,
                        help="the monitor's parameters file (default: config/monitor.yaml, calibrated for the "
                             "shipped model); a model of its own needs its own calibration (README 'Your airframe')")
    return parser.parse_args(argv)


def _node_parameters(args: argparse.Namespace, model: str, faults: str, bag: str,
                     tlog: str = "", port: int = 0) -> Dict[str, dict]:
    if args.vehicle == "mavlink":
        lock_step = not args.real_time
        # lock-step: the vehicle's clock is /clock; real time: the bridge stamps on the system clock
        clock = {"use_sim_time": lock_step}
        return {
            "record": {"output": bag},
            "monitor": dict(clock),
            "world_model": {"model_path": model, **clock},
            "policy": {"model_path": model, **clock},
            # the demo (and a SITL) lets the bridge ask for OFFBOARD at its first setpoint
            "mavlink_bridge": {"connection": f"udpin:127.0.0.1:{port}", "tlog_path": tlog,
                               "request_offboard": True, "offboard_after_setpoints": 1,
                               "clock": "vehicle" if lock_step else "system", "sync_prediction": lock_step},
        }
    sim_time = {"use_sim_time": True}
    return {
        "record": {"output": bag},
        "monitor": dict(sim_time),
        "world_model": {"model_path": model, **sim_time},
        "policy": {"model_path": model, **sim_time},
        # Lock-step waits for the world model's prediction too, so the monitor judges every step.
        "sim_bridge": {"fault_schedule_file": faults, "lock_step": not args.real_time,
                       "sync_prediction_topic": "" if args.real_time else "world_model/prediction",
                       "min_subscribers": len(ODOM_LISTENERS),
                       # a stall of a node on a loaded machine must not turn into a hover fallback
                       "command_timeout_s": LOCK_STEP_TIMEOUT_S,
                       "vehicle_file": args.vehicle_file},
    }


def _params_files(name: str, monitor_config: Optional[str] = None) -> List[str]:
    if name == "monitor" and monitor_config:
        return [monitor_config]
    config = {"record": None, "monitor": "monitor.yaml", "world_model": "world_model.yaml",
              "policy": "policy.yaml", "sim_bridge": "sim_bridge.yaml", "mavlink_bridge": "mavlink_bridge.yaml"}[name]
    if config is None:
        return []
    path = _share("config", config)
    return [path] if os.path.isfile(path) else []


class Watcher:
    """An in-process rclpy node that listens like an e-stop handler and fills a Timeline."""

    def __init__(self, timeline: Timeline) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rclpy.node import Node
        from std_msgs.msg import Bool, Float32

        from wm_monitor.ros import conversions as rc
        from wm_monitor.ros import topics as rt

        self._rc = rc
        self.timeline = timeline
        self.node = Node("demo_watcher")
        self.node.create_subscription(Odometry, rt.ODOM_TOPIC, self._on_odom, rt.STREAM_QOS)
        self.node.create_subscription(DiagnosticArray, rt.FAULT_STATE_TOPIC, self._on_faults, rt.STREAM_QOS)
        self.node.create_subscription(Bool, rt.EMERGENCY_STOP_TOPIC, self._on_stop, rt.EMERGENCY_STOP_QOS)
        self.node.create_subscription(Bool, rt.LANDED_TOPIC, self._on_landed, rt.LATCHED_QOS)
        self.node.create_subscription(Float32, rt.ANOMALY_SCORE_TOPIC, self._on_score, rt.STREAM_QOS)
        self.node.create_subscription(DiagnosticArray, rt.DIAGNOSTICS_TOPIC, self._on_diagnostics, rt.DIAGNOSTICS_QOS)
        self._rclpy = rclpy

    def spin_once(self, timeout_s: float = 0.05) -> None:
        self._rclpy.spin_once(self.node, timeout_sec=timeout_s)

    def _on_odom(self, msg) -> None:
        t = self.timeline.flight_time(self._rc.stamp_to_seconds(msg.header.stamp))
        self.timeline.sim_time = max(self.timeline.sim_time, t)

    def listeners_ready(self, odom_listeners: int) -> bool:
        """Every listener and the bridge's writer are on /odom (the graph; matching follows)."""
        from wm_monitor.ros import topics as rt

        return (self.node.count_subscribers(rt.ODOM_TOPIC) >= odom_listeners
                and self.node.count_publishers(rt.ODOM_TOPIC) >= 1)

    def fault_began(self, names: List[str], starts: Dict[str, float]) -> None:
        """A fault the vehicle reported (MAVLink carries no fault state): onset = its scheduled start
        on the vehicle's clock, put on the flight's through the bridge's stamp <-> vehicle time pair
        (a real-time vehicle's clock starts before the flight's state 0)."""
        tl = self.timeline
        if tl.fault_onset is not None or tl.vehicle_to_stamp_ns is None:
            return  # the mapping comes with the bridge's next /diagnostics (1 s), before the fault
        tl.fault_names = names
        scheduled = [starts[n] for n in names if n in starts]
        tl.fault_onset = (tl.flight_time(min(scheduled) + tl.vehicle_to_stamp_ns / 1e9) if scheduled
                          else tl.sim_time)
        print(f"[{tl.fault_onset:7.3f} s] fault {', '.join(names)} began (step {tl.step(tl.fault_onset)}; "
              f"sim_vehicle's log)", flush=True)

    def _on_faults(self, msg) -> None:
        if self.timeline.fault_onset is not None or not msg.status:
            return
        active = [kv.value for kv in msg.status[0].values if kv.key == "active" and kv.value]
        if active:
            # The state stamped t reports the faults active during the step that ended at t; the
            # onset is the scheduled start (per-fault statuses carry it), else the step's start.
            names = active[0].split(",")
            starts = [float(kv.value) for st in msg.status[1:] if st.name.rsplit("/", 1)[-1] in names
                      for kv in st.values if kv.key == "start"]
            step_start = self._rc.stamp_to_seconds(msg.header.stamp) - 1.0 / self.timeline.control_hz
            self.timeline.fault_onset = min(starts) if starts else step_start
            self.timeline.fault_names = names
            print(f"[{self.timeline.fault_onset:7.3f} s] fault {', '.join(self.timeline.fault_names)} began "
                  f"(step {self.timeline.step(self.timeline.fault_onset)})", flush=True)

    def _on_stop(self, msg) -> None:
        if msg.data and self.timeline.stop_time is None:
            # The Bool has no stamp: take the newest state seen; the monitor's own trip stamp (on
            # /diagnostics, just after) replaces it when it arrives.
            self.timeline.stop_time = self.timeline.sim_time
            print(f"[{self.timeline.stop_time:7.3f} s] EMERGENCY STOP received from the monitor (time of the "
                  f"newest state seen here; the monitor's trip stamp is in the summary)", flush=True)

    def _on_landed(self, msg) -> None:
        if msg.data and self.timeline.landed_time is None:
            self.timeline.landed_time = self.timeline.sim_time
            print(f"[{self.timeline.landed_time:7.3f} s] landed", flush=True)

    def _on_score(self, msg) -> None:
        self.timeline.last_score = float(msg.data)
        self.timeline.max_score = max(self.timeline.max_score, float(msg.data))

    def _on_diagnostics(self, msg) -> None:
        tl = self.timeline
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if values.get("tripped") == "true" and values.get("trip_reason") and not tl.trip_reason:
                tl.trip_reason = values["trip_reason"]
                try:
                    tl.stop_time = tl.flight_time(float(values["trip_time"]))
                except (KeyError, ValueError):
                    pass
            if "last_state_stamp_ns" in values and tl.vehicle_to_stamp_ns is None:
                try:
                    tl.vehicle_to_stamp_ns = int(values["last_state_stamp_ns"]) - int(values["last_state_vehicle_ns"])
                except (KeyError, ValueError):  # no state yet ("None")
                    pass
            if status.name == LADDER_STATUS:
                tl.bridge_ready = tl.bridge_ready or status.message == BRIDGE_READY
                if values.get("rung") == LADDER_LANDED and tl.landed_time is None:
                    tl.landed_time = tl.sim_time
                    print(f"[{tl.landed_time:7.3f} s] landed (mavlink_bridge: the autopilot says on the "
                          f"ground / disarmed)", flush=True)

    def close(self) -> None:
        self.node.destroy_node()


def run(args: argparse.Namespace) -> int:
    explicit = args.domain_id if args.domain_id is not None else os.environ.get("ROS_DOMAIN_ID")
    if explicit not in (None, ""):
        return run_demo_flight(args, int(explicit))
    with launching.reserve_domain_id(random.randrange(len(launching.DOMAIN_IDS))) as domain:
        return run_demo_flight(args, domain)


def run_demo_flight(args: argparse.Namespace, domain: int) -> int:
    """The demo flight on ROS domain ``domain``."""
    out = Path(args.out) / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    model = os.path.abspath(args.model) if args.model else _share(SHIPPED_MODEL)
    faults = os.path.abspath(args.faults) if args.faults else _share("config", "faults", "push_paper.yaml")
    monitor_config = os.path.abspath(args.monitor_config) if args.monitor_config else None
    args.monitor_config = monitor_config  # the nodes run elsewhere
    for label, path in (("model", model), ("fault schedule", faults), ("monitor config", monitor_config)):
        if path is None:
            continue
        if not os.path.isfile(path):
            print(f"demo: {label} {path} does not exist", file=sys.stderr)
            return 2
    if args.vehicle_file:
        from sim_bridge.airframe import VehicleFileError, load_vehicle

        try:
            spec = load_vehicle(args.vehicle_file)
        except VehicleFileError as exc:
            print(f"demo: {exc}", file=sys.stderr)
            return 2
        args.vehicle_file = os.path.abspath(spec.source)  # the nodes run elsewhere
        print(f"demo: airframe {spec.name} ({spec.source})", flush=True)
    from wm_monitor.agent.checkpoint import CheckpointError

    try:
        mismatch = _airframe_mismatch(model, args.vehicle_file)
    except CheckpointError as exc:
        print(f"demo: model: {exc}", file=sys.stderr)
        return 2
    if mismatch:
        print(f"demo: WARNING: {mismatch}", flush=True)
    env = {"ROS_DOMAIN_ID": str(domain),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")}
    os.environ.update(env)  # the watcher joins the same domain
    bag = str(out / "flight.mcap")
    mavlink = args.vehicle == "mavlink"
    tlog = str(out / "flight.tlog") if mavlink else ""
    port = _free_udp_port() if mavlink else 0
    order = MAVLINK_NODE_ORDER if mavlink else NODE_ORDER
    print(f"wm_monitor demo: ROS_DOMAIN_ID={domain}, model {model}, faults {faults}"
          + (f", through MAVLink (udp 127.0.0.1:{port})" if mavlink else "") + "\n"
          f"  watch it live: ROS_DOMAIN_ID={domain} ros2 topic echo /anomaly_score", flush=True)

    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    timeline = Timeline(origin_from_first_state=mavlink and args.real_time)
    watcher = Watcher(timeline)
    nodes: Dict[str, launching.NodeProcess] = {}
    parameters = _node_parameters(args, model, faults, bag, tlog, port)
    fault_starts = _fault_starts(faults) if mavlink else {}
    ready_since: Optional[float] = None
    status = 1
    try:
        for name in order:
            if name == "sim_vehicle":
                continue  # started in the loop, once the bridge is ready
            nodes[name] = launching.start_node(
                name, params_files=_params_files(name, args.monitor_config), parameters=parameters[name], env=env,
                log_path=out / f"{name}.log")
        deadline = time.monotonic() + WALL_TIMEOUT_S
        while time.monotonic() < deadline:
            watcher.spin_once()
            if mavlink and "sim_vehicle" not in nodes:
                if ready_since is None and timeline.bridge_ready and watcher.listeners_ready(len(ODOM_LISTENERS)):
                    ready_since = time.monotonic()
                if ready_since is not None and time.monotonic() - ready_since >= MAVLINK_SETTLE_S:
                    nodes["sim_vehicle"] = _start_vehicle(args, faults, port, env, out)
            if mavlink and timeline.fault_onset is None and "sim_vehicle" in nodes:
                began = re.findall(VEHICLE_FAULT_LINE, nodes["sim_vehicle"].read_log())
                if began:
                    watcher.fault_began(began[:1], fault_starts)
            dead = [n for n, p in nodes.items() if not p.running]
            if dead:
                print(f"demo: node(s) {dead} exited early; see their logs in {out}", file=sys.stderr)
                for name in dead:
                    print(f"--- {name}.log (tail)\n{nodes[name].read_log()[-1500:]}", file=sys.stderr)
                break
            if timeline.landed_time is not None:
                grace_end = time.monotonic() + LANDED_GRACE_S
                while time.monotonic() < grace_end:
                    watcher.spin_once()
                break
            if timeline.stop_time is None and timeline.sim_time >= args.duration:
                break
        else:
            print(f"demo: wall-clock limit of {WALL_TIMEOUT_S:.0f} s reached", file=sys.stderr)
    except (KeyboardInterrupt, ExternalShutdownException):
        print("demo: interrupted; stopping the nodes", file=sys.stderr)
    finally:
        for name in reversed(order):  # the recorder last: it closes the bag with everything in it
            if name in nodes:
                nodes[name].stop()
        watcher.close()
        rclpy.try_shutdown()
    status = _summary(timeline, args)
    if tlog and os.path.isfile(tlog):
        print(f"tlog:   {tlog}")
    if os.path.isfile(bag):
        print(f"bag:    {bag}")
        if not args.no_plot:
            from wm_monitor.tools import plot_flight

            png = str(out / "flight.png")
            title = f"wm_monitor demo: {', '.join(timeline.fault_names) or 'no fault'} ({os.path.basename(faults)})"
            marks: List[str] = []
            if mavlink and timeline.fault_onset is not None:  # the bag has no fault state: mark it
                for start, end in _fault_windows(faults, timeline):
                    marks += ["--fault", f"{start:.6f}", f"{end:.6f}"]
            if plot_flight.main([bag, "--out", png, "--title", title, *marks]) != 0:
                status = status or 1
    return status


def _airframe_mismatch(model: str, vehicle_file: str) -> Optional[str]:
    """The warning of ``sim_bridge.airframe.airframe_mismatch`` for this model and airframe."""
    from sim_bridge.airframe import airframe_id, airframe_mismatch, trained_airframe
    from wm_monitor.agent.checkpoint import read_checkpoint

    return airframe_mismatch(trained_airframe(read_checkpoint(model).get("provenance", {})), airframe_id(vehicle_file))


def _free_udp_port() -> int:
    """A UDP port of loopback nobody holds now (the bridge binds it, the vehicle sends to it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _fault_windows(faults: str, timeline: Timeline) -> List[Tuple[float, float]]:
    """The scheduled faults' windows on the flight's clock (shifted as the onset the watcher placed;
    an open-ended fault runs to the end of the flight seen)."""
    from sim_bridge.faults import FaultSchedule

    schedule = FaultSchedule.from_yaml(faults).faults
    shift = timeline.fault_onset - min(f.start for f in schedule)
    return [(f.start + shift, (timeline.sim_time if f.end is None or not math.isfinite(f.end) else f.end) + shift)
            for f in schedule]


def _fault_starts(faults: str) -> Dict[str, float]:
    from sim_bridge.faults import FaultSchedule

    return {f.name: float(f.start) for f in FaultSchedule.from_yaml(faults).faults}


def _start_vehicle(args: argparse.Namespace, faults: str, port: int, env: Dict[str, str],
                   out: Path) -> launching.NodeProcess:
    """sim_vehicle (not a ROS node: plain arguments), lock-step unless --real-time."""
    argv = [str(launching.find_executable("sim_vehicle")), "--config", _share("config", "sim_vehicle.yaml"),
            "--connection", f"udpout:127.0.0.1:{port}", "--faults", faults]
    if not args.real_time:
        argv.append("--lock-step")
    if args.vehicle_file:
        argv += ["--vehicle-file", args.vehicle_file]
    return launching.NodeProcess(argv, env=env, log_path=out / "sim_vehicle.log").start()


def _summary(tl: Timeline, args: argparse.Namespace) -> int:
    print("--- summary")
    if tl.origin_from_first_state and tl.origin is not None:
        print(f"clock:  flight time = stamp - {tl.origin:.3f} s (state 0; the monitor's reason below "
              f"names system-clock steps, flight step = step - {tl.step(tl.origin)})")
    if tl.fault_onset is None:
        print("fault:  none became active")
    else:
        print(f"fault:  {', '.join(tl.fault_names)} began at t = {tl.fault_onset:.3f} s (step {tl.step(tl.fault_onset)})")
    if tl.stop_time is None:
        print(f"stop:   did NOT fire within {args.duration:.0f} s (max /anomaly_score {tl.max_score:.3f})")
    else:
        delay = "" if tl.fault_onset is None else f", {tl.stop_time - tl.fault_onset:+.3f} s after the fault began"
        print(f"stop:   fired at t = {tl.stop_time:.3f} s (step {tl.step(tl.stop_time)}){delay}"
              + (f" [{tl.trip_reason}]" if tl.trip_reason else ""))
    print("landed: " + ("yes, at t = %.3f s" % tl.landed_time if tl.landed_time is not None else "NO"))
    ok = (tl.fault_onset is not None and tl.stop_time is not None and tl.stop_time >= tl.fault_onset
          and tl.landed_time is not None)
    return 0 if ok else 1


def main(argv: Optional[List[str]] = None) -> int:
    try:
        return run(_parse(argv))
    except launching.LaunchError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
