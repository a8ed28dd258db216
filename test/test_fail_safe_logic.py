"""Never fail open, the pure rules (no DDS): the monitor's stale trip (``Decision``,
``MonitorRuntime``), its latch file, and the bridge's watchdog and command-loss guard
(``sim_bridge.failsafe``). The same rules through DDS: test_fail_safe.py."""
from __future__ import annotations

import os
from typing import Optional

import numpy as np
import pytest

from sim_bridge.failsafe import CommandLossGuard, MonitorWatchdog
from sim_bridge.stepping import BridgeConfig, CommandArbiter
from wm_monitor.monitor.error_tracker import Decision, DecisionConfig, MonitorState
from wm_monitor.monitor.latch_file import LatchRecord, clear_latch, read_latch, write_latch
from wm_monitor.monitor.params import monitor_params_from_dict
from wm_monitor.runtime.monitor import MonitorNodeConfig, MonitorRuntime
from wm_monitor.task.sensed_state import ImuReading, OdometryReading

HZ = 30.0
DT = 1.0 / HZ
STALE_TRIP_S = 0.5
GRAVITY = 9.81
N = 16
WARMUP = 4


# ---------------------------------------------------------------------- Decision: stale trip
def decision(**kw) -> Decision:
    return Decision(DecisionConfig(1.0, 2.0, persistence_steps=3, stale_trip_s=STALE_TRIP_S, **kw))


def stale_steps(d: Decision, first: int, count: int):
    """``count`` unjudged states after step ``first``; returns the last verdict."""
    v = None
    for k in range(first + 1, first + 1 + count):
        v = d.update(None, now=k * DT, step=k, stale_why="no prediction covers the state")
    return v


@pytest.mark.parametrize("count,trips", [(14, False), (15, False), (16, True)])
def test_stale_for_longer_than_stale_trip_s_after_a_judged_state_trips(count, trips):
    d = decision()
    d.update(0.1, now=0.0, step=0)  # judged: warm-up over
    v = stale_steps(d, 0, count)
    assert v.tripped is trips and d.tripped is trips
    if trips:  # the 16th unjudged state is 16/30 = 0.533 s after the last judged one
        assert v.state is MonitorState.ERROR and v.trip_step == 16 and v.trip_time == pytest.approx(16 * DT)
        assert v.reason == d.trip_reason == "stale: no prediction covers the state for 0.533 s (limit 0.5 s)"
    else:
        assert v.state is MonitorState.STALE and d.trip_reason == ""


def test_warm_up_does_not_count_and_a_judged_state_restarts_the_stale_clock():
    d = decision()
    assert not stale_steps(d, -1, 100).tripped  # 3.3 s unjudged, but nothing was ever judged: warm-up
    d.update(0.1, now=100 * DT, step=100)
    stale_steps(d, 100, 15)
    d.update(0.1, now=116 * DT, step=116)  # judged again: the clock restarts
    assert not stale_steps(d, 116, 15).tripped
    assert stale_steps(d, 131, 1).tripped


def test_trip_stale_poll_path_and_reset_keeps_the_stale_clock_past_warm_up():
    d = decision()
    assert d.trip_stale("no state", now=10.0) is None  # warm-up: nothing to measure from
    d.update(0.1, now=1.0, step=30)
    assert d.trip_stale("no state", now=1.5) is None
    v = d.trip_stale("no state", now=1.6, step=30)
    assert v.tripped and v.reason == "stale: no state for 0.6 s (limit 0.5 s)" and d.poll(99.0).tripped
    d.reset(stale_since=2.0)  # a reset after the warm-up: the stale clock runs from the reset
    assert not d.tripped and d.trip_stale("x", now=2.5) is None and d.trip_stale("x", now=2.51) is not None
    d.reset()
    assert d.trip_stale("x", now=1e6) is None  # a plain reset (new flight) is warm-up again


def test_external_trip_and_config_validation():
    d = decision()
    v = d.trip("restored: earlier trip", now=3.0, step=90)
    assert v.state is MonitorState.ERROR and v.reason == "restored: earlier trip" and v.trip_step == 90
    assert d.update(0.0, now=3.1, step=91).state is MonitorState.ERROR  # latched
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="stale_trip_s"):
            DecisionConfig(1.0, 2.0, stale_trip_s=bad)


