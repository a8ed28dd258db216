"""Monitored episodes of a vector env (the paper's other systems) and the detection numbers of the
early score (pure logic, no rclpy).

One episode, at each step k (the monitor's timeline, ``monitor.error_tracker``)::

    tracker.add_observation(k, x_k, r_k)           # early error of x_k; completes eq. 1/2 of base k-n
    latent_k = filter.update(x_k, a_{k-1});  a_k = act(latent_k)
    tracker.add_prediction(k, imagine(latent_k, n, first_action=a_k))   # rows for k+1 .. k+n
    x_{k+1}, r_{k+1} = env.step(a_k)

Eq. 1 / eq. 2 (paper) come per base step 0 .. T-n of a T-step episode (T - n + 1 values). The early
score is calibrated on nominal episodes (``calibration.calibrate_from_traces``: normaliser and
thresholds) and replayed through ``Decision`` on other nominal and on changed episodes: a trip on a
nominal episode, or before the change, is a false alarm; the delay is trip step - change step.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from wm_monitor.agent.agent import Agent
from wm_monitor.common.units import SECONDS_PER_HOUR
from wm_monitor.monitor.calibration import CalibrationConfig, calibrate_from_traces
from wm_monitor.monitor.error_tracker import (DecisionConfig, ErrorTracker, TrackerConfig, decision_trace,
                                              score_error_trace)
from wm_monitor.monitor.params import Calibration


@dataclass
class EpisodeTrace:
    """What one monitored episode recorded (step k = state x_k; T = steps taken)."""

    seed: int
    measured: np.ndarray  # (T + 1, m) monitored variables of x_0 .. x_T
    predicted: np.ndarray  # (T + 1, m) the same as predicted ``figure_age`` steps before (NaN: none)
    eq1: np.ndarray  # (T - n + 1,) paper eq. 1 per base step 0 .. T - n
    eq2: np.ndarray  # (T - n + 1,) paper eq. 2 (NaN where no reward pair was usable)
    abs_errors: np.ndarray  # (T + 1, n, m) the early errors of each state (StepUpdate.abs_errors)
    ret: float
    change_step: Optional[int]


def run_episode(agent: Agent, env: Any, seed: int, tracker_config: TrackerConfig,
                figure_age: int) -> EpisodeTrace:
    """One episode of the deterministic actor with the world model's predictions tracked."""
    if not 1 <= figure_age <= tracker_config.horizon:
        raise ValueError(f"figure_age must be in [1, horizon={tracker_config.horizon}], got {figure_age}")
    layout, n = agent.layout, tracker_config.horizon
    cols = layout.monitored_indices
    tracker = ErrorTracker(cols, layout.monitored_names, tracker_config)
    filt = agent.new_filter()
    obs, reward = env.reset(seed=seed), None
    measured, abs_errors, eq1, eq2 = [], [], {}, {}
    predicted: Dict[int, np.ndarray] = {}
    ret, k, done = 0.0, 0, False
    while True:
        update = tracker.add_observation(k, obs, reward)
        measured.append(obs[cols].astype(np.float64))
        abs_errors.append(update.abs_errors)
        for h in update.horizon:
            eq1[h.base_step] = h.obs_error
            eq2[h.base_step] = np.nan if h.reward_error is None else h.reward_error
        if done:
            break
        action = agent.act(filt.update(obs, env.last_action))
        imag = agent.imagine(filt.latent, n, first_action=action)
        tracker.add_prediction(k, imag.obs, imag.reward)
        predicted[k + figure_age] = imag.obs[figure_age - 1, cols]
        obs, reward, terminated, truncated, _ = env.step(action)
        ret += reward
        k += 1
        done = terminated or truncated
    bases = range(k - n + 1)
    nan_row = np.full(cols.size, np.nan)
    change = getattr(env, "change", None)
    return EpisodeTrace(
        seed=seed, measured=np.array(measured), ret=float(ret),
        predicted=np.array([predicted.get(s, nan_row) for s in range(k + 1)]),
        eq1=np.array([eq1.get(b, np.nan) for b in bases]), eq2=np.array([eq2.get(b, np.nan) for b in bases]),
        abs_errors=np.array(abs_errors), change_step=None if change is None else int(change.at_step))


