"""CommandArbiter: which command each bridge step flies (pure, no ROS)."""
import numpy as np
import pytest

from sim_bridge.stepping import BridgeConfig, CommandArbiter, TimeoutFallback, CommandOutcome

HOVER = np.array([0.0, 0.0, 0.0, 0.3])


def validate(command):
    c = np.asarray(command, dtype=np.float64)
    if not np.all(np.isfinite(c)):
        raise ValueError("command[0] (roll_rate): must be finite")
    if not 0.0 <= c[3] <= 1.0:
        raise ValueError("command[3] (thrust): must be in [0, 1]")
    return c


def arbiter(**cfg):
    return CommandArbiter(validate, HOVER, BridgeConfig(**cfg))


def test_lock_step_accepts_only_the_expected_stamp():
    a = arbiter()
    a.expect(100)
    assert a.submit(99, np.array([0, 0, 0, 0.5]), 0.0) is CommandOutcome.STALE
    assert a.submit(101, np.array([0, 0, 0, 0.5]), 0.0) is CommandOutcome.STALE
    assert a.submit(100, np.array([0, 0, 0, 0.6]), 0.0) is CommandOutcome.ACCEPTED
    assert a.submit(100, np.array([0, 0, 0, 0.7]), 0.0) is CommandOutcome.STALE  # first answer wins
    np.testing.assert_array_equal(a.consume(), [0, 0, 0, 0.6])
    assert a.expected_stamp is None
    assert (a.counters.received, a.counters.accepted, a.counters.stale) == (4, 1, 3)
    with pytest.raises(RuntimeError, match="no command"):
        a.consume()


def test_the_same_answer_again_is_a_duplicate_another_one_is_stale():
    """A re-sent first state is answered again: that copy (pending or already stepped on) is a
    duplicate, not a problem; a different command for the same stamp is still stale."""
    a = arbiter()
    a.expect(0)
    assert a.submit(0, np.array([0, 0, 0, 0.6]), 0.0) is CommandOutcome.ACCEPTED
    assert a.submit(0, np.array([0, 0, 0, 0.6]), 0.0) is CommandOutcome.DUPLICATE  # still pending
    a.consume()
    a.expect(100)
    assert a.submit(0, np.array([0, 0, 0, 0.6]), 0.0) is CommandOutcome.DUPLICATE  # after its step
    assert a.submit(0, np.array([0, 0, 0, 0.7]), 0.0) is CommandOutcome.STALE
    assert a.pending is None and a.expected_stamp == 100
    assert (a.counters.accepted, a.counters.duplicates, a.counters.stale) == (1, 2, 1)


def test_invalid_commands_are_rejected_with_the_reason():
    a = arbiter()
    a.expect(0)
    assert a.submit(0, np.array([np.nan, 0, 0, 0.5]), 0.0) is CommandOutcome.REJECTED
    assert "roll_rate" in a.last_error
    assert a.submit(0, None, 0.0, error="twist.linear.x unused") is CommandOutcome.REJECTED
    assert a.submit(0, np.array([0, 0, 0, 1.5]), 0.0) is CommandOutcome.REJECTED
    assert a.counters.rejected == 3 and a.pending is None
    assert a.submit(0, np.array([0, 0, 0, 0.5]), 0.0) is CommandOutcome.ACCEPTED


@pytest.mark.parametrize("fallback,expected", [("hover", HOVER), ("hold_last", [0.1, 0, 0, 0.5])])
def test_timeout_fallback(fallback, expected):
    a = arbiter(timeout_fallback=fallback)
    np.testing.assert_array_equal(a.fallback(), HOVER)  # nothing flown yet: hover either way
    a.expect(0)
    a.submit(0, np.array([0.1, 0, 0, 0.5]), 0.0)
    a.consume()
    np.testing.assert_array_equal(a.fallback(), expected)
    assert a.counters.timeouts == 2


def test_after_emergency_stop_everything_is_ignored():
    a = arbiter()
    a.expect(0)
    a.emergency_stop()
    assert a.submit(0, np.array([0, 0, 0, 0.5]), 0.0) is CommandOutcome.IGNORED
    assert a.submit(0, np.array([np.nan, 0, 0, 0.5]), 0.0) is CommandOutcome.IGNORED
    assert a.counters.ignored_after_stop == 2 and a.counters.rejected == 0


def test_real_time_uses_the_newest_fresh_command():
    a = arbiter(lock_step=False, command_timeout_s=0.5)
    np.testing.assert_array_equal(a.command_at(0.0), HOVER)
    assert a.counters.timeouts == 1
    assert a.submit(10, np.array([0, 0, 0, 0.4]), wall_time=1.0) is CommandOutcome.ACCEPTED
    assert a.submit(5, np.array([0, 0, 0, 0.9]), wall_time=1.1) is CommandOutcome.STALE
    np.testing.assert_array_equal(a.command_at(1.4), [0, 0, 0, 0.4])
    np.testing.assert_array_equal(a.command_at(1.6), HOVER)  # too old
    assert a.counters.timeouts == 2


@pytest.mark.parametrize("field,value,match", [
    ("timeout_fallback", "land", "timeout_fallback: must be one of hover, hold_last"),
    ("real_time_factor", 0.0, "real_time_factor"),
    ("max_steps", -1, "max_steps"),
    ("min_subscribers", -2, "min_subscribers"),
    ("lock_step", "yes", "lock_step"),
    ("command_timeout_s", float("nan"), "command_timeout_s"),
    ("first_state_resend_s", -1.0, "first_state_resend_s: must be a finite number >= 0"),
    ("first_state_resend_s", float("inf"), "first_state_resend_s"),
])
def test_config_errors_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        BridgeConfig(**{field: value})
    assert TimeoutFallback("hover") is TimeoutFallback.HOVER
