"""Stamp bookkeeping shared by the node runtimes: odometry/IMU pairing, stamp order, step counters."""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Generic, Optional, Tuple, TypeVar


DEFAULT_PAIRING_DEPTH = 10
"""Messages kept per stream while waiting for a partner (a few steps of real-time slack)."""
A = TypeVar("A")
B = TypeVar("B")


@dataclass
class PairingCounters:
    """What :class:`StampPairer` did: pairs made, messages dropped without a partner."""

    paired: int = 0
    unmatched: int = 0


class StampPairer(Generic[A, B]):
    """Pairs two streams (odometry, IMU) by exact stamp (integer nanoseconds).

    Either may arrive first (DDS does not order messages across topics). When a pair completes,
    buffered messages older than it can no longer pair (a step is published once) and are dropped,
    counted; each buffer also keeps at most ``depth`` messages.
    """

    def __init__(self, depth: int = DEFAULT_PAIRING_DEPTH) -> None:
        if depth < 1:
            raise ValueError(f"pairing depth must be >= 1, got {depth}")
        self.depth = depth
        self._first: "OrderedDict[int, A]" = OrderedDict()
        self._second: "OrderedDict[int, B]" = OrderedDict()
        self.counters = PairingCounters()

    def add_first(self, stamp: int, item: A) -> Optional[Tuple[int, A, B]]:
        """Add an odometry-side message; returns (stamp, first, second) when it completes a pair."""
        return self._add(stamp, item, self._first, self._second, first=True)

    def add_second(self, stamp: int, item: B) -> Optional[Tuple[int, A, B]]:
        """Add an IMU-side message; returns (stamp, first, second) when it completes a pair."""
        return self._add(stamp, item, self._second, self._first, first=False)

    def _add(self, stamp: int, item: Any, own: OrderedDict, other: OrderedDict,
             first: bool) -> Optional[Tuple[int, Any, Any]]:
        if stamp in other:
            partner = other.pop(stamp)
            own.pop(stamp, None)
            self._drop_older(stamp)
            self.counters.paired += 1
            return (stamp, item, partner) if first else (stamp, partner, item)
        own[stamp] = item  # a repeated stamp replaces the earlier message
        own.move_to_end(stamp)
        while len(own) > self.depth:
            own.popitem(last=False)
            self.counters.unmatched += 1
        return None

    def _drop_older(self, stamp: int) -> None:
        for buffer in (self._first, self._second):
            for old in [s for s in buffer if s < stamp]:
                del buffer[old]
                self.counters.unmatched += 1

    def clear(self) -> None:
        """Forget everything buffered (counters stay)."""
        self._first.clear()
        self._second.clear()


DEFAULT_MAX_STAMP_JUMP_S = 1.0
"""Largest step of a state stamp, forward or back, taken as the same stream (s): beyond it a stamp
is a jump (a sensor glitch, a foreign sender, or a restart) that must be confirmed."""
DEFAULT_STAMP_CONFIRM_STATES = 3
"""Consecutive states that must continue a jump before it is believed (a single bad stamp never
resets a filter or the monitor's trackers)."""


