"""`replay` (wm_monitor/tools/replay.py): one demo flight (`python -m wm_monitor.tools.demo`, its
MCAP bag) per module, replayed offline and published into a live monitor.

Pass rules, fixed before the first run (RTOL 1e-5, ATOL 1e-6: float64 scores of the same code, and
the float32 of /anomaly_score), compared up to the live monitor's last /monitor/errors row:

* The raw early score of every step both the replay and the live monitor judged agrees to RTOL /
  ATOL. It depends only on the state and the prediction of the step before (k = 1): no history.
* The smoothed score (what /anomaly_score carries): the live monitor judges what has *arrived*.
  When a prediction reaches it after the next state (the bridge waits for the prediction, the monitor
  does not; on this loaded 2-core machine ~70 and 17 of the 228 lock-step states before the stop in
  two runs, and after the stop nearly every state, when the bridge steps on its own) or when it missed the first predictions (DDS
  matching at start-up), it leaves that state unjudged and its EMA skips it; the replay judges every
  state in stamp order. So each step both judged must agree to RTOL / ATOL plus what such
  differences can still contribute: the EMA is linear, a state judged by one side only changes the
  difference by at most ema_alpha * 2 M (M the largest score so far), and every later common step
  shrinks it by (1 - ema_alpha). With the same judged steps this is RTOL / ATOL exactly. When the
  two start judging at different steps, the first common step's difference is the start value; with
  the consistency term, whose window holds the last W states each side received, the W states after
  the later start count as judged by one side only.
* /anomaly_score (one Float32 per judged state, in order) equals the live /monitor/errors rows.
* Trip step: the same as the live monitor's when it judged the ``persistence_steps`` states up to its
  trip; otherwise (a skipped state delays a live trip) the replay's is not later.
* Recomputed predictions (the world model runs again): the same rules when every recomputed
  prediction equals the recorded one of its base (the live world model got each command within
  ``command_wait_s``); otherwise (it predicted some bases with its actor's action) rtol 1e-3 +
  atol 1e-3, as test_one_timeline.
* Publish mode into a live ``monitor`` node: the same trip step as the recorded flight.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Dict, Iterator, Optional, Tuple

import numpy as np
import pytest
from dds_helpers import LOG_TAIL

from wm_monitor.common.paths import SHIPPED_MODEL
from wm_monitor.tools import replay

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
MODEL = REPO / SHIPPED_MODEL
RTOL, ATOL = 1e-5, 1e-6
LOOSE_RTOL, LOOSE_ATOL = 1e-3, 1e-3
DEMO_TIMEOUT_S = 300.0
CLI_TIMEOUT_S = 120.0
MONITOR_START_S = 60.0
TRIP_LOG_S = 60.0
PUBLISH_RATE = 2.0
MIN_COMMON_STEPS = 100  # a flight of ~400 states: far fewer means the comparison shows nothing

pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason="shipped model missing")


@pytest.fixture(scope="module")
def demo_bag(built_workspace: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The bag of one demo flight (the paper's push at 8 s; the stop trips, the drone lands)."""
    from wm_monitor.tools.launching import reserve_domain_id

    out = tmp_path_factory.mktemp("demo")
    with reserve_domain_id(os.getpid()) as domain:  # the pid spreads concurrent pytest runs over the ids
        env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        run = subprocess.run([sys.executable, "-m", "wm_monitor.tools.demo", "--out", str(out), "--no-plot",
                              "--domain-id", str(domain)], cwd=REPO, env=env, capture_output=True, text=True,
                             timeout=DEMO_TIMEOUT_S)
    bags = sorted(out.glob("*/flight.mcap"))  # the demo writes <out>/<time>/flight.mcap
    assert run.returncode == 0 and bags, (
        f"demo failed ({run.returncode}):\n{run.stdout[-LOG_TAIL:]}\n{run.stderr[-LOG_TAIL:]}")
    yield bags[0]


@pytest.fixture(scope="module")
def recorded(demo_bag: Path) -> replay.RecordedBag:
    return replay.load_bag(str(demo_bag))


@pytest.fixture(scope="module")
def config(built_workspace: Path) -> replay.ReplayConfig:
    return replay.load_replay_config()


