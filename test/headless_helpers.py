"""Shared helpers of the headless-flight, calibrate and benchmark tests: a hovering tiny checkpoint.

The checkpoint is an untrained tiny agent whose actor's last layer is set to output the hover
command (zero rates, hover thrust), so short test flights stay airborne; nothing is asked of the
world model's quality.
"""
from __future__ import annotations

import math
import shutil
from pathlib import Path

import torch
import yaml
from torch import nn

from sim_bridge.quadcopter import QuadcopterSim, SimConfig
from wm_monitor.agent import Agent, preset
from wm_monitor.evaluation.detection_suite import REPO_ROOT
from wm_monitor.task.observation import ActionScaling, default_layout

FLIGHT_S = 3.0  # short enough that the open-loop hover stays airborne
PROVENANCE = {"git_commit": "test", "env_steps": 0, "updates": 0, "seed": 0, "wall_time_s": 0.0,
              "metrics": {}}


def hover_action() -> float:
    """Normalised thrust action of the sim's hover command."""
    cfg = SimConfig()
    sim = QuadcopterSim(cfg)
    try:
        return float(ActionScaling.from_sim_config(cfg).to_action([0.0, 0.0, 0.0, sim.hover_thrust])[3])
    finally:
        sim.close()


def hovering_checkpoint(path: Path, seed: int = 0, actor_obs_input: bool = False) -> Path:
    """Write the tiny hovering checkpoint to ``path`` (``actor_obs_input`` as the shipped preset)."""
    torch.manual_seed(seed)
    agent = Agent(preset("tiny", actor_obs_input=actor_obs_input), default_layout(),
                  ActionScaling.from_sim_config(SimConfig()))
    last = [m for m in agent.ac.actor.net.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
        last.bias[3] = math.atanh(hover_action())
    return agent.save(path, PROVENANCE)


def tiny_suite(tmp: Path, ckpt: Path, **calibration) -> Path:
    """A suite file with a few 3-s calibration flights and a copy of config/monitor.yaml."""
    monitor = tmp / "monitor.yaml"
    shutil.copy(REPO_ROOT / "config" / "monitor.yaml", monitor)
    cal = {"seed_base": 200000, "flights": 3, "holdout_seed_base": 300000, "holdout_flights": 2,
           "episode_seconds": FLIGHT_S, "false_alarm_target_per_hour": 1.0}
    cal.update(calibration)
    doc = {"suite": {"name": "tiny", "model": str(ckpt), "monitor_config": str(monitor),
                     "detector_calibration": str(tmp / "detectors.json"), "workers": 1},
           "calibration": cal,
           "scenarios": [{"name": "nominal", "episodes": 1, "seed_base": 400000, "episode_seconds": FLIGHT_S},
                         {"name": "push", "fault": {"type": "push", "duration": 0.1, "delta_v": [0.8, 0.6, 0.0]},
                          "start": 1.5, "start_jitter_s": 0.5, "episodes": 2, "seed_base": 410000,
                          "episode_seconds": FLIGHT_S}]}
    path = tmp / "suite.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path
