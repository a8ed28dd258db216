"""The error tracker's algorithm before the vectorised ring (main at d3860ac), kept verbatim as
the reference that ``test_error_tracker_equivalence.py`` compares the shipped ``ErrorTracker``
with: one Python object per stored prediction and a loop over them per state. Only the names
changed (``Reference...``); the dataclasses it returns are the shipped ones. Do not "fix" it: it
is the definition of the outputs the fast tracker must reproduce bit for bit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.monitor.error_tracker import (ExponentialSmoother, HorizonError, Normaliser, StepUpdate,
                                              TrackerConfig, TrackerCounters)


def _nanmean_rows(values: np.ndarray, axis: int) -> np.ndarray:
    """NaN-ignoring mean that returns NaN (no warning) where nothing is finite."""
    finite = np.isfinite(values)
    count = finite.sum(axis=axis)
    total = np.where(finite, values, 0.0).sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)



def reference_early_score(abs_err: np.ndarray, normaliser: Normaliser, config: TrackerConfig) -> Tuple[
        Optional[float], np.ndarray, int]:
    """Early score of one arriving state from its (n, m) absolute error matrix.

    Row i-1 holds |x̂ - x| of the prediction made i steps before (NaN: no such prediction, or the
    value was non-finite). Returns (score or None, per-variable normalised score (m,), number of
    predictions used). None when fewer than ``config.min_predictions`` predictions are usable.
    The same function serves the online tracker and offline re-scoring in calibration.
    """
    err = np.where(config.horizon_mask()[:, None], abs_err, np.nan)
    used = int(np.any(np.isfinite(err), axis=1).sum())
    z = normaliser.normalise(err)
    per_var = _nanmean_rows(z, axis=0)
    if used < config.min_predictions or not np.any(np.isfinite(per_var)):
        return None, per_var, used
    finite = per_var[np.isfinite(per_var)]
    score = float(finite.mean()) if config.combine == "mean" else float(finite.max())
    return score, per_var, used



@dataclass
class _StoredPrediction:
    """One stored prediction and its running horizon-error sums."""

    obs: np.ndarray            # (n, m) predicted monitored variables
    reward: Optional[np.ndarray]  # (n,) or None
    err_sum: np.ndarray        # (m,)
    err_count: np.ndarray      # (m,)
    rew_sum: float = 0.0
    rew_count: int = 0
    steps_seen: set = field(default_factory=set)



class ReferenceErrorTracker:
    """Pairs predictions with arriving states; computes early and horizon errors. Bounded memory.

    Args:
        monitored_indices: indices into the observation vector that enter the error (12 by contract).
        names: one name per monitored index (default "x<index>").
        config: TrackerConfig (horizon, smoothing, combine ...).
        normaliser: per-variable nominal statistics; None = identity (raw mean absolute error).

    Call ``add_observation(t, ...)`` when state t arrives, then ``add_prediction(t, ...)`` for the
    prediction made at base t. Call ``reset()`` at a new flight (step numbers restart).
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
        self._smoother = ExponentialSmoother(config.ema_alpha)
        self.reset()

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def smoothed(self) -> Optional[float]:
        """Current EMA of the early score (None before the first judged state)."""
        return self._smoother.value

    @property
    def evidence(self) -> np.ndarray:
        """The last judged state's normalised per-variable scores (the "ema" accumulation's evidence)."""
        return self._evidence

    @property
    def last_step(self) -> Optional[int]:
        """Newest state step accepted (None before any)."""
        return self._last_obs_step

    def reset(self) -> None:
        """Forget predictions, states and smoothing (counters are kept; see counters)."""
        self._pending: Dict[int, _StoredPrediction] = {}
        self._obs_ring: Dict[int, Tuple[np.ndarray, Optional[float]]] = {}
        self._last_obs_step: Optional[int] = None
        self._first_obs_step: Optional[int] = None
        self._obs_dim: Optional[int] = None
        self._emitted_on_evict: List[HorizonError] = []  # finalised by eviction, reported with the next state
        self._smoother.reset()
        self._evidence = np.full(self.indices.size, np.nan)

    # ------------------------------------------------------------------ input checks
    def _check_dim(self, field_name: str, dim: int) -> None:
        if dim <= int(self.indices.max()):
            raise ValueError(f"{field_name} has {dim} columns; monitored index {int(self.indices.max())} needs more")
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
            bad_r = ~np.isfinite(rew)
            if bad_r.any():
                self.counters.nonfinite_reward_values += int(bad_r.sum())
                rew = np.where(bad_r, np.nan, rew)
        self.counters.predictions += 1
        if step in self._pending:
            self.counters.duplicate_predictions += 1
            return
        last = self._last_obs_step
        if last is not None and step + n <= last - n:
            # Covers nothing still stored or to come: it can never be compared.
            self.counters.dropped_old_predictions += 1
            return
        monitored = pred[:, self.indices]
        bad = ~np.isfinite(monitored)
        if bad.any():
            self.counters.nonfinite_prediction_values += int(bad.sum())
            monitored = np.where(bad, np.nan, monitored)
        m = self.indices.size
        entry = _StoredPrediction(obs=monitored, reward=rew, err_sum=np.zeros(m), err_count=np.zeros(m, dtype=np.int64))
        self._pending[step] = entry
        if last is not None and step < last:
            self.counters.late_predictions += 1
            for s, (x, r) in self._obs_ring.items():
                if step < s <= step + n:
                    self._accumulate(step, entry, s, x, r)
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
        x = x_full[self.indices].copy()
        bad = ~np.isfinite(x)
        n, m = self.horizon, self.indices.size
        nan_nm = np.full((n, m), np.nan)
        nan_m = np.full(m, np.nan)
        self.counters.observations += 1
        if bad.any():
            self.counters.nonfinite_observation_values += int(bad.sum())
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
            return StepUpdate(step, False, None, None, 0, nan_nm, nan_m, nan_m, None, ())
        if last is not None and step < last:
            if step <= last - n:
                self.counters.dropped_old_observations += 1
                return StepUpdate(step, False, None, None, 0, nan_nm, nan_m, nan_m, None, ())
            # Late but still useful for horizon errors; the early verdict for it has passed.
            self.counters.out_of_order_observations += 1
            self._store_obs(step, x, r)
            for b, entry in self._pending.items():
                if b < step <= b + n:
                    self._accumulate(b, entry, step, x, r)
            return StepUpdate(step, False, None, None, 0, nan_nm, nan_m, nan_m, None, ())
        if last is not None and step > last + 1:
            self.counters.missed_steps += step - last - 1
        self._last_obs_step = step
        if self._first_obs_step is None:
            self._first_obs_step = step
        self._store_obs(step, x, r)

        abs_err = nan_nm.copy()
        rew_errs: List[float] = []
        for b, entry in self._pending.items():
            i = step - b
            if 1 <= i <= n:
                abs_err[i - 1] = np.abs(entry.obs[i - 1] - x)
                if r is not None and entry.reward is not None and np.isfinite(entry.reward[i - 1]):
                    rew_errs.append(abs(float(entry.reward[i - 1]) - r))
                self._accumulate(b, entry, step, x, r)
        score, per_var_score, used = reference_early_score(abs_err, self.normaliser, self.config)
        if step - self._first_obs_step < self.config.warmup_steps:
            score = None  # warming up: errors are computed and returned, but not judged
            self.counters.warmup_steps += 1
        elif score is None:
            self.counters.uncovered_steps += 1
        smoothed = None if score is None else self._smoother.update(score)
        if score is not None:
            self._evidence = per_var_score
        horizon: List[HorizonError] = list(self._emitted_on_evict)
        self._emitted_on_evict = []
        for b in sorted(b for b in self._pending if b + n <= step):
            self._finalise(b, horizon)
        return StepUpdate(
            step=step, accepted=True, score=score, smoothed=smoothed, n_predictions=used,
            abs_errors=abs_err, per_variable_error=_nanmean_rows(abs_err, axis=0),
            per_variable_score=per_var_score,
            reward_error=float(np.mean(rew_errs)) if rew_errs else None,
            horizon=tuple(horizon))

    # ------------------------------------------------------------------ internals
    def _store_obs(self, step: int, x: np.ndarray, r: Optional[float]) -> None:
        self._obs_ring[step] = (x, r)
        newest = self._last_obs_step if self._last_obs_step is not None else step
        for s in [s for s in self._obs_ring if s <= newest - self.horizon]:
            del self._obs_ring[s]

    def _accumulate(self, base: int, entry: _StoredPrediction, s: int, x: np.ndarray, r: Optional[float]) -> None:
        if s in entry.steps_seen:
            return
        entry.steps_seen.add(s)
        e = np.abs(entry.obs[s - base - 1] - x)
        ok = np.isfinite(e)
        entry.err_sum += np.where(ok, e, 0.0)
        entry.err_count += ok
        if r is not None and entry.reward is not None and np.isfinite(entry.reward[s - base - 1]):
            entry.rew_sum += abs(float(entry.reward[s - base - 1]) - r)
            entry.rew_count += 1

    def _finalise(self, base: int, out: List[HorizonError]) -> None:
        entry = self._pending.pop(base)
        if not entry.err_count.any():
            self.counters.empty_horizon_errors += 1
            return
        with np.errstate(invalid="ignore", divide="ignore"):
            per_var = np.where(entry.err_count > 0, entry.err_sum / np.maximum(entry.err_count, 1), np.nan)
        out.append(HorizonError(
            base_step=base, obs_error=float(np.nanmean(per_var)),
            reward_error=entry.rew_sum / entry.rew_count if entry.rew_count else None,
            per_variable=per_var, steps_used=len(entry.steps_seen)))
