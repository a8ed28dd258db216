"""The course envelope: rotated / reversed squares, draws per seed, what lies outside, FlightEnv on it."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from wm_monitor.common.paths import REPO_ROOT
from wm_monitor.task.course import CourseConfig
from wm_monitor.task.course_envelope import CourseEnvelope, EnvelopeError, load_course_envelope

ENVELOPE = yaml.safe_load((REPO_ROOT / "config" / "course.yaml").read_text())["envelope"]


def test_the_default_course_keeps_its_corners():
    np.testing.assert_array_equal(CourseConfig().corners(),
                                  [[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.5, 0.5, 1.0], [-0.5, 0.5, 1.0]])


def test_heading_turns_the_square_counter_clockwise_and_clockwise_reverses_the_order():
    turned = CourseConfig(heading_deg=90.0).corners()
    np.testing.assert_allclose(turned[0], [0.5, -0.5, 1.0], atol=1e-12)  # (-0.5, -0.5) turned by +90 deg
    reverse = CourseConfig(clockwise=True).corners()
    np.testing.assert_array_equal(reverse[0], CourseConfig().corners()[0])  # the first corner stays first
    np.testing.assert_array_equal(reverse[1:], CourseConfig().corners()[:0:-1])
    # a 2 m square at 45 deg reaches 1.414 m from its centre: bounds are checked on the turned corners
    with pytest.raises(ValueError, match="corners' offset from the origin"):
        CourseConfig(side=2.0, heading_deg=45.0, bound_horizontal=1.5)


def test_draws_are_per_seed_inside_the_envelope_and_start_near_the_first_corner():
    env = load_course_envelope()
    draws = [env.sample(seed) for seed in range(300)]
    assert [c for c, _ in draws[:5]] == [env.sample(seed)[0] for seed in range(5)]  # reproducible
    for course, start in draws:
        assert env.outside(course) == []
        assert math.hypot(*(start[:2] - course.corners()[0][:2])) <= env.start_radius + 1e-12
        assert start[2] == course.altitude
    sides = np.array([c.side for c, _ in draws])
    assert sides.min() < 0.6 and sides.max() > 1.9  # spread over the range, not one course
    assert {c.clockwise for c, _ in draws} == {True, False}


def test_outside_names_what_is_unfamiliar():
    env = load_course_envelope()
    assert env.outside(CourseConfig()) == []  # the paper's course is inside
    assert env.outside(CourseConfig(altitude=2.5)) == ["altitude 2.5 m outside [0.5, 2]"]
    assert env.outside(CourseConfig(side=4.0, bound_horizontal=5.0)) == ["side 4 m outside [0.5, 2]"]
    assert env.outside(CourseConfig(origin=(1.0, 1.0)))[0].startswith("centre 1.41421 m from the origin")


@pytest.mark.parametrize("change, message", [
    ({"side": [2.0, 0.5]}, r"course.envelope.side: must be finite with 0 <= low <= high"),
    ({"directions": ["sideways"]}, r"course.envelope.directions"),
    ({"start_radius": -1.0}, r"course.envelope.start_radius: must be a finite number >= 0"),
    ({"sides": [0.5, 1.0]}, r"unknown key"),
    ({"altitude": [0.5, 3.5]}, r"side .* at altitude 3.5 m is not a valid course"),
])
def test_a_bad_envelope_names_the_key(change, message):
    with pytest.raises(EnvelopeError, match=message):
        CourseEnvelope.from_dict({**ENVELOPE, **change}, CourseConfig())


def test_a_missing_key_is_named():
    data = dict(ENVELOPE)
    del data["centre_radius"]
    with pytest.raises(EnvelopeError, match=r"missing key\(s\) \['centre_radius'\]"):
        CourseEnvelope.from_dict(data, CourseConfig())


def test_flight_env_flies_the_drawn_course_from_the_drawn_start():
    from wm_monitor.task.flight_env import FlightEnv

    envelope = load_course_envelope()
    env = FlightEnv(course_envelope=envelope, episode_seconds=1.0)
    try:
        for seed in (7, 8):
            course, start = envelope.sample(seed)
            env.reset(seed=seed)
            assert env.course.config == course
            np.testing.assert_allclose(env.state.position, start, atol=1e-6)
            np.testing.assert_allclose(env.course.current_waypoint, course.corners()[0])
    finally:
        env.close()
    plain = FlightEnv(episode_seconds=1.0)
    try:
        plain.reset(seed=7)
        assert plain.course.config == CourseConfig()
        np.testing.assert_allclose(plain.state.position, [0.0, 0.0, 1.0], atol=1e-6)
    finally:
        plain.close()


def test_a_suite_with_course_envelope_flies_every_flight_on_its_seeds_course(tmp_path):
    from wm_monitor.evaluation.detection_suite import load_suite
    from wm_monitor.evaluation.headless_flight import WorkerSetup, _Worker

    doc = yaml.safe_load((REPO_ROOT / "config" / "detection_suite_quick.yaml").read_text())
    doc["suite"].pop("course_envelope", None)
    path = tmp_path / "suite.yaml"
    path.write_text(yaml.safe_dump(doc))
    assert not load_suite(path).settings.course_envelope  # off unless the suite says so
    for shipped in ("detection_suite.yaml", "detection_suite_long.yaml", "detection_suite_quick.yaml"):
        assert load_suite(REPO_ROOT / "config" / shipped).settings.course_envelope, shipped  # envelope models
    envelope = load_course_envelope()
    for drawn in (True, False):
        worker = object.__new__(_Worker)  # the worker's env without loading a model
        worker.setup, worker.envs = WorkerSetup(model="", monitored_groups=(), course_envelope=drawn), {}
        try:
            env = worker.env(1.0)
            env.reset(seed=11)
            assert env.course.config == (envelope.sample(11)[0] if drawn else CourseConfig())
        finally:
            worker.close()


@pytest.mark.parametrize("kind", ["altitude", "side"])
def test_outside_courses_keep_the_draws_but_leave_the_envelope(kind):
    from wm_monitor.task.course_envelope import OUTSIDE_ABOVE_M, OUTSIDE_SIDE_FACTOR, outside_envelope

    envelope = load_course_envelope()
    beyond = outside_envelope(envelope, kind)
    for seed in range(20):
        inside, _ = envelope.sample(seed)
        course, start = beyond.sample(seed)
        why = envelope.outside(course)
        assert len(why) == 1 and why[0].startswith(kind)
        assert (course.heading_deg, course.clockwise, course.origin) == (inside.heading_deg, inside.clockwise,
                                                                         inside.origin)
        if kind == "altitude":
            assert course.altitude == pytest.approx(envelope.altitude[1] + OUTSIDE_ABOVE_M) and start[2] == course.altitude
        else:
            assert course.side == pytest.approx(envelope.side[1] * OUTSIDE_SIDE_FACTOR)
            corners = course.corners()[:, :2] - np.asarray(course.origin)
            assert np.abs(corners).max() + course.reach_radius < course.bound_horizontal
    with pytest.raises(ValueError, match="outside kind"):
        outside_envelope(envelope, "heading")


def test_a_headless_flight_on_the_envelope_flies_its_seeds_course(tmp_path):
    """The node runtimes of a headless flight get the course the reset drew (their waypoints are the
    observation's), not the previous flight's."""
    from headless_helpers import hovering_checkpoint
    from wm_monitor.agent.agent import load_agent
    from wm_monitor.evaluation.headless_flight import DetectorBank, fly, monitored_variables
    from wm_monitor.task.flight_env import FlightEnv

    agent = load_agent(hovering_checkpoint(tmp_path / "hover.pt"))
    idx, names = monitored_variables(agent.layout, ("position", "velocity"))
    envelope = load_course_envelope()
    env = FlightEnv(course_envelope=envelope, episode_seconds=0.5)
    try:
        for seed in (21, 22):
            bank = DetectorBank(idx, names, agent.layout.slice("attitude").start, agent_names=agent.layout.names)
            rec = fly(agent, env, seed, bank)
            course, _ = envelope.sample(seed)
            np.testing.assert_allclose(rec.obs[0, agent.layout.slice("waypoint_1")], course.corners()[0], atol=1e-5)
    finally:
        env.close()
