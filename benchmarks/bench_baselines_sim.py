"""Monitor pipeline on real sim flights, before any world model exists: the linear-model and
attitude-limit baselines with the shared calibration, decision and detection metrics.

Flies the scripted controller on the square course: nominal flights to fit the linear model and to
calibrate (separate seeds), then held-out nominal flights and faulty flights (push, actuator).
Prints per-detector detection rate, delays, false alarms per flight-hour and AUROC.

    taskset -c 0 .venv/bin/python benchmarks/bench_baselines_sim.py --seconds 20 --flights 4
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from sim_bridge.faults import FaultSchedule  # noqa: E402
from wm_monitor.monitor.baselines import (AttitudeLimitDetector, LinearDynamicsModel, LinearModelDetector,  # noqa: E402
                                  StepInput, load_baseline_config, run_detector)
from wm_monitor.monitor.calibration import CalibrationConfig, calibrate_from_traces, false_trip_stats  # noqa: E402
from wm_monitor.evaluation.detection_metrics import FlightTrace, summarise  # noqa: E402
from wm_monitor.monitor.error_tracker import Decision, DecisionConfig, TrackerConfig, score_error_trace  # noqa: E402
from wm_monitor.task.flight_env import FlightEnv, rollout  # noqa: E402
from wm_monitor.task.scripted_controller import make_controller  # noqa: E402

GRACE_S = 1.0
FAULTS = {
    "push": [{"type": "push", "start": 8.0, "duration": 0.1, "delta_v": [1.5, 1.0, 0.0]}],
    "actuator": [{"type": "actuator", "start": 8.0, "motor": 2, "factor": 0.6}],
}


def fly(seconds: float, seed: int, faults=None):
    env = FlightEnv(faults=FaultSchedule.from_config(faults) if faults else None, episode_seconds=seconds)
    try:
        ctl = make_controller(env, seed=seed)
        ro = rollout(env, ctl, seed=seed)
        return ro, env.layout, env.dt
    finally:
        env.close()


def steps_of(ro):
    """StepInput per observed state s = 0..T-1 (the action chosen at s is known)."""
    return [StepInput(s, ro.obs[s].astype(np.float64), action=ro.actions[s],
                      reward=float(ro.rewards[s - 1]) if s else None) for s in range(len(ro))]


def truth_of(ro):
    """fault_active[t] is at step t's end = state t + 1."""
    return np.concatenate([[False], ro.fault_active[:-1]])


def alarms(score, cfg: DecisionConfig, dt: float):
    d = Decision(cfg)
    return np.array([d.update(None if np.isnan(s) else float(s), now=k * dt, step=k).tripped
                     for k, s in enumerate(score)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--flights", type=int, default=4, help="flights per set (fit, calibrate, test, each fault)")
    ap.add_argument("--persistence", type=int, default=3)
    args = ap.parse_args()
    t0 = time.perf_counter()
    bcfg = load_baseline_config(os.path.join(REPO, "config", "baselines.yaml"))
    k = args.flights
    fit_set = [fly(args.seconds, 100 + i) for i in range(k)]
    layout, dt = fit_set[0][1], fit_set[0][2]
    hz = 1.0 / dt
    model = LinearDynamicsModel.fit([(ro.obs, ro.actions) for ro, _, _ in fit_set], rcond=bcfg.linear_model.rcond)
    idx, names = layout.monitored_indices, layout.monitored_names
    tcfg = TrackerConfig(horizon=16, ema_alpha=bcfg.linear_model.ema_alpha)

    def linear_errors(ro):
        det = LinearModelDetector(model, idx, names, tcfg)
        det.reset()
        errs = []
        for s in steps_of(ro):
            det.update(s)
            errs.append(det.last_update.abs_errors)
        return np.stack(errs)

    cal_seeds = [200 + i for i in range(k)]
    cal = calibrate_from_traces([linear_errors(fly(args.seconds, s)[0]) for s in cal_seeds], names, cal_seeds, hz,
                                tcfg, args.persistence, CalibrationConfig(false_alarm_target_per_hour=0.0))
    nz = cal.normaliser
    lin_cfg = cal.decision_config()
    att = AttitudeLimitDetector(layout.slice("attitude").start, bcfg.attitude_limit.roll_limit_deg,
                                bcfg.attitude_limit.pitch_limit_deg, bcfg.attitude_limit.trigger_time_s)
    att_cfg = att.decision_config(hz)
    print(f"linear model: calibrated on {k} flights ({cal.flight_hours * 3600:.0f} s): "
          f"warn {cal.warn_threshold:.3g}, error {cal.error_threshold:.3g}, k={cal.persistence_steps}")

    test_sets = {"nominal": [fly(args.seconds, 300 + i)[0] for i in range(k)]}
    for name, faults in FAULTS.items():
        test_sets[name] = [fly(args.seconds, 400 + i, faults)[0] for i in range(k)]
    held = [score_error_trace(linear_errors(ro), nz, tcfg)[1] for ro in test_sets["nominal"]]
    st = false_trip_stats(held, cal.error_threshold, cal.persistence_steps, hz)
    print(f"linear model on held-out nominal: {st.tripped_flights}/{st.flights} flights tripped")
    for set_name, flights in test_sets.items():
        for det_name in ("linear", "attitude_limit"):
            traces = []
            for ro in flights:
                if det_name == "linear":
                    score = score_error_trace(linear_errors(ro), nz, tcfg)[1]
                    cfg = lin_cfg
                else:
                    score = run_detector(att, steps_of(ro))
                    cfg = att_cfg
                t = np.arange(len(score)) * dt
                traces.append(FlightTrace(t, score, alarms(score, cfg, dt), truth_of(ro)))
            s = summarise(traces, GRACE_S)
            print(f"{set_name:9s} {det_name:15s} detected {s.detected}/{s.faulty_flights} "
                  f"median delay {s.delays.median_s:.3f} s p90 {s.delays.p90_s:.3f} s "
                  f"false alarms {s.false_alarms} in {s.nominal_hours * 3600:.0f} s "
                  f"AUROC {s.auroc:.3f}")
    print(f"wall time {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
