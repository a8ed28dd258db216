"""World-model prediction errors and the stop decision (pure logic, no rclpy).

Two scores are computed from the same stream of predictions and observations:

* **Horizon errors** (paper eq. 1 and 2): for base step t,
  ``e_obs_t = 1/n sum_{i=1..n} |x̂_{t+i} - x_{t+i}|`` (averaged over the monitored variables) and
  ``e_rew_t`` likewise. They are known only once state t+n has arrived, and are emitted then with
  their base step t.
* **Early score**: when state x_s arrives it is compared at once with every earlier prediction that
  covered s (made at bases s-1, ..., s-n). Each absolute error is normalised by nominal statistics for
  its (horizon, variable) cell, so every variable counts in units of its own nominal error (as an
  EKF innovation gate divides by the innovation's standard deviation); the normalised errors are
  averaged over the available predictions per variable and combined over variables.

**The early score drives the stop.** The paper's score for base t needs x_{t+n}: with n = 16 at
30 Hz it is 16 steps = 0.53 s late before any smoothing or persistence, which alone exceeds the
0.5 s budget from fault to stop. The early score uses the same predictions but judges each state the
step it arrives, so a fault shows within a step or two. The horizon errors are still emitted (for the
paper's plots and the paper baseline).

Timeline at control step t (see docs/ARCHITECTURE.md, prediction contract)::

    step:        t-2      t-1       t        t+1
    state:       x_{t-2}  x_{t-1}   x_t ---> add_observation(t): early score of x_t against the
                                              predictions made at t-1, t-2, ..., t-n
    prediction:  P_{t-2}  P_{t-1}   P_t ---> add_prediction(t): rows for t+1 .. t+n
    horizon:     add_observation(t) also completes e_obs_{t-n} (prediction P_{t-n} is then fully seen)

The decision (`Decision`) turns the smoothed early score into OK / WARN / ERROR / STALE with a
persistence of k consecutive steps and a latched trip. Time is always passed in; nothing here reads a
clock.
"""
from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

COMBINE_METHODS = ("mean", "max")
ACCUMULATE_METHODS = ("ema", "cusum")


class MonitorState(enum.IntEnum):
    """Monitor verdict. Values equal diagnostic_msgs/DiagnosticStatus levels (OK=0 .. STALE=3)."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of the error tracker (YAML: ``monitor.ros__parameters.score``).

    horizon: prediction length n (rows of each prediction).
    ema_alpha: weight of the newest early score in the exponential moving average (1 = no smoothing).
    combine: how per-variable normalised errors are combined: "mean" or "max" over variables.
    min_predictions: fewest predictions that must cover a state for it to be judged (else STALE).
    max_prediction_age: the early score of a state uses the predictions made at most this many steps
        before it (rows 1..k); 0 = all n. 1 is the one-step baseline. Chosen on development flights
        (``python -m wm_monitor.evaluation.score_selection``): the freshest predictions separate faulty from
        nominal states best, older ones add nominal spread more than signal.
    warmup_steps: states after the first one (of a flight, or after reset) that are not judged: the
        start of a flight (take-off, a filter's recurrent state settling) is not what nominal
        statistics describe, and judging it gave false trips at step 1 on sim flights.
    accumulate: what the decision judges. "ema": the EMA of the early score (``ema_alpha``).
        "cusum": evidence accumulated per variable, ``S_v <- max(0, S_v + z_v - cusum_allowance)``
        on each judged state's normalised per-variable score z_v, combined over the variables
        (``combine``): a small persistent excess (a drifting sensor, a slow loss of thrust) adds
        up instead of being averaged away, and an abrupt one shows at once (``ScoreAccumulator``).
    cusum_allowance: the per-step excess (in nominal-scale units) that "cusum" ignores; above the
        nominal mean of z, so nominal flights do not accumulate.
    """

    horizon: int = 16
    ema_alpha: float = 0.3
    combine: str = "mean"
    min_predictions: int = 1
    max_prediction_age: int = 0
    warmup_steps: int = 16
    accumulate: str = "ema"
    cusum_allowance: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"horizon must be an int >= 1, got {self.horizon!r}")
        if not (0.0 < float(self.ema_alpha) <= 1.0):
            raise ValueError(f"ema_alpha must be in (0, 1], got {self.ema_alpha!r}")
        if self.combine not in COMBINE_METHODS:
            raise ValueError(f"combine must be one of {COMBINE_METHODS}, got {self.combine!r}")
        if not isinstance(self.min_predictions, int) or not (1 <= self.min_predictions <= self.horizon):
            raise ValueError(
                f"min_predictions must be an int in [1, horizon={self.horizon}], got {self.min_predictions!r}")
        if isinstance(self.warmup_steps, bool) or not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be an int >= 0, got {self.warmup_steps!r}")
        k = self.max_prediction_age
        if isinstance(k, bool) or not isinstance(k, int) or not (0 <= k <= self.horizon):
            raise ValueError(f"max_prediction_age must be an int in [0, horizon={self.horizon}] "
                             f"(0 = all), got {k!r}")
        if k and self.min_predictions > k:
            raise ValueError(f"min_predictions={self.min_predictions} exceeds max_prediction_age={k}")
        if self.accumulate not in ACCUMULATE_METHODS:
            raise ValueError(f"accumulate must be one of {ACCUMULATE_METHODS}, got {self.accumulate!r}")
        a = self.cusum_allowance
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a) or a < 0:
            raise ValueError(f"cusum_allowance must be a finite number >= 0, got {a!r}")

    def horizon_mask(self) -> np.ndarray:
        """Boolean (n,) mask of the prediction rows that enter the early score."""
        mask = np.ones(self.horizon, dtype=bool)
        if self.max_prediction_age:
            mask[self.max_prediction_age:] = False
        return mask


