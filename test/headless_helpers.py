"""Shared helpers of the headless-flight, calibrate and benchmark tests: a hovering tiny checkpoint.

The checkpoint is an untrained tiny agent whose actor's last layer is set to output the hover
command (zero rates, hover thrust), so short test flights stay airborne; nothing is asked of the
world model's quality.
"""
from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from sim_bridge.quadcopter import QuadcopterSim, SimConfig
from wm_monitor.agent import Agent, preset
from wm_monitor.observation import ActionScaling, default_layout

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


def hovering_checkpoint(path: Path, seed: int = 0) -> Path:
    """Write the tiny hovering checkpoint to ``path``."""
    torch.manual_seed(seed)
    agent = Agent(preset("tiny"), default_layout(), ActionScaling.from_sim_config(SimConfig()))
    last = [m for m in agent.ac.actor.net.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
        last.bias[3] = math.atanh(hover_action())
    return agent.save(path, PROVENANCE)
