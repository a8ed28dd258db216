"""The MAVLink demo against the ROS-bridge demo: same seed, same push, same model; anomaly scores.

    python benchmarks/mavlink_demo_agreement.py --out runs/mavlink_agreement      # flies both demos (~2 min)
    python benchmarks/mavlink_demo_agreement.py --ros-bag A.mcap --mavlink-bag B.mcap

Same physics, different transport: MAVLink carries float32 (states, setpoints), the ROS topics
float64. The pass rule was fixed before the first comparison, from a measured float32 effect, not
from the comparison itself:

* **F32**, the float32 effect on the score: the ROS flight's bag replayed offline (``replay``,
  predictions recomputed) twice, as recorded and with every state field (/odom, /imu) rounded to
  float32 as MAVLink rounds it; F32 = the largest |difference| of the smoothed score over the steps
  before the fault (step < fault step). It is what the rounding of one state does to its score.
* **Scores before the fault**: on every step both live monitors judged (``/monitor/errors``),
  |smoothed_mavlink - smoothed_ros| <= TOLERANCE_FACTOR x F32 + ATOL. The factor (10) covers
  what the replay cannot: the MAVLink vehicle also flies float32 setpoints, so its trajectory
  drifts from the ROS one by a few float32 ulps per step through the closed loop (a stable loop:
  the drift stays bounded, it does not grow with every step).
* **Trip step**: equal, or within TRIP_STEPS (1) of the ROS demo's.

Prints both trips, the common steps, the measured F32, the largest differences (absolute and
relative to the score) and PASS / FAIL per rule. Exit status 0 when all pass.
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

TOLERANCE_FACTOR = 10.0
ATOL = 1e-6
TRIP_STEPS = 1
FAULT_STEP = 240  # the default demo's push (config/faults/push_paper.yaml: 8.0 s at 30 Hz)
HZ = 30
DEMO_TIMEOUT_S = 600


def fly(vehicle: str, out: Path) -> Path:
    """One demo flight (``python -m wm_monitor.tools.demo``); the bag's path."""
    out.mkdir(parents=True, exist_ok=True)
    run = subprocess.run([sys.executable, "-m", "wm_monitor.tools.demo", "--vehicle", vehicle, "--out", str(out),
                          "--no-plot"], cwd=REPO, capture_output=True, text=True, timeout=DEMO_TIMEOUT_S)
    print(f"--- demo --vehicle {vehicle} (exit {run.returncode})\n" + run.stdout[-1200:], flush=True)
    bags = sorted(out.glob("*/flight.mcap"))
    if run.returncode != 0 or not bags:
        raise SystemExit(f"demo --vehicle {vehicle} failed:\n{run.stderr[-3000:]}")
    return bags[-1]


def live_scores(bag) -> Dict[int, Tuple[float, float]]:
    """step -> (smoothed, raw) of the live monitor (stamps on the 30 Hz grid from 0)."""
    return {int(round(stamp * HZ / 1e9)): v for stamp, v in bag.live.errors.items()}


def _round_fields(obj, names: List[str]) -> None:
    for name in names:
        setattr(obj, name, float(np.float32(getattr(obj, name))))


def round_states_to_float32(bag) -> None:
    """Every state field as MAVLink carries it (float32), in place."""
    for step in bag.steps.values():
        if step.odom is not None:
            pose, twist = step.odom.pose.pose, step.odom.twist.twist
            _round_fields(pose.position, ["x", "y", "z"])
            _round_fields(pose.orientation, ["x", "y", "z", "w"])
            _round_fields(twist.linear, ["x", "y", "z"])
            _round_fields(twist.angular, ["x", "y", "z"])
        if step.imu is not None:
            _round_fields(step.imu.orientation, ["x", "y", "z", "w"])
            _round_fields(step.imu.angular_velocity, ["x", "y", "z"])
            _round_fields(step.imu.linear_acceleration, ["x", "y", "z"])


