"""MonitorRuntime without DDS (and without rclpy): the monitor node's per-step logic on constructed
flights with known answers. The node-level tests (test_monitor_node.py) check the same through DDS."""
from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from wm_monitor.monitor.params import monitor_params_from_dict
from wm_monitor.runtime.monitor import MonitorNodeConfig, MonitorRuntime
from wm_monitor.task.observation import ObservationLayout
from wm_monitor.task.sensed_state import ImuReading, OdometryReading

REPO = Path(__file__).resolve().parents[1]
N = 16
WARMUP = 4
PERSISTENCE = 3
ERROR = 0.5
CFG = MonitorNodeConfig()
PARAMS = {
    "horizon": N, "monitored_groups": ["position", "velocity", "acceleration", "angular_velocity"],
    "score.ema_alpha": 1.0, "score.combine": "mean", "score.min_predictions": 1, "score.warmup_steps": WARMUP,
    "decision.warn_threshold": 0.3, "decision.error_threshold": ERROR,
    "decision.persistence_steps": PERSISTENCE, "decision.latch": True,
}
NAMES = ObservationLayout(groups=("position", "velocity", "acceleration", "angular_velocity"),
                          monitored=("position", "velocity", "acceleration", "angular_velocity")).monitored_names


def stamp(step: int) -> int:
    return int(round(step * 1e9 / CFG.control_hz))


def readings(step: int, offset: float = 0.0):
    """Level flight along x at 1 m/s (+ ``offset`` on the position): known monitored values."""
    t = step / CFG.control_hz
    q = np.array([0.0, 0.0, 0.0, 1.0])
    odom = OdometryReading(position=np.array([t + offset, 0.0, 1.0]), orientation=q,
                           body_velocity=np.array([1.0, 0.0, 0.0]), angular_velocity=np.zeros(3))
    imu = ImuReading(orientation=q, angular_velocity=np.zeros(3), specific_force=np.array([0.0, 0.0, CFG.gravity]))
    return odom, imu


def monitored(step: int) -> np.ndarray:
    """What the monitor rebuilds from ``readings(step)``: position, velocity, acceleration (0), rates."""
    return np.concatenate([[step / CFG.control_hz, 0.0, 1.0], [1.0, 0.0, 0.0], np.zeros(3), np.zeros(3)])


def exact_prediction(base: int) -> np.ndarray:
    return np.array([monitored(base + i) for i in range(1, N + 1)])


def runtime(**overrides) -> MonitorRuntime:
    return MonitorRuntime(monitor_params_from_dict({**PARAMS, **overrides}), CFG)


DEVIATION = 12.0  # on position.x, one of the 12 variables: the mean (identity-normalised) error is 1 > ERROR


def fly(rt: MonitorRuntime, steps, offset_from=None, offset: float = DEVIATION, reward: bool = True):
    results = []
    for k in steps:
        odom, imu = readings(k, offset if offset_from is not None and k >= offset_from else 0.0)
        assert rt.add_imu(stamp(k), imu, wall_s=0.0) is None, "half a state is not judged"
        res = rt.add_odometry(stamp(k), odom, wall_s=0.0)
        results.append(res)
        rt.add_prediction(stamp(k), exact_prediction(k), np.full(N, 0.5))
        if reward:
            rt.add_reward(stamp(k), 0.5)
    return results


def test_exact_predictions_score_zero_and_every_state_after_the_warm_up_is_judged():
    rt = runtime()
    results = fly(rt, range(40))
    assert [r.step for r in results] == list(range(40))
    judged = [r.step for r in results if r.score is not None]
    assert judged == list(range(WARMUP, 40)), "states 0 .. WARMUP - 1 (from the flight's first) are the warm-up"
    assert max(r.score for r in results if r.score is not None) < 1e-6, "zero up to the float32 observation"
    assert all(r.stop is None for r in results) and not rt.tripped
    rows = rt.flush_rows()
    assert [r.base_step for r in rows] == list(range(0, 40 - N)), "eq. 1 of base t once state t + n arrived"
    assert all(r.obs_error < 1e-6 and r.reward_error == 0.0 and r.steps_used == N for r in rows)
    assert rt.counters.scores_published == 40 - WARMUP


