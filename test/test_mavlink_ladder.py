"""The e-stop ladder (pure): LAND first, ACK wait and retry, escalation only when configured, latched."""
import pytest

from wm_monitor.mavlink.ladder import LAND, TERMINATE, EstopLadder, LadderConfig, Rung
from wm_monitor.mavlink.link import mavlink

ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
CFG = LadderConfig(ack_timeout_s=0.5, max_attempts=3, descent_timeout_s=3.0, descent_min_drop_m=0.2,
                   retry_period_s=1.0)


def sends(ladder, t0, t1, dt=0.1):
    """Poll from t0 to t1; the commands sent, with their times."""
    out = []
    for i in range(int(round((t1 - t0) / dt)) + 1):
        t = round(t0 + i * dt, 6)
        request = ladder.poll(t).send
        if request is not None:
            out.append((t, request.command, request.confirmation))
    return out


def test_land_is_sent_at_once_and_an_accepted_ack_moves_to_landing_then_landed():
    ladder = EstopLadder(CFG)
    out = ladder.trigger("emergency_stop received", 0.0)
    assert out.send.command == LAND and out.send.confirmation == 0
    assert ladder.rung is Rung.LAND_REQUESTED and "LAND" in out.events[0].text
    ladder.on_ack(LAND, ACCEPTED, 0.1)
    assert ladder.rung is Rung.LANDING
    assert sends(ladder, 0.2, 2.0) == []  # accepted: nothing re-sent
    ladder.observe(1.0, mavlink.MAV_LANDED_STATE_IN_AIR, True, 0.5)
    events = ladder.observe(0.7, mavlink.MAV_LANDED_STATE_IN_AIR, True, 1.5).events
    assert [e.text for e in events] == ["descending"]
    ladder.observe(0.0, mavlink.MAV_LANDED_STATE_ON_GROUND, True, 4.0)
    assert ladder.rung is Rung.LANDED
    assert sends(ladder, 4.0, 10.0) == []  # no escalation after the descent was seen


def test_an_absent_ack_is_retried_with_rising_confirmation_then_escalates_to_termination_when_allowed():
    ladder = EstopLadder(LadderConfig(**{**CFG.__dict__, "allow_termination": True}))
    first = ladder.trigger("watchdog", 0.0).send
    later = sends(ladder, 0.1, 1.6)
    assert [(first.command, first.confirmation)] + [(c, k) for _, c, k in later][:2] == [
        (LAND, 0), (LAND, 1), (LAND, 2)]
    assert later[2][1] == TERMINATE and ladder.rung is Rung.TERMINATE_REQUESTED
    assert any("no COMMAND_ACK for MAV_CMD_NAV_LAND after 3 attempts" in e.text for e in ladder.history)
    ladder.on_ack(TERMINATE, ACCEPTED, 1.7)
    assert ladder.rung is Rung.TERMINATED


def test_a_refused_land_without_termination_allowed_keeps_resending_land_and_says_so():
    ladder = EstopLadder(CFG)
    ladder.trigger("emergency_stop received", 0.0)
    out = ladder.on_ack(LAND, DENIED, 0.05)
    assert ladder.rung is Rung.UNCONFIRMED and ladder.failed
    assert any("refused (MAV_RESULT_DENIED)" in e.text for e in out.events)
    assert any("not allowed" in e.text and e.error for e in out.events)
    resent = sends(ladder, 0.1, 3.1)
    assert [c for _, c, _ in resent] == [LAND] * 4  # at once, then every retry_period_s
    assert all(c != TERMINATE for _, c, _ in resent)
    ladder.on_ack(LAND, ACCEPTED, 3.2)  # the autopilot finally takes it
    assert ladder.rung is Rung.LANDING


def test_no_descent_after_an_accepted_land_escalates():
    ladder = EstopLadder(LadderConfig(**{**CFG.__dict__, "allow_termination": True}))
    ladder.trigger("emergency_stop received", 0.0)
    ladder.on_ack(LAND, ACCEPTED, 0.1)
    for t in (0.5, 1.5, 2.5, 3.0):
        ladder.observe(1.0, mavlink.MAV_LANDED_STATE_IN_AIR, True, t)  # holding altitude
    assert sends(ladder, 0.2, 3.0) == []
    request = ladder.poll(3.2).send
    assert request.command == TERMINATE and request.param1 == 1.0
    assert any("no descent within 3 s" in e.text for e in ladder.history)


def test_temporarily_rejected_waits_and_retries_and_acks_for_other_commands_are_ignored():
    ladder = EstopLadder(CFG)
    ladder.trigger("x", 0.0)
    ladder.on_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, ACCEPTED, 0.01)
    assert ladder.rung is Rung.LAND_REQUESTED
    ladder.on_ack(LAND, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 0.1)
    assert ladder.rung is Rung.LAND_REQUESTED
    assert sends(ladder, 0.2, 0.5) == []
    assert sends(ladder, 0.6, 0.6)[0][1:] == (LAND, 1)


def test_the_ladder_is_latched_and_a_second_trigger_changes_nothing():
    ladder = EstopLadder(CFG)
    ladder.trigger("first", 0.0)
    assert ladder.trigger("second", 0.1).send is None and ladder.reason == "first"


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="ack_timeout_s"):
        LadderConfig(ack_timeout_s=0.0)
    with pytest.raises(ValueError, match="max_attempts"):
        LadderConfig(max_attempts=0)
