"""`make demo DEMO_ARGS="--vehicle mavlink"` as a user runs it (``python -m wm_monitor.tools.demo
--vehicle mavlink``, lock-step: sim_vehicle + mavlink_bridge over UDP loopback), one flight per
module, and its tlog replayed offline (`replay flight.tlog`).

The flight must exit 0, print the fault, the monitor's stop and the landing, and leave the MCAP bag
and the tlog beside it. The tlog, decoded through the bridge's telemetry path, replayed through the
world model and monitor, must trip at the step the live monitor tripped at (its /diagnostics in
the bag). How close the flight is to the ROS-bridge demo: benchmarks/mavlink_demo_agreement.py.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from wm_monitor.common.paths import SHIPPED_MODEL
from wm_monitor.tools import replay

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / SHIPPED_MODEL
DEMO_TIMEOUT_S = 600.0
MCAP_MAGIC = b"\x89MCAP0\r\n"
FAULT_STEP = 240

pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason=f"no trained model at {MODEL}")


@pytest.fixture(scope="module")
def flight(built_workspace, tmp_path_factory):
    """(stdout, bag path) of one `demo --vehicle mavlink` flight."""
    from wm_monitor.tools.launching import reserve_domain_id

    out = tmp_path_factory.mktemp("mavdemo")
    with reserve_domain_id(os.getpid()) as domain:
        env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        env.pop("ROS_DOMAIN_ID", None)
        result = subprocess.run(
            [sys.executable, "-m", "wm_monitor.tools.demo", "--vehicle", "mavlink", "--out", str(out), "--no-plot",
             "--domain-id", str(domain)], cwd=REPO, env=env, capture_output=True, text=True, timeout=DEMO_TIMEOUT_S)
    print(result.stdout)
    assert result.returncode == 0, f"demo exited {result.returncode}\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    bag = Path(re.search(r"^bag:\s+(\S+)", result.stdout, re.MULTILINE).group(1))
    return result.stdout, bag


def test_mavlink_demo_flies_stops_lands_and_leaves_the_bag_and_the_tlog(flight):
    out, bag = flight
    assert re.search(r"through MAVLink \(udp 127\.0\.0\.1:\d+\)", out), out
    assert re.search(r"\[\s*8\.000 s\] fault push_paper began \(step 240; sim_vehicle's log\)", out), out
    assert re.search(r"\] EMERGENCY STOP received from the monitor", out), out
    assert re.search(r"\] landed \(mavlink_bridge: ", out), out
    assert re.search(r"^fault:  push_paper began at t = 8\.000 s", out, re.MULTILINE), out
    assert re.search(r"^stop:   fired at t = [0-9.]+ s \(step \d+\), \+[0-9.]+ s after the fault began "
                     r"\[smoothed early score", out, re.MULTILINE), out
    assert re.search(r"^landed: yes, at t = [0-9.]+ s", out, re.MULTILINE), out
    assert bag.name == "flight.mcap" and bag.read_bytes()[:len(MCAP_MAGIC)] == MCAP_MAGIC
    tlog = Path(re.search(r"^tlog:\s+(\S+)", out, re.MULTILINE).group(1))
    assert tlog == bag.with_name("flight.tlog") and tlog.stat().st_size > 0
    for node in ("record", "monitor", "world_model", "policy", "mavlink_bridge", "sim_vehicle"):
        assert (bag.parent / f"{node}.log").is_file(), node
    vehicle_log = (bag.parent / "sim_vehicle.log").read_text()
    assert "lock-step flight starts (OFFBOARD)" in vehicle_log and "landed, disarmed" in vehicle_log, vehicle_log
    assert "lock_step_timeouts=0" in vehicle_log, vehicle_log  # every step flew the setpoint answering its state


def test_the_tlog_replayed_trips_at_the_live_monitors_step(flight):
    _, bag = flight
    live = replay.load_bag(str(bag)).live
    assert live.trip_step is not None and live.trip_step > FAULT_STEP
    tlog = replay.load_tlog(str(bag.with_name("flight.tlog")), clock="vehicle")
    assert replay.required_topics(False)[0] in tlog.topics  # commands from SET_ATTITUDE_TARGET
    result = replay.replay_offline(tlog, replay.load_replay_config())
    assert result.trip_step == live.trip_step, (result.trip_reason, live.trip_reason)
    # the CLI says the same
    cli = subprocess.run([sys.executable, "-m", "wm_monitor.tools.replay", str(bag.with_name("flight.tlog")),
                          "--clock", "vehicle"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert cli.returncode == 0, cli.stderr[-2000:]
    assert f"tripped at step {live.trip_step} " in cli.stdout, cli.stdout


def test_a_tlog_without_vehicle_states_is_refused_naming_it(tmp_path):
    from wm_monitor.mavlink.link import Link, mavlink

    path = tmp_path / "empty.tlog"
    link = Link("udpout:127.0.0.1:9", 1, 191, path)  # nobody listens: only the tlog matters
    link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    link.close()
    with pytest.raises(replay.ReplayError, match="no vehicle state"):
        replay.load_tlog(str(path), clock="vehicle")
    assert replay.main([str(path), "--predictions-from-bag"]) == replay.EXIT_USAGE