@dataclass(frozen=True, eq=False)
class Normaliser:
    """Nominal statistics of the absolute early error, per (horizon row, variable) or per variable.

    ``center`` and ``scale`` have shape (n, m) or (m,); z = (|err| - center) / scale.
    """

    variables: Tuple[str, ...]
    center: np.ndarray
    scale: np.ndarray

    def __post_init__(self) -> None:
        names = tuple(str(v) for v in self.variables)
        if not names or len(set(names)) != len(names):
            raise ValueError(f"normaliser.variables must be distinct non-empty names, got {self.variables!r}")
        center = np.array(self.center, dtype=np.float64)
        scale = np.array(self.scale, dtype=np.float64)
        for label, arr in (("center", center), ("scale", scale)):
            if arr.ndim not in (1, 2) or arr.shape[-1] != len(names):
                raise ValueError(
                    f"normaliser.{label} must have shape (m,) or (n, m) with m={len(names)}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"normaliser.{label} has non-finite entries")
        if center.shape != scale.shape:
            raise ValueError(f"normaliser.center {center.shape} and scale {scale.shape} differ in shape")
        if np.any(scale <= 0.0):
            bad = np.argwhere(scale <= 0.0)[0]
            raise ValueError(f"normaliser.scale must be > 0; entry {tuple(int(b) for b in bad)} is {scale[tuple(bad)]}")
        center.setflags(write=False)
        scale.setflags(write=False)
        object.__setattr__(self, "variables", names)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "scale", scale)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Normaliser):
            return NotImplemented
        return (self.variables == other.variables and np.array_equal(self.center, other.center)
                and np.array_equal(self.scale, other.scale))

    __hash__ = None  # type: ignore[assignment]  # equality by value of mutable-typed arrays

    @property
    def horizon(self) -> Optional[int]:
        """Rows n if the statistics are per horizon row, else None."""
        return int(self.center.shape[0]) if self.center.ndim == 2 else None

    def normalise(self, abs_err: np.ndarray) -> np.ndarray:
        """(n, m) absolute errors -> (n, m) errors in units of nominal scale (NaN stays NaN)."""
        return (abs_err - self.center) / self.scale

    @staticmethod
    def identity(variables: Sequence[str]) -> "Normaliser":
        """center 0, scale 1: the score is the raw mean absolute error (the paper's units)."""
        m = len(variables)
        return Normaliser(tuple(variables), np.zeros(m), np.ones(m))


def _nanmean_rows(values: np.ndarray, axis: int) -> np.ndarray:
    """NaN-ignoring mean that returns NaN (no warning) where nothing is finite.

    (No ``np.errstate`` needed: the divisor is a count >= 1, so the division can neither divide by
    zero nor be invalid; NaN and inf totals pass through without a floating-point flag.)"""
    finite = np.isfinite(values)
    count = finite.sum(axis=axis)
    total = np.where(finite, values, 0.0).sum(axis=axis)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _nanmean_1d(values: np.ndarray) -> float:
    """``float(np.nanmean(values))`` of a 1-D float64 array, at a fraction of its call cost: the same
    operations (NaN -> 0, one ``add.reduce`` over the same contiguous values, divided by the count)."""
    nan = np.isnan(values)
    return float(np.add.reduce(np.where(nan, 0.0, values)) / (values.size - int(np.count_nonzero(nan))))


@functools.lru_cache(maxsize=64)
def _row_mask(config: "TrackerConfig") -> np.ndarray:
    """``config.horizon_mask()[:, None]``, computed once per config (read-only)."""
    mask = config.horizon_mask()[:, None]
    mask.setflags(write=False)
    return mask


def early_score(abs_err: np.ndarray, normaliser: Normaliser, config: TrackerConfig) -> Tuple[
        Optional[float], np.ndarray, int]:
    """Early score of one arriving state from its (n, m) absolute error matrix.

    Row i-1 holds |x̂ - x| of the prediction made i steps before (NaN: no such prediction, or the
    value was non-finite). Returns (score or None, per-variable normalised score (m,), number of
    predictions used). None when fewer than ``config.min_predictions`` predictions are usable.
    The same function serves the online tracker and offline re-scoring in calibration.
    """
    err = np.where(_row_mask(config), abs_err, np.nan)
    used = int(np.isfinite(err).any(axis=1).sum())
    z = normaliser.normalise(err)
    per_var = _nanmean_rows(z, axis=0)
    finite_var = np.isfinite(per_var)
    if used < config.min_predictions or not finite_var.any():
        return None, per_var, used
    finite = per_var[finite_var]
    # finite.mean() is add.reduce(finite) / size; "max" as before
    score = float(np.add.reduce(finite) / finite.size) if config.combine == "mean" else float(finite.max())
    return score, per_var, used


class ExponentialSmoother:
    """EMA y <- alpha x + (1 - alpha) y from y = 0 (no evidence yet); a missing value (None) leaves
    y unchanged. ``value`` is None until the first value came.

    Why from 0 and not from the first value: an EMA started at its first value gives that one
    noisy score the weight of the whole average, so its first states spread as the raw score does
    (sqrt((2 - alpha) / alpha) = 2.4x the EMA's spread at alpha 0.3). On the 20-h long run every
    false stop of every calibrated score detector began at the first state a stop could come
    (warm-up + persistence); the same scores started from 0 had none (docs/detection_report.md,
    session 22). An EWMA control chart starts at the in-control level for the same reason, and the
    CUSUM (``ScoreAccumulator``) starts at 0 too; scores are errors (>= 0) with a nominal level far
    below any threshold, so 0 differs from that level by less than the noise.
    """

    def __init__(self, alpha: float) -> None:
        if not (0.0 < float(alpha) <= 1.0):
            raise ValueError(f"ema_alpha must be in (0, 1], got {alpha!r}")
        self.alpha = float(alpha)
        self.value: Optional[float] = None

    def update(self, x: Optional[float]) -> Optional[float]:
        """Feed one value (None or non-finite: skipped); returns the smoothed value."""
        if x is None or not math.isfinite(x):
            return self.value
        self.value = self.alpha * x + (1.0 - self.alpha) * (0.0 if self.value is None else self.value)
        return self.value

    def reset(self) -> None:
        self.value = None