# ---------------------------------------------------------------------- MonitorRuntime
def runtime(latch_file: str = "") -> MonitorRuntime:
    params = monitor_params_from_dict({
        "horizon": N, "monitored_groups": ["position", "velocity", "acceleration", "angular_velocity"],
        "score": {"warmup_steps": WARMUP, "max_prediction_age": 2},
        "decision": {"warn_threshold": 1.0, "error_threshold": 2.0, "stale_trip_s": STALE_TRIP_S}})
    return MonitorRuntime(params, MonitorNodeConfig(control_hz=HZ, gravity=GRAVITY, latch_file=latch_file))


ODOM = OdometryReading(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3))
IMU = ImuReading(np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.array([0.0, 0.0, GRAVITY]))


def stamp(step: int) -> int:
    return int(round(step * 1e9 / HZ))


def feed(rt: MonitorRuntime, step: int, predict: bool, now_s: Optional[float] = None):
    """State ``step`` (hovering, exactly as predicted), then the prediction of base ``step``."""
    result = rt.add_state(stamp(step), ODOM, IMU, wall_s=step * DT, now_s=step * DT if now_s is None else now_s)
    if predict:
        rt.add_prediction(stamp(step), np.tile(obs_of(rt), (N, 1)), None)
    return result


def obs_of(rt: MonitorRuntime) -> np.ndarray:
    from wm_monitor.task.sensed_state import sensed_state
    return rt.layout.build(sensed_state(ODOM, IMU, GRAVITY, 0.0), None, None)


def test_runtime_trips_stale_when_the_world_model_dies_and_says_why():
    rt = runtime()
    for k in range(30):  # warm-up (4), then judged against exact predictions: OK
        r = feed(rt, k, predict=True)
    assert r.verdict.state is MonitorState.OK and not rt.tripped
    # The world model dies after predicting base 29: states 30, 31 are still covered (age <= 2).
    results = [feed(rt, k, predict=False) for k in range(30, 48)]
    stops = [r.stop for r in results]
    # Last judged: state 31; 16 unjudged states later (step 47 = 0.533 s) the stop trips, once.
    assert stops.index(True) == 47 - 30 and stops.count(True) == 1
    trip = results[47 - 30]
    assert trip.verdict.state is MonitorState.ERROR and trip.verdict.trip_step == 47
    assert rt.trip_reason.startswith("stale: no prediction covers the state (newest prediction: step 29) "
                                     "for 0.533 s (limit 0.5 s); tripped at step 47")
    assert dict(rt.report(rt.poll(47 * DT, 47 * DT)))["trip_reason"] == rt.trip_reason
    assert any(e.kind == "trip" and "EMERGENCY STOP: stale" in e.text for e in trip.logs)


def test_runtime_poll_path_trips_when_no_state_arrives_on_the_node_clock():
    rt = runtime()
    for k in range(10):
        feed(rt, k, predict=True, now_s=k * DT)
    last = 9 * DT
    v, stop, _ = rt.poll_stop(last + STALE_TRIP_S, wall_s=0.0)  # exactly the limit: not yet
    assert stop is None and not v.tripped
    v, stop, logs = rt.poll_stop(last + STALE_TRIP_S + 0.01, wall_s=0.0)
    assert stop is True and v.tripped and rt.trip_reason.startswith("stale: no state for 0.51 s of node-clock time")
    assert rt.poll_stop(last + 5.0, 0.0)[1] is None  # published once


