"""The state input of the nodes that act on it (policy, world model): odometry + IMU messages, each
checked for its frame id, then paired by exact stamp (either may arrive first)."""
from __future__ import annotations

from typing import Any, Optional, Tuple

from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from wm_monitor.ros.conversions import StateFrames, stamp_to_nanoseconds
from wm_monitor.runtime.stamps import StampPairer, StepCounters

Pair = Tuple[int, Odometry, Imu]


class StateInput:
    """Frame check + ``StampPairer``. A message in another frame is dropped before pairing,
    counted in ``counters.wrong_frames`` and warned (throttled) on ``logger``."""

    def __init__(self, frames: StateFrames, depth: int, counters: StepCounters, logger: Any,
                 throttle_s: float) -> None:
        self.frames = frames
        self.pairer: StampPairer[Odometry, Imu] = StampPairer(depth)
        self._counters = counters
        self._logger = logger
        self._throttle_s = throttle_s

    def odometry(self, msg: Odometry) -> Optional[Pair]:
        """The pair this message completes, or None."""
        if self._wrong_frame(self.frames.odometry_problem(msg)):
            return None
        return self.pairer.add_first(stamp_to_nanoseconds(msg.header.stamp), msg)

    def imu(self, msg: Imu) -> Optional[Pair]:
        """The pair this message completes, or None."""
        if self._wrong_frame(self.frames.imu_problem(msg)):
            return None
        return self.pairer.add_second(stamp_to_nanoseconds(msg.header.stamp), msg)

    def _wrong_frame(self, problem: Optional[str]) -> bool:
        if problem is None:
            return False
        self._counters.wrong_frames += 1
        self._logger.warning(f"dropped (#{self._counters.wrong_frames}): {problem}",
                             throttle_duration_sec=self._throttle_s)
        return True
