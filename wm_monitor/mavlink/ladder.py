"""The e-stop ladder (pure, no I/O): what the MAVLink bridge asks the autopilot to do once stopped.

Triggered by ``/emergency_stop`` true or the monitor watchdog; latched (nothing un-triggers it but
a restart). Each rung is a COMMAND_LONG that must be acknowledged (COMMAND_ACK), retried with an
increasing ``confirmation`` when it is not::

    IDLE --trigger--> LAND_REQUESTED --ACK ACCEPTED--> LANDING --landed--> LANDED
                        | no ACK after max_attempts,      | no descent within descent_timeout_s
                        | or refused (DENIED, FAILED,     v
                        | UNSUPPORTED, ...)             escalate
                        v
                      escalate: allow_termination ? TERMINATE_REQUESTED --ACCEPTED--> TERMINATED
                                                  : UNCONFIRMED (LAND re-sent every retry_period_s)
                      TERMINATE_REQUESTED unanswered / refused -> UNCONFIRMED (termination re-sent)

LAND is MAV_CMD_NAV_LAND (PX4: AUTO.LAND; ArduPilot: LAND mode), flight termination is
MAV_CMD_DO_FLIGHTTERMINATION (param1 = 1: motors off, the vehicle falls; PX4 also needs
CBRK_FLIGHTTERM disabled): only when ``allow_termination`` is configured *and* the vehicle does
not descend. TEMPORARILY_REJECTED and IN_PROGRESS are answers that keep the rung waiting (a retry
follows). "Descending": the altitude fell by ``descent_min_drop_m`` since LAND was accepted, or the
autopilot reports MAV_LANDED_STATE_LANDING / ON_GROUND, or it disarmed. UNCONFIRMED is never
silent: ERROR on /diagnostics, the command re-sent, an ACCEPTED answer moves back to LANDING.
Every transition is an event (``LadderEvent``) that the node logs and puts on /diagnostics.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import List, Optional

from wm_monitor.mavlink.link import mavlink

LAND = mavlink.MAV_CMD_NAV_LAND
TERMINATE = mavlink.MAV_CMD_DO_FLIGHTTERMINATION
TERMINATE_PARAM = 1.0
"""DO_FLIGHTTERMINATION param1: > 0.5 terminates."""
WAIT_RESULTS = (mavlink.MAV_RESULT_IN_PROGRESS, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
LANDING_STATES = (mavlink.MAV_LANDED_STATE_LANDING, mavlink.MAV_LANDED_STATE_ON_GROUND)


class Rung(str, enum.Enum):
    IDLE = "idle"
    LAND_REQUESTED = "land_requested"
    LANDING = "landing"
    LANDED = "landed"
    TERMINATE_REQUESTED = "terminate_requested"
    TERMINATED = "terminated"
    UNCONFIRMED = "unconfirmed"
    """Neither rung confirmed: the last command is re-sent, ERROR until an ACK moves on."""


@dataclass(frozen=True)
class LadderConfig:
    """Timing and permissions of the ladder (ROS parameters ``ladder.*``).

    Attributes:
        ack_timeout_s: wait this long for a COMMAND_ACK before re-sending.
        max_attempts: sends of one rung's command before it counts as unanswered.
        descent_timeout_s: after LAND was accepted, the vehicle must descend within this.
        descent_min_drop_m: an altitude drop of this much counts as descending.
        allow_termination: may escalate to flight termination (motors off) when LAND fails.
        retry_period_s: UNCONFIRMED re-sends its command this often.
    """

    ack_timeout_s: float = 0.5
    max_attempts: int = 3
    descent_timeout_s: float = 3.0
    descent_min_drop_m: float = 0.2
    allow_termination: bool = False
    retry_period_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("ack_timeout_s", "descent_timeout_s", "descent_min_drop_m", "retry_period_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        if isinstance(self.max_attempts, bool) or not isinstance(self.max_attempts, int) or self.max_attempts < 1:
            raise ValueError(f"max_attempts: must be an integer >= 1, got {self.max_attempts!r}")
        if not isinstance(self.allow_termination, bool):
            raise ValueError(f"allow_termination: must be a bool, got {self.allow_termination!r}")


@dataclass(frozen=True)
class LadderEvent:
    """One step of the ladder, for the log and /diagnostics."""

    time_s: float
    rung: Rung
    text: str
    error: bool = False


@dataclass(frozen=True)
class CommandRequest:
    """A COMMAND_LONG to send now."""

    command: int
    confirmation: int
    param1: float = 0.0


@dataclass
class LadderOutput:
    events: List[LadderEvent] = field(default_factory=list)
    send: Optional[CommandRequest] = None


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


class EstopLadder:
    """The state machine of the module docstring; time is passed in (s, any monotonic base)."""

    def __init__(self, config: LadderConfig) -> None:
        self.config = config
        self.rung = Rung.IDLE
        self.reason = ""
        self.history: List[LadderEvent] = []
        self._command: Optional[int] = None
        self._attempts = 0
        self._next_send_s = 0.0
        self._land_accepted_s: Optional[float] = None
        self._altitude_at_accept: Optional[float] = None
        self._descending = False
        self.acks = 0
        self.sends = 0

    # ------------------------------------------------------------------ state
    @property
    def triggered(self) -> bool:
        return self.rung is not Rung.IDLE

    @property
    def failed(self) -> bool:
        """True while no rung is confirmed after escalation (ERROR)."""
        return self.rung is Rung.UNCONFIRMED

    @property
    def pending_command(self) -> Optional[int]:
        return self._command

    def _event(self, out: LadderOutput, now_s: float, text: str, error: bool = False) -> None:
        event = LadderEvent(now_s, self.rung, text, error)
        self.history.append(event)
        out.events.append(event)

    def _request(self, command: int, now_s: float) -> None:
        self._command = command
        self._attempts = 0
        self._next_send_s = now_s

    # ------------------------------------------------------------------ inputs
    def trigger(self, reason: str, now_s: float) -> LadderOutput:
        """Start the ladder (idempotent: a second trigger only adds nothing)."""
        out = LadderOutput()
        if self.triggered:
            return out
        self.reason = reason
        self.rung = Rung.LAND_REQUESTED
        self._request(LAND, now_s)
        self._event(out, now_s, f"emergency stop ({reason}): requesting LAND (MAV_CMD_NAV_LAND)")
        out.send = self._maybe_send(now_s, out)
        return out

    def on_ack(self, command: int, result: int, now_s: float) -> LadderOutput:
        """A COMMAND_ACK from the autopilot."""
        out = LadderOutput()
        if self._command is None or command != self._command:
            return out
        self.acks += 1
        name, verdict = command_name(command), result_name(result)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            if command == LAND:
                if self.rung is not Rung.LANDING:
                    self.rung = Rung.LANDING
                    self._land_accepted_s = now_s
                    self._altitude_at_accept = None
                    self._descending = False
                    self._event(out, now_s, f"{name} accepted: landing; watching for descent within "
                                            f"{self.config.descent_timeout_s:g} s")
            else:
                self.rung = Rung.TERMINATED
                self._event(out, now_s, f"{name} accepted: flight terminated (motors off)", error=True)
            self._command = None
        elif result in WAIT_RESULTS:
            self._next_send_s = max(self._next_send_s, now_s + self.config.ack_timeout_s)
        else:
            self._event(out, now_s, f"{name} refused ({verdict})", error=True)
            if self.rung is not Rung.UNCONFIRMED:
                self._escalate(now_s, out, f"{name} refused")
        return out

    def observe(self, altitude_m: Optional[float], landed_state: Optional[int], armed: Optional[bool],
                now_s: float) -> LadderOutput:
        """The vehicle's newest altitude (ENU z, m), landed state (MAV_LANDED_STATE) and armed flag."""
        out = LadderOutput()
        if self.rung is not Rung.LANDING:
            return out
        if landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND or armed is False:
            self.rung = Rung.LANDED
            self._event(out, now_s, "landed (" + ("on ground" if armed is not False else "disarmed") + ")")
            return out
        if altitude_m is not None and math.isfinite(altitude_m) and self._altitude_at_accept is None:
            self._altitude_at_accept = altitude_m
        dropped = (altitude_m is not None and self._altitude_at_accept is not None
                   and self._altitude_at_accept - altitude_m >= self.config.descent_min_drop_m)
        if not self._descending and (dropped or landed_state in LANDING_STATES):
            self._descending = True
            self._event(out, now_s, "descending")
        return out

    def poll(self, now_s: float) -> LadderOutput:
        """Timeouts and (re-)sends; call often (the bridge's timer)."""
        out = LadderOutput()
        if self.rung is Rung.LANDING and not self._descending and self._land_accepted_s is not None:
            if now_s - self._land_accepted_s > self.config.descent_timeout_s:
                self._event(out, now_s, f"no descent within {self.config.descent_timeout_s:g} s of LAND", error=True)
                self._escalate(now_s, out, "no descent")
        out.send = self._maybe_send(now_s, out)
        return out

    # ------------------------------------------------------------------ internals
    def _maybe_send(self, now_s: float, out: LadderOutput) -> Optional[CommandRequest]:
        if self._command is None or now_s < self._next_send_s:
            return None
        if self.rung is Rung.UNCONFIRMED:
            self._next_send_s = now_s + self.config.retry_period_s
        elif self._attempts >= self.config.max_attempts:
            name = command_name(self._command)
            self._event(out, now_s, f"no COMMAND_ACK for {name} after {self._attempts} attempts", error=True)
            self._escalate(now_s, out, f"{name} unanswered")
            return self._maybe_send(now_s, out) if self._command is not None and now_s >= self._next_send_s else None
        else:
            self._next_send_s = now_s + self.config.ack_timeout_s
        confirmation = min(self._attempts, 255)
        self._attempts += 1
        self.sends += 1
        param1 = TERMINATE_PARAM if self._command == TERMINATE else 0.0
        return CommandRequest(self._command, confirmation, param1)

    def _escalate(self, now_s: float, out: LadderOutput, why: str) -> None:
        if self.rung in (Rung.LAND_REQUESTED, Rung.LANDING) and self.config.allow_termination:
            self.rung = Rung.TERMINATE_REQUESTED
            self._request(TERMINATE, now_s)
            self._event(out, now_s, f"{why}: escalating to flight termination (MAV_CMD_DO_FLIGHTTERMINATION)",
                        error=True)
            return
        command = TERMINATE if self.rung is Rung.TERMINATE_REQUESTED else LAND
        self.rung = Rung.UNCONFIRMED
        self._command = command
        self._next_send_s = now_s  # re-sent at once, then every retry_period_s
        hint = "" if self.config.allow_termination else " (flight termination not allowed: ladder.allow_termination)"
        self._event(out, now_s, f"{why}: stop NOT confirmed, re-sending {command_name(command)} every "
                                f"{self.config.retry_period_s:g} s{hint}; the operator must act", error=True)


__all__ = ["CommandRequest", "EstopLadder", "LAND", "LadderConfig", "LadderEvent", "LadderOutput", "Rung",
           "TERMINATE", "command_name", "result_name"]