def calibrate(nominal: Sequence[EpisodeTrace], agent: Agent, tracker_config: TrackerConfig,
              persistence_steps: int, control_hz: float, config: CalibrationConfig) -> Calibration:
    """Normaliser and thresholds of the early score from nominal episodes."""
    return calibrate_from_traces([t.abs_errors for t in nominal], agent.layout.monitored_names,
                                 [t.seed for t in nominal], control_hz, tracker_config, persistence_steps, config)


def early_trip(trace: EpisodeTrace, calibration: Calibration, tracker_config: TrackerConfig,
               decision: DecisionConfig, dt: float) -> tuple:
    """(smoothed early score (T + 1,), the step the stop trips or None) of one episode."""
    _, smoothed = score_error_trace(trace.abs_errors, calibration.normaliser, tracker_config)
    verdicts = decision_trace(smoothed, np.arange(smoothed.size) * dt, decision)
    trips = [k for k, v in enumerate(verdicts) if v.tripped]
    return smoothed, (trips[0] if trips else None)


def detection_numbers(nominal_trips: Sequence[Optional[int]], changed_trips: Sequence[Optional[int]],
                      change_step: int, dt: float, nominal_steps: int) -> dict:
    """Delays (steps, s) on changed episodes, misses, false alarms (before the change; on nominal
    episodes, also per hour of nominal episodes)."""
    delays = [t - change_step for t in changed_trips if t is not None and t >= change_step]
    early = sum(1 for t in changed_trips if t is not None and t < change_step)
    nominal_alarms = sum(1 for t in nominal_trips if t is not None)
    hours = nominal_steps * dt / SECONDS_PER_HOUR
    return {
        "changed_episodes": len(changed_trips),
        "detected": len(delays),
        "missed": sum(1 for t in changed_trips if t is None),
        "false_alarms_before_change": early,
        "delay_steps": [int(d) for d in delays],
        "delay_s": [float(d * dt) for d in delays],
        "median_delay_s": float(np.median(delays) * dt) if delays else None,
        "nominal_episodes": len(nominal_trips),
        "nominal_false_alarms": nominal_alarms,
        "nominal_hours": hours,
        "nominal_false_alarms_per_hour": nominal_alarms / hours if hours > 0 else None,
    }


def eq1_change_ratios(nominal: Sequence[EpisodeTrace], changed: Sequence[EpisodeTrace], window_steps: int,
                      target: float) -> dict:
    """How far the change raises eq. 1: per changed episode, the mean eq. 1 of the base steps in
    [change, change + window_steps) (predictions made after the change, compared with what the
    changed system did) over the nominal level (the mean eq. 1 of every base step of the nominal
    episodes); None where the episode has no such base step. ``reaching_target``: episodes whose
    ratio is >= ``target``."""
    if window_steps < 1:
        raise ValueError(f"window_steps must be >= 1, got {window_steps}")
    level = np.concatenate([t.eq1[np.isfinite(t.eq1)] for t in nominal]) if nominal else np.zeros(0)
    if level.size == 0 or not np.mean(level) > 0:
        raise ValueError("the nominal episodes have no positive eq. 1 to compare with")
    nominal_level = float(np.mean(level))
    ratios: List[Optional[float]] = []
    for trace in changed:
        if trace.change_step is None:
            raise ValueError(f"episode (seed {trace.seed}) has no change step")
        window = trace.eq1[trace.change_step:trace.change_step + window_steps]
        window = window[np.isfinite(window)]
        ratios.append(float(np.mean(window)) / nominal_level if window.size else None)
    known = [r for r in ratios if r is not None]
    return {"nominal_eq1": nominal_level, "window_steps": int(window_steps), "target": float(target),
            "ratios": ratios, "median_ratio": float(np.median(known)) if known else None,
            "reaching_target": sum(1 for r in known if r >= target)}


def finite_list(values: np.ndarray) -> List[Optional[float]]:
    """A float array as a JSON list (NaN -> None)."""
    return [float(v) if np.isfinite(v) else None for v in np.asarray(values, dtype=np.float64).reshape(-1)]
