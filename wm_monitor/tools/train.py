"""``train``: fit the DreamerV3-style agent on the square course (pure torch + FlightEnv, no rclpy).

    train --config config/train_envelope_aa.yaml            # from scratch (the shipped model)
    train --config config/train_envelope_aa.yaml --resume   # continue from <run_dir>/train_state.pt
    train --plot runs/default                            # redraw <run_dir>/curves.png from log.csv

Phases (all in one loop, world model trained throughout):
  1. demonstrations: the scripted controller flies ``demo_episodes`` episodes with correlated
     exploration noise added to the executed action; every step is labelled with the noiseless
     controller action (DART-style) and seeds the replay buffer.
  2. pretraining (``pretrain_updates``): world model + behaviour cloning of the actor on posterior
     latents + critic on imagined rollouts (no RL gradient for the actor yet).
  3. Dreamer: world model + actor (REINFORCE on imagined lambda-returns, normalised, plus a BC term
     of weight ``bc_weight``) + critic; every ``updates_per_collect`` updates the *learned actor*
     flies ``collect_steps`` env steps (with small exploration noise) into the replay, labelled with
     the scripted controller's action for those observations (DAgger) for the BC term.

A config file may start with ``extends: other.yaml`` (relative to its folder) and give only what it
changes: the other file's settings with these on top, nested mappings (``model``) merged key by key
(the fine-tuning runs, e.g. config/train_envelope_ac.yaml, say so). The resolved config is written
to ``run_dir``/config.yaml and recorded in the checkpoint.

Outputs in ``run_dir``: log.csv (one row per ``log_every`` updates), checkpoints (last.pt, best.pt by
validation completion), train_state.pt (optimisers, replay, RNG: for --resume), curves.png; and the
final checkpoint at ``output``.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

import numpy as np
import torch
import yaml

from wm_monitor.agent.agent import Agent, load_agent
from wm_monitor.agent.checkpoint import save_checkpoint
from wm_monitor.agent.learner import Learner, UpdateSettings, fit_observation_normaliser
from wm_monitor.agent.presets import LOSS_ONLY_FIELDS, ModelConfig, preset
from wm_monitor.common.strict_config import read_layered_yaml, reject_unknown, strict_dataclass
from wm_monitor.agent.replay import ReplayBuffer
from wm_monitor.common.paths import REPO_ROOT, repo_path
from wm_monitor.common.provenance import git_commit

TRAIN_SOURCES = ("wm_monitor/agent", "wm_monitor/tools/train.py", "config")
"""What a training run's '-dirty' flag looks at: the code and configs that shape the model."""

# Seed ranges: training episodes, in-training validation, and held-out evaluation never overlap.
TRAIN_SEED_BASE = 1_000
VALIDATION_SEED_BASE = 50_000
EVAL_SEED_BASE = 100_000