def test_a_frozen_sim_says_no_state_by_wall_time_even_after_an_unjudged_last_state():
    """The sim freezes (SIGSTOP: no state, and /clock, i.e. the node clock, stands still) just after
    a state that no prediction covered (a late world model). /diagnostics must say that no state
    comes, not that a prediction was missing; and it must not trip while the node clock stands
    (a frozen sim is a frozen vehicle). Found by test_fail_safe's frozen bridge."""
    rt = runtime()
    for k in range(10):
        feed(rt, k, predict=True)
    results = [feed(rt, k, predict=False) for k in range(10, 13)]  # P_9 covers 10, 11 (age <= 2), not 12
    assert results[-1].verdict.state is MonitorState.STALE
    assert results[-1].verdict.reason.startswith("no prediction covers the state")
    frozen = 12 * DT
    wall_limit = MonitorNodeConfig().wall_state_timeout_s
    assert rt.poll(frozen, wall_s=frozen + wall_limit).reason.startswith("no prediction covers")  # not yet
    v, stop, _ = rt.poll_stop(frozen, wall_s=frozen + wall_limit + 0.2)
    assert v.state is MonitorState.STALE and v.reason == f"no state for 1.200 s of wall time (limit {wall_limit:g} s)"
    assert stop is None and not v.tripped and not rt.tripped
    assert rt.poll_stop(frozen + STALE_TRIP_S + 0.01, wall_s=frozen + 5.0)[1] is True  # once the clock runs on


def test_runtime_poll_path_waits_for_warm_up_and_headless_callers_never_poll_trip():
    rt = runtime()
    feed(rt, 0, predict=True)  # in the warm-up: nothing judged yet
    assert rt.poll_stop(100.0, 0.0)[1] is None
    headless = runtime()
    for k in range(10):
        headless.add_state(stamp(k), ODOM, IMU, wall_s=0.0)  # no node clock given
        headless.add_prediction(stamp(k), np.tile(obs_of(headless), (N, 1)), None)
    assert headless.poll_stop(100.0, 0.0)[1] is None


# ---------------------------------------------------------------------- latch file
def test_latch_file_round_trip_is_atomic_and_cleared(tmp_path):
    path = str(tmp_path / "latch.yaml")
    assert read_latch(path) == LatchRecord(False)  # first start: no file, not tripped
    write_latch(path, LatchRecord(True, "stale: x", 47, 1.5666))
    assert read_latch(path) == LatchRecord(True, "stale: x", 47, 1.5666)
    assert sorted(os.listdir(tmp_path)) == ["latch.yaml"]  # no temporary file left behind
    clear_latch(path)
    assert read_latch(path) == LatchRecord(False)


@pytest.mark.parametrize("content,problem", [
    ("tripped: [unclosed", "not YAML"),
    ("just a string", "not a mapping"),
    ("schema_version: 1\ntripped: maybe\n", "tripped must be true or false"),
    ("tripped: false\n", "schema_version None"),
    ("", "not a mapping"),
])
def test_a_corrupt_latch_file_reads_as_tripped(tmp_path, content, problem):
    path = tmp_path / "latch.yaml"
    path.write_text(content)
    record = read_latch(str(path))
    assert record.tripped and problem in record.problem and "assumed tripped" in record.reason


def test_an_unreadable_latch_file_reads_as_tripped(tmp_path):
    folder = tmp_path / "latch.yaml"
    folder.mkdir()  # a directory where the file should be: cannot be read (works as root too)
    record = read_latch(str(folder))
    assert record.tripped and "cannot read" in record.problem


def test_runtime_persists_the_trip_restores_it_and_reset_clears_it(tmp_path):
    path = str(tmp_path / "latch.yaml")
    rt = runtime(path)
    assert not rt.tripped and read_latch(path) == LatchRecord(False)  # created at start-up
    for k in range(30):
        feed(rt, k, predict=True)
    for k in range(30, 48):
        feed(rt, k, predict=False)
    assert rt.tripped
    on_disk = read_latch(path)
    assert on_disk.tripped and on_disk.trip_step == 47 and on_disk.reason == rt.trip_reason
    again = runtime(path)  # a restart
    assert again.tripped and again.trip_reason.startswith(f"restored from {path}: stale:")
    assert again.poll(0.0, 0.0).state is MonitorState.ERROR
    assert any(e.level == "error" and "restored" in e.text for e in again.startup_events)
    was, message = again.reset(0.0)
    assert was and f"cleared {path}" in message and read_latch(path) == LatchRecord(False)
    assert not runtime(path).tripped


