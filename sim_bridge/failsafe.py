"""The bridge's own fail-safes, vehicle side (pure logic, no rclpy): a dead or stalled monitor or
policy must stop the vehicle, not leave it flying unwatched or on a fallback for ever.

Both rules trigger the same action as ``emergency_stop`` (hold, then land); the bridge names the
rule in its log and on ``/diagnostics`` (``stop_reason``).

**Monitor watchdog** (``require_monitor``, ``monitor_timeout_s``). The monitor publishes
``monitor/heartbeat`` from its state path, stamped with the state it just judged. The lag is
measured in sim time: ``lag = (bridge's current step time) - (newest heartbeat stamp)``. In
real-time mode sim time follows the wall clock, so this is the wall time since the monitor judged
the state of that time; in lock-step it is what the vehicle flew unwatched. While airborne, a lag
above ``monitor_timeout_s`` triggers the landing. Timeline (lock-step, 30 Hz, timeout 0.5 s)::

    step time:   ...  T      T+1/30 ...  T+15/30        T+16/30
    heartbeat:        T      (monitor dead: none)
    lag:              0      1/30   ...  0.5 (allowed)  0.533 > 0.5 -> land
    gate:        advancing to T+16/30 would exceed the timeout: the bridge first waits (up to
                 command_timeout_s of wall time) for a heartbeat, then steps anyway, and lands

The gate exists because a lock-step sim runs faster than real time: a monitor that is merely a
little behind (a busy core) would otherwise count as dead. **Arming check**: the bridge publishes
no state before the first heartbeat (the monitor's start-up "ready"), as PX4 refuses to arm on a
failed pre-flight check. A heartbeat stamped later than the bridge's own time (a monitor on
another clock) counts as "alive at the bridge time it arrived", never as a credit for the future.

**Command loss** (``command_loss_land_s``). A fallback step (no command in time) is flown, but
``command_loss_land_s`` of *consecutive* fallback steps while airborne start the landing: a dead
policy must not leave the vehicle hovering on the fallback for ever. With 30 Hz and 1.0 s: the
30th consecutive fallback step lands.
"""
from __future__ import annotations

import math
from typing import Optional

TIME_EPS_S = 1e-6
"""Sim times are multiples of the control period, stamps are whole nanoseconds: without this
tolerance 15 steps of 1/30 s could compare as more (or less) than 0.5 s."""


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
    return float(value)


class MonitorWatchdog:
    """Heartbeat lag of the monitor in sim time, and the rule that lands on it.

    Args:
        timeout_s: largest allowed lag (sim s), ``monitor_timeout_s``.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = _positive("monitor_timeout_s", timeout_s)
        self.newest_s: Optional[float] = None
        self.heartbeats = 0
        self.future_stamps = 0

    @property
    def ready(self) -> bool:
        """True once any heartbeat arrived: the arming check passes."""
        return self.newest_s is not None

    def heartbeat(self, stamp_s: float, now_s: float) -> None:
        """A heartbeat stamped ``stamp_s`` arrived while the bridge's time was ``now_s``."""
        self.heartbeats += 1
        if not math.isfinite(stamp_s):
            return
        if stamp_s > now_s + TIME_EPS_S:
            self.future_stamps += 1
            stamp_s = now_s  # alive now, no credit for the future
        self.newest_s = stamp_s if self.newest_s is None else max(self.newest_s, stamp_s)

    def flight_started(self, now_s: float) -> None:
        """The watched flight begins at ``now_s`` (a bridge whose vehicle flew before the policy took
        over, e.g. in a hold mode): the lag counts from here at most, since the "ready" heartbeat
        of the arming check may be much older than the flight. Nothing before the arming check."""
        if self.newest_s is not None and math.isfinite(now_s):
            self.newest_s = max(self.newest_s, now_s)

    def lag(self, now_s: float) -> Optional[float]:
        """Sim seconds since the newest heartbeat stamp; None before the first one."""
        return None if self.newest_s is None else now_s - self.newest_s

    def may_advance(self, next_s: float) -> bool:
        """Lock-step gate: stepping to ``next_s`` keeps the lag within the timeout."""
        lag = self.lag(next_s)
        return lag is not None and lag <= self.timeout_s + TIME_EPS_S

    def check(self, now_s: float, airborne: bool) -> Optional[str]:
        """The reason to land at bridge time ``now_s``, or None (on the ground: nothing to land)."""
        if not airborne:
            return None
        lag = self.lag(now_s)
        if lag is None:
            return "monitor watchdog: no heartbeat from the monitor at all"
        if lag > self.timeout_s + TIME_EPS_S:
            return (f"monitor watchdog: no heartbeat for {lag:.3f} s of sim time (newest stamp "
                    f"{self.newest_s:.3f} s, limit {self.timeout_s:g} s)")
        return None


class CommandLossGuard:
    """Counts consecutive fallback steps while airborne; says when to land.

    Args:
        land_after_s: ``command_loss_land_s`` (sim s of consecutive fallback flight).
        control_period_s: sim seconds per step.
    """

    def __init__(self, land_after_s: float, control_period_s: float) -> None:
        self.land_after_s = _positive("command_loss_land_s", land_after_s)
        self.control_period_s = _positive("control_period_s", control_period_s)
        self.fallback_steps = 0

    @property
    def fallback_s(self) -> float:
        """Sim seconds flown on the fallback, consecutively, so far."""
        return self.fallback_steps * self.control_period_s

    def step(self, fallback: bool, airborne: bool) -> Optional[str]:
        """One step was flown; ``fallback``: with the fallback command. Returns the reason to land
        when the consecutive fallback flight reached ``land_after_s``, else None."""
        if not fallback or not airborne:
            self.fallback_steps = 0  # a command got through (or nothing is flying): the loss ended
            return None
        self.fallback_steps += 1
        if self.fallback_s >= self.land_after_s - TIME_EPS_S:
            return (f"command loss: {self.fallback_steps} consecutive fallback steps "
                    f"({self.fallback_s:.3f} s of sim time, limit {self.land_after_s:g} s)")
        return None


__all__ = ["CommandLossGuard", "MonitorWatchdog", "TIME_EPS_S"]