def test_a_deviation_trips_once_after_the_persistence_steps():
    rt = runtime()
    results = fly(rt, range(30), offset_from=20)
    stops = [r for r in results if r.stop is not None]
    # EMA weight 1: every state from 20 on is over ERROR; the 3rd consecutive one (22) trips
    assert [(r.step, r.stop) for r in stops] == [(22, True)]
    assert rt.tripped and rt.counters.trips == 1 and "tripped at step 22" in rt.trip_reason
    assert results[-1].verdict.state.name == "ERROR"
    # the offset is on position.x only: position is blamed, on the trip reason and on /diagnostics
    assert rt.blamed is not None and rt.blamed.group == "position"
    assert "largest error: position" in rt.trip_reason
    assert dict(rt.report(results[-1].verdict))["blamed_group"] == "position"
    was, message = rt.reset(now_s=1.0)
    assert was and "step 22" in message and not rt.tripped and rt.blamed is None


def test_accumulated_evidence_trips_on_a_small_persistent_deviation_the_ema_lets_pass():
    """An offset of 3 on position.x alone: the mean over 12 variables is 0.25, under ERROR 0.5, so
    the EMA never trips; per-variable CUSUMs (allowance 0.1) add 2.9 per state on position.x, whose
    mean over the variables passes 0.5 at the 3rd state, and the trip blames the accumulated group."""
    ema = runtime()
    assert not any(r.stop for r in fly(ema, range(60), offset_from=20, offset=3.0)) and not ema.tripped
    cusum = runtime(**{"score.accumulate": "cusum", "score.cusum_allowance": 0.1})
    results = fly(cusum, range(60), offset_from=20, offset=3.0)
    assert max(r.score for r in results[:20] if r.score is not None) == 0.0  # exact predictions add nothing
    stops = [r.step for r in results if r.stop]
    # states 20, 21, 22 carry 0.242, 0.483, 0.725: 22 is the first above 0.5, the trip needs 3 in a row
    assert stops == [24] and cusum.blamed is not None and cusum.blamed.group == "position"
    np.testing.assert_allclose(results[22].score, 3 * 2.9 / 12, rtol=1e-6)


def test_a_prediction_before_its_state_is_held_and_pairing_works_in_either_order():
    rt = runtime()
    for k in range(10):
        odom, imu = readings(k)
        rt.add_prediction(stamp(k), exact_prediction(k), None)   # before its base state: held
        first, second = (rt.add_odometry, rt.add_imu) if k % 2 else (rt.add_imu, rt.add_odometry)
        assert first(stamp(k), odom if first == rt.add_odometry else imu, 0.0) is None
        res = second(stamp(k), imu if second == rt.add_imu else odom, 0.0)
    assert res.step == 9 and res.update.n_predictions == 9, "every earlier prediction covered state 9"
    assert rt.counters.held_predictions_dropped == 0 and rt.tracker.counters.late_predictions == 0


def test_bad_stamps_and_states_are_counted_and_never_judged():
    rt = runtime()
    odom, imu = readings(1)
    off_grid = stamp(1) + int(0.4e9 / CFG.control_hz)  # 0.4 periods off the grid
    res = rt.add_state(off_grid, odom, imu, 0.0)
    assert res.step is None and rt.counters.off_grid_stamps == 1 and "off the 30 Hz step grid" in res.logs[0].text
    nan_odom = OdometryReading(odom.position * np.nan, odom.orientation, odom.body_velocity, odom.angular_velocity)
    res = rt.add_state(stamp(2), nan_odom, imu, 0.0)
    assert res.step is None and rt.counters.invalid_states == 1
    assert res.verdict.state.name == "STALE" and "invalid states" in res.verdict.reason, "cannot judge: STALE"
    assert "position" in res.logs[0].text


def test_a_stream_at_ten_times_the_control_rate_is_judged_on_its_on_grid_states_only():
    """A 300 Hz sender stamps every 1/300 s. The states 0.1 / 0.2 periods before a grid point arrive
    first: judging one of them as that step would compare it with a prediction made for a moment
    6.7 ms later (a wrong score, not a STALE one). Only the on-grid states are judged; the others
    are counted as off the grid (benchmarks/bench_monitor_load.py, mode offgrid)."""
    rt = runtime()
    results = []
    for j in range(40 * 10):
        k, sub = divmod(j, 10)
        odom, imu = readings(j / 10)  # the state at j / 300 s
        ns = int(round(j * 1e9 / (10 * CFG.control_hz)))
        rt.add_imu(ns, imu, wall_s=0.0)
        res = rt.add_odometry(ns, odom, wall_s=0.0)
        if res is not None and res.score is not None:
            results.append((res.step, res.stamp_ns, res.score))
        if sub == 0:
            rt.add_prediction(stamp(k), exact_prediction(k), None)
    assert [s for s, _, _ in results] == list(range(WARMUP, 40)), "every step judged once"
    assert all(ns == stamp(s) for s, ns, _ in results), "each on its own on-grid state"
    assert max(score for _, _, score in results) < 1e-6, "against exact predictions: zero, as at 30 Hz"
    assert rt.counters.off_grid_stamps == 40 * 9 and not rt.tripped


