"""Train the DreamerV3-style agent from scratch on a gym-like vector environment (``wm_monitor.envs``).

RL in imagination only (no demonstrations, no behaviour cloning), as DreamerV3:

  1. prefill: ``prefill_steps`` env steps of uniform random actions seed the replay; the observation
     standardisation (``WorldModel.set_normaliser``) is fitted on them (image models: the fixed
     ``agent.conv.image_normaliser``);
  2. loop until ``total_env_steps`` (or ``max_wall_minutes``): ``updates_per_collect`` gradient steps
     (``agent.learner``: world model, then actor + critic on imagined rollouts), then ``collect_steps``
     env steps with actions sampled from the actor's distribution.

The gradient step is the quadcopter trainer's (``tools/train.py``), shared through ``agent.learner``.
Writes ``<out>/log.csv`` and the checkpoint ``<out>/model.pt`` (loadable with ``load_agent(path,
env.layout, act_dim=env.act_dim)``).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional

import numpy as np
import torch

from wm_monitor.agent.actor_critic import actor_input
from wm_monitor.agent.agent import Agent
from wm_monitor.agent.conv import image_normaliser
from wm_monitor.agent.learner import Learner, UpdateSettings, fit_observation_normaliser
from wm_monitor.agent.presets import OBS_IMAGE, ModelConfig, preset
from wm_monitor.agent.replay import ReplayBuffer
from wm_monitor.common.provenance import git_commit
from wm_monitor.common.strict_config import require_positive_ints, strict_dataclass
from wm_monitor.task.observation import ActionScaling
from wm_monitor.tools.train import (TRAIN_SEED_BASE, VALIDATION_SEED_BASE, device_info, machine_info,
                                    resolve_device)

TRAIN_ENV_SOURCES = ("wm_monitor/agent", "wm_monitor/envs", "wm_monitor/tools/train_env.py", "config")
"""What a run's '-dirty' flag looks at."""
# Pure RL in imagination: the actor's REINFORCE term at full weight, no behaviour cloning.
RL_WEIGHT = 1.0
BC_WEIGHT = 0.0
LAST_EPISODES = 10  # the training return is the mean over this many last finished episodes


@dataclass(frozen=True)
class EnvTrainConfig:
    """The ``train`` section of a paper reproduction's YAML (unknown keys are rejected)."""

    seed: int = 0
    preset: str = "default"
    model: Dict[str, Any] = field(default_factory=dict)  # overrides of the preset
    update: Dict[str, Any] = field(default_factory=dict)  # overrides of agent.learner.UpdateSettings
    threads: int = 1
    device: str = "cpu"
    prefill_steps: int = 2500
    total_env_steps: int = 100_000
    updates_per_collect: int = 1
    collect_steps: int = 8  # env steps per cycle: the replay ratio is updates * B * T / collect_steps
    replay_capacity: int = 500_000
    log_every: int = 100  # updates
    eval_every: int = 2500  # updates
    eval_episodes: int = 1
    max_wall_minutes: float = 170.0
    obs_std_min: float = 0.01  # floor of the per-variable observation std (constant variables)

    def __post_init__(self) -> None:
        require_positive_ints(self, ("threads", "prefill_steps", "total_env_steps", "updates_per_collect", "collect_steps",
                     "replay_capacity", "log_every", "eval_every", "eval_episodes"), "train")
        for name in ("model", "update"):
            if not isinstance(getattr(self, name), dict):
                raise ValueError(f"train.{name} must be a mapping of overrides, got {getattr(self, name)!r}")
        if not self.max_wall_minutes > 0:
            raise ValueError(f"train.max_wall_minutes must be > 0, got {self.max_wall_minutes!r}")
        self.update_settings()  # a bad update key fails here, naming it
        if self.prefill_steps < self.update_settings().seq_len:
            raise ValueError(f"train.prefill_steps {self.prefill_steps} is shorter than a replay window "
                             f"(update.seq_len {self.update_settings().seq_len})")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "EnvTrainConfig":
        """Strict: unknown keys and wrong types raise ValueError naming the key."""
        return strict_dataclass(cls, data, "train")

    def model_config(self) -> ModelConfig:
        """The preset with this config's overrides."""
        return preset(self.preset, **self.model)

    def update_settings(self) -> UpdateSettings:
        """``UpdateSettings`` with this config's overrides."""
        return strict_dataclass(UpdateSettings, self.update, "train.update")


