"""Headless flights: shapes, the node timeline (a prediction made at t is compared with x_{t+i}),
batched vs in-loop imagination, the e-stop landing, fault ground truth, parallel workers."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from headless_helpers import hovering_checkpoint
from sim_bridge.faults import FaultSchedule
from sim_bridge.quadcopter import SimConfig
from wm_monitor.agent.agent import load_agent
from wm_monitor.monitor.baselines import LinearDynamicsModel
from wm_monitor.monitor.error_tracker import DecisionConfig, TrackerConfig
from wm_monitor.task.course import CourseConfig
from wm_monitor.task.flight_env import FlightEnv
from wm_monitor.evaluation.headless_flight import (ATTITUDE, EARLY, LINEAR, ONE_STEP, PAPER, DetectorBank, FlightJob,
                                        WorkerSetup, fly, monitored_group_columns, monitored_variables,
                                        run_flights)

GROUPS = ("position", "velocity", "acceleration", "angular_velocity")
SECONDS = 2.0
PUSH = [{"type": "push", "start": 1.0, "duration": 0.1, "delta_v": [0.8, 0.6, 0.0]}]
TC = TrackerConfig(warmup_steps=4)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return hovering_checkpoint(tmp_path_factory.mktemp("ckpt") / "hover.pt")


@pytest.fixture(scope="module")
def agent(ckpt):
    return load_agent(ckpt)


@pytest.fixture(scope="module")
def env():
    e = FlightEnv(episode_seconds=SECONDS)
    yield e
    e.close()


def _bank(agent, **kw):
    idx, names = monitored_variables(agent.layout, GROUPS)
    return DetectorBank(idx, names, agent.layout.slice("attitude").start, kw.pop("tracker_config", TC),
                        agent_names=agent.layout.names, **kw)


@pytest.fixture(scope="module")
def flight(agent, env):
    return fly(agent, env, 3, _bank(agent), faults=PUSH)


def test_monitored_variables_follow_the_layout(agent):
    idx, names = monitored_variables(agent.layout, GROUPS)
    assert list(idx) == list(agent.layout.monitored_indices)
    assert names == agent.layout.monitored_names
    cols = monitored_group_columns(agent.layout, GROUPS)
    assert cols["position"] == [0, 1, 2] and cols["angular_velocity"] == [9, 10, 11]


def test_shapes(flight, agent):
    T1 = int(round(SECONDS * 30)) + 1
    n, d, m = 16, agent.obs_dim, 12
    assert flight.termination_reason is None and flight.steps == T1
    assert flight.time.shape == (T1,) and flight.obs.shape == (T1, d)
    assert flight.actions.shape == (T1, 4) and np.isnan(flight.actions[-1]).all()
    assert np.isfinite(flight.actions[:-1]).all()
    assert np.isnan(flight.rewards[0]) and np.isfinite(flight.rewards[1:]).all()
    assert flight.predictions.shape == (T1, n, d) and flight.reward_predictions.shape == (T1, n)
    assert np.isnan(flight.predictions[-1]).all() and np.isfinite(flight.predictions[:-1]).all()
    assert flight.abs_errors.shape == (T1, n, m)
    for name in (EARLY, ONE_STEP, PAPER, ATTITUDE):
        assert flight.scores[name].shape == (T1,)
    assert LINEAR not in flight.scores  # no model given
    np.testing.assert_allclose(np.diff(flight.time), 1 / 30, atol=1e-9)


def test_prediction_at_t_is_compared_with_x_t_plus_i(flight, agent):
    idx, _ = monitored_variables(agent.layout, GROUPS)
    n = 16
    T1 = flight.steps
    for s in range(T1):
        for i in range(1, n + 1):
            got = flight.abs_errors[s, i - 1]
            if s - i < 0:
                assert np.isnan(got).all()
            else:
                want = np.abs(flight.predictions[s - i, i - 1, idx] - flight.obs[s, idx])
                np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # paper eq. 1 of base b: mean over i = 1..n and the monitored variables of |x̂_{b+i} - x_{b+i}|
    for b in range(T1 - n):
        e = np.abs(flight.predictions[b, :, idx].T - flight.obs[b + 1:b + n + 1][:, idx]).mean()
        assert flight.obs_error[b] == pytest.approx(e, rel=1e-5)
        assert flight.horizon_steps_used[b] == n
    # eq. 2 pairs the prediction with the reward received on reaching x_{b+i}
    b = 5
    r = np.abs(flight.reward_predictions[b] - flight.rewards[b + 1:b + n + 1]).mean()
    assert flight.reward_error[b] == pytest.approx(r, rel=1e-5)
    # the warm-up (states 0..3) is not judged; every later state is
    assert np.isnan(flight.early_smoothed[:4]).all() and np.isfinite(flight.early_smoothed[4:]).all()


def test_fault_truth_is_the_schedule_of_each_step(flight):
    # state s is produced by the step over [(s-1)/30, s/30); the push acts over [1.0, 1.1) (half-open)
    assert np.flatnonzero(flight.fault_active).tolist() == [31, 32, 33]
    assert not FaultSchedule.from_config(PUSH).active(flight.time[0])


def test_batched_imagination_equals_the_in_loop_one(agent, env, flight):
    never = DecisionConfig(1e12, 1e12)
    online = fly(agent, env, 3, _bank(agent), faults=PUSH, after_trip="land", decision_config=never)
    assert online.trip_step is None and online.steps == flight.steps
    np.testing.assert_allclose(online.predictions, flight.predictions, atol=1e-4)
    for name, trace in flight.scores.items():
        np.testing.assert_allclose(online.scores[name], trace, rtol=1e-4, atol=1e-5, equal_nan=True)


def test_batched_equals_in_loop_with_an_actor_reading_the_observation(tmp_path):
    agent = load_agent(hovering_checkpoint(tmp_path / "obs.pt", seed=1, actor_obs_input=True))
    env = FlightEnv(episode_seconds=1.0)
    try:
        batched = fly(agent, env, 5, _bank(agent), faults=PUSH)
        online = fly(agent, env, 5, _bank(agent), faults=PUSH, after_trip="land",
                     decision_config=DecisionConfig(1e12, 1e12))
    finally:
        env.close()
    np.testing.assert_allclose(online.predictions, batched.predictions, atol=1e-4)
    np.testing.assert_allclose(online.scores[EARLY], batched.scores[EARLY], rtol=1e-4, equal_nan=True)


def test_land_mode_trips_then_lands(agent):
    env = FlightEnv(episode_seconds=8.0)
    try:
        eager = DecisionConfig(-1e9, -1e9, persistence_steps=3)  # any judged state is "over"
        rec = fly(agent, env, 4, _bank(agent), after_trip="land", decision_config=eager)
    finally:
        env.close()
    # warm-up states 0..3, then 3 judged states over the threshold (4, 5, 6): trips at state 6
    assert rec.trip_step == 6 and rec.trip_time == pytest.approx(6 / 30)
    # A real landing: the sim touched down (motors off) and the flight ended there, not on a
    # termination. A touchdown faster than landing_max_touchdown_speed is a collision, which the
    # course turns into "crash"; below the course's min_altitude is no crash while landing.
    assert rec.landed
    assert rec.termination_reason is None
    assert rec.steps < 8 * 30 + 1 and np.isnan(rec.actions[-1]).all()  # stopped at touchdown, early
    # on the ground: far below min_altitude (0.15 m), where a flight cut off before touchdown stops
    assert rec.obs[-1, 2] < 0.5 * CourseConfig().min_altitude
    # the way down at the setpoint's descent rate: the last airborne state's speed is gentle
    vel = agent.layout.slice("velocity")
    touchdown_speed = np.linalg.norm(rec.obs[-2, vel])
    assert touchdown_speed < 2 * SimConfig().landing_descent_rate < SimConfig().landing_max_touchdown_speed
    assert np.all(np.diff(rec.obs[rec.trip_step + 40:-1, 2]) < 0)  # after the 1-s hold: going down


def test_decision_in_continue_mode_records_the_trip_and_flies_on(agent, env):
    eager = DecisionConfig(-1e9, -1e9, persistence_steps=3)
    bank = _bank(agent)
    rec = fly(agent, env, 4, bank, decision_config=eager)
    assert rec.trip_step == 6 and rec.steps == int(SECONDS * 30) + 1 and not rec.landed
    # the benchmark's attribution (blame on the recorded per-variable scores of the tripping state) is
    # the group the monitor runtime blamed, i.e. what the node's /diagnostics say
    from wm_monitor.monitor.attribution import blame

    runtime = bank.early.runtime
    assert runtime.blamed is not None and rec.per_variable_evidence.shape == (rec.steps, len(runtime.names))
    offline = blame(rec.per_variable_evidence[rec.trip_step], runtime.layout.monitored_group_columns)
    assert offline.group == runtime.blamed.group and offline.score == pytest.approx(runtime.blamed.score, rel=1e-6)


def test_bank_validation(agent):
    with pytest.raises(ValueError, match="linear"):
        _bank(agent, detectors=(EARLY, LINEAR))
    with pytest.raises(ValueError, match="unknown"):
        _bank(agent, detectors=(EARLY, "kalman"))
    with pytest.raises(ValueError, match="normalisers"):
        _bank(agent, normalisers={PAPER: None})
    with pytest.raises(ValueError, match="after_trip"):
        fly(agent, None, 0, _bank(agent), after_trip="hover")
    with pytest.raises(ValueError, match="decision_config"):
        fly(agent, None, 0, _bank(agent), after_trip="land")


def test_linear_baseline_is_fed_the_same_steps(agent, env, flight):
    model = LinearDynamicsModel.fit([(flight.obs, flight.actions[:-1])])
    rec = fly(agent, env, 3, _bank(agent, linear_model=model), faults=PUSH)
    assert rec.scores[LINEAR].shape == (rec.steps,)
    lin = rec.detector_abs_errors[LINEAR]
    idx, _ = monitored_variables(agent.layout, GROUPS)
    s, i = 20, 3  # linear rollout from x_{s-i} holding a_{s-i}, compared with x_s
    pred = model.rollout(rec.obs[s - i], rec.actions[s - i], 16)[i - 1, idx]
    np.testing.assert_allclose(lin[s, i - 1], np.abs(pred - rec.obs[s, idx]), rtol=1e-5, atol=1e-6)


def _reduce(record, job, worker):
    return {"seed": job.seed, "score": record.scores[EARLY], "obs": record.obs}


def test_two_workers_give_the_same_flights_as_one(ckpt):
    setup = WorkerSetup(model=str(ckpt), monitored_groups=GROUPS, tracker_config=dataclasses.replace(TC))
    jobs = [FlightJob("a", 0, 11, None, 1.0), FlightJob("b", 0, 12, tuple(PUSH), 1.2)]
    one = run_flights(setup, jobs, _reduce, workers=1)
    two = run_flights(setup, jobs, _reduce, workers=2)
    for a, b in zip(one, two):
        assert a["seed"] == b["seed"]
        np.testing.assert_array_equal(a["obs"], b["obs"])
        np.testing.assert_allclose(a["score"], b["score"], rtol=1e-6, equal_nan=True)


def test_a_baselines_stop_can_land_the_vehicle_and_its_trip_matches_the_offline_decision(agent, env):
    from wm_monitor.evaluation.detection_benchmark import alarm_trace

    eager = DecisionConfig(-1e9, -1e9, persistence_steps=3)
    bank = _bank(agent)
    # continue mode: the one-step baseline's decision over its recorded scores, as the benchmark's alarm_trace
    rec = fly(agent, env, 4, bank, decision_config=eager, stop_on=ONE_STEP)
    trips = np.flatnonzero(alarm_trace(rec.scores[ONE_STEP], rec.time, eager))
    assert rec.trip_step == trips[0] and rec.trip_time == pytest.approx(rec.time[trips[0]])
    assert not bank.early.runtime.tripped  # ours only recorded (no thresholds given to it)
    landing_env = FlightEnv(episode_seconds=8.0)
    try:
        landed = fly(agent, landing_env, 4, _bank(agent), after_trip="land", decision_config=eager, stop_on=ONE_STEP)
    finally:
        landing_env.close()
    assert landed.landed and landed.termination_reason is None and landed.trip_step == rec.trip_step
    with pytest.raises(ValueError, match="stop_on"):
        fly(agent, env, 4, _bank(agent, detectors=(EARLY,)), decision_config=eager, stop_on=ONE_STEP)


def test_a_fault_after_a_corner_starts_its_delay_from_the_corner(agent):
    from wm_monitor.evaluation.detection_suite import scenario_jobs, suite_from_dict

    # the square moved so that its first corner is where the hovering agent starts: reached at once
    env = FlightEnv(course_config=CourseConfig(origin=(0.5, 0.5)), episode_seconds=6.0)
    try:
        plain = fly(agent, env, 5, _bank(agent))
        assert env.course.corners_reached == 1
        wind = [{"type": "wind", "start": 0.5, "duration": 0.5, "force": [0.05, 0.0, 0.0]}]
        rec = fly(agent, env, 5, _bank(agent), faults=wind, after_corner=1)
        never = fly(agent, env, 5, _bank(agent), faults=wind, after_corner=99)
    finally:
        env.close()
    onset = int(np.flatnonzero(rec.fault_active)[0])
    (start,) = [f["start"] for f in rec.faults]
    assert 0.5 <= start <= 0.5 + 1.0 and rec.time[onset] == pytest.approx(start + 1 / 30, abs=1e-6)
    assert not never.fault_active.any() and never.faults == []
    np.testing.assert_array_equal(never.obs, plain.obs)  # never armed: the nominal flight, bit for bit
    doc = {"calibration": {"seed_base": 1000, "flights": 1, "holdout_seed_base": 2000},
           "scenarios": [{"name": "turn", "episodes": 1, "seed_base": 10, "episode_seconds": 5.0, "start": 0.2,
                          "start_after_corner": 2, "fault": {"type": "wind", "force": [0.1, 0, 0]}}]}
    suite = suite_from_dict(doc)
    (job,) = scenario_jobs(suite.scenarios)
    assert job.after_corner == 2 and suite.fault_types == ["wind_turn"]
    with pytest.raises(ValueError, match="after_corner"):
        fly(agent, FlightEnv(episode_seconds=1.0), 5, _bank(agent), faults=wind, after_corner=-1)
