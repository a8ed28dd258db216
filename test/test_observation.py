"""Observation layout sizes / slices / names / round trip / bad dicts; action scaling round trip."""
from types import SimpleNamespace

import numpy as np
import pytest

from wm_monitor.task.course import SquareCourse
from wm_monitor.task.observation import ActionScaling, LayoutError, ObservationLayout, SCHEMA_VERSION


def _state(**over):
    fields = dict(
        position=np.array([0.1, 0.2, 1.0]),
        linear_velocity=np.array([0.3, -0.4, 0.05]),
        linear_acceleration=np.array([1.0, 2.0, -3.0]),
        angular_velocity=np.array([0.01, 0.02, 0.03]),
        orientation=np.array([0.0, 0.0, 0.0, 1.0]),
    )
    fields.update(over)
    return SimpleNamespace(**fields)


def test_default_layout_sizes_and_slices():
    layout = ObservationLayout()
    assert layout.size == 26
    expected = {
        "position": slice(0, 3),
        "velocity": slice(3, 6),
        "acceleration": slice(6, 9),
        "angular_velocity": slice(9, 12),
        "attitude": slice(12, 16),
        "last_action": slice(16, 20),
        "waypoint_1": slice(20, 23),
        "waypoint_2": slice(23, 26),
    }
    assert layout.slices == expected
    assert len(layout.names) == 26 and len(set(layout.names)) == 26
    assert layout.names[0] == "position.x" and layout.names[15] == "attitude.w"
    assert layout.names[19] == "last_action.thrust"
    np.testing.assert_array_equal(layout.monitored_indices, np.arange(12))
    assert layout.monitored_names[-1] == "angular_velocity.z"
    assert layout.index("velocity.z") == 5


def test_build_places_every_group():
    layout = ObservationLayout()
    course = SquareCourse()
    course.reset([0.0, 0.0, 1.0])
    state = _state()
    action = np.array([0.1, -0.2, 0.3, -0.4])
    obs = layout.build(state, action, course)
    assert obs.dtype == np.float32 and obs.shape == (26,)
    parts = layout.split(obs)
    np.testing.assert_allclose(parts["position"], state.position, rtol=1e-6)
    np.testing.assert_allclose(parts["velocity"], state.linear_velocity, rtol=1e-6)
    np.testing.assert_allclose(parts["acceleration"], state.linear_acceleration, rtol=1e-6)
    np.testing.assert_allclose(parts["angular_velocity"], state.angular_velocity, rtol=1e-6)
    np.testing.assert_allclose(parts["attitude"], state.orientation)
    np.testing.assert_allclose(parts["last_action"], action, rtol=1e-6)
    np.testing.assert_allclose(parts["waypoint_1"], course.corners[0])
    np.testing.assert_allclose(parts["waypoint_2"], course.corners[1])


def test_build_rejects_non_finite_naming_the_group():
    layout = ObservationLayout()
    course = SquareCourse()
    course.reset([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="velocity"):
        layout.build(_state(linear_velocity=np.array([0.0, np.inf, 0.0])), np.zeros(4), course)
    with pytest.raises(ValueError, match="last_action"):
        layout.build(_state(), np.array([0.0, np.nan, 0.0, 0.0]), course)
    with pytest.raises(ValueError, match="last_action"):
        layout.build(_state(), np.zeros(3), course)


def test_round_trip_and_custom_layout():
    layout = ObservationLayout()
    assert ObservationLayout.from_dict(layout.to_dict()) == layout
    small = ObservationLayout(groups=("velocity", "position"), monitored=("position",))
    back = ObservationLayout.from_dict(small.to_dict())
    assert back == small and back.size == 6
    np.testing.assert_array_equal(back.monitored_indices, [3, 4, 5])


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.pop("monitored"), "missing key"),
        (lambda d: d.update(extra=1), "unknown key"),
        (lambda d: d.update(schema_version=SCHEMA_VERSION + 1), "schema_version"),
        (lambda d: d["groups"].__setitem__(0, {"name": "positon", "size": 3}), "positon"),
        (lambda d: d["groups"].__setitem__(1, {"name": "velocity", "size": 4}), "velocity"),
        (lambda d: d["groups"].__setitem__(1, {"name": "position", "size": 3}), "duplicate"),
        (lambda d: d.update(monitored=["wind"]), "wind"),
        (lambda d: d["names"].reverse(), "names"),
        (lambda d: d.update(groups="position"), "groups"),
    ],
)
def test_from_dict_names_what_is_wrong(mutate, message):
    data = ObservationLayout().to_dict()
    mutate(data)
    with pytest.raises(LayoutError, match=message):
        ObservationLayout.from_dict(data)


def test_action_scaling_round_trip_and_mapping():
    scaling = ActionScaling(max_body_rate=(2.0, 2.0, 1.0))
    rng = np.random.default_rng(0)
    for action in rng.uniform(-1.0, 1.0, size=(50, 4)):
        np.testing.assert_allclose(scaling.to_action(scaling.to_command(action)), action, atol=1e-12)
    np.testing.assert_allclose(scaling.to_command([1.0, -1.0, 0.5, -1.0]), [2.0, -2.0, 0.5, 0.0])
    np.testing.assert_allclose(scaling.to_command([0.0, 0.0, 0.0, 0.0])[3], 0.5)
    np.testing.assert_allclose(scaling.to_command([0.0, 0.0, 0.0, 1.0])[3], 1.0)
    assert ActionScaling.from_dict(scaling.to_dict()) == scaling


