"""How the sim bridge picks the command for each step (pure logic, no rclpy).

Lock-step mode (deterministic, as fast as the nodes allow)::

    bridge:  publish state s_t (stamp T_t) --- wait --- step(c_t) -> publish s_{t+1} (T_{t+1}) ...
    policy:              receive s_t -> send c_t stamped T_t
                                        (any other stamp: stale, dropped and counted)

If no acceptable command arrives within ``command_timeout_s`` (wall clock) the bridge steps with
the fallback and counts a timeout, so a dead policy cannot freeze the simulation. The fallback is
``hover`` by default (zero body rates, hover thrust): repeating the last *rate* command of a
policy that died mid-manoeuvre keeps integrating attitude, which flips the vehicle within a second;
``hold_last`` is available for experiments. The timeout only runs once a first command has been
accepted: before that nothing has flown, and waiting keeps a run deterministic while the policy
loads its model. ``command_timeout_s <= 0`` disables timeouts (always wait).

First-state re-sends (lock-step): until the first step, the bridge sends its first state again every
``first_state_resend_s``. DDS matches each pair of endpoints on its own: a policy can receive the
first state before its command writer has matched the bridge's command reader, and a VOLATILE answer
sent then reaches nobody; without a re-send the bridge would wait for it for ever. The policy and
the world model answer a re-sent state again with the answer they sent (``runtime.policy``,
``runtime.world_model``); that second answer, the same command for a step already answered, counts
as a duplicate, not as a problem.

Real-time mode: the bridge steps on a wall timer; each step uses the newest accepted command if it
is at most ``command_timeout_s`` old, else the fallback (counted).

After an emergency stop every command is ignored (counted); the vehicle lands under the sim's own
controller and the bridge steps on its own.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable, Optional, Tuple

import numpy as np


class TimeoutFallback(str, enum.Enum):
    """What the bridge flies when no command arrives in time."""

    HOVER = "hover"
    HOLD_LAST = "hold_last"


class CommandOutcome(enum.Enum):
    """What happened to one offered command."""

    ACCEPTED = "accepted"
    REJECTED = "rejected"
    """Non-finite, out of range or malformed: never reaches the physics."""
    STALE = "stale"
    """Valid, but not for the step the bridge waits for (lock-step) or older than the newest."""
    IGNORED = "ignored"
    """Arrived after an emergency stop."""
    DUPLICATE = "duplicate"
    """Lock-step: the command already accepted for its stamp, sent again (an answer to a re-sent
    first state): not a problem."""


@dataclass(frozen=True)
class BridgeConfig:
    """Stepping settings of the sim bridge (ROS parameters of the same names).

    Attributes:
        lock_step: step once per answered state (True) or on a wall timer (False).
        real_time_factor: sim seconds per wall second when the bridge steps on its own (real-time
            mode, and lock-step after an emergency stop).
        command_timeout_s: wall seconds to wait for a command before the fallback; <= 0: never.
        timeout_fallback: ``hover`` or ``hold_last`` (see module docstring).
        max_steps: stop stepping after this many steps; 0: no limit.
        fault_schedule_file: YAML fault schedule (``faults:`` list); empty: no faults.
        diagnostics_period_s: wall seconds between the bridge's /diagnostics messages.
        sync_prediction_topic: lock-step only: also wait for the world model's prediction
            (trajectory_msgs/JointTrajectory) stamped with the step on this topic before stepping, so
            the world model and the monitor see every step before the next one (the world model is
            the slowest node; without this it would fall behind a bridge that runs as fast as the
            policy answers). Empty: wait for the command only.
        min_subscribers: publish the first state only once this many subscriptions are matched on
            odom (nodes started together discover each other in about a second); 0: start at once.
        require_monitor: arming check and monitor watchdog (``sim_bridge.failsafe``): no first
            state before the monitor's heartbeat, and a landing when it lapses for
            ``monitor_timeout_s`` while airborne. False: neither (a bridge flown without a monitor).
        monitor_timeout_s: largest heartbeat lag (sim s: step time - newest heartbeat stamp).
        command_loss_land_s: sim seconds of consecutive fallback steps while airborne after which
            the bridge lands (a dead policy must not hover on the fallback for ever).
        first_state_resend_s: lock-step: wall seconds between re-sends of the first state while the
            first step waits (module docstring); 0: never. Above the policy's first answer time, so
            that a flight without lost answers sends it once.
    """

    lock_step: bool = True
    real_time_factor: float = 1.0
    command_timeout_s: float = 0.5
    timeout_fallback: str = TimeoutFallback.HOVER.value
    max_steps: int = 0
    fault_schedule_file: str = ""
    diagnostics_period_s: float = 1.0
    sync_prediction_topic: str = ""
    min_subscribers: int = 0
    require_monitor: bool = True
    monitor_timeout_s: float = 0.5
    command_loss_land_s: float = 1.0
    first_state_resend_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("lock_step", "require_monitor"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: must be a bool, got {getattr(self, name)!r}")
        for name in ("real_time_factor", "diagnostics_period_s", "monitor_timeout_s", "command_loss_land_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and value > 0
            ):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        timeout = self.command_timeout_s
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or math.isnan(timeout):
            raise ValueError(f"command_timeout_s: must be a number, got {timeout!r}")
        try:
            TimeoutFallback(self.timeout_fallback)
        except ValueError:
            options = ", ".join(f.value for f in TimeoutFallback)
            raise ValueError(f"timeout_fallback: must be one of {options}, got {self.timeout_fallback!r}") from None
        resend = self.first_state_resend_s
        if isinstance(resend, bool) or not isinstance(resend, (int, float)) or not (math.isfinite(resend) and resend >= 0):
            raise ValueError(f"first_state_resend_s: must be a finite number >= 0, got {resend!r}")
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 0:
            raise ValueError(f"max_steps: must be an integer >= 0, got {self.max_steps!r}")
        if isinstance(self.min_subscribers, bool) or not isinstance(self.min_subscribers, int) or self.min_subscribers < 0:
            raise ValueError(f"min_subscribers: must be an integer >= 0, got {self.min_subscribers!r}")
        if not isinstance(self.fault_schedule_file, str):
            raise ValueError(f"fault_schedule_file: must be a string, got {self.fault_schedule_file!r}")

    @property
    def timeout_enabled(self) -> bool:
        return self.command_timeout_s > 0


@dataclass
class CommandCounters:
    """Counts of what happened to commands (published in the bridge's diagnostics)."""

    received: int = 0
    accepted: int = 0
    rejected: int = 0
    stale: int = 0
    ignored_after_stop: int = 0
    timeouts: int = 0
    duplicates: int = 0


class CommandArbiter:
    """Decides which command the next step uses.

    Args:
        validate: returns the command as float64 (4,) or raises ``ValueError`` naming the element
            (``QuadcopterSim.validate_command``).
        hover_command: the fallback for ``hover`` and for ``hold_last`` before any command.
        config: the bridge settings.
    """

    def __init__(
        self,
        validate: Callable[[np.ndarray], np.ndarray],
        hover_command: np.ndarray,
        config: BridgeConfig,
    ) -> None:
        self._validate = validate
        self._hover = np.asarray(validate(hover_command), dtype=np.float64).copy()
        self._config = config
        self._fallback = TimeoutFallback(config.timeout_fallback)
        self.counters = CommandCounters()
        self.stopped = False
        self._expected: Optional[int] = None
        self._pending: Optional[np.ndarray] = None
        self._last: Optional[np.ndarray] = None
        self._taken: Optional[Tuple[int, np.ndarray]] = None  # lock-step: (stamp, command) last consumed
        self._newest_stamp: Optional[int] = None
        self._newest_wall: Optional[float] = None
        self.last_error: str = ""
        self.last_was_fallback = False
        """Whether the command handed out last was the fallback (for ``failsafe.CommandLossGuard``)."""

    # ------------------------------------------------------------------ state
    @property
    def hover_command(self) -> np.ndarray:
        return self._hover.copy()

    @property
    def has_command(self) -> bool:
        """True once any command was accepted (the timeout runs from then on)."""
        return self._last is not None or self._pending is not None

    @property
    def expected_stamp(self) -> Optional[int]:
        """Stamp (ns) the lock-step bridge waits for, None when not waiting."""
        return self._expected

    @property
    def pending(self) -> Optional[np.ndarray]:
        """The accepted command for the expected stamp, if it has arrived."""
        return None if self._pending is None else self._pending.copy()

    # ------------------------------------------------------------------ input
    def emergency_stop(self) -> None:
        """From now on every command is ignored."""
        self.stopped = True
        self._pending = None

    def expect(self, stamp_ns: int) -> None:
        """Lock-step: the next step needs a command stamped ``stamp_ns``."""
        self._expected = int(stamp_ns)
        self._pending = None

    def submit(self, stamp_ns: int, command: Optional[np.ndarray], wall_time: float,
               error: str = "") -> CommandOutcome:
        """Offer a command received at ``wall_time`` (s). ``command`` None with ``error`` set: the
        message could not be converted (the reason is kept in ``last_error``)."""
        c = self.counters
        c.received += 1
        if self.stopped:
            c.ignored_after_stop += 1
            return CommandOutcome.IGNORED
        if command is None:
            return self._reject(error or "malformed command")
        try:
            valid = np.asarray(self._validate(command), dtype=np.float64).copy()
        except ValueError as exc:
            return self._reject(str(exc))
        stamp_ns = int(stamp_ns)
        if self._config.lock_step:
            if self._repeats(stamp_ns, valid):
                c.duplicates += 1
                return CommandOutcome.DUPLICATE
            if self._expected is None or stamp_ns != self._expected or self._pending is not None:
                c.stale += 1
                return CommandOutcome.STALE
            self._pending = valid
        else:
            if self._newest_stamp is not None and stamp_ns < self._newest_stamp:
                c.stale += 1
                return CommandOutcome.STALE
            self._newest_stamp = stamp_ns
            self._newest_wall = wall_time
            self._last = valid
        c.accepted += 1
        return CommandOutcome.ACCEPTED

    def _repeats(self, stamp_ns: int, command: np.ndarray) -> bool:
        """The command already accepted for ``stamp_ns`` (pending or consumed last), sent again."""
        if self._pending is not None and stamp_ns == self._expected:
            return bool(np.array_equal(command, self._pending))
        taken = self._taken
        return taken is not None and stamp_ns == taken[0] and bool(np.array_equal(command, taken[1]))

    def _reject(self, reason: str) -> CommandOutcome:
        self.counters.rejected += 1
        self.last_error = reason
        return CommandOutcome.REJECTED

    # ------------------------------------------------------------------ output
    def consume(self) -> np.ndarray:
        """Lock-step: take the pending command for the step about to run."""
        if self._pending is None:
            raise RuntimeError("CommandArbiter.consume: no command for the expected stamp")
        self._taken = (self._expected, self._pending)
        command, self._pending, self._expected = self._pending, None, None
        self._last = command
        self.last_was_fallback = False
        return command.copy()

    def fallback(self) -> np.ndarray:
        """The timeout command (counted as a timeout)."""
        self.counters.timeouts += 1
        self._expected = None
        self._pending = None
        self.last_was_fallback = True
        if self._fallback is TimeoutFallback.HOLD_LAST and self._last is not None:
            return self._last.copy()
        return self._hover.copy()

    def command_at(self, wall_time: float) -> np.ndarray:
        """Real-time mode: the newest command if fresh enough, else the (counted) fallback."""
        if self.stopped:
            return self._hover.copy()
        fresh = self._newest_wall is not None and (
            not self._config.timeout_enabled
            or wall_time - self._newest_wall <= self._config.command_timeout_s
        )
        if fresh:
            self.last_was_fallback = False
            return self._last.copy()
        return self.fallback()


__all__ = ["BridgeConfig", "CommandArbiter", "CommandCounters", "CommandOutcome", "TimeoutFallback"]
