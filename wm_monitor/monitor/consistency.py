"""Kinematic consistency of the sensed state (pure logic, no rclpy).

The world model judges each state against a prediction made from the *measured* previous state, so
a sensor that lies consistently (a velocity bias, a position drift) is carried into the prediction
and barely shows in the 1-step error (docs/detection_report.md, sessions 12-13). What such a
sensor cannot do is stay consistent with the other sensors: over a window of W steps,

    R_p = (p_t - p_{t-W}) - dt * sum_{j=t-W+1..t} (v_j + v_{j-1}) / 2     position vs integrated velocity
    R_v = (v_t - v_{t-W}) - dt * sum_{j=t-W+1..t} (a_j + a_{j-1}) / 2     velocity vs integrated acceleration

(trapezoid rule, world frame; ``a`` is the kinematic acceleration rebuilt from the IMU with the
nominal gravity, ``task.sensed_state``). On nominal flights both are integration error only; a
velocity bias b grows R_p by b * W * dt, a position drift shows in R_p, an accelerometer that
disagrees with the motion (or a gravity that is not the nominal one) in R_v. This is what an EKF's
innovation test sees; it needs no model of the vehicle.

Each channel's |R| is normalised by its nominal statistics (a ``Normaliser`` fitted by
``calibrate``), the channels are combined by their maximum, and ``gain`` puts that maximum in the
units of the world-model score: the monitor's statistic is ``max(world-model statistic, gain * c)``
(``combined_statistic``), judged by the same thresholds and persistence. ``calibrate`` sets gain so
that the consistency term alone would trip at the world-model score's own calibrated threshold, then
calibrates the thresholds of the combined statistic (``monitor.calibration.calibrate_with_consistency``).
An ``offset`` (0 by default) is subtracted from the largest channel score before the gain: set at a
high quantile of its nominal values, the term then stays below the world-model statistic on nominal
states and adds to the combined score only where the sensors disagree beyond their nominal spread
(the offset and the gain together map the term's own threshold to the same point).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from wm_monitor.monitor.error_tracker import Normaliser

# the residual channels: "position.x" is position against integrated velocity, "velocity.x"
# velocity against integrated acceleration (named by the reading whose rate is checked)
CHANNELS: Tuple[str, ...] = tuple(f"{g}.{a}" for g in ("position", "velocity") for a in "xyz")
NEEDED_GROUPS: Tuple[str, ...] = ("position", "velocity", "acceleration")
DEFAULT_WINDOW_STEPS = 30  # 1 s at 30 Hz: a 0.1 m/s velocity bias is then 0.1 m of position residual
# Blame: when the residual of the other channel group is at least this fraction of the larger one,
# both disagree and the reading they share (velocity) is blamed; otherwise the larger one's own
# reading (position for R_p, acceleration for R_v). A rule stated here, measured by the benchmark.
SHARED_BLAME_RATIO = 0.5


@dataclass(frozen=True)
class ConsistencyConfig:
    """The consistency term of config/monitor.yaml (section ``consistency``, written by calibrate).

    window_steps: W, the steps integrated over. gain: the factor that puts the combined channel
    score in the world-model score's units. normaliser: nominal |R| statistics over ``CHANNELS``.
    offset: subtracted from the largest normalised channel score before the gain.
    """

    window_steps: int
    gain: float
    normaliser: Normaliser
    offset: float = 0.0

    def __post_init__(self) -> None:
        _check_window(self.window_steps, "consistency.window_steps")
        g = self.gain
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not math.isfinite(g) or g <= 0:
            raise ValueError(f"consistency.gain must be a finite number > 0, got {g!r}")
        o = self.offset
        if isinstance(o, bool) or not isinstance(o, (int, float)) or not math.isfinite(o):
            raise ValueError(f"consistency.offset must be a finite number, got {o!r}")
        if self.normaliser.variables != CHANNELS:
            raise ValueError(f"consistency.normaliser.variables must be {list(CHANNELS)}, "
                             f"got {list(self.normaliser.variables)}")
        if self.normaliser.horizon is not None:
            raise ValueError("consistency.normaliser must have one row per channel (rows: 0)")


def _check_window(w: object, name: str) -> None:
    if isinstance(w, bool) or not isinstance(w, int) or w < 1:
        raise ValueError(f"{name} must be an int >= 1, got {w!r}")


def channel_columns(names: Sequence[str]) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Columns of position, velocity and acceleration (x, y, z each) in the monitored ``names``;
    ValueError naming what is missing."""
    missing = [f"{g}.{a}" for g in NEEDED_GROUPS for a in "xyz" if f"{g}.{a}" not in names]
    if missing:
        raise ValueError(f"the consistency term needs the monitored groups {list(NEEDED_GROUPS)}; "
                         f"missing {missing}")
    cols = [np.array([list(names).index(f"{g}.{a}") for a in "xyz"]) for g in NEEDED_GROUPS]
    return cols[0], cols[1], cols[2]