def float32_effect(ros_bag_path: str) -> Tuple[float, int]:
    """F32 (module docstring) and the number of pre-fault steps it was measured on."""
    from wm_monitor.tools import replay

    config = replay.load_replay_config()
    as_recorded = replay.replay_offline(replay.load_bag(ros_bag_path), config)
    rounded_bag = replay.load_bag(ros_bag_path)
    round_states_to_float32(rounded_bag)
    rounded = replay.replay_offline(rounded_bag, config)
    a = {r.step: r.smoothed for r in as_recorded.rows if r.step < FAULT_STEP}
    b = {r.step: r.smoothed for r in rounded.rows if r.step < FAULT_STEP}
    common = sorted(set(a) & set(b))
    return max(abs(a[s] - b[s]) for s in common), len(common)


def compare(ros_path: str, mav_path: str) -> int:
    from wm_monitor.tools import replay

    ros, mav = replay.load_bag(ros_path), replay.load_bag(mav_path)
    f32, f32_steps = float32_effect(ros_path)
    tolerance = TOLERANCE_FACTOR * f32 + ATOL
    a, b = live_scores(ros), live_scores(mav)
    common = sorted(set(a) & set(b))
    pre = [s for s in common if s < FAULT_STEP]
    diffs = np.array([abs(a[s][0] - b[s][0]) for s in pre])
    raw = np.array([abs(a[s][1] - b[s][1]) for s in pre if math.isfinite(a[s][1]) and math.isfinite(b[s][1])])
    rel = np.array([abs(a[s][0] - b[s][0]) / max(abs(a[s][0]), 1e-12) for s in pre])
    post = [s for s in common if s >= FAULT_STEP]
    post_rel = [abs(a[s][0] - b[s][0]) / max(abs(a[s][0]), 1e-12) for s in post]
    print(f"ROS bag:     {ros_path}\nMAVLink bag: {mav_path}")
    print(f"trip step:   ROS {ros.live.trip_step}, MAVLink {mav.live.trip_step}")
    print(f"judged:      ROS {len(a)}, MAVLink {len(b)}, both {len(common)} ({len(pre)} before step {FAULT_STEP})")
    print(f"F32 (float32 rounding of the ROS flight's states, replayed): {f32:.3g} over {f32_steps} steps "
          f"-> tolerance {TOLERANCE_FACTOR:g} x F32 + {ATOL:g} = {tolerance:.3g}")
    print(f"before the fault: smoothed max |diff| {diffs.max():.3g} (median {np.median(diffs):.3g}), "
          f"max relative {rel.max():.3g}; raw max |diff| {raw.max() if raw.size else math.nan:.3g}")
    if post:
        print(f"from the fault on ({len(post)} common steps): smoothed max relative diff {max(post_rel):.3g}")
    ok_trip = (ros.live.trip_step is not None and mav.live.trip_step is not None
               and abs(ros.live.trip_step - mav.live.trip_step) <= TRIP_STEPS)
    ok_scores = bool(pre) and float(diffs.max()) <= tolerance
    print(f"rule trip step within {TRIP_STEPS}: {'PASS' if ok_trip else 'FAIL'}")
    print(f"rule scores before the fault within {tolerance:.3g}: {'PASS' if ok_scores else 'FAIL'} "
          f"(max diff / tolerance = {float(diffs.max()) / tolerance:.3g})")
    return 0 if ok_trip and ok_scores else 1


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ros-bag", default=None)
    parser.add_argument("--mavlink-bag", default=None)
    parser.add_argument("--out", default="runs/mavlink_agreement", help="where the two demos fly (when no bags)")
    args = parser.parse_args(argv)
    ros = args.ros_bag or str(fly("sim", Path(args.out) / "ros"))
    mav = args.mavlink_bag or str(fly("mavlink", Path(args.out) / "mavlink"))
    return compare(ros, mav)


if __name__ == "__main__":
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sys.exit(main())
