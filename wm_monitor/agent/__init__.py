"""DreamerV3-style agent: world model, actor, critic, checkpoints and the inference API."""
from wm_monitor.agent.agent import Agent, Imagination, Latent, LatentFilter, load_agent
from wm_monitor.agent.checkpoint import CheckpointError
from wm_monitor.agent.presets import PRESETS, ModelConfig, preset

__all__ = ["Agent", "CheckpointError", "Imagination", "Latent", "LatentFilter", "ModelConfig",
           "PRESETS", "load_agent", "preset"]