def check_agreement(result: replay.ReplayResult, live: replay.LiveRecord, config: replay.ReplayConfig,
                    rtol: float, atol: float) -> Tuple[int, float, float]:
    """Assert the module docstring's rules; returns (steps both judged, max |diff| raw, smoothed)."""
    params = config.monitor_params
    alpha = params.tracker.ema_alpha
    rows = {r.stamp_ns: r for r in result.rows}
    last = max(live.errors)
    union = sorted(s for s in set(rows) | set(live.errors) if s <= last)
    common = [s for s in union if s in rows and s in live.errors]
    assert len(common) > MIN_COMMON_STEPS, f"only {len(common)} steps judged by both"
    raw_off = np.array([rows[s].raw for s in common])
    raw_on = np.array([live.errors[s][1] for s in common])
    np.testing.assert_allclose(raw_off, raw_on, rtol=rtol, atol=atol, err_msg="raw early score")
    same_start = union[0] in rows and union[0] in live.errors
    bound: Optional[float] = 0.0 if same_start else None
    # The consistency term (monitor.consistency) integrates the last W states each side received:
    # when the two start at different states, for W states after the later start one side may have
    # a residual the other does not have yet, so those states count as judged by one side only.
    window = params.consistency.window_steps if params.consistency is not None else 0
    later_start = max(min(rows), min(live.errors))
    settled = later_start + (window + 1) * config.monitor_config.period_ns if window and not same_start else 0
    largest, worst = 0.0, 0.0
    for stamp in union:
        mine, theirs = rows.get(stamp), live.errors.get(stamp)
        largest = max([largest] + [abs(v) for v in ((mine.raw, mine.smoothed) if mine is not None else ())]
                      + [abs(v) for v in (theirs or ())])
        if mine is None or theirs is None or stamp < settled:  # judged by one side only (or unsettled)
            if bound is not None:
                bound = (1.0 - alpha) * bound + alpha * 2.0 * largest
            elif stamp < settled:
                bound = 2.0 * largest  # a max() of the two terms can hide the EMA's start difference
            continue
        diff = abs(mine.smoothed - theirs[0])
        bound = diff if bound is None else (1.0 - alpha) * bound
        assert diff <= bound + atol + rtol * abs(theirs[0]), (
            f"smoothed score at step {mine.step}: replay {mine.smoothed!r}, live {theirs[0]!r}")
        worst = max(worst, diff)
    live_order = sorted(live.errors)
    n = min(len(live.anomaly_score), len(live_order))
    np.testing.assert_allclose(live.anomaly_score[:n], [live.errors[s][0] for s in live_order[:n]], rtol=rtol,
                               atol=atol, err_msg="/anomaly_score vs /monitor/errors of the live monitor")
    assert live.trip_step is not None and result.trip_step is not None
    steps_judged_live = {round(s / config.monitor_config.period_ns) for s in live.errors}
    window = range(live.trip_step - params.decision.persistence_steps + 1, live.trip_step + 1)
    if all(step in steps_judged_live for step in window):
        assert result.trip_step == live.trip_step
    else:
        assert result.trip_step <= live.trip_step
    return len(common), float(np.max(np.abs(raw_off - raw_on))), worst


def test_offline_predictions_from_bag_equal_the_live_scores(recorded, config) -> None:
    assert recorded.live.trip_step is not None, "the demo flight did not trip"
    result = replay.replay_offline(recorded, config, predictions_from_bag=True)
    count, raw, smoothed = check_agreement(result, recorded.live, config, RTOL, ATOL)
    print(f"predictions from the bag: {count} steps judged by both, max |diff| raw {raw:.3g}, smoothed "
          f"{smoothed:.3g}; trip step {result.trip_step} (live {recorded.live.trip_step})")


def test_offline_recomputed_predictions_equal_the_live_scores(recorded, config) -> None:
    result = replay.replay_offline(recorded, config)
    assert result.prediction_diff, "no recorded prediction to compare the recomputed ones with"
    differing = sum(d > 0 for d in result.prediction_diff.values())
    rtol, atol = (RTOL, ATOL) if differing == 0 else (LOOSE_RTOL, LOOSE_ATOL)
    count, raw, smoothed = check_agreement(result, recorded.live, config, rtol, atol)
    print(f"recomputed: {differing} of {len(result.prediction_diff)} bases differ from the bag's "
          f"(max {max(result.prediction_diff.values()):.3g}); {count} steps judged by both, max |diff| raw "
          f"{raw:.3g}, smoothed {smoothed:.3g}; trip step {result.trip_step}")