class EnvCollector:
    """Steps one env with random actions (prefill) or actions sampled from the actor; fills the replay."""

    def __init__(self, env: Any, agent: Agent, replay: ReplayBuffer, seed: int,
                 rng: np.random.Generator, device: torch.device) -> None:
        self.env, self.agent, self.replay = env, agent, replay
        self.seed, self.rng, self.device = seed, rng, device
        self.filter = agent.new_filter()
        self.obs: Optional[np.ndarray] = None
        self.episodes_started = 0
        self.env_steps = 0
        self.ret = 0.0
        self.returns: List[float] = []  # finished episodes' returns

    def _sample(self) -> np.ndarray:
        agent = self.agent
        latent = self.filter.update(self.obs, self.env.last_action)
        with torch.no_grad():
            h, z = latent.h.to(self.device), latent.z.to(self.device)
            inp = actor_input(agent.wm, agent.wm.features(h, z), latent.obs.to(self.device),
                              agent.cfg.actor_obs_input)
            action = agent.ac.actor(inp).sample().clamp(-1.0, 1.0)
        return action[0].cpu().numpy().astype(np.float64)

    def run(self, steps: int, random: bool = False) -> None:
        """Collect ``steps`` env steps (uniform random actions when ``random``)."""
        for _ in range(steps):
            if self.obs is None:
                self.obs = self.env.reset(seed=TRAIN_SEED_BASE + self.seed * 100_000 + self.episodes_started)
                self.episodes_started += 1
                self.filter.reset()
                self.replay.add(self.obs, np.zeros(self.env.act_dim, np.float32), 0.0, True, False)
                self.ret = 0.0
            action = self.rng.uniform(-1.0, 1.0, self.env.act_dim) if random else self._sample()
            obs, reward, terminated, truncated, _ = self.env.step(action)
            self.replay.add(obs, self.env.last_action.astype(np.float32), reward, False, terminated)
            self.obs, self.ret, self.env_steps = obs, self.ret + reward, self.env_steps + 1
            if terminated or truncated:
                self.returns.append(self.ret)
                self.obs = None


def evaluate_return(agent: Agent, env: Any, episodes: int, seed_base: int) -> float:
    """Mean return of the deterministic actor (as deployed) over ``episodes``."""
    total = []
    for i in range(episodes):
        filt = agent.new_filter()
        obs, done, ret = env.reset(seed=seed_base + i), False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.act(filt.update(obs, env.last_action)))
            ret += reward
            done = terminated or truncated
        total.append(ret)
    return float(np.mean(total))


def train_env(cfg: EnvTrainConfig, make_env: Callable[[], Any], out_dir: Path,
              provenance: Optional[Mapping[str, Any]] = None, progress: bool = True) -> Path:
    """Train on ``make_env()`` envs; writes ``out_dir``/log.csv and returns ``out_dir``/model.pt."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    device = resolve_device(cfg.device)
    commit = git_commit(TRAIN_ENV_SOURCES)
    env, eval_env = make_env(), make_env()
    # ActionScaling is the quadcopter's command mapping; other envs take the actor's [-1, 1] actions
    # as they are, so the checkpoint carries the (unused) default.
    agent = Agent(cfg.model_config(), env.layout, ActionScaling(), env.act_dim)
    replay = ReplayBuffer(cfg.replay_capacity, env.obs_dim, env.act_dim)
    collector = EnvCollector(env, agent, replay, cfg.seed, rng, device)
    start = time.monotonic()
    collector.run(cfg.prefill_steps, random=True)
    if agent.cfg.obs_kind == OBS_IMAGE:
        agent.wm.set_normaliser(*image_normaliser(env.obs_dim))
    else:
        fit_observation_normaliser(agent, replay, cfg.obs_std_min)
    for module in (agent.wm, agent.ac):
        module.to(device)
    learner = Learner(agent, cfg.update_settings(), device)
    out_dir.mkdir(parents=True, exist_ok=True)
    updates, window, eval_return = 0, [], float("nan")
    deadline = cfg.max_wall_minutes * 60.0
    with open(out_dir / "log.csv", "w", newline="", encoding="utf-8") as log_file:
        writer: Optional[csv.DictWriter] = None
        while collector.env_steps < cfg.total_env_steps and time.monotonic() - start < deadline:
            for _ in range(cfg.updates_per_collect):
                window.append(learner.update(replay, rng, RL_WEIGHT, BC_WEIGHT))
                updates += 1
                if updates % cfg.eval_every == 0:
                    eval_return = evaluate_return(agent, eval_env, cfg.eval_episodes, VALIDATION_SEED_BASE)
                if updates % cfg.log_every == 0:
                    row = {k: float(np.mean([w[k] for w in window])) for k in window[0]}
                    window = []
                    recent = collector.returns[-LAST_EPISODES:]
                    row.update({"updates": updates, "env_steps": collector.env_steps,
                                "wall_s": round(time.monotonic() - start, 1),
                                "episodes": len(collector.returns),
                                "train_return": float(np.mean(recent)) if recent else float("nan"),
                                "eval_return": eval_return})
                    if writer is None:
                        writer = csv.DictWriter(log_file, fieldnames=list(row))
                        writer.writeheader()
                    writer.writerow(row)
                    log_file.flush()
                    if progress:
                        print(f"updates {updates} env steps {collector.env_steps} wall {row['wall_s']:.0f} s "
                              f"train return {row['train_return']:.1f} eval return {eval_return:.1f}", flush=True)
            collector.run(cfg.collect_steps)
    wall = time.monotonic() - start
    eval_return = evaluate_return(agent, eval_env, cfg.eval_episodes, VALIDATION_SEED_BASE)
    env.close()
    eval_env.close()
    for module in (agent.wm, agent.ac):
        module.to("cpu")
        module.eval()
    prov = {"git_commit": commit, "env_steps": int(collector.env_steps), "updates": int(updates),
            "seed": int(cfg.seed), "wall_time_s": float(wall), "machine": machine_info(),
            "device": device_info(device), "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "metrics": {"eval_return": eval_return,
                        "train_return": float(np.mean(collector.returns[-LAST_EPISODES:]))
                        if collector.returns else float("nan")},
            "train_config": json.dumps(dataclasses.asdict(cfg), sort_keys=True)}
    prov.update(provenance or {})
    return agent.save(out_dir / "model.pt", prov)