class KinematicConsistency:
    """The windowed residuals of consecutive states, one state at a time.

    ``update(step, x)`` with the monitored vector ``x`` (in ``names`` order) returns |R| per channel
    (6,), or None while the window is not yet full: after a reset, a skipped step or a non-finite
    value the window starts again (a residual across a gap would integrate what was never seen).
    """

    def __init__(self, names: Sequence[str], dt: float, window_steps: int) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        _check_window(window_steps, "window_steps")
        self._p, self._v, self._a = channel_columns(names)
        self.dt = float(dt)
        self.window_steps = window_steps
        n = window_steps + 1
        self._order = (np.arange(n)[None, :] + np.arange(n)[:, None]) % n  # row s: the ring read from slot s
        self.reset()

    def reset(self) -> None:
        # a ring of the last W + 1 rows (p, v, a), each (3, 3); written in place, read oldest first
        self._ring = np.empty((self.window_steps + 1, 3, 3))
        self._count = 0  # rows written since the window (re)started
        self._last: Optional[int] = None

    def update(self, step: int, x: np.ndarray) -> Optional[np.ndarray]:
        n = self.window_steps + 1
        slot = self._ring[self._count % n]
        slot[0], slot[1], slot[2] = x[self._p], x[self._v], x[self._a]
        finite = bool(np.isfinite(slot).all())
        if self._last is None or step != self._last + 1 or not finite:
            self._count = 0  # the window starts again (this row, if finite, is its first)
            if finite:
                self._ring[0] = slot
        self._last = step
        if not finite:
            return None
        self._count += 1
        if self._count < n:
            return None
        start = self._count % n  # the oldest row; the gather is the window in time order (as stacked)
        w = self._ring[self._order[start]] if start else self._ring  # (W + 1, 3, 3): state, (p, v, a), axis
        rates = w[:, 1:3]  # what p and v integrate: v and a
        integral = self.dt * (rates.sum(axis=0) - 0.5 * (rates[0] + rates[-1]))  # trapezoid, (2, 3)
        residual = (w[-1, 0:2] - w[0, 0:2]) - integral
        return np.abs(residual).reshape(-1)


def channel_scores(abs_residual: np.ndarray, normaliser: Normaliser) -> np.ndarray:
    """Normalised per-channel scores (6,) of |R| (the early score's convention, (|R| - centre) / scale)."""
    return normaliser.normalise(abs_residual)


def consistency_score(abs_residual: Optional[np.ndarray], config: ConsistencyConfig) -> Optional[float]:
    """gain * (the largest normalised channel score - offset) (None when there is no residual)."""
    if abs_residual is None:
        return None
    return float(config.gain * (np.max(channel_scores(abs_residual, config.normaliser)) - config.offset))


def combined_statistic(world_model: Optional[float], abs_residual: Optional[np.ndarray],
                       config: Optional[ConsistencyConfig]) -> Tuple[Optional[float], bool]:
    """What the decision judges: the larger of the world-model statistic and the consistency score,
    and whether the consistency score was the larger. A state the world model does not judge (None)
    is not judged (the monitor's STALE semantics stay the world model's)."""
    if world_model is None or config is None:
        return world_model, False
    c = consistency_score(abs_residual, config)
    if c is not None and c > world_model:
        return c, True
    return world_model, False


def blamed_group(abs_residual: np.ndarray, normaliser: Normaliser) -> str:
    """The reading a consistency trip blames (``SHARED_BLAME_RATIO``): velocity when both residuals
    disagree, else position (R_p alone) or acceleration (R_v alone)."""
    z = channel_scores(abs_residual, normaliser)
    zp, zv = float(np.max(z[:3])), float(np.max(z[3:]))
    if min(zp, zv) >= SHARED_BLAME_RATIO * max(zp, zv):
        return "velocity"
    return "position" if zp > zv else "acceleration"


def consistency_residuals(obs: np.ndarray, names: Sequence[str], dt: float, window_steps: int,
                          steps: Optional[np.ndarray] = None) -> np.ndarray:
    """Offline |R| (T, 6) of recorded monitored vectors ``obs`` (T, m) (NaN where none), computed by
    the online class, so calibration and the monitor see the same numbers."""
    x = np.asarray(obs, dtype=np.float64)
    steps_arr = np.arange(x.shape[0]) if steps is None else np.asarray(steps, dtype=np.int64)
    kc = KinematicConsistency(names, dt, window_steps)
    out = np.full((x.shape[0], len(CHANNELS)), np.nan)
    for k in range(x.shape[0]):
        r = kc.update(int(steps_arr[k]), x[k])
        if r is not None:
            out[k] = r
    return out


__all__ = ["CHANNELS", "DEFAULT_WINDOW_STEPS", "NEEDED_GROUPS", "SHARED_BLAME_RATIO", "ConsistencyConfig",
           "KinematicConsistency", "blamed_group", "channel_columns", "channel_scores", "combined_statistic",
           "consistency_residuals", "consistency_score"]
