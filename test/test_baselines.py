"""Baseline detectors on synthetic data, through the shared threshold / persistence machinery."""
import math
import os

import numpy as np
import pytest

from wm_monitor.monitor.baselines import (AttitudeLimitDetector, BaselineConfig, EarlyScoreDetector, LinearDynamicsModel,
                                  LinearModelDetector, PaperHorizonDetector, StepInput, baseline_config_from_dict,
                                  load_baseline_config, one_step_detector, run_detector)
from wm_monitor.monitor.calibration import CalibrationConfig, calibrate_thresholds
from wm_monitor.monitor.error_tracker import Decision, DecisionConfig, TrackerConfig

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
N = 4
HZ = 30.0


def ramp_flight(steps, pred_error_by_horizon):
    """State x_t = (t, 2t); the prediction at base t for t+i is off by pred_error_by_horizon[i-1] on x0."""
    out = []
    for t in range(steps):
        obs = np.array([t, 2.0 * t])
        pred = np.stack([[t + i, 2.0 * (t + i)] for i in range(1, N + 1)]).astype(float)
        pred[:, 0] += pred_error_by_horizon
        out.append(StepInput(step=t, obs=obs, obs_pred=pred))
    return out


def test_paper_horizon_detector_is_known_n_steps_late():
    err = np.array([1.0, 2.0, 3.0, 4.0])
    det = PaperHorizonDetector([0, 1], horizon=N, ema_alpha=1.0)
    scores = run_detector(det, ramp_flight(12, err))
    assert np.all(np.isnan(scores[:N]))           # e_obs_0 needs state 0 + n
    np.testing.assert_allclose(scores[N:], err.mean() / 2)  # eq. 1: mean over horizon, over 2 variables
    assert det.last_base_steps == (11 - N,)


def test_one_step_detector_sees_only_the_first_prediction():
    err = np.array([0.0, 3.0, 3.0, 3.0])          # i = 1 perfect, later horizons wrong
    one = run_detector(one_step_detector([0, 1], config=TrackerConfig(horizon=N, ema_alpha=1.0, warmup_steps=0)),
                       ramp_flight(10, err))
    ours = run_detector(EarlyScoreDetector([0, 1], config=TrackerConfig(horizon=N, ema_alpha=1.0, warmup_steps=0)),
                        ramp_flight(10, err))
    np.testing.assert_allclose(one[1:], 0.0)
    assert np.all(ours[N:] == pytest.approx(2.25 / 2))  # mean(0, 3, 3, 3) on one of 2 variables
    assert math.isnan(one[0])


def simulate_linear(rng, steps, B_scale=1.0, noise=1e-3, smooth=False):
    A = np.array([[1.0, 0.1], [-0.2, 0.95]])
    B = np.array([[0.0], [0.5]]) * B_scale
    c = np.array([0.01, -0.02])
    x = np.zeros((steps, 2))
    if smooth:  # slowly varying actions, as a controller gives: holding a_t over the horizon is close
        a = np.sin(0.05 * np.arange(steps) + rng.uniform(0, 2 * np.pi))[:, None]
    else:       # rich excitation for the fit
        a = rng.uniform(-1, 1, (steps, 1))
    for t in range(steps - 1):
        x[t + 1] = A @ x[t] + B @ a[t] + c + rng.normal(0, noise, 2)
    return x, a, (A, B, c)


def test_linear_model_fit_recovers_dynamics_and_rolls_out():
    rng = np.random.default_rng(0)
    x, a, (A, B, c) = simulate_linear(rng, 2000)
    model = LinearDynamicsModel.fit([(x, a)])
    np.testing.assert_allclose(model.A, A, atol=5e-3)
    np.testing.assert_allclose(model.B, B, atol=5e-3)
    np.testing.assert_allclose(model.c, c, atol=5e-3)
    exact = LinearDynamicsModel(A, B, c)
    roll = exact.rollout(np.array([1.0, 0.0]), np.array([0.5]), 3)
    x1 = A @ [1.0, 0.0] + B @ [0.5] + c
    np.testing.assert_allclose(roll[0], x1)
    np.testing.assert_allclose(roll[2], A @ (A @ x1 + B @ [0.5] + c) + B @ [0.5] + c)
    with pytest.raises(ValueError, match="finite transitions"):
        LinearDynamicsModel.fit([(x[:3], a[:3])])


def test_linear_model_detector_flags_an_actuator_change():
    rng = np.random.default_rng(1)
    x, a, _ = simulate_linear(rng, 3000)
    model = LinearDynamicsModel.fit([(x, a)])
    cfg = TrackerConfig(horizon=N, ema_alpha=0.5)

    def scores(B_scale, seed):
        xs, acts, _ = simulate_linear(np.random.default_rng(seed), 400, B_scale, smooth=True)
        steps = [StepInput(t, xs[t], action=acts[t]) for t in range(len(xs))]
        return run_detector(LinearModelDetector(model, [0, 1], config=cfg), steps)

    nominal = [scores(1.0, s) for s in range(2, 6)]
    th = calibrate_thresholds(nominal, persistence_steps=3, control_hz=HZ,
                              config=CalibrationConfig(false_alarm_target_per_hour=0.0))
    faulty = scores(3.0, 9)                  # actuator gain tripled
    d = Decision(DecisionConfig(th.warn_threshold, th.error_threshold, th.persistence_steps))
    trips = [d.update(None if np.isnan(s) else float(s), now=k / HZ, step=k).tripped for k, s in enumerate(faulty)]
    assert any(trips) and trips.index(True) < 20
    assert np.nanmedian(faulty) > 5 * max(np.nanmedian(n) for n in nominal)


def quat_about(axis, angle):
    q = np.zeros(4)
    q[axis] = math.sin(angle / 2)
    q[3] = math.cos(angle / 2)
    return q


def test_attitude_limit_trips_after_the_trigger_time():
    det = AttitudeLimitDetector(attitude_index=1, roll_limit_deg=60.0, pitch_limit_deg=60.0, trigger_time_s=0.3)
    cfg = det.decision_config(HZ)
    assert cfg.persistence_steps == 10     # 10 samples at 30 Hz span 0.3 s
    dec = Decision(cfg)
    tip_at = 5
    trip = None
    for k in range(40):
        angle = math.radians(70) if k >= tip_at else math.radians(10)
        obs = np.concatenate([[0.0], quat_about(0, angle), [0.0]])
        s = det.update(StepInput(k, obs))
        if k >= tip_at:
            assert s == pytest.approx(70 / 60)
        if dec.update(s, now=k / HZ, step=k).tripped and trip is None:
            trip = k
    assert (trip - tip_at) / HZ == pytest.approx(0.3)
    # 50 degrees never trips
    dec.reset()
    for k in range(40):
        obs = np.concatenate([[0.0], quat_about(1, math.radians(50)), [0.0]])
        assert not dec.update(det.update(StepInput(k, obs)), now=k / HZ).tripped


def test_baseline_config_file_and_validation():
    cfg = load_baseline_config(os.path.join(REPO, "config", "baselines.yaml"))
    assert cfg == BaselineConfig()
    with pytest.raises(ValueError, match="unknown key.*roll_limit"):
        baseline_config_from_dict({"attitude_limit": {"roll_limit": 60}})
    with pytest.raises(ValueError, match="paper_horizon.min_steps_used must be an integer"):
        baseline_config_from_dict({"paper_horizon": {"min_steps_used": 2.5}})
    with pytest.raises(ValueError, match="unknown section"):
        baseline_config_from_dict({"kalman": {}})
