"""Speed of FlightEnv.step and ScriptedController.act (control steps per second, 1 thread).

    .venv/bin/python benchmarks/bench_flight_env.py [--steps 900]
"""
import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from wm_monitor.task.flight_env import FlightEnv
from wm_monitor.task.scripted_controller import make_controller


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=900, help="control steps to time (30 Hz)")
    args = parser.parse_args()
    env = FlightEnv(episode_seconds=args.steps / 30.0 + 1.0)
    ctrl = make_controller(env)
    obs = env.reset(seed=0)
    t_env = t_ctrl = 0.0
    for _ in range(args.steps):
        t0 = time.perf_counter()
        action = ctrl(obs)
        t1 = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(action)
        t2 = time.perf_counter()
        t_ctrl += t1 - t0
        t_env += t2 - t1
        if terminated or truncated:
            obs = env.reset(seed=0)
    env.close()
    print(f"FlightEnv.step: {args.steps / t_env:.0f} steps/s ({1e3 * t_env / args.steps:.2f} ms/step)")
    print(f"ScriptedController.act: {args.steps / t_ctrl:.0f} calls/s ({1e6 * t_ctrl / args.steps:.0f} us/call)")
    print(f"real-time factor at 30 Hz: {args.steps / 30.0 / (t_env + t_ctrl):.1f}x")


if __name__ == "__main__":
    main()