def smooth_trace(raw: np.ndarray, alpha: float) -> np.ndarray:
    """Offline EMA of a score trace exactly as online: NaN steps keep the last value (NaN before any)."""
    ema = ExponentialSmoother(alpha)
    out = np.full(len(raw), np.nan)
    for k, x in enumerate(np.asarray(raw, dtype=np.float64)):
        y = ema.update(float(x) if np.isfinite(x) else None)
        if y is not None and np.isfinite(x):
            out[k] = y
    return out


class ScoreAccumulator:
    """What the decision judges, fed once per judged state (``TrackerConfig.accumulate``).

    ``update(score, per_variable)`` with the early score and its normalised per-variable scores
    (NaN: a variable not judged this step) returns the statistic: the EMA of ``score`` ("ema"), or
    the per-variable CUSUMs combined over the variables ("cusum"; a variable with a NaN keeps its
    sum). ``per_variable``: the per-variable evidence (the CUSUMs; for "ema" the last scores).
    The online tracker and the offline re-scoring use this one class, so both give the same numbers.
    """

    def __init__(self, config: TrackerConfig, variables: int) -> None:
        self.config = config
        self._ema = ExponentialSmoother(config.ema_alpha)
        self._cusum = config.accumulate == "cusum"
        self._allowance = float(config.cusum_allowance)
        self._sums = np.zeros(int(variables))
        self.reset()

    @property
    def value(self) -> Optional[float]:
        """The statistic after the last judged state (None before the first)."""
        return self._value

    @property
    def per_variable(self) -> np.ndarray:
        """The per-variable evidence after the last judged state: a copy of the CUSUMs, or the last
        judged state's scores ("ema"); NaN before the first."""
        if self._value is None:
            return np.full(self._sums.size, np.nan)
        return self._sums.copy() if self._cusum else self._last

    def reset(self) -> None:
        self._ema.reset()
        self._value: Optional[float] = None
        self._sums[:] = 0.0
        self._last = np.full(self._sums.size, np.nan)

    def update(self, score: Optional[float], per_variable: np.ndarray) -> Optional[float]:
        """Feed one judged state (``score`` None: not judged; nothing changes)."""
        if score is None or not math.isfinite(score):
            return self._value
        if not self._cusum:
            self._last = per_variable
            self._value = self._ema.update(score)
            return self._value
        z = np.asarray(per_variable, dtype=np.float64)
        finite = np.isfinite(z)
        sums = self._sums
        sums[finite] = np.maximum(0.0, sums[finite] + z[finite] - self._allowance)
        used = sums[finite]  # the variables judged now (the early score combines the same ones)
        self._value = float(np.add.reduce(used) / used.size) if self.config.combine == "mean" else float(used.max())
        return self._value


@dataclass(frozen=True)
class HorizonError:
    """Paper eq. 1/2 for one base step, emitted when state base_step + n has arrived (or was passed).

    obs_error is the mean over monitored variables of per_variable; steps_used < n when states were
    lost or non-finite. reward_error is None when no reward pair was usable.
    """

    base_step: int
    obs_error: float
    reward_error: Optional[float]
    per_variable: np.ndarray
    steps_used: int


@dataclass(frozen=True)
class StepUpdate:
    """What one add_observation produced.

    accepted: False for duplicate or too-old states (nothing else is then meaningful).
    score: raw early score (None: not judged, e.g. no prediction covers this step).
    smoothed: the statistic the decision judges after this step (EMA of the early score, or the
        combined per-variable CUSUM: ``TrackerConfig.accumulate``); None when this step was not judged.
    abs_errors: (n, m) |x̂ - x| of the predictions made 1..n steps before (NaN where none).
    per_variable_error: (m,) mean absolute early error per variable (raw units).
    per_variable_score: (m,) normalised early score per variable.
    reward_error: mean |r̂ - r| over the covering predictions (None if none).
    horizon: paper horizon errors completed by this state.
    """

    step: int
    accepted: bool
    score: Optional[float]
    smoothed: Optional[float]
    n_predictions: int
    abs_errors: np.ndarray
    per_variable_error: np.ndarray
    per_variable_score: np.ndarray
    reward_error: Optional[float]
    horizon: Tuple[HorizonError, ...]


@dataclass
class TrackerCounters:
    """Counts of everything unusual the tracker saw (reported on diagnostics)."""

    observations: int = 0
    predictions: int = 0
    duplicate_observations: int = 0
    duplicate_predictions: int = 0
    out_of_order_observations: int = 0
    dropped_old_observations: int = 0
    dropped_old_predictions: int = 0
    late_predictions: int = 0
    missed_steps: int = 0
    uncovered_steps: int = 0
    nonfinite_observation_values: int = 0
    nonfinite_prediction_values: int = 0
    nonfinite_reward_values: int = 0
    empty_horizon_errors: int = 0
    warmup_steps: int = 0

    def as_dict(self) -> Dict[str, int]:
        return dict(self.__dict__)


