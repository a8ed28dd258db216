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


class StampOrder:
    """Classifies a state's stamp against the last stepped one: new, duplicate, or older (restart)."""

    NEW, DUPLICATE, RESTART = "new", "duplicate", "restart"

    def __init__(self) -> None:
        self.last: Optional[int] = None

    def classify(self, stamp: int) -> str:
        if self.last is None or stamp > self.last:
            return self.NEW
        return self.DUPLICATE if stamp == self.last else self.RESTART


@dataclass
class StepCounters:
    """Per-node counters, logged and reported (``/diagnostics`` of the monitor does not own them)."""

    states: int = 0
    duplicates: int = 0
    restarts: int = 0
    non_finite: int = 0
    commands_used: int = 0
    commands_missing: int = 0
    commands_late: int = 0
    commands_bad: int = 0
    predictions: int = 0
    predictions_non_finite: int = 0


def step_from_stamp(stamp_ns: int, period_ns: float, tolerance: float) -> Optional[int]:
    """Step index of a stamp (ns since reset): ``round(stamp / period)``; None if it is negative or
    off the step grid by more than ``tolerance`` periods."""
    step = int(round(stamp_ns / period_ns))
    if step < 0 or abs(stamp_ns - step * period_ns) > tolerance * period_ns:
        return None
    return step