@dataclass(frozen=True)
class TrainConfig:
    """Everything the ``train`` command reads from YAML (unknown keys are rejected)."""

    seed: int = 0
    preset: str = "default"
    model: Dict[str, Any] = field(default_factory=dict)  # overrides of the preset
    threads: int = 1
    # torch device of the gradient updates ("cpu", "cuda", "cuda:1"); collection and validation fly
    # the numpy inference kernel on the CPU either way. ``train --device`` overrides it.
    device: str = "cpu"
    run_dir: str = "runs/default"
    # start from a trained checkpoint's weights, observation normaliser and return scale instead of
    # from scratch (fresh optimisers and replay; demonstrations are still flown to seed the replay).
    # Its model config must equal this run's except in the fields that shape only the losses
    # (presets.LOSS_ONLY_FIELDS). Empty: from scratch.
    init_from: str = ""
    output: str = "models/square_default.pt"
    episode_seconds: float = 60.0
    # the airframe flown (sim_bridge.airframe; README "Your airframe"): a vehicle file's path or a
    # shipped name (quad_600g); empty: PyFlyt's built-in cf2x. ``train --vehicle`` overrides it.
    vehicle_file: str = ""
    # demonstrations
    demo_episodes: int = 16
    demo_noise_rate_std: float = 0.06  # std of the exploration noise on the rate actions
    demo_noise_thrust_std: float = 0.02  # ... on the thrust action (thrust is far more sensitive)
    noise_correlation: float = 0.8  # AR(1) coefficient of the exploration noise per step
    # updates
    pretrain_updates: int = 1000
    total_updates: int = 5000
    batch_size: int = UpdateSettings.batch_size
    seq_len: int = UpdateSettings.seq_len
    imag_starts: int = UpdateSettings.imag_starts  # imagination start states drawn from the batch's posteriors
    # A window that starts mid-episode begins from the zero state: its first steps' latents know
    # little (unlike a real episode start, which is the same state every time). They are kept out
    # of behaviour cloning and imagination starts for ``burn_in`` steps (R2D2-style burn-in).
    burn_in: int = UpdateSettings.burn_in
    lr_model: float = UpdateSettings.lr_model
    lr_actor: float = UpdateSettings.lr_actor
    lr_critic: float = UpdateSettings.lr_critic
    adam_eps: float = UpdateSettings.adam_eps
    clip_model: float = UpdateSettings.clip_model
    clip_actor: float = UpdateSettings.clip_actor
    clip_critic: float = UpdateSettings.clip_critic
    rl_weight: float = 1.0
    bc_weight: float = 1.0
    # Behaviour-cloning schedule: bc_weight until pretraining ends, then linearly to bc_weight_final at
    # update bc_anneal_end * total_updates, then bc_weight_final (the agent issue: "anneals to 0 by the
    # middle of training"). None: bc_weight for the whole run (the shipped models).
    bc_weight_final: Optional[float] = None
    bc_anneal_end: float = 0.5
    # draw each episode's course and start from config/course.yaml's envelope (task.course_envelope)
    course_envelope: bool = False
    # online collection with the learned actor
    updates_per_collect: int = 50
    collect_steps: int = 300
    actor_noise_std: float = 0.03
    online_demo_fraction: float = 0.25  # share of online episodes flown by the noisy controller
    # DAgger-style mixing: an actor episode executes (1 - beta) * actor + beta * controller with
    # beta ~ U(0, dagger_beta_max) per episode, so early actors still visit states near their own
    # distribution without flying straight out of bounds; 0 = the pure actor.
    dagger_beta_max: float = 0.0
    replay_capacity: int = 300_000
    # bookkeeping
    log_every: int = 25
    checkpoint_every: int = 500
    eval_every: int = 1000
    eval_episodes: int = 3
    max_wall_minutes: float = 85.0  # stop (and write the final checkpoint) after this
    obs_std_min: float = 0.01  # floor of the per-variable observation std (constant variables)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrainConfig":
        """Strict: unknown keys and wrong types raise ValueError naming the key."""
        cfg = strict_dataclass(cls, data, "train")
        if not isinstance(cfg.model, dict):
            raise ValueError(f"train.model must be a mapping of preset overrides, got {cfg.model!r}")
        if not 0 <= cfg.burn_in < cfg.seq_len:
            raise ValueError(f"train.burn_in must be in [0, seq_len), got {cfg.burn_in}")
        for name in ("demo_episodes", "total_updates", "batch_size", "seq_len", "imag_starts",
                     "updates_per_collect", "collect_steps", "log_every", "checkpoint_every",
                     "eval_every", "replay_capacity", "threads"):
            if getattr(cfg, name) < 1:
                raise ValueError(f"train.{name} must be >= 1, got {getattr(cfg, name)}")
        if cfg.pretrain_updates < 0 or cfg.pretrain_updates > cfg.total_updates:
            raise ValueError(f"train.pretrain_updates must be in [0, total_updates], got "
                             f"{cfg.pretrain_updates}")
        if not 0.0 <= cfg.online_demo_fraction <= 1.0:
            raise ValueError(f"train.online_demo_fraction must be in [0, 1], got "
                             f"{cfg.online_demo_fraction}")
        if not 0.0 <= cfg.dagger_beta_max <= 1.0:
            raise ValueError(f"train.dagger_beta_max must be in [0, 1], got {cfg.dagger_beta_max}")
        if not 0.0 <= cfg.noise_correlation < 1.0:
            raise ValueError(f"train.noise_correlation must be in [0, 1), got {cfg.noise_correlation}")
        if cfg.bc_weight_final is not None and not cfg.bc_weight_final >= 0.0:
            raise ValueError(f"train.bc_weight_final must be >= 0 (or null), got {cfg.bc_weight_final}")
        model = cfg.model_config()  # the preset with the overrides: a bad override fails here, by name
        rolled = model.open_loop_scale > 0 or model.action_consistency_scale > 0
        if rolled and model.open_loop_horizon >= cfg.seq_len:
            raise ValueError(f"train.model.open_loop_horizon {model.open_loop_horizon} needs train.seq_len > "
                             f"{model.open_loop_horizon}, got {cfg.seq_len}")
        if not cfg.pretrain_updates / cfg.total_updates <= cfg.bc_anneal_end <= 1.0:
            raise ValueError(f"train.bc_anneal_end must be in [pretrain_updates / total_updates, 1], got "
                             f"{cfg.bc_anneal_end}")
        return cfg

    def bc_weight_at(self, update: int) -> float:
        """The behaviour-cloning weight of update ``update`` (1-based), per the schedule above."""
        if self.bc_weight_final is None or update <= self.pretrain_updates:
            return self.bc_weight
        end = self.bc_anneal_end * self.total_updates
        if update >= end:
            return self.bc_weight_final
        frac = (update - self.pretrain_updates) / (end - self.pretrain_updates)
        return self.bc_weight + frac * (self.bc_weight_final - self.bc_weight)

    def model_config(self) -> ModelConfig:
        """The preset with this config's overrides."""
        return preset(self.preset, **self.model)

    def update_settings(self) -> UpdateSettings:
        """Batch shape, optimisers and clipping of one gradient step."""
        return UpdateSettings(**{f.name: getattr(self, f.name) for f in dataclasses.fields(UpdateSettings)})

    def to_dict(self) -> dict:
        """Primitive-typed form (checkpoint provenance)."""
        return dataclasses.asdict(self)