def test_action_scaling_rejects_bad_input():
    scaling = ActionScaling()
    with pytest.raises(ValueError, match="action"):
        scaling.to_command([0.0, 0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match=r"\[1\]"):
        scaling.to_command([0.0, 1.5, 0.0, 0.0])
    with pytest.raises(ValueError, match="command"):
        scaling.to_action([0.0, 0.0, 0.0, 2.0])
    with pytest.raises(ValueError, match="max_body_rate"):
        ActionScaling(max_body_rate=0.0)
    with pytest.raises(ValueError, match="thrust"):
        ActionScaling(thrust_min=0.8, thrust_max=0.2)
    with pytest.raises(ValueError, match="unknown"):
        ActionScaling.from_dict({"max_rate": 1.0})
    # Tiny rounding beyond the range is clipped, not rejected.
    assert ActionScaling().to_command([0.0, 0.0, 0.0, 1.0 + 1e-9])[3] == pytest.approx(1.0)


# ---------------------------------------------------------------- generic layouts (other environments)
from wm_monitor.task.observation import vector_layout  # noqa: E402


def test_vector_layout_places_any_groups_and_round_trips():
    layout = vector_layout({"orientations": 14, "height": 1, "velocity": 9}, ("height", "velocity"))
    assert layout.generic and layout.size == 24
    assert layout.slices == {"orientations": slice(0, 14), "height": slice(14, 15), "velocity": slice(15, 24)}
    assert layout.names[14] == "height.0" and layout.names[-1] == "velocity.8"
    np.testing.assert_array_equal(layout.monitored_indices, np.arange(14, 24))
    assert layout.monitored_group_columns == {"height": [0], "velocity": list(range(1, 10))}
    data = layout.to_dict()
    assert data["generic"] is True and data["groups"][1] == {"name": "height", "size": 1}
    assert ObservationLayout.from_dict(data) == layout
    assert ObservationLayout.from_dict(data) != vector_layout({"orientations": 14, "height": 1, "velocity": 9},
                                                              ("velocity",))


def test_quadcopter_layout_serialises_exactly_as_before_generic_layouts():
    data = ObservationLayout().to_dict()
    assert set(data) == {"schema_version", "groups", "monitored", "names"}
    # a generic layout with the quadcopter's group names is still a different layout
    generic = vector_layout({g: ObservationLayout().group_size(g) for g in ObservationLayout().groups},
                            ObservationLayout().monitored)
    assert generic != ObservationLayout() and generic.size == 26
    assert ObservationLayout.from_dict(generic.to_dict()) == generic


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: vector_layout({}, ()), "non-empty"),
        (lambda: vector_layout({"a": 0}, ()), "size"),
        (lambda: vector_layout({"a": 2.5}, ()), "size"),
        (lambda: vector_layout({"a.b": 2}, ()), "'.'"),
        (lambda: vector_layout({"a": 2}, ("b",)), "'b'"),
        (lambda: vector_layout({"a": 2}, "a"), "string"),
        (lambda: ObservationLayout(groups=("a", "b"), sizes=(2,)), "one int size"),
    ],
)
def test_vector_layout_names_what_is_wrong(build, message):
    with pytest.raises(LayoutError, match=message):
        build()


def test_generic_layout_from_dict_and_build_name_what_is_wrong():
    data = vector_layout({"a": 2}, ("a",)).to_dict()
    data["generic"] = "yes"
    with pytest.raises(LayoutError, match="generic"):
        ObservationLayout.from_dict(data)
    data = vector_layout({"a": 2}, ("a",)).to_dict()
    data.pop("generic")  # read as the quadcopter's groups: 'a' is not one
    with pytest.raises(LayoutError, match="unknown group 'a'"):
        ObservationLayout.from_dict(data)
    with pytest.raises(ValueError, match="generic"):
        vector_layout({"a": 2}, ("a",)).build(_state(), np.zeros(4), None)


# ---------------------------------------------------------------- the per-step fast paths
def test_finite_vector_fast_test_falls_back_to_the_exact_one():
    """The one-dot-product test must neither pass a NaN / inf nor refuse huge finite values whose
    squares overflow (those fall through to the element test)."""
    from wm_monitor.task.observation import finite_vector

    huge = [1e200, -1e200, 3.0]
    assert finite_vector(huge, 3, "v").tolist() == huge
    for bad, index in (([0.0, np.nan, 1.0], 1), ([np.inf, 0.0, 1e200], 0), ([1.0, 2.0, -np.inf], 2)):
        with pytest.raises(ValueError, match=rf"v has non-finite element\(s\) at index \[{index}\]"):
            finite_vector(bad, 3, "v")


def test_to_command_clips_within_tolerance_as_np_clip_and_names_what_is_outside():
    scaling = ActionScaling(tolerance=1e-3)
    a = np.array([1.0005, -1.0005, 0.25, -0.999])
    expected = np.clip(a, -1.0, 1.0)
    cmd = scaling.to_command(a)
    assert cmd[:3].tolist() == (expected[:3] * np.asarray(scaling.max_body_rate)).tolist()
    assert cmd[3] == scaling.thrust_min + (expected[3] + 1.0) / 2.0 * (scaling.thrust_max - scaling.thrust_min)
    with pytest.raises(ValueError, match=r"action element\(s\) \[1, 3\] outside"):
        scaling.to_command([0.0, 1.01, 0.0, -1.2])


def test_layout_geometry_is_computed_once_and_not_shared_or_mutable():
    layout = ObservationLayout()
    slices = layout.slices
    slices["position"] = slice(0, 0)  # a caller's copy
    assert layout.slice("position") == slice(0, 3) and layout.size == 26
    assert sum(s.stop - s.start for s in layout.slices.values()) == layout.size


def test_every_known_group_has_a_source_to_build_it_from():
    from wm_monitor.task.observation import _SOURCES, KNOWN_GROUPS

    assert set(_SOURCES) == set(KNOWN_GROUPS)
