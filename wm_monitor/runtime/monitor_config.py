"""The ``monitor`` node's own settings (ROS parameters of the same names, not in config/monitor.yaml):
control rate, clocks, stamp rules, the latch file. Pure; ``runtime.monitor.MonitorRuntime`` takes them."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict

from wm_monitor.common.units import NANOSECONDS_PER_SECOND
from wm_monitor.runtime.stamps import DEFAULT_MAX_STAMP_JUMP_S, DEFAULT_STAMP_CONFIRM_STATES


@dataclass(frozen=True)
class MonitorNodeConfig:
    """Node-only parameters (not in config/monitor.yaml; ROS parameters of the same names).

    control_hz: control steps per sim second; step = round(stamp * control_hz). Default =
        ``SimConfig.control_hz`` (not imported: that pulls in pybullet; a test checks they agree).
        Must equal ``calibration.control_hz`` when the file is calibrated.
    gravity: nominal g (m/s^2) to turn the IMU's specific force into acceleration, as
        ``task.sensed_state.sensed_state`` wants. Default = ``SimConfig.gravity`` (test-checked).
    poll_period_s: wall seconds between polls of the decision (STALE); a change of level is
        published at once.
    diagnostics_period_s: wall seconds between /diagnostics heartbeats (a full status is costly for
        the publisher and every subscriber: docs/ARCHITECTURE.md, monitor node).
    wall_state_timeout_s: wall seconds without a state after which the monitor says STALE even when
        sim time stands still (a dead bridge stops /clock); <= 0 disables.
    stamp_tolerance: largest distance of a stamp from the step grid, in control periods. Small
        (0.01 = 0.33 ms at 30 Hz): every node of the suite stamps with sim time (``step /
        control_hz``, exact to the nanosecond) and pairs by exact stamp. It was 0.25 until
        2026-12-16: a sender at 10x the control rate then had its states 0.1 / 0.2 periods before a
        grid point judged as that step (the first to arrive), against a prediction made for 3-7 ms
        later, and the on-grid state dropped as a duplicate: wrong scores instead of counted drops
        (benchmarks/bench_monitor_load.py, mode offgrid).
    reward_grace_steps: steps a /monitor/errors row waits after state t+n for eq. 2 of base t (the
        reward of t+n comes from the policy, after the state) before it goes out with NaN.
    clock_mismatch_warn_s: warn once if state stamps and the node clock differ by more than this
        (sim stamps on a wall-clock node: use_sim_time is off).
    pairing_depth: odometry / IMU halves held per topic while waiting for the partner: the reader
        backlog (after a stall one topic's queue may be served well ahead of the other's).
    latch_file: where the trip is persisted so that it survives a restart
        (``monitor.latch_file``); empty: not persisted. A deployment should set it: without it a
        restarted monitor comes back untripped.
    max_stamp_jump_s, stamp_confirm_states: a state stamp further than this from the newest one is
        a jump, believed only once that many consecutive states continue it
        (``runtime.stamps.StampOrder``); until then dropped and counted.
    prediction_wait_s: wall seconds a state s may wait for the prediction of base s-1 when the world
        model is one step behind (it sent s-2): the two come from different processes, so state s
        can overtake P_{s-1} on the way, and judged without it (k = 1: not at all) it would be
        STALE for no reason. The next state, or P_{s-1}, ends the wait at once; 0: never wait.
    """

    control_hz: float = 30.0
    gravity: float = 9.81
    poll_period_s: float = 0.1
    diagnostics_period_s: float = 1.0
    wall_state_timeout_s: float = 1.0
    stamp_tolerance: float = 0.01
    reward_grace_steps: int = 1
    clock_mismatch_warn_s: float = 1.0
    pairing_depth: int = 100
    latch_file: str = ""
    max_stamp_jump_s: float = DEFAULT_MAX_STAMP_JUMP_S
    stamp_confirm_states: int = DEFAULT_STAMP_CONFIRM_STATES
    prediction_wait_s: float = 0.03

    def __post_init__(self) -> None:
        if not isinstance(self.latch_file, str):
            raise ValueError(f"latch_file must be a path string, got {self.latch_file!r}")
        for name in ("control_hz", "gravity", "poll_period_s", "diagnostics_period_s", "stamp_tolerance",
                     "clock_mismatch_warn_s", "max_stamp_jump_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        v = self.prediction_wait_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"prediction_wait_s must be a finite number >= 0, got {v!r}")
        object.__setattr__(self, "prediction_wait_s", float(v))
        v = self.wall_state_timeout_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"wall_state_timeout_s must be a finite number, got {v!r}")
        object.__setattr__(self, "wall_state_timeout_s", float(v))
        if self.stamp_tolerance >= 0.5:
            raise ValueError(f"stamp_tolerance must be < 0.5 control periods, got {self.stamp_tolerance!r}")
        for name, low in (("reward_grace_steps", 0), ("pairing_depth", 1), ("stamp_confirm_states", 1)):
            r = getattr(self, name)
            if isinstance(r, bool) or not isinstance(r, int) or r < low:
                raise ValueError(f"{name} must be an int >= {low}, got {r!r}")

    @property
    def period_ns(self) -> float:
        return NANOSECONDS_PER_SECOND / self.control_hz


NODE_DESCRIPTIONS: Dict[str, str] = {  # ROS parameter descriptions of the fields above
    "control_hz": "control steps per sim second; step index = round(stamp * control_hz)",
    "gravity": "nominal g (m/s^2): world acceleration = R * imu specific force - g",
    "poll_period_s": "wall s between decision polls (STALE); a change of level is published at once",
    "diagnostics_period_s": "wall s between /diagnostics heartbeats",
    "wall_state_timeout_s": "wall s without a state before STALE even if sim time stands still; <= 0: off",
    "stamp_tolerance": "largest distance of a stamp from the step grid (control periods)",
    "reward_grace_steps": "steps a /monitor/errors row waits for the reward error after state t+n",
    "clock_mismatch_warn_s": "warn once when state stamps and node clock differ by more (use_sim_time off?)",
    "pairing_depth": "odometry / imu halves held per topic while waiting for the same-stamp partner",
    "latch_file": "file the trip is persisted to (restored at start-up, cleared by monitor/reset); "
    "empty: off (a deployment should set it)",
    "max_stamp_jump_s": "a state stamp further than this (s) from the newest is a jump, to be confirmed",
    "stamp_confirm_states": "consecutive states that must continue a stamp jump before it is believed",
    "prediction_wait_s": "wall s a state waits for the prediction of the step before when it overtook it; 0: off",
}


__all__ = ["MonitorNodeConfig", "NODE_DESCRIPTIONS"]