class ErrorTracker:
    """Pairs predictions with arriving states; computes early and horizon errors. Bounded memory.

    Args:
        monitored_indices: indices into the observation vector that enter the error (12 by contract).
        names: one name per monitored index (default "x<index>").
        config: TrackerConfig (horizon, smoothing, combine ...).
        normaliser: per-variable nominal statistics; None = identity (raw mean absolute error).

    Call ``add_observation(t, ...)`` when state t arrives, then ``add_prediction(t, ...)`` for the
    prediction made at base t. Call ``reset()`` at a new flight (step numbers restart).

    Storage (the per-state cost is a fixed number of numpy calls, not a loop over predictions): the
    stored predictions live in one ``(n + 2, n, m)`` array of slots (at most n are stored, n + 1
    while the oldest is evicted, and one slot stays NaN for rows without a prediction);
    ``_pending`` maps each base step to its slot, in arrival order. ``_acc`` keeps each slot's
    running horizon-error sums and counts. A state gathers the rows of all covering predictions
    with one indexed read and adds to their sums with one indexed add. Every floating-point reduction runs on arrays
    of the same shape and in the same order as the per-prediction loop it replaced (kept in
    ``test/reference_error_tracker.py``), so all outputs are bit-identical to it
    (``test/test_error_tracker_equivalence.py``).
    """

    def __init__(self, monitored_indices: Sequence[int], names: Optional[Sequence[str]] = None,
                 config: TrackerConfig = TrackerConfig(), normaliser: Optional[Normaliser] = None) -> None:
        idx = np.asarray(list(monitored_indices), dtype=np.int64)
        if idx.ndim != 1 or idx.size == 0 or np.any(idx < 0) or len(set(idx.tolist())) != idx.size:
            raise ValueError(f"monitored_indices must be distinct non-negative ints, got {monitored_indices!r}")
        self.indices = idx
        self.names: Tuple[str, ...] = tuple(names) if names is not None else tuple(f"x{i}" for i in idx)
        if len(self.names) != idx.size:
            raise ValueError(f"names has {len(self.names)} entries for {idx.size} monitored_indices")
        self.config = config
        self.normaliser = normaliser if normaliser is not None else Normaliser.identity(self.names)
        if self.normaliser.variables != self.names:
            raise ValueError(
                f"normaliser.variables {self.normaliser.variables} differ from monitored names {self.names}")
        if self.normaliser.horizon is not None and self.normaliser.horizon != config.horizon:
            raise ValueError(
                f"normaliser has {self.normaliser.horizon} horizon rows, tracker horizon is {config.horizon}")
        self.counters = TrackerCounters()
        self._accumulator = ScoreAccumulator(config, idx.size)
        self._max_index = int(idx.max())
        first = int(idx[0])
        # Monitored columns as a slice when they are consecutive (a view, not a fancy-index copy).
        self._columns = (slice(first, first + idx.size)
                         if idx.tolist() == list(range(first, first + idx.size)) else idx)
        # With the identity normaliser and every row in the score, z = (|e| - 0) / 1 = |e| exactly:
        # the per-variable score is then the per-variable error (computed once).
        self._score_is_error = (bool(np.all(self.normaliser.center == 0.0)) and bool(np.all(self.normaliser.scale == 1.0))
                                and not config.max_prediction_age)
        # max_prediction_age 1 with n >= 2: only row 0 can be finite in early_score, so its sums
        # over rows are z[0] + 0.0 in any order (x + 0.0 is exact; it turns -0.0 into 0.0).
        self._score_row0 = config.max_prediction_age == 1 and config.horizon >= 2
        center, scale = self.normaliser.center, self.normaliser.scale
        self._center0 = center[0] if center.ndim == 2 else center
        self._scale0 = scale[0] if scale.ndim == 2 else scale
        self._rows = np.arange(config.horizon)
        self.reset()

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def smoothed(self) -> Optional[float]:
        """Current statistic the decision judges (EMA of the early score, or the combined CUSUM:
        ``TrackerConfig.accumulate``); None before the first judged state."""
        return self._accumulator.value

    @property
    def evidence(self) -> np.ndarray:
        """Per-variable evidence behind :attr:`smoothed` (the CUSUMs, or the last judged state's
        normalised scores for "ema"; NaN where none): what blame reads."""
        return self._accumulator.per_variable

    @property
    def last_step(self) -> Optional[int]:
        """Newest state step accepted (None before any)."""
        return self._last_obs_step

    def reset(self) -> None:
        """Forget predictions, states and smoothing (counters are kept; see counters)."""
        n, m = self.horizon, self.indices.size
        slots = n + 2  # n + 1 for predictions (n stored, one more while evicting) + the empty slot
        self._pending: Dict[int, int] = {}  # base step -> slot, in arrival order
        self._free: List[int] = list(range(n, -1, -1))
        self._empty = n + 1  # never stored to: all NaN, what a row without a prediction reads
        self._pred = np.full((slots, n, m), np.nan)        # predicted monitored variables, NaN = missing
        self._pred_reward = np.full((slots, n), np.nan)    # predicted reward, NaN = missing or none
        # running eq. 1 sums per variable [:, 0] and their counts [:, 1] (small integers, exact in
        # float64): one array, so a state updates both with one indexed add
        self._acc = np.zeros((slots, 2, m))
        self._rew_sum: List[float] = [0.0] * slots         # running eq. 2 sums (Python floats, as before)
        self._rew_count: List[int] = [0] * slots
        self._steps_used: List[int] = [0] * slots          # states compared with the slot's prediction
        self._obs_ring: Dict[int, Tuple[np.ndarray, Optional[float]]] = {}
        self._last_obs_step: Optional[int] = None
        self._first_obs_step: Optional[int] = None
        self._obs_dim: Optional[int] = None
        self._emitted_on_evict: List[HorizonError] = []  # finalised by eviction, reported with the next state
        self._accumulator.reset()

    # ------------------------------------------------------------------ input checks
    def _check_dim(self, field_name: str, dim: int) -> None:
        if dim <= self._max_index:
            raise ValueError(f"{field_name} has {dim} columns; monitored index {self._max_index} needs more")
        if self._obs_dim is None:
            self._obs_dim = dim
        elif dim != self._obs_dim:
            raise ValueError(f"{field_name} has {dim} columns, earlier messages had {self._obs_dim}")

    @staticmethod
    def _check_step(step: int) -> int:
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
            raise ValueError(f"step must be an int, got {step!r}")
        return int(step)

    # ------------------------------------------------------------------ predictions
    def add_prediction(self, step: int, obs_pred: np.ndarray, reward_pred: Optional[np.ndarray] = None) -> None:
        """Store the prediction made at base ``step`` for steps step+1 .. step+n.

        obs_pred: (n, D) raw units; reward_pred: (n,) or None. Non-finite values are kept as
        missing (counted). Duplicates of a stored base are ignored (counted); predictions too old
        to cover any state still to come are back-filled against stored states and finalised.
        """
        step = self._check_step(step)
        pred = np.asarray(obs_pred, dtype=np.float64)
        n = self.horizon
        if pred.ndim != 2 or pred.shape[0] != n:
            raise ValueError(f"obs_pred must have shape ({n}, D), got {pred.shape}")
        self._check_dim("obs_pred", pred.shape[1])
        rew = None
        if reward_pred is not None:
            rew = np.asarray(reward_pred, dtype=np.float64).reshape(-1)
            if rew.shape != (n,):
                raise ValueError(f"reward_pred must have shape ({n},), got {np.shape(reward_pred)}")
            finite_r = np.isfinite(rew)
            if not finite_r.all():
                self.counters.nonfinite_reward_values += int(n - np.count_nonzero(finite_r))
                rew = np.where(finite_r, rew, np.nan)
        self.counters.predictions += 1
        if step in self._pending:
            self.counters.duplicate_predictions += 1
            return
        last = self._last_obs_step
        if last is not None and step + n <= last - n:
            # Covers nothing still stored or to come: it can never be compared.
            self.counters.dropped_old_predictions += 1
            return
        slot = self._free.pop()
        stored = self._pred[slot]
        stored[...] = pred[:, self._columns]
        finite = np.isfinite(stored)
        if not finite.all():
            bad = ~finite
            self.counters.nonfinite_prediction_values += int(np.count_nonzero(bad))
            stored[bad] = np.nan
        self._pred_reward[slot] = np.nan if rew is None else rew
        self._acc[slot] = 0.0
        self._rew_sum[slot], self._rew_count[slot], self._steps_used[slot] = 0.0, 0, 0
        self._pending[step] = slot
        if last is not None and step < last:
            self.counters.late_predictions += 1
            for s, (x, r) in self._obs_ring.items():  # in arrival order: the sums' order as before
                if step < s <= step + n:
                    self._accumulate([slot], [s - step - 1], x, r, None)
        # Keep at most n predictions: older ones cannot cover the next state.
        while len(self._pending) > n:
            oldest = min(self._pending)
            self._finalise(oldest, self._emitted_on_evict)

    # ------------------------------------------------------------------ observations
    def add_observation(self, step: int, obs: np.ndarray, reward: Optional[float] = None) -> StepUpdate:
        """Judge state ``step`` against the predictions covering it; complete horizon errors.

        obs: (D,) raw observation. reward: the reward received on reaching this state, or None.
        """
        step = self._check_step(step)
        x_full = np.asarray(obs, dtype=np.float64).reshape(-1)
        self._check_dim("obs", x_full.shape[0])
        x = x_full[self._columns].copy()
        n, m = self.horizon, self.indices.size
        self.counters.observations += 1
        finite = np.isfinite(x)
        if not finite.all():
            bad = ~finite
            self.counters.nonfinite_observation_values += int(np.count_nonzero(bad))
            x[bad] = np.nan
        r: Optional[float] = None
        if reward is not None:
            r = float(reward)
            if not math.isfinite(r):
                self.counters.nonfinite_reward_values += 1
                r = None
        last = self._last_obs_step
        if step in self._obs_ring or (last is not None and step == last):
            self.counters.duplicate_observations += 1
            return _rejected(step, n, m)
        if last is not None and step < last:
            if step <= last - n:
                self.counters.dropped_old_observations += 1
                return _rejected(step, n, m)
            # Late but still useful for horizon errors; the early verdict for it has passed.
            self.counters.out_of_order_observations += 1
            self._store_obs(step, x, r)
            slots, rows = self._covering(step)
            if slots:
                self._accumulate(slots, rows, x, r, None)
            return _rejected(step, n, m)
        if last is not None and step > last + 1:
            self.counters.missed_steps += step - last - 1
        self._last_obs_step = step
        if self._first_obs_step is None:
            self._first_obs_step = step
        self._store_obs(step, x, r)

        # Row i-1 of the prediction of base step - i, for all i at once (the empty slot where none).
        slot_of_row = [self._empty] * n
        slots: List[int] = []
        rows: List[int] = []
        for b, slot in self._pending.items():
            i = step - b
            if 0 < i <= n:
                slot_of_row[i - 1] = slot
                slots.append(slot)
                rows.append(i - 1)
        index = np.array(slot_of_row)
        abs_err = self._pred[index, self._rows]   # (n, m) gathered copy
        np.subtract(abs_err, x, out=abs_err)
        np.abs(abs_err, out=abs_err)
        finite = np.isfinite(abs_err)
        contrib = np.where(finite, abs_err, 0.0)
        # horizon sums of the covering predictions (the empty slot only ever gets 0)
        self._acc[index] += np.stack((contrib, finite), axis=1)
        steps_used = self._steps_used
        for slot in slots:
            steps_used[slot] += 1
        rew_errs: List[float] = []
        if r is not None and slots:
            self._accumulate_reward(slots, rows, r, rew_errs)
        # = _nanmean_rows(abs_err, axis=0), sharing its isfinite and where
        count = np.add.reduce(finite.view(np.int8), axis=0, dtype=np.int64)  # = finite.sum(axis=0)
        per_var_err = np.where(count > 0, contrib.sum(axis=0) / np.maximum(count, 1), np.nan)
        if self._score_is_error:  # identical to early_score's, without recomputing it
            score, per_var_score, used = self._score_from(finite, per_var_err)
        elif self._score_row0:
            score, per_var_score, used = self._score_row0_from(abs_err, finite)
        else:
            score, per_var_score, used = early_score(abs_err, self.normaliser, self.config)
        if step - self._first_obs_step < self.config.warmup_steps:
            score = None  # warming up: errors are computed and returned, but not judged
            self.counters.warmup_steps += 1
        elif score is None:
            self.counters.uncovered_steps += 1
        smoothed = None if score is None else self._accumulator.update(score, per_var_score)
        horizon: List[HorizonError] = self._emitted_on_evict
        self._emitted_on_evict = []
        done = [b for b in self._pending if b + n <= step]
        if done:
            for b in sorted(done):
                self._finalise(b, horizon)
        return StepUpdate(
            step=step, accepted=True, score=score, smoothed=smoothed, n_predictions=used,
            abs_errors=abs_err, per_variable_error=per_var_err,
            per_variable_score=per_var_score,
            reward_error=float(np.mean(rew_errs)) if rew_errs else None,
            horizon=tuple(horizon))

    # ------------------------------------------------------------------ internals
    def _score_from(self, finite: np.ndarray, per_var_err: np.ndarray) -> Tuple[Optional[float], np.ndarray, int]:
        """``early_score`` for the identity normaliser over all rows, where its z is abs_err itself
        and its per-variable score is ``per_var_err`` (so only the count and the combine remain).
        ``finite``: isfinite(abs_err)."""
        used = int(finite.any(axis=1).sum())
        per_var = per_var_err.copy()
        return self._combine(per_var, used)

    def _score_row0_from(self, abs_err: np.ndarray, finite: np.ndarray) -> Tuple[Optional[float], np.ndarray, int]:
        """``early_score`` with ``max_prediction_age`` 1 (n >= 2): rows 1.. are masked to NaN, so
        each variable's sum over rows is z[0] + 0.0 whatever the order, divided by a count of 1."""
        z0 = (abs_err[0] - self._center0) / self._scale0
        finite_z = np.isfinite(z0)
        per_var = np.where(finite_z, z0 + 0.0, np.nan)
        return self._combine(per_var, int(finite[0].any()), finite_z)

    def _combine(self, per_var: np.ndarray, used: int, finite_var: Optional[np.ndarray] = None) -> Tuple[
            Optional[float], np.ndarray, int]:
        """The end of ``early_score``: the count check and the combine over variables."""
        if finite_var is None:
            finite_var = np.isfinite(per_var)
        if used < self.config.min_predictions or not finite_var.any():
            return None, per_var, used
        finite = per_var[finite_var]
        score = (float(np.add.reduce(finite) / finite.size) if self.config.combine == "mean"
                 else float(finite.max()))
        return score, per_var, used

    def _accumulate_reward(self, slots: List[int], rows: List[int], r: float, rew_errs: Optional[List[float]]) -> None:
        """|r̂ - r| of row ``rows[j]`` of the prediction in ``slots[j]``, appended to ``rew_errs`` in
        slot order (None: not wanted) and added to the slots' eq. 2 sums (Python floats, as before)."""
        rew_sum, rew_count = self._rew_sum, self._rew_count
        for slot, rp in zip(slots, self._pred_reward[slots, rows].tolist()):
            if math.isfinite(rp):
                d = abs(rp - r)
                if rew_errs is not None:
                    rew_errs.append(d)
                rew_sum[slot] += d
                rew_count[slot] += 1

    def _covering(self, step: int) -> Tuple[List[int], List[int]]:
        """Slots and rows of the stored predictions that cover ``step``, in arrival order."""
        n = self.horizon
        slots: List[int] = []
        rows: List[int] = []
        for b, slot in self._pending.items():
            i = step - b
            if 0 < i <= n:
                slots.append(slot)
                rows.append(i - 1)
        return slots, rows

    def _store_obs(self, step: int, x: np.ndarray, r: Optional[float]) -> None:
        self._obs_ring[step] = (x, r)
        newest = self._last_obs_step if self._last_obs_step is not None else step
        cut = newest - self.horizon
        for s in [s for s in self._obs_ring if s <= cut]:
            del self._obs_ring[s]

    def _accumulate(self, slots: List[int], rows: List[int], x: np.ndarray, r: Optional[float],
                    rew_errs: Optional[List[float]]) -> np.ndarray:
        """Compare state (x, r) with row ``rows[j]`` of the prediction in ``slots[j]`` (each slot at
        most once) and add it to those predictions' horizon-error sums; returns the (k, m) |x̂ - x|.
        ``rew_errs``: the |r̂ - r| are appended to it in slot order (None: not wanted).

        A state is compared with a prediction at most once (so no per-prediction "seen" set): a
        new state (newer than any) has never been compared; a late state not in the ring was never
        stored (the ring holds every state within n of the newest); a late prediction is new."""
        e = self._pred[slots, rows]          # (k, m) gathered copy
        np.subtract(e, x, out=e)
        np.abs(e, out=e)
        ok = np.isfinite(e)
        self._acc[slots] += np.stack((np.where(ok, e, 0.0), ok), axis=1)
        steps_used = self._steps_used
        for slot in slots:
            steps_used[slot] += 1
        if r is not None:
            self._accumulate_reward(slots, rows, r, rew_errs)
        return e

    def _finalise(self, base: int, out: List[HorizonError]) -> None:
        slot = self._pending.pop(base)
        self._free.append(slot)
        total, count = self._acc[slot]
        if not count.any():
            self.counters.empty_horizon_errors += 1
            return
        per_var = np.where(count > 0, total / np.maximum(count, 1.0), np.nan)
        rew_count = self._rew_count[slot]
        out.append(HorizonError(
            base_step=base, obs_error=_nanmean_1d(per_var),
            reward_error=self._rew_sum[slot] / rew_count if rew_count else None,
            per_variable=per_var, steps_used=self._steps_used[slot]))