def test_a_restarted_flight_resets_the_trackers_but_not_the_latched_stop():
    rt = runtime()
    fly(rt, range(30), offset_from=20)
    assert rt.tripped
    results = fly(rt, range(5))
    assert rt.counters.new_flights == 1 and rt.tripped, "the latched stop stays until reset"
    assert results[0].verdict.state.name == "ERROR"


def test_poll_is_stale_without_states_and_on_a_stopped_wall_clock():
    rt = runtime(**{"decision.state_timeout_s": 0.2})
    assert rt.poll(now_s=0.0, wall_s=0.0).state.name == "STALE", "no state yet"
    fly(rt, range(10))
    t = 9 / CFG.control_hz
    assert rt.poll(now_s=t + 0.1, wall_s=0.5).state.name == "OK"
    assert rt.poll(now_s=t + 0.3, wall_s=0.5).state.name == "STALE", "node clock: no state for 0.3 s"
    assert rt.poll(now_s=t, wall_s=CFG.wall_state_timeout_s + 0.1).state.name == "STALE", "wall clock"


def test_the_runtime_imports_and_runs_with_rclpy_unavailable():
    script = textwrap.dedent(f"""
        import sys
        sys.modules["rclpy"] = None  # any import of rclpy now raises ImportError
        sys.path.insert(0, {str(REPO / 'test')!r})
        import test_monitor_runtime as t
        rt = t.runtime()
        results = t.fly(rt, range(30), offset_from=20)
        assert any(r.stop for r in results) and rt.tripped
        assert not any(m == "rclpy" or m.startswith("rclpy.") for m in sys.modules if sys.modules[m] is not None)
        print("ok", rt.counters.scores_published)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == ["ok", str(30 - WARMUP)]


@pytest.mark.parametrize("bad", [{"control_hz": 60.0}])
def test_a_calibration_at_another_rate_is_refused(bad):
    from wm_monitor.monitor.params import load_monitor_params

    params = load_monitor_params(str(REPO / "config" / "monitor.yaml"))
    with pytest.raises(ValueError, match="calibration.control_hz"):
        MonitorRuntime(params, MonitorNodeConfig(**bad))
    assert math.isclose(params.calibration.control_hz, CFG.control_hz)


def test_a_state_that_overtook_the_prediction_before_it_waits_for_it():
    """Live, state s and P_{s-1} come from two processes: s may arrive first. It waits (briefly) and
    is judged once P_{s-1} is in, with it; if the next state or the wait's end comes first, it is
    judged without it (counted)."""
    rt = runtime(**{"score.max_prediction_age": 1, "score.min_predictions": 1})
    for k in range(WARMUP + 2):  # in order: state k, then P_k
        assert rt.add_state(stamp(k), *readings(k), 0.0).step == k
        rt.add_prediction(stamp(k), exact_prediction(k), None)
    s = WARMUP + 2
    rt.add_state(stamp(s), *readings(s), 0.0)
    rt.add_prediction(stamp(s), exact_prediction(s), None)
    # State s+2 overtakes P_{s+1}... first s+1 overtakes nothing (P_s is in): judged at once.
    assert rt.add_state(stamp(s + 1), *readings(s + 1), 0.0).score == pytest.approx(0.0, abs=1e-6)
    waited = rt.add_state(stamp(s + 2), *readings(s + 2), 1.0)  # P_{s+1} not in yet: it waits
    assert waited.step is None and waited.score is None and rt.take_released() == []
    rt.add_prediction(stamp(s + 1), exact_prediction(s + 1), None)
    (judged,) = rt.take_released()
    assert judged.step == s + 2 and judged.update.n_predictions == 1 and judged.score == pytest.approx(0.0, abs=1e-6)
    assert rt.counters.deferred_states == 1 and rt.counters.deferred_unmet == 0
    # P_{s+2} never comes; state s+3 waits, then s+4 arrives: s+3 is judged (without: STALE) first.
    rt.add_state(stamp(s + 3), *readings(s + 3), 2.0)
    assert rt.take_released() == []
    rt.add_prediction(stamp(s + 3), exact_prediction(s + 3), None)  # (s+3's own prediction)
    (unmet,) = rt.take_released() or (None,)
    assert unmet is None, "P_{s+3} is not the prediction s+3 waits for"
    nxt = rt.add_state(stamp(s + 4), *readings(s + 4), 2.01)
    (unmet,) = rt.take_released()
    assert unmet.step == s + 3 and unmet.score is None and unmet.verdict.state.name == "STALE"
    assert nxt.step == s + 4 and nxt.score == pytest.approx(0.0, abs=1e-6), "P_{s+3} covers s+4"
    assert rt.counters.deferred_unmet == 1
    # The wait runs out at a poll: judged without it.
    rt.add_state(stamp(s + 6), *readings(s + 6), 3.0)  # P_{s+5} missing... s+5 lost too: no wait
    assert rt.take_released() == [] and rt.counters.deferred_states == 2
    rt.add_prediction(stamp(s + 6), exact_prediction(s + 6), None)
    rt.add_state(stamp(s + 8), *readings(s + 8), 4.0)
    assert rt.counters.deferred_states == 2, "P_{s+6} is in and s+7 missing: nothing to wait for"
    rt.add_prediction(stamp(s + 8), exact_prediction(s + 8), None)
    assert rt.add_state(stamp(s + 9), *readings(s + 9), 5.0).step == s + 9
    assert rt.add_state(stamp(s + 10), *readings(s + 10), 6.0).step is None, "P_{s+9} not in: waits"
    rt.poll_stop(6.0, 6.0 + 0.5 * CFG.prediction_wait_s)
    assert rt.take_released() == [], "still within prediction_wait_s"
    rt.poll_stop(6.0, 6.0 + 1.5 * CFG.prediction_wait_s)
    (late,) = rt.take_released()
    assert late.step == s + 10 and late.score is None and rt.counters.deferred_unmet == 2


def _calibrated_for(model: str) -> MonitorRuntime:
    import dataclasses

    from wm_monitor.monitor.params import load_monitor_params

    params = load_monitor_params(str(REPO / "config" / "monitor.yaml"))
    params = dataclasses.replace(params, calibration=dataclasses.replace(params.calibration, model=model))
    return MonitorRuntime(params, CFG)


def test_a_world_model_running_another_model_than_the_calibrated_one_trips_the_stop():
    rtm = _calibrated_for("2026-12-16T08:00:00Z@abc")
    assert rtm.check_model("2026-12-16T08:00:00Z@abc", 1.0)[0].level == "info"
    assert not rtm.poll_stop(1.0, 1.0)[0].tripped
    assert rtm.check_model("2026-12-12T14:55:16Z@3d7b", 2.0) == ()
    verdict, stop, logs = rtm.poll_stop(2.0, 2.0)
    assert verdict.tripped and stop is True
    assert "model mismatch: the world model runs 2026-12-12T14:55:16Z@3d7b, the calibration is for " \
           "2026-12-16T08:00:00Z@abc" in rtm.trip_reason
    values = dict(rtm.report(verdict))
    assert values["calibrated_model"] == "2026-12-16T08:00:00Z@abc"
    assert values["world_model_model"] == "2026-12-12T14:55:16Z@3d7b"
    # a reset does not make another model's predictions judgeable: the stop comes back at once
    was, message = rtm.reset(3.0)
    assert was and "tripped again" in message
    assert rtm.poll_stop(3.0, 3.0)[1] is True


def test_a_calibration_that_names_no_model_is_not_checked_and_says_so():
    rtm = _calibrated_for("")
    (event,) = rtm.check_model("2026-12-12T14:55:16Z@3d7b", 1.0)
    assert event.level == "warning" and "does not name its model: not checked" in event.text
    assert not rtm.poll_stop(1.0, 1.0)[0].tripped


def test_calibrate_records_the_model_and_the_file_round_trips_it(tmp_path):
    from wm_monitor.monitor.params import Calibration, load_monitor_params

    params = load_monitor_params(str(REPO / "config" / "monitor.yaml"))
    import dataclasses
    import shutil

    path = tmp_path / "monitor.yaml"
    shutil.copy(REPO / "config" / "monitor.yaml", path)
    dataclasses.replace(params.calibration, model="2026-12-16T08:00:00Z@abc").save(str(path))
    assert Calibration.load(str(path)).model == "2026-12-16T08:00:00Z@abc"
    assert load_monitor_params(str(path)).calibration.model == "2026-12-16T08:00:00Z@abc"


def test_blame_names_the_group_with_the_largest_mean_normalised_score():
    from wm_monitor.monitor.attribution import blame

    cols = {"position": [0, 1, 2], "velocity": [3, 4, 5]}
    # one large velocity error against three moderate position ones: means 2.0 vs 1.5
    assert blame(np.array([2.0, 2.0, 2.0, 4.5, 0.0, 0.0]), cols).group == "position"
    got = blame(np.array([1.0, 1.0, 1.0, 6.0, np.nan, 0.0]), cols)  # NaN ignored: (6 + 0) / 2 = 3
    assert (got.group, got.score) == ("velocity", 3.0)
    assert blame(np.full(6, np.nan), cols) is None