def test_cli_writes_the_scores_and_params_files_override(demo_bag, recorded, tmp_path) -> None:
    out = tmp_path / "scores.csv"
    run = subprocess.run(["replay", str(demo_bag), "--predictions-from-bag", "--out", str(out)], cwd=REPO,
                         capture_output=True, text=True, timeout=CLI_TIMEOUT_S)
    assert run.returncode == 0, run.stderr
    assert f"tripped at step {recorded.live.trip_step}" in run.stdout
    lines = out.read_text().splitlines()
    assert lines[0] == "step,stamp_s,smoothed_score,raw_score,level"
    first = lines[1].split(",")
    assert int(first[0]) == round(float(first[1]) * config_hz()) and first[4] in ("OK", "WARN", "ERROR")
    assert any(line.endswith(",ERROR") for line in lines[1:])
    # a --params-file on top of config/monitor.yaml, as the node takes it: the stop out of reach
    override = tmp_path / "high.yaml"
    override.write_text("monitor:\n  ros__parameters:\n    decision: {error_threshold: 1.0e+12}\n")
    high = replay.replay_offline(recorded, replay.load_replay_config([str(override)]), predictions_from_bag=True)
    assert high.trip_step is None and high.judged == len(lines) - 1


def config_hz() -> float:
    from wm_monitor.runtime.monitor import MonitorNodeConfig

    return MonitorNodeConfig().control_hz


def test_publish_into_a_live_monitor_trips_at_the_same_step(demo_bag, recorded, ros_env, tmp_path) -> None:
    from wm_monitor.tools.launching import start_node

    with start_node("monitor", params_files=[CONFIG / "monitor.yaml"], parameters={"use_sim_time": True},
                    env=ros_env, log_path=tmp_path / "monitor.log") as monitor:
        monitor.wait_for_log(r"monitoring \d+ variables", MONITOR_START_S)
        run = subprocess.run(["replay", str(demo_bag), "--publish", "--rate", str(PUBLISH_RATE)], cwd=REPO,
                             env={**os.environ, **ros_env}, capture_output=True, text=True, timeout=CLI_TIMEOUT_S)
        assert run.returncode == 0, run.stderr
        assert "/odom" in run.stdout and "/anomaly_score" not in run.stdout  # the monitor's outputs are left out
        match = monitor.wait_for_log(r"EMERGENCY STOP: .*tripped at step (\d+)", TRIP_LOG_S)
    assert int(match.group(1)) == recorded.live.trip_step


# ------------------------------------------------------------------------------- bad input
def small_bag(path: Path, topics: Dict[str, str], steps: int = 3) -> Path:
    """A bag with ``steps`` default messages (stamps on the 30 Hz grid) on each of ``topics``."""
    from rclpy.serialization import serialize_message

    from wm_monitor.ros import conversions as rc
    from wm_monitor.ros.mcap_writer import McapRecorder, message_class

    with McapRecorder(str(path)) as bag:
        for topic, datatype in topics.items():
            bag.add_topic(topic, datatype)
        for i in range(steps):
            stamp_ns = int(round(i * 1e9 / config_hz()))
            for topic, datatype in topics.items():
                msg = message_class(datatype)()
                msg.header.stamp = rc.stamp_from_nanoseconds(stamp_ns)
                bag.write(topic, serialize_message(msg), stamp_ns)
    return path


def test_a_missing_bag_exits_2_naming_it(built_workspace, tmp_path) -> None:
    missing = tmp_path / "nope.mcap"
    run = subprocess.run(["replay", str(missing)], cwd=REPO, capture_output=True, text=True, timeout=CLI_TIMEOUT_S)
    assert run.returncode == 2 and str(missing) in run.stderr and "Traceback" not in run.stderr


def test_bad_bags_exit_2_naming_what_is_missing(built_workspace, tmp_path, capsys) -> None:
    imu_only = small_bag(tmp_path / "imu.mcap", {"/imu": "sensor_msgs/msg/Imu"})
    assert replay.main([str(imu_only)]) == 2
    assert "no /odom" in capsys.readouterr().err
    state = small_bag(tmp_path / "state.mcap", {"/odom": "nav_msgs/msg/Odometry", "/imu": "sensor_msgs/msg/Imu"})
    assert replay.main([str(state)]) == 2
    assert "no /command" in capsys.readouterr().err
    assert replay.main([str(state), "--predictions-from-bag"]) == 2
    assert "no /world_model/prediction" in capsys.readouterr().err
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file")
    assert replay.main([str(garbage)]) == 2
    assert "not a readable" in capsys.readouterr().err
    bad_key = tmp_path / "bad.yaml"
    bad_key.write_text("monitor:\n  ros__parameters:\n    decision: {error_treshold: 3.0}\n")
    assert replay.main([str(state), "--predictions-from-bag", "--params-file", str(bad_key)]) == 2
    assert "error_treshold" in capsys.readouterr().err