class StampOrder:
    """Classifies each state's stamp (integer ns) against the stream so far.

    - NEW: the first stamp, or later than the last by at most ``max_jump_ns``.
    - DUPLICATE: equal to the last.
    - RESTART: back to the start of time (a stamp within ``max_jump_ns`` of 0 while the last was
      later: stamps are time since reset, so the sim restarted), or a backward jump confirmed.
    - OUT_OF_ORDER: else older than the last by at most ``max_jump_ns`` (its time has passed: the
      policy and world model drop it; the monitor's tracker may still use it for horizon errors).
    - JUMP: a forward jump confirmed (states were lost for longer than ``max_jump_ns``).
    - SUSPECT: a jump not yet confirmed by ``confirm`` consecutive states that continue it
      (each within ``max_jump_ns`` of the one before); dropped. A state of the old stream in
      between discards the candidate: one future or wildly old stamp is dropped, never adopted.

    NEW, RESTART and JUMP make the stamp the last one.
    """

    NEW, DUPLICATE, RESTART, OUT_OF_ORDER, JUMP, SUSPECT = (
        "new", "duplicate", "restart", "out_of_order", "jump", "suspect")
    ACCEPTED = (NEW, RESTART, JUMP)

    def __init__(self, max_jump_ns: int = int(DEFAULT_MAX_STAMP_JUMP_S * 1e9),
                 confirm: int = DEFAULT_STAMP_CONFIRM_STATES) -> None:
        if isinstance(max_jump_ns, bool) or not isinstance(max_jump_ns, int) or max_jump_ns <= 0:
            raise ValueError(f"max_jump_ns must be an int > 0, got {max_jump_ns!r}")
        if isinstance(confirm, bool) or not isinstance(confirm, int) or confirm < 1:
            raise ValueError(f"confirm must be an int >= 1, got {confirm!r}")
        self.max_jump_ns = max_jump_ns
        self.confirm = confirm
        self.last: Optional[int] = None
        self._candidate: Optional[Tuple[int, int]] = None  # (states seen, newest stamp) of a jump

    def plausible(self, stamp: int) -> bool:
        """Whether ``stamp`` is within ``max_jump_ns`` of the stream (or the stream has not begun):
        the stamps of other messages (predictions, rewards, invalid states) are checked with it."""
        return self.last is None or abs(stamp - self.last) <= self.max_jump_ns

    def reset(self) -> None:
        """Forget the stream (a new flight begins with the next stamp)."""
        self.last = None
        self._candidate = None

    def classify(self, stamp: int) -> str:
        last, jump = self.last, self.max_jump_ns
        if last is None or last < stamp <= last + jump:
            self._candidate = None
            self.last = stamp
            return self.NEW
        if stamp == last:
            return self.DUPLICATE
        if stamp < last and stamp <= jump:  # before OUT_OF_ORDER: a restart soon after a start
            self._candidate = None
            self.last = stamp
            return self.RESTART
        if last - jump <= stamp < last:
            return self.OUT_OF_ORDER
        c = self._candidate
        seen = c[0] + 1 if c is not None and c[1] < stamp <= c[1] + jump else 1
        if seen < self.confirm:
            self._candidate = (seen, stamp)
            return self.SUSPECT
        self._candidate = None
        self.last = stamp
        return self.RESTART if stamp < last else self.JUMP


@dataclass
class StepCounters:
    """Per-node counters, logged and reported (``/diagnostics`` of the monitor does not own them)."""

    states: int = 0
    duplicates: int = 0
    restarts: int = 0
    out_of_order: int = 0
    suspect_stamps: int = 0
    stamp_jumps: int = 0
    wrong_frames: int = 0
    non_finite: int = 0
    commands_used: int = 0
    commands_missing: int = 0
    commands_late: int = 0
    commands_bad: int = 0
    predictions: int = 0
    predictions_non_finite: int = 0


def count_stamp(order: str, counters: StepCounters) -> Optional[str]:
    """Count a stamp classified by :class:`StampOrder`; why its state is skipped, or None when it
    is taken (NEW, JUMP, RESTART: the caller resets on RESTART)."""
    if order == StampOrder.DUPLICATE:
        counters.duplicates += 1
        return "duplicate"
    if order == StampOrder.OUT_OF_ORDER:
        counters.out_of_order += 1
        return "out of order: older than the last state"
    if order == StampOrder.SUSPECT:
        counters.suspect_stamps += 1
        return "suspect stamp: a jump not (yet) continued by the states after it"
    if order == StampOrder.JUMP:
        counters.stamp_jumps += 1
    elif order == StampOrder.RESTART:
        counters.restarts += 1
    return None


def step_from_stamp(stamp_ns: int, period_ns: float, tolerance: float) -> Optional[int]:
    """Step index of a stamp (ns since reset): ``round(stamp / period)``; None if it is negative or
    off the step grid by more than ``tolerance`` periods."""
    step = int(round(stamp_ns / period_ns))
    if step < 0 or abs(stamp_ns - step * period_ns) > tolerance * period_ns:
        return None
    return step