def _rejected(step: int, n: int, m: int) -> StepUpdate:
    """The StepUpdate of a state that was not accepted (duplicate, too old, or late)."""
    nan_m = np.full(m, np.nan)
    return StepUpdate(step, False, None, None, 0, np.full((n, m), np.nan), nan_m, nan_m, None, ())


# ====================================================================== decision
@dataclass(frozen=True)
class DecisionConfig:
    """Thresholds and timing of the stop decision (YAML: ``monitor.ros__parameters.decision``).

    warn_threshold / error_threshold: on the smoothed score; exceeded when score > threshold.
    persistence_steps: consecutive judged steps above error_threshold needed to trip.
    state_timeout_s: with no state for longer than this, the verdict is STALE.
    latch: a trip stays ERROR until reset().
    stale_trip_s: a monitor that cannot judge must not fail open: once a state has been judged
        (warm-up is over), no judged state for longer than this trips the stop with reason
        "stale: ...". Measured from the time of the last judged state: in ``update`` on the
        stamps of the states that arrive unjudged (no prediction covers them: the world model is
        dead or late), in ``trip_stale`` on whatever clock the caller measured (the runtime's poll
        path: no state arrived at all). With 30 Hz states and 0.5 s: 15 unjudged states (0.5 s) do
        not trip, the 16th (0.533 s) does.
    """

    warn_threshold: float
    error_threshold: float
    persistence_steps: int = 3
    state_timeout_s: float = 0.2
    latch: bool = True
    stale_trip_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("warn_threshold", "error_threshold", "state_timeout_s", "stale_trip_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"decision.{name} must be a finite number, got {v!r}")
        if self.warn_threshold > self.error_threshold:
            raise ValueError(
                f"decision.warn_threshold {self.warn_threshold} exceeds error_threshold {self.error_threshold}")
        if isinstance(self.persistence_steps, bool) or not isinstance(self.persistence_steps, int) \
                or self.persistence_steps < 1:
            raise ValueError(f"decision.persistence_steps must be an int >= 1, got {self.persistence_steps!r}")
        if self.state_timeout_s <= 0:
            raise ValueError(f"decision.state_timeout_s must be > 0, got {self.state_timeout_s!r}")
        if self.stale_trip_s <= 0:  # no "off": a monitor that cannot judge must stop the vehicle
            raise ValueError(f"decision.stale_trip_s must be > 0, got {self.stale_trip_s!r}")


@dataclass(frozen=True)
class Verdict:
    """The decision's output: state, whether the stop has tripped, and why."""

    state: MonitorState
    tripped: bool
    score: Optional[float]
    consecutive_over: int
    reason: str
    trip_step: Optional[int] = None
    trip_time: Optional[float] = None


class Decision:
    """OK / WARN / ERROR / STALE from the smoothed score, persistence and a state timeout.

    ``update(score, now, step)`` once per accepted state (score None = could not judge: STALE);
    ``poll(now)`` from a timer, which turns STALE when no state arrived within state_timeout_s.
    WARN shows at once when score > warn_threshold, or while a trip is building up. Judged steps
    above error_threshold count towards persistence; a judged step below resets the count; STALE
    steps neither count nor reset it (they are no evidence either way). A monitor that cannot judge
    says STALE, never OK; a latched trip stays ERROR over everything.

    Never fail open: STALE for longer than ``stale_trip_s`` after the first judged state trips the
    stop ("stale: <why>"); the warm-up at the start of a flight (before the first judged state) is
    deliberate and does not count. ``trip(reason, ...)`` trips from outside (a trip restored from
    the latch file); ``trip_stale(why, now)`` is the poll path's check (no state at all).
    """

    def __init__(self, config: DecisionConfig) -> None:
        self.config = config
        self.reset()

    def reset(self, stale_since: Optional[float] = None) -> None:
        """Clear the trip and all history (a new flight). ``stale_since``: count the stale time
        from then, as if a state had been judged (a reset after the warm-up); None: warm-up again."""
        self._over = 0
        self._tripped = False
        self._trip_step: Optional[int] = None
        self._trip_time: Optional[float] = None
        self._trip_reason = ""
        self._last_time: Optional[float] = None
        self._last_judged: Optional[float] = stale_since  # time of the last judged state (None: warm-up)
        self._verdict = Verdict(MonitorState.STALE, False, None, 0, "no state yet")

    @property
    def tripped(self) -> bool:
        return self._tripped

    @property
    def trip_reason(self) -> str:
        """Why the stop tripped ("" when not tripped)."""
        return self._trip_reason

    @property
    def last_judged_time(self) -> Optional[float]:
        """Time of the last judged state; None before the first one (warm-up)."""
        return self._last_judged

    def trip(self, reason: str, now: Optional[float] = None, step: Optional[int] = None) -> Verdict:
        """Trip the stop for ``reason`` (no-op when already tripped). Returns the verdict."""
        if not self._tripped:
            self._tripped = True
            self._trip_step, self._trip_time, self._trip_reason = step, now, reason
        v = self._verdict
        self._verdict = Verdict(MonitorState.ERROR, True, v.score, self._over, self._trip_reason,
                                self._trip_step, self._trip_time)
        return self._verdict

    def stale_for(self, now: float) -> Optional[float]:
        """Seconds since the last judged state at ``now``; None during warm-up."""
        return None if self._last_judged is None else now - self._last_judged

    def trip_stale(self, why: str, now: float, step: Optional[int] = None) -> Optional[Verdict]:
        """Trip "stale: <why>" when no state was judged for longer than ``stale_trip_s`` before
        ``now`` (and warm-up is over). Returns the verdict when it tripped now, else None."""
        age = self.stale_for(now)
        limit = self.config.stale_trip_s
        if self._tripped or age is None or not age > limit:
            return None
        return self.trip(f"stale: {why} for {age:.3g} s (limit {limit:g} s)", now, step)

    def update(self, score: Optional[float], now: float, step: Optional[int] = None,
               stale_why: str = "no prediction covers the state") -> Verdict:
        """Judge one state. ``now``: its time in seconds (message stamp or node clock);
        ``stale_why``: why it could not be judged when ``score`` is None (the trip reason)."""
        if not math.isfinite(now):
            raise ValueError(f"now must be finite, got {now!r}")
        self._last_time = now
        cfg = self.config
        if score is not None and not math.isfinite(score):
            score = None
        if score is not None:
            self._last_judged = now
            self._over = self._over + 1 if score > cfg.error_threshold else 0
            if not self._tripped and self._over >= cfg.persistence_steps:
                self._tripped = True
                self._trip_step, self._trip_time = step, now
                self._trip_reason = f"score above {cfg.error_threshold:g} for {cfg.persistence_steps} steps"
            elif self._tripped and not cfg.latch and self._over == 0:
                # Unlatched: the trip clears on the first judged step back below error_threshold.
                self._tripped = False
                self._trip_reason = ""
        elif not self._tripped and self.trip_stale(stale_why, now, step) is not None:
            return self._verdict
        if self._tripped:
            state, reason = MonitorState.ERROR, self._trip_reason
        elif score is None:
            state, reason = MonitorState.STALE, stale_why
        elif score > cfg.warn_threshold or self._over > 0:
            state, reason = MonitorState.WARN, f"score {score:.3g} above warn {cfg.warn_threshold:g}"
        else:
            state, reason = MonitorState.OK, f"score {score:.3g}"
        self._verdict = Verdict(state, self._tripped, score, self._over, reason, self._trip_step, self._trip_time)
        return self._verdict

    def poll(self, now: float) -> Verdict:
        """Current verdict at time ``now``; STALE when states stopped arriving (unless tripped)."""
        v = self._verdict
        if v.tripped:
            return v
        if self._last_time is None:
            return Verdict(MonitorState.STALE, False, None, 0, "no state yet")
        age = now - self._last_time
        if age > self.config.state_timeout_s:
            return Verdict(MonitorState.STALE, v.tripped, v.score, v.consecutive_over,
                           f"no state for {age:.3g} s (timeout {self.config.state_timeout_s:g} s)",
                           v.trip_step, v.trip_time)
        return v


def decision_trace(score: Sequence[float], time_s: Sequence[float], config: DecisionConfig) -> List[Verdict]:
    """The verdicts of a fresh :class:`Decision` fed ``score`` per state at ``time_s`` (NaN = not
    judged), exactly as online: the offline benchmark's alarms and a replayed stop come from here."""
    decision = Decision(config)
    return [decision.update(float(x) if np.isfinite(x) else None, float(t), k)
            for k, (x, t) in enumerate(zip(score, time_s))]


def score_error_trace(abs_errors: np.ndarray, normaliser: Normaliser, config: TrackerConfig,
                      steps: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Offline re-scoring of recorded early errors, identical to the online tracker.

    abs_errors: (T, n, m) = StepUpdate.abs_errors of T accepted states. steps: their step numbers
    (StepUpdate.step), which place the warm-up when steps were lost; default 0..T-1. Returns
    (raw (T,), smoothed (T,): the statistic the decision judges) with NaN where a state was not
    judged. Used by calibration (fit the normaliser on raw errors, then score with it) and by the
    detection benchmark.
    """
    errs = np.asarray(abs_errors, dtype=np.float64)
    if errs.ndim != 3 or errs.shape[1] != config.horizon:
        raise ValueError(f"abs_errors must have shape (T, {config.horizon}, m), got {errs.shape}")
    steps_arr = np.arange(errs.shape[0]) if steps is None else np.asarray(steps, dtype=np.int64)
    if steps_arr.shape != (errs.shape[0],):
        raise ValueError(f"steps must have shape ({errs.shape[0]},), got {steps_arr.shape}")
    raw = np.full(errs.shape[0], np.nan)
    acc = ScoreAccumulator(config, errs.shape[2])
    stat = np.full(errs.shape[0], np.nan)
    for k in range(errs.shape[0]):
        if steps_arr[k] - steps_arr[0] < config.warmup_steps:
            continue
        score, per_var, _ = early_score(errs[k], normaliser, config)
        if score is not None:
            raw[k] = score
            stat[k] = acc.update(score, per_var)
    return raw, stat