def test_runtime_comes_back_tripped_from_a_corrupt_file_and_refuses_an_unwritable_one(tmp_path):
    path = tmp_path / "latch.yaml"
    path.write_text("\x00garbage: [")
    rt = runtime(str(path))
    assert rt.tripped and "unusable" in rt.trip_reason
    assert any("EMERGENCY STOP restored" in e.text for e in rt.startup_events)
    with pytest.raises(ValueError, match="parameter latch_file: cannot write"):
        runtime(str(tmp_path / "no_such_folder" / "latch.yaml"))


# ---------------------------------------------------------------------- bridge: monitor watchdog
def test_watchdog_lands_when_the_heartbeat_lags_more_than_the_timeout():
    w = MonitorWatchdog(0.5)
    assert not w.ready and w.check(0.0, airborne=True) == "monitor watchdog: no heartbeat from the monitor at all"
    w.heartbeat(0.0, now_s=0.0)  # the start-up "ready"
    assert w.ready
    w.heartbeat(10 * DT, now_s=10 * DT)
    assert w.check(25 * DT, airborne=True) is None  # lag 15 steps = 0.5 s: allowed
    reason = w.check(26 * DT, airborne=True)  # 0.533 s
    assert reason == ("monitor watchdog: no heartbeat for 0.533 s of sim time (newest stamp 0.333 s, "
                      "limit 0.5 s)")
    assert w.check(26 * DT, airborne=False) is None  # on the ground: nothing to land


def test_watchdog_gate_and_no_credit_for_future_stamps():
    w = MonitorWatchdog(0.5)
    assert not w.may_advance(DT)  # not armed
    w.heartbeat(1e9, now_s=0.0)  # a monitor on another clock: alive now, not in the future
    assert w.newest_s == 0.0 and w.future_stamps == 1
    assert w.may_advance(15 * DT) and not w.may_advance(16 * DT)
    w.heartbeat(0.2, now_s=1.0)
    w.heartbeat(0.1, now_s=1.0)  # older than the newest: no step back
    assert w.newest_s == 0.2 and w.lag(1.0) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="monitor_timeout_s"):
        MonitorWatchdog(0.0)


# ---------------------------------------------------------------------- bridge: command loss
def test_command_loss_lands_after_command_loss_land_s_of_consecutive_fallback():
    g = CommandLossGuard(1.0, DT)
    assert all(g.step(True, airborne=True) is None for _ in range(29))  # 29 steps = 0.967 s
    assert g.step(False, airborne=True) is None and g.fallback_steps == 0  # a command got through
    assert all(g.step(True, airborne=True) is None for _ in range(29))
    assert g.step(True, airborne=True) == ("command loss: 30 consecutive fallback steps (1.000 s of sim time, "
                                           "limit 1 s)")
    ground = CommandLossGuard(1.0, DT)
    assert all(ground.step(True, airborne=False) is None for _ in range(100))


def test_arbiter_says_which_steps_flew_the_fallback():
    hover = np.array([0.0, 0.0, 0.0, 0.5])
    a = CommandArbiter(lambda c: np.asarray(c, float), hover, BridgeConfig(lock_step=True))
    a.fallback()
    assert a.last_was_fallback
    a.expect(5)
    a.submit(5, np.zeros(4), 0.0)
    a.consume()
    assert not a.last_was_fallback
    rt = CommandArbiter(lambda c: np.asarray(c, float), hover, BridgeConfig(lock_step=False, command_timeout_s=0.5))
    rt.submit(1, np.zeros(4), wall_time=0.0)
    rt.command_at(0.4)
    assert not rt.last_was_fallback
    rt.command_at(0.6)
    assert rt.last_was_fallback


def test_bridge_config_fail_safe_parameters():
    cfg = BridgeConfig()
    assert cfg.require_monitor is True and cfg.monitor_timeout_s == 0.5 and cfg.command_loss_land_s == 1.0
    with pytest.raises(ValueError, match="require_monitor"):
        BridgeConfig(require_monitor="yes")
    for name in ("monitor_timeout_s", "command_loss_land_s"):
        with pytest.raises(ValueError, match=name):
            BridgeConfig(**{name: 0.0})
