"""`make demo`'s module as a user runs it: ``python -m wm_monitor.tools.demo`` (default arguments: the
paper's push on the shipped model, lock-step) as a subprocess, its output folder in a temporary
directory (``--out``). It must exit 0, print the fault, the monitor's stop and the landing, and
leave the MCAP bag and the figure. The flight's timing is checked by test_end_to_end.py; here, that
the command a user types works from start to end.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from wm_monitor.common.paths import SHIPPED_MODEL

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / SHIPPED_MODEL
DEMO_TIMEOUT_S = 600.0       # wall: node start-up (torch) + ~13 s of lock-step flight + landing + figure
MCAP_MAGIC = b"\x89MCAP0\r\n"
FIRST_STEP_SLACK_S = 3.0     # sim s: the recorder may match late writers after the start (see below)

pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason=f"no trained model at {MODEL}")


def test_make_demo_module_flies_stops_lands_and_writes_the_bag_and_figure(built_workspace, ros_domain_id, tmp_path):
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    env.pop("ROS_DOMAIN_ID", None)  # --domain-id says which (reserved for this test)
    result = subprocess.run(
        [sys.executable, "-m", "wm_monitor.tools.demo", "--out", str(tmp_path), "--domain-id", str(ros_domain_id)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=DEMO_TIMEOUT_S)
    out = result.stdout
    print(out)
    assert result.returncode == 0, f"demo exited {result.returncode}\n{out[-3000:]}\n{result.stderr[-3000:]}"
    # the timeline, as it happens
    assert re.search(r"\[\s*8\.000 s\] fault push_paper began \(step 240\)", out), out
    assert re.search(r"\] EMERGENCY STOP received from the monitor", out), out
    assert re.search(r"\] landed$", out, re.MULTILINE), out
    # the summary
    assert re.search(r"^fault:  push_paper began at t = 8\.000 s", out, re.MULTILINE), out
    assert re.search(r"^stop:   fired at t = [0-9.]+ s \(step \d+\), \+[0-9.]+ s after the fault began "
                     r"\[smoothed early score", out, re.MULTILINE), out
    assert re.search(r"^landed: yes, at t = [0-9.]+ s", out, re.MULTILINE), out
    # what it leaves behind: runs/demo/<time>/ by default, here under --out
    bag = Path(re.search(r"^bag:\s+(\S+)", out, re.MULTILINE).group(1))
    assert bag.parent.parent == tmp_path and bag.name == "flight.mcap", bag
    assert bag.stat().st_size > 0 and bag.read_bytes()[:len(MCAP_MAGIC)] == MCAP_MAGIC
    figure = bag.with_name("flight.png")
    assert figure.is_file() and figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for node in ("record", "monitor", "world_model", "policy", "sim_bridge"):
        assert (bag.parent / f"{node}.log").is_file(), node
    _the_bag_has_the_whole_flight_on_every_suite_topic(bag)


def _the_bag_has_the_whole_flight_on_every_suite_topic(bag: Path) -> None:
    """Every topic of ``topics.SUITE_TOPIC_TYPES`` has messages of that type (the recorder subscribes
    to them with these types at start-up: a wrong type would match no publisher and leave the topic
    empty), and each per-step topic begins within ``FIRST_STEP_SLACK_S`` of the flight's start.
    Not at 0: subscribing early is not enough, DDS may match the recorder with the policy's and
    the world model's writers only after the flight began (seen: 1.7 s under a full test run's
    load). Gating the flight on the recorder's matches is still to do."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from wm_monitor.ros import topics as rt

    per_step = ["/" + t for t in (rt.ODOM_TOPIC, rt.COMMAND_TOPIC, rt.TASK_STATE_TOPIC, rt.PREDICTION_TOPIC)]
    counts: dict = {}
    first_stamp: dict = {}
    with open(bag, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        for _, channel, _, msg in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic in per_step:
                stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
                first_stamp[channel.topic] = min(first_stamp.get(channel.topic, stamp), stamp)
    for topic, datatype in rt.SUITE_TOPIC_TYPES.items():
        name = "/" + topic.lstrip("/")
        assert counts.get(name, 0) > 0, f"{name} [{datatype}] empty in the bag: {counts}"
        assert schemas[name] == datatype, (name, schemas[name], datatype)
    assert first_stamp["/" + rt.ODOM_TOPIC] == 0, first_stamp  # the states: TRANSIENT_LOCAL, from the start
    late = {t: v / 1e9 for t, v in first_stamp.items() if v > FIRST_STEP_SLACK_S * 1e9}
    assert not late, f"per-step topics recorded only from (s): {late}"
