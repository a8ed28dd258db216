"""Headless flight speed: ms per control step of ``headless_flight.fly`` (sim + policy + batched
world-model predictions + our monitor + every baseline), and the wall time it implies for the
default detection suite on 2 workers.

    taskset -c 0 .venv/bin/python benchmarks/bench_headless_flight.py --model models/envelope_aa.pt

Target: the default suite (config/detection_suite.yaml, 1.64 flight-hours) in <= 20 minutes with
2 workers; the script prints the estimate from the measured cost per step.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


from wm_monitor.agent.agent import load_agent  # noqa: E402
from wm_monitor.common.paths import SHIPPED_MODEL  # noqa: E402
from wm_monitor.monitor.baselines import LinearDynamicsModel  # noqa: E402
from wm_monitor.evaluation.detection_suite import DEFAULT_SUITE, load_suite  # noqa: E402
from wm_monitor.monitor.error_tracker import TrackerConfig  # noqa: E402
from wm_monitor.task.flight_env import FlightEnv  # noqa: E402
from wm_monitor.evaluation.headless_flight import DetectorBank, fly, monitored_variables  # noqa: E402

SUITE_BUDGET_S = 20 * 60.0
GROUPS = ("position", "velocity", "acceleration", "angular_velocity")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=os.path.join(REPO, SHIPPED_MODEL))
    ap.add_argument("--seconds", type=float, default=20.0, help="episode length")
    ap.add_argument("--flights", type=int, default=3)
    args = ap.parse_args()
    agent = load_agent(args.model)
    env = FlightEnv(episode_seconds=args.seconds)
    idx, names = monitored_variables(agent.layout, GROUPS)
    att = agent.layout.slice("attitude").start
    warm = fly(agent, env, 0, DetectorBank(idx, names, att, TrackerConfig(), agent_names=agent.layout.names))
    lin = LinearDynamicsModel.fit([(warm.obs, warm.actions[:-1])])
    rows = []
    for label, bank in (("monitor + all baselines", DetectorBank(idx, names, att, TrackerConfig(), linear_model=lin, agent_names=agent.layout.names)),
                        ("monitor only", DetectorBank(idx, names, att, TrackerConfig(), detectors=("early",), agent_names=agent.layout.names))):
        steps, wall = 0, 0.0
        for k in range(args.flights):
            t0 = time.perf_counter()
            rec = fly(agent, env, 1 + k, bank)
            wall += time.perf_counter() - t0
            steps += rec.steps
        rows.append((label, 1e3 * wall / steps, steps))
    env.close()
    suite = load_suite(DEFAULT_SUITE)
    suite_steps = sum(s.episodes * (s.episode_seconds * 30 + 1) for s in suite.scenarios)
    for label, ms, steps in rows:
        est = suite_steps * ms / 1e3 / 2
        print(f"{label:25s}: {ms:6.2f} ms per control step ({steps} steps) -> default suite on 2 workers "
              f"~{est / 60:.1f} min (budget {SUITE_BUDGET_S / 60:.0f} min)")


if __name__ == "__main__":
    main()