def load_config(path: str | os.PathLike) -> TrainConfig:
    """Read a YAML file whose top level is the ``train`` mapping, on top of the file it
    ``extends`` if it names one (``strict_config.read_layered_yaml``)."""
    data = read_layered_yaml(path)
    if "train" not in data:
        raise ValueError(f"{path}: expected a top-level 'train' mapping")
    reject_unknown(data, ("train",), f"{path} (top level)")
    return TrainConfig.from_dict(data["train"] or {})


# ---------------------------------------------------------------------------------------- helpers
def resolve_device(name: str) -> torch.device:
    """The torch device ``name``, or ValueError saying why it cannot train here."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"train.device {name!r} is not a torch device: {exc}") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"train.device {name!r}: torch.cuda.is_available() is False "
                             f"(torch {torch.__version__}; the pinned wheel is the CPU build)")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(f"train.device {name!r}: only {torch.cuda.device_count()} CUDA device(s)")
    elif device.type != "cpu":
        raise ValueError(f"train.device {name!r}: only cpu and cuda are supported")
    return device


def device_info(device: torch.device) -> str:
    """What trained the model, for the provenance ("cpu", or the GPU's name)."""
    if device.type == "cuda":
        return f"{device} ({torch.cuda.get_device_name(device)})"
    return str(device)


def machine_info() -> str:
    """One line describing the machine the run used."""
    return (f"{platform.node()} {platform.machine()} {os.cpu_count()} CPUs, "
            f"python {platform.python_version()}, torch {torch.__version__}")


class CorrelatedNoise:
    """AR(1) Gaussian noise per action channel with stationary std ``std`` (4,)."""

    def __init__(self, std: np.ndarray, correlation: float, rng: np.random.Generator) -> None:
        self.std = np.asarray(std, dtype=np.float64)
        self.correlation = correlation
        self.rng = rng
        self.value = np.zeros_like(self.std)

    def reset(self) -> None:
        """Zero the state (episode start)."""
        self.value = np.zeros_like(self.std)

    def __call__(self) -> np.ndarray:
        innovation = self.rng.normal(0.0, 1.0, self.std.shape) * self.std
        self.value = (self.correlation * self.value
                      + math.sqrt(1.0 - self.correlation ** 2) * innovation)
        return self.value


@dataclass
class EpisodeStats:
    """Outcome of one finished episode."""

    kind: str  # "demo" or "actor"
    steps: int
    ret: float
    corners: int
    completed: bool
    crashed: bool


class Collector:
    """Steps one FlightEnv with either the noisy scripted controller or the learned actor.

    Every stored step carries the noiseless scripted action for its observation (BC label).
    """

    def __init__(self, env: Any, agent: Agent, replay: ReplayBuffer, cfg: TrainConfig,
                 rng: np.random.Generator) -> None:
        from wm_monitor.task.scripted_controller import make_controller

        self.env = env
        self.agent = agent
        self.replay = replay
        self.cfg = cfg
        self.rng = rng
        self.expert = make_controller(env)  # noiseless: labels and (plus noise) demonstrations
        self.filter = agent.new_filter()
        self.demo_noise = CorrelatedNoise(
            [cfg.demo_noise_rate_std] * 3 + [cfg.demo_noise_thrust_std], cfg.noise_correlation, rng)
        self.actor_noise = CorrelatedNoise([cfg.actor_noise_std] * 4, cfg.noise_correlation, rng)
        self.episodes_started = 0
        self.env_steps = 0
        self.obs: Optional[np.ndarray] = None
        self.label: Optional[np.ndarray] = None
        self.kind = "demo"
        self.ret = 0.0
        self.ep_steps = 0
        self.finished: List[EpisodeStats] = []

    def _reset(self, kind: str) -> None:
        seed = TRAIN_SEED_BASE + self.cfg.seed * 100_000 + self.episodes_started
        self.episodes_started += 1
        self.kind = kind
        self.obs = self.env.reset(seed=seed)
        self.expert.reset(seed)
        self.filter.reset()
        self.demo_noise.reset()
        self.actor_noise.reset()
        # per-episode noise scale in [0, 1]: some clean, some noisy episodes (coverage)
        self.noise_scale = float(self.rng.uniform(0.0, 1.0))
        self.beta = float(self.rng.uniform(0.0, self.cfg.dagger_beta_max))
        self.label = self.expert.act(self.obs)
        self.replay.add(self.obs, np.zeros(4, np.float32), 0.0, True, False, self.label)
        self.ret, self.ep_steps = 0.0, 0

    def _choose(self) -> np.ndarray:
        if self.kind == "demo":
            action = self.label + self.noise_scale * self.demo_noise()
        else:
            latent = self.filter.update(self.obs, self.env.last_action)
            action = ((1.0 - self.beta) * self.agent.act(latent) + self.beta * self.label
                      + self.actor_noise())
        return np.clip(action, -1.0, 1.0)

    def run(self, steps: int, kind: Optional[str] = None) -> None:
        """Collect ``steps`` env steps; at each episode start pick the kind (given or mixed)."""
        for _ in range(steps):
            if self.obs is None:
                chosen = kind or ("demo" if self.rng.uniform() < self.cfg.online_demo_fraction
                                  else "actor")
                self._reset(chosen)
            action = self._choose()
            obs, reward, terminated, truncated, info = self.env.step(action)
            self.label = self.expert.act(obs)
            self.replay.add(obs, self.env.last_action.astype(np.float32), reward, False,
                            terminated, self.label)
            self.obs = obs
            self.ret += reward
            self.ep_steps += 1
            self.env_steps += 1
            if terminated or truncated:
                prog = info["progress"]
                self.finished.append(EpisodeStats(
                    self.kind, self.ep_steps, self.ret, int(prog["corners_reached"]),
                    bool(prog["completed_square"]) and not terminated, bool(terminated)))
                self.obs = None

    def run_episodes(self, episodes: int, kind: str) -> None:
        """Collect whole episodes of one kind."""
        target = len(self.finished) + episodes
        while len(self.finished) < target:
            self.run(1, kind)


def validate(agent: Agent, make_env: Callable[[], Any], episodes: int, seed_base: int) -> dict:
    """Fly the learned actor (deterministic, as deployed) for ``episodes``; completion stats."""
    env = make_env()
    completed, corners = [], []
    try:
        for i in range(episodes):
            filt = agent.new_filter()
            obs = env.reset(seed=seed_base + i)
            done = False
            info: dict = {"progress": {"corners_reached": 0, "completed_square": False}}
            terminated = False
            while not done:
                action = agent.act(filt.update(obs, env.last_action))
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            corners.append(int(info["progress"]["corners_reached"]))
            completed.append(bool(info["progress"]["completed_square"]) and not terminated)
    finally:
        env.close()
    return {"val_completion": float(np.mean(completed)), "val_corners": float(np.mean(corners))}


def default_env_factory(cfg: TrainConfig) -> Callable[[], Any]:
    """FlightEnv with the default sim (on ``cfg.vehicle_file``'s airframe) and course, the configured
    episode length."""
    from sim_bridge.quadcopter import SimConfig
    from wm_monitor.task.flight_env import FlightEnv

    envelope = None
    if cfg.course_envelope:
        from wm_monitor.task.course_envelope import load_course_envelope

        envelope = load_course_envelope()
    return lambda: FlightEnv(SimConfig(vehicle_file=cfg.vehicle_file), episode_seconds=cfg.episode_seconds,
                             course_envelope=envelope)


# ---------------------------------------------------------------------------------------- trainer
class Trainer:
    """Holds agent, optimisers, replay and counters; one ``update()`` is one gradient step."""

    def __init__(self, cfg: TrainConfig, make_env: Callable[[], Any]) -> None:
        self.cfg = cfg
        self.make_env = make_env
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.env = make_env()
        from wm_monitor.task.observation import ActionScaling

        self.device = resolve_device(cfg.device)
        self.agent = Agent(cfg.model_config(), self.env.layout,
                           getattr(self.env, "scaling", ActionScaling()))
        for module in (self.agent.wm, self.agent.ac):
            module.to(self.device)
        self.replay = ReplayBuffer(cfg.replay_capacity, self.env.obs_dim, self.agent.act_dim)
        self.collector = Collector(self.env, self.agent, self.replay, cfg, self.rng)
        self.learner = Learner(self.agent, cfg.update_settings(), self.device)
        self.opt_model = self.learner.opt_model
        self.opt_actor = self.learner.opt_actor
        self.opt_critic = self.learner.opt_critic
        self.updates = 0
        self.wall_before = 0.0  # wall time of earlier sessions (resume)
        self.best_completion = -1.0
        self.last_metrics: dict = {}
        self.commit = git_commit(TRAIN_SOURCES)  # the code this run started with, not HEAD at save time

    def fit_normaliser(self) -> None:
        """Observation mean / std over the replay (the demonstrations), std floored."""
        fit_observation_normaliser(self.agent, self.replay, self.cfg.obs_std_min)

    def init_from(self, path: Path) -> None:
        """Weights, observation normaliser and return scale of the checkpoint at ``path``, checked as
        every checkpoint is (``load_agent``); a model config that differs beyond ``LOSS_ONLY_FIELDS``
        raises ValueError naming the fields."""
        source = load_agent(path, expected_layout=self.agent.layout, threads=None, warm_up=False,
                            act_dim=self.agent.act_dim)
        theirs, ours = source.cfg.to_dict(), self.agent.cfg.to_dict()
        differ = sorted(k for k in ours if k not in LOSS_ONLY_FIELDS and theirs.get(k) != ours[k])
        if differ:
            raise ValueError(f"train.init_from {path}: its model config differs from this run's in "
                             f"{differ} (only {list(LOSS_ONLY_FIELDS)} may change)")
        for name, module in self.agent.modules().items():
            module.load_state_dict(source.modules()[name].state_dict())
        self.agent.ac.slow_critic.load_state_dict(self.agent.ac.critic.state_dict())
        self.agent.ac.returns.load_state_dict(source.ac.returns.state_dict())

    # -------------------------------------------------------------- one gradient step
    def update(self) -> dict:
        """World-model step, then actor/critic step on imagined rollouts from its posteriors
        (``agent.learner``): no RL gradient while pretraining, BC weight per the schedule."""
        cfg = self.cfg
        pretraining = self.updates < cfg.pretrain_updates
        row = self.learner.update(self.replay, self.rng, 0.0 if pretraining else cfg.rl_weight,
                                  cfg.bc_weight_at(self.updates + 1))
        self.updates += 1
        return row

    # -------------------------------------------------------------- persistence
    def provenance(self, wall: float, metrics: Mapping[str, Any]) -> dict:
        """Checkpoint provenance: commit, steps, seed, wall time, machine, metrics, config."""
        return {
            "git_commit": self.commit, "env_steps": int(self.collector.env_steps),
            "updates": int(self.updates), "seed": int(self.cfg.seed), "wall_time_s": float(wall),
            "machine": machine_info(), "device": device_info(self.device), "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                    time.gmtime()),
            "metrics": {k: float(v) for k, v in metrics.items()},
            "train_config": json.dumps(self.cfg.to_dict(), sort_keys=True),
            "airframe": self.airframe(),
        }

    def airframe(self) -> str:
        """What the model was trained on: ``<name>`` of PyFlyt's built-in model, or ``<name>@<digest>``
        of the vehicle file's (the digest changes with any number in it)."""
        sim = getattr(self.env, "sim", None)
        vehicle = getattr(sim, "vehicle", None)
        if vehicle is not None:
            return f"{vehicle.name}@{vehicle.digest()}"
        return str(getattr(sim, "airframe", "unknown"))

    def save_state(self, path: Path, wall: float) -> None:
        """Everything --resume needs (weights incl. slow critic, optimisers, replay, RNG)."""
        ac = self.agent.ac
        state = {
            "format": "wm_monitor.train_state", "schema_version": 1,
            "train_config": self.cfg.to_dict(),
            "world_model": self.agent.wm.state_dict(), "actor": ac.actor.state_dict(),
            "critic": ac.critic.state_dict(), "slow_critic": ac.slow_critic.state_dict(),
            "returns": ac.returns.state_dict(),
            "opt_model": self.opt_model.state_dict(), "opt_actor": self.opt_actor.state_dict(),
            "opt_critic": self.opt_critic.state_dict(), "replay": self.replay.state_dict(),
            "updates": self.updates, "env_steps": self.collector.env_steps,
            "episodes_started": self.collector.episodes_started, "wall_time_s": wall,
            "best_completion": self.best_completion,
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": json.dumps(self.rng.bit_generator.state),
        }
        save_checkpoint(state, path)

    def load_state(self, path: Path) -> None:
        """Inverse of :meth:`save_state` (the episode in progress when saved is dropped)."""
        state = torch.load(path, map_location="cpu", weights_only=True)
        if state.get("format") != "wm_monitor.train_state":
            raise ValueError(f"{path}: not a wm_monitor training state")
        if state["train_config"] != self.cfg.to_dict():
            changed = sorted(k for k, v in self.cfg.to_dict().items()
                             if state["train_config"].get(k) != v)
            print(f"resume: config differs from the saved run in {changed}; using the new values",
                  file=sys.stderr)
        ac = self.agent.ac
        self.agent.wm.load_state_dict(state["world_model"])
        ac.actor.load_state_dict(state["actor"])
        ac.critic.load_state_dict(state["critic"])
        ac.slow_critic.load_state_dict(state["slow_critic"])
        ac.returns.load_state_dict(state["returns"])
        self.opt_model.load_state_dict(state["opt_model"])
        self.opt_actor.load_state_dict(state["opt_actor"])
        self.opt_critic.load_state_dict(state["opt_critic"])
        self.replay.load_state_dict(state["replay"])
        self.updates = int(state["updates"])
        self.collector.env_steps = int(state["env_steps"])
        self.collector.episodes_started = int(state["episodes_started"])
        self.wall_before = float(state["wall_time_s"])
        self.best_completion = float(state["best_completion"])
        torch.set_rng_state(state["torch_rng"])
        self.rng.bit_generator.state = json.loads(state["numpy_rng"])


# ---------------------------------------------------------------------------------------- main loop
def _episode_summary(episodes: Sequence[EpisodeStats], kind: str) -> dict:
    chosen = [e for e in episodes if e.kind == kind]
    if not chosen:
        return {}
    return {f"{kind}_return": float(np.mean([e.ret for e in chosen])),
            f"{kind}_corners": float(np.mean([e.corners for e in chosen])),
            f"{kind}_crash": float(np.mean([e.crashed for e in chosen]))}


def train(cfg: TrainConfig, resume: bool = False, make_env: Optional[Callable[[], Any]] = None,
          progress: bool = True) -> Path:
    """Run training; returns the path of the final checkpoint (``cfg.output``)."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    make_env = make_env or default_env_factory(cfg)
    run_dir = Path(cfg.run_dir)
    if not run_dir.is_absolute():
        run_dir = REPO_ROOT / run_dir
    output = Path(cfg.output)
    if not output.is_absolute():
        output = REPO_ROOT / output
    run_dir.mkdir(parents=True, exist_ok=True)
    state_path = run_dir / "train_state.pt"
    trainer = Trainer(cfg, make_env)
    start = time.monotonic()
    if resume:
        if not state_path.is_file():
            raise FileNotFoundError(f"--resume: no training state at {state_path}")
        trainer.load_state(state_path)
    else:
        with open(run_dir / "config.yaml", "w", encoding="utf-8") as stream:
            yaml.safe_dump({"train": cfg.to_dict()}, stream, sort_keys=False)
        if cfg.init_from:
            trainer.init_from(repo_path(cfg.init_from))
        trainer.collector.run_episodes(cfg.demo_episodes, "demo")
        if len(trainer.replay) < cfg.seq_len:
            raise ValueError(f"demonstrations gave {len(trainer.replay)} steps, fewer than "
                             f"seq_len {cfg.seq_len}: raise demo_episodes or episode_seconds")
        if not cfg.init_from:  # a trained latent keeps the normaliser it was learned with
            trainer.fit_normaliser()

    def wall() -> float:
        return trainer.wall_before + time.monotonic() - start

    log_path = run_dir / "log.csv"
    log_file = open(log_path, "a", newline="", encoding="utf-8")
    writer: Optional[csv.DictWriter] = None
    bar = tqdm(total=cfg.total_updates, initial=trainer.updates, disable=not progress,
               dynamic_ncols=True, desc="train")
    window: List[dict] = []
    episodes_seen = len(trainer.collector.finished)
    recent: List[EpisodeStats] = list(trainer.collector.finished)
    last_log_time, last_log_updates = time.monotonic(), trainer.updates
    deadline = cfg.max_wall_minutes * 60.0
    try:
        while trainer.updates < cfg.total_updates and wall() < deadline:
            window.append(trainer.update())
            bar.update(1)
            u = trainer.updates
            if u >= cfg.pretrain_updates and u % cfg.updates_per_collect == 0:
                trainer.collector.run(cfg.collect_steps)
            new = trainer.collector.finished[episodes_seen:]
            episodes_seen = len(trainer.collector.finished)
            recent = (recent + new)[-20:]
            if u % cfg.eval_every == 0 or u == cfg.total_updates:
                trainer.agent.wm.eval()
                trainer.last_metrics = validate(trainer.agent, make_env, cfg.eval_episodes,
                                                VALIDATION_SEED_BASE)
                trainer.agent.wm.train()
                if trainer.last_metrics["val_completion"] >= trainer.best_completion:
                    trainer.best_completion = trainer.last_metrics["val_completion"]
                    trainer.agent.save(run_dir / "best.pt",
                                       trainer.provenance(wall(), trainer.last_metrics))
            if u % cfg.log_every == 0 or u == cfg.total_updates:
                now = time.monotonic()
                row = {key: float(np.mean([w[key] for w in window])) for key in window[0]}
                window = []
                row.update({"updates": u, "env_steps": trainer.collector.env_steps,
                            "wall_s": round(wall(), 1),
                            "updates_per_s": (u - last_log_updates) / max(now - last_log_time, 1e-9),
                            "phase": 0 if u <= cfg.pretrain_updates else 1})
                row.update({k: math.nan for k in ("demo_return", "demo_corners", "demo_crash",
                                                  "actor_return", "actor_corners", "actor_crash",
                                                  "val_completion", "val_corners")})
                row.update(_episode_summary(recent, "demo"))
                row.update(_episode_summary(recent, "actor"))
                row.update(trainer.last_metrics)
                last_log_time, last_log_updates = now, u
                if writer is None:
                    writer = csv.DictWriter(log_file, fieldnames=list(row))
                    if log_file.tell() == 0:
                        writer.writeheader()
                writer.writerow(row)
                log_file.flush()
                bar.set_postfix({"wm": f"{row['loss_model']:.2f}", "bc": f"{row['loss_bc']:.2f}",
                                 "critic": f"{row['loss_critic']:.2f}",
                                 "ret": f"{row.get('actor_return', math.nan):.0f}",
                                 "val": f"{row.get('val_completion', math.nan):.2f}",
                                 "upd/s": f"{row['updates_per_s']:.2f}",
                                 "steps": trainer.collector.env_steps}, refresh=False)
            if u % cfg.checkpoint_every == 0:
                trainer.agent.save(run_dir / "last.pt",
                                   trainer.provenance(wall(), trainer.last_metrics))
                trainer.save_state(state_path, wall())
    finally:
        bar.close()
        log_file.close()
    # final: validation of the last weights, then ship the best of (best.pt, last)
    trainer.agent.wm.eval()
    trainer.last_metrics = validate(trainer.agent, make_env, cfg.eval_episodes,
                                    VALIDATION_SEED_BASE)
    final_prov = trainer.provenance(wall(), trainer.last_metrics)
    trainer.agent.save(run_dir / "last.pt", final_prov)
    trainer.save_state(state_path, wall())
    chosen = run_dir / "last.pt"
    if trainer.last_metrics["val_completion"] < trainer.best_completion \
            and (run_dir / "best.pt").is_file():
        chosen = run_dir / "best.pt"
    output.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(torch.load(chosen, map_location="cpu", weights_only=True), output)
    trainer.env.close()
    try:
        plot_curves(log_path, run_dir / "curves.png")
    except (ValueError, KeyError) as exc:  # too few rows to plot is not a training failure
        print(f"curves not drawn: {exc}", file=sys.stderr)
    print(f"wrote {output} (from {chosen.name}; updates {trainer.updates}, env steps "
          f"{trainer.collector.env_steps}, wall {wall():.0f} s, metrics {trainer.last_metrics})")
    return output


def plot_curves(log_path: Path, png_path: Path) -> Path:
    """Training curves (losses, returns, validation completion) from log.csv into a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(log_path, newline="", encoding="utf-8") as stream:
        rows = [r for r in csv.DictReader(stream) if r.get("updates") not in (None, "updates")]
    if len(rows) < 2:
        raise ValueError(f"{log_path}: fewer than 2 log rows")

    def col(name: str) -> np.ndarray:
        return np.array([float(r[name]) if r.get(name) not in (None, "") else math.nan
                         for r in rows])

    x = col("updates")
    panels = [
        ("world model", ["loss_decoder", "loss_reward", "kl_dyn"], True),
        ("actor / critic", ["loss_bc", "loss_critic"], False),
        ("episode return (last 20 episodes)", ["actor_return", "demo_return"], False),
        ("validation completion rate", ["val_completion"], False),
    ]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for ax, (title, names, logy) in zip(axes.ravel(), panels):
        for name in names:
            y = col(name)
            ok = np.isfinite(y)
            if ok.any():
                ax.plot(x[ok], y[ok], label=name, marker="." if name == "val_completion" else None)
        if logy:
            ax.set_yscale("log")
        ax.set_title(title)
        ax.set_xlabel("updates")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
    return png_path


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Console script ``train``."""
    parser = argparse.ArgumentParser(description="Train the DreamerV3-style quadcopter agent.")
    parser.add_argument("--config", default=str(REPO_ROOT / "config" / "train_envelope_aa.yaml"),
                        help="YAML file with a top-level 'train' mapping")
    parser.add_argument("--resume", action="store_true",
                        help="continue from <run_dir>/train_state.pt")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--vehicle", metavar="VEHICLE_FILE",
                        help="airframe to train on: a vehicle file or a shipped name (quad_600g); "
                             "overrides train.vehicle_file (README 'Your airframe')")
    parser.add_argument("--device", help="torch device of the updates (cpu, cuda, cuda:1); overrides "
                                          "train.device")
    parser.add_argument("--plot", metavar="RUN_DIR", help="only redraw RUN_DIR/curves.png")
    args = parser.parse_args(argv)
    if args.plot:
        print(plot_curves(Path(args.plot) / "log.csv", Path(args.plot) / "curves.png"))
        return 0
    cfg = load_config(args.config)
    if args.vehicle is not None:
        from sim_bridge.airframe import load_vehicle

        load_vehicle(args.vehicle)  # a bad file fails here, naming the key, not after the set-up
        cfg = dataclasses.replace(cfg, vehicle_file=args.vehicle)
    if args.device is not None:
        resolve_device(args.device)  # fails here, saying why, before the demonstrations are flown
        cfg = dataclasses.replace(cfg, device=args.device)
    train(cfg, resume=args.resume, progress=not args.no_progress)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
