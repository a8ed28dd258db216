"""Square course: corners, reward by hand-made positions, corner order, termination, config."""
import math

import numpy as np
import pytest

from wm_monitor.task.course import (
    CourseConfig,
    SquareCourse,
    TerminationReason,
    load_course_config,
)

LEVEL = (0.0, 0.0, 0.0, 1.0)


def test_corners_in_counter_clockwise_order_at_altitude():
    corners = CourseConfig(side=1.0, altitude=1.0, origin=(2.0, -1.0)).corners()
    expected = [[1.5, -1.5, 1.0], [2.5, -1.5, 1.0], [2.5, -0.5, 1.0], [1.5, -0.5, 1.0]]
    np.testing.assert_allclose(corners, expected)


def test_approach_reward_is_scaled_decrease_in_distance():
    cfg = CourseConfig(approach_weight=10.0, reach_bonus=5.0)
    course = SquareCourse(cfg)
    corner0 = cfg.corners()[0]  # (-0.5, -0.5, 1)
    course.reset(corner0 + [1.0, 0.0, 0.0])  # 1 m east of corner 0
    assert course.update(corner0 + [0.6, 0.0, 0.0]) == pytest.approx(10.0 * 0.4)
    # Moving away costs reward symmetrically.
    assert course.update(corner0 + [0.7, 0.0, 0.0]) == pytest.approx(-10.0 * 0.1)
    assert course.corners_reached == 0


def test_reaching_gives_bonus_and_advances_without_switch_penalty():
    cfg = CourseConfig(approach_weight=10.0, reach_bonus=5.0, reach_radius=0.2)
    course = SquareCourse(cfg)
    c = cfg.corners()
    course.reset(c[0] + [0.5, 0.0, 0.0])
    reward = course.update(c[0] + [0.15, 0.0, 0.0])  # inside 0.2 m
    assert reward == pytest.approx(10.0 * 0.35 + 5.0)
    assert course.corners_reached == 1
    np.testing.assert_allclose(course.current_waypoint, c[1])
    np.testing.assert_allclose(course.next_waypoint, c[2])
    # Distance reference is now corner 1: staying put gives zero, not a jump penalty.
    assert course.update(c[0] + [0.15, 0.0, 0.0]) == pytest.approx(0.0)


def test_just_outside_radius_is_not_reached():
    course = SquareCourse(CourseConfig(reach_radius=0.2))
    c = course.corners
    course.reset(c[0] + [0.0, 0.0, 0.5])
    course.update(c[0] + [0.0, 0.0, 0.2001])
    assert course.corners_reached == 0 and course.target_index == 0


def test_corners_only_count_in_order():
    course = SquareCourse()
    c = course.corners
    course.reset([0.0, 0.0, 1.0])
    # Visiting corner 2 and 1 before corner 0 counts nothing.
    course.update(c[2])
    course.update(c[1])
    assert course.corners_reached == 0
    for i in (0, 1, 2):
        course.update(c[i])
    assert course.corners_reached == 3 and not course.completed_square
    course.update(c[1])  # back-tracking does not count
    assert course.corners_reached == 3
    course.update(c[3])
    assert course.completed_square and course.laps == 1
    np.testing.assert_allclose(course.current_waypoint, c[0])  # continuous: first corner again
    for i in (0, 1, 2, 3):
        course.update(c[i])
    assert course.laps == 2 and course.corners_reached == 8


def test_reset_clears_progress():
    course = SquareCourse()
    course.reset([0.0, 0.0, 1.0])
    course.update(course.corners[0])
    course.reset([0.0, 0.0, 1.0])
    assert course.corners_reached == 0 and course.target_index == 0
    assert course.distance == pytest.approx(math.sqrt(0.5))


def test_update_rejects_non_finite_and_unreset():
    course = SquareCourse()
    with pytest.raises(RuntimeError, match="before reset"):
        course.update([0.0, 0.0, 1.0])
    course.reset([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="position"):
        course.update([0.0, float("nan"), 1.0])


def test_termination_reasons():
    course = SquareCourse(CourseConfig(bound_horizontal=2.0, min_altitude=0.15, max_altitude=3.0, max_tilt=1.0))
    assert course.termination([0.0, 0.0, 1.0], LEVEL) is None
    assert course.termination([0.0, 0.0, 1.0], LEVEL, collided=True) is TerminationReason.CRASH
    assert course.termination([0.0, 0.0, 0.1], LEVEL) is TerminationReason.CRASH
    # an emergency landing goes below min_altitude on purpose: only a collision is a crash then
    assert course.termination([0.0, 0.0, 0.1], LEVEL, landing=True) is None
    assert course.termination([0.0, 0.0, 0.1], LEVEL, collided=True, landing=True) is TerminationReason.CRASH
    assert course.termination([2.1, 0.0, 0.1], LEVEL, landing=True) is TerminationReason.OUT_OF_BOUNDS
    assert course.termination([2.1, 0.0, 1.0], LEVEL) is TerminationReason.OUT_OF_BOUNDS
    assert course.termination([0.0, -2.1, 1.0], LEVEL) is TerminationReason.OUT_OF_BOUNDS
    assert course.termination([0.0, 0.0, 3.1], LEVEL) is TerminationReason.OUT_OF_BOUNDS
    # Roll of 1.1 rad about x: quaternion (sin(a/2), 0, 0, cos(a/2)).
    tilted = (math.sin(0.55), 0.0, 0.0, math.cos(0.55))
    assert course.termination([0.0, 0.0, 1.0], tilted) is TerminationReason.EXCESSIVE_TILT
    slight = (0.0, math.sin(0.45), 0.0, math.cos(0.45))
    assert course.termination([0.0, 0.0, 1.0], slight) is None


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"side": 0.0}, "side"),
        ({"reach_radius": -0.1}, "reach_radius"),
        ({"altitude": float("nan")}, "altitude"),
        ({"origin": (0.0, 0.0, 0.0)}, "origin"),
        ({"altitude": 0.1}, "min_altitude < altitude"),
        ({"reach_radius": 0.6}, "reach_radius"),
        ({"bound_horizontal": 0.6}, "bound_horizontal"),
        ({"reach_bonus": -1.0}, "reach_bonus"),
    ],
)
def test_config_rejects_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CourseConfig(**kwargs)


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match="reach_raduis"):
        CourseConfig.from_dict({"reach_raduis": 0.2})
    cfg = CourseConfig(side=2.0, reach_radius=0.3)
    assert CourseConfig.from_dict(cfg.to_dict()) == cfg


def test_yaml_matches_dataclass_defaults():
    assert load_course_config() == CourseConfig()
