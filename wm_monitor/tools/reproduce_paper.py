"""``reproduce_paper``: the paper's other systems, trained from scratch and monitored (sec. V).

    reproduce_paper --env walker --out DIR            # load the shipped model, or train one
    reproduce_paper --env walker --out DIR --train    # train from scratch even if a model is shipped
    reproduce_paper --env walker --out DIR --quick    # tiny end-to-end run (tests; not a result)

Trains the agent on the environment (``tools.train_env``: RL in imagination, no demonstrations) or
loads ``reproduce.model``; runs nominal and changed episodes with the monitor (``evaluation.
paper_episodes``); calibrates the early score on other nominal seeds; writes DIR/results.json
(eq. 1 / eq. 2 and early-score series per episode, change step, thresholds, detection numbers) and
DIR/figure.png (``evaluation.flight_figure``: predicted vs measured, eq. 1 and eq. 2 smoothed, early
score, change and stop marked).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np
import yaml

from wm_monitor.agent.agent import Agent, load_agent
from wm_monitor.common.paths import REPO_ROOT
from wm_monitor.common.strict_config import reject_unknown, require_mapping, strict_dataclass
from wm_monitor.envs.dmc import DmcChange, DmcEnv, DmcEnvConfig
from wm_monitor.evaluation.flight_figure import FlightFigureData, draw_flight_figure
from wm_monitor.evaluation.paper_episodes import (EpisodeTrace, calibrate, detection_numbers, early_trip,
                                                  finite_list, run_episode, smoothed)
from wm_monitor.monitor.calibration import CalibrationConfig
from wm_monitor.monitor.error_tracker import DecisionConfig, TrackerConfig
from wm_monitor.tools.train import EVAL_SEED_BASE
from wm_monitor.tools.train_env import EnvTrainConfig, train_env

# --env name -> its config file under config/
PAPER_ENVS: Dict[str, str] = {"walker": "paper_walker.yaml"}
SECTIONS = ("env", "change", "train", "monitor", "reproduce", "quick")
# Seed offsets from EVAL_SEED_BASE: calibration, nominal test and changed episodes never share a seed.
CALIBRATION_SEEDS, NOMINAL_SEEDS, CHANGED_SEEDS = 0, 1_000, 2_000


@dataclass(frozen=True)
class ReproduceConfig:
    """The ``reproduce`` section: episodes and figure."""

    model: str = ""
    calibration_episodes: int = 5
    nominal_episodes: int = 5
    changed_episodes: int = 5
    figure_variables: tuple = ("height.0",)
    figure_age: int = 8
    figure_ema_alpha: float = 0.1

    def __post_init__(self) -> None:
        for name in ("calibration_episodes", "nominal_episodes", "changed_episodes", "figure_age"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"reproduce.{name} must be an int >= 1, got {value!r}")
        object.__setattr__(self, "figure_variables", tuple(self.figure_variables))
        if not 0.0 < self.figure_ema_alpha <= 1.0:
            raise ValueError(f"reproduce.figure_ema_alpha must be in (0, 1], got {self.figure_ema_alpha!r}")


@dataclass(frozen=True)
class PaperConfig:
    """One reproduction's settings, every section read strictly."""

    env: DmcEnvConfig
    change: DmcChange
    train: EnvTrainConfig
    tracker: TrackerConfig
    persistence_steps: int
    calibration: CalibrationConfig
    reproduce: ReproduceConfig


def _merged(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict:
    """``base`` with ``over``'s keys replaced, mappings merged key by key."""
    out = dict(base)
    for key, value in over.items():
        out[key] = _merged(out.get(key) or {}, value) if isinstance(value, Mapping) else value
    return out


def load_paper_config(path: Path, quick: bool = False) -> PaperConfig:
    """Read a reproduction's YAML (``quick``: with its ``quick`` overrides); errors name the key."""
    with open(path, "r", encoding="utf-8") as stream:
        data = require_mapping(yaml.safe_load(stream), str(path))
    reject_unknown(data, SECTIONS, f"{path} (top level)")
    if quick:
        data = _merged(data, require_mapping(data.get("quick") or {}, f"{path}: quick"))
    monitor = dict(require_mapping(data.get("monitor") or {}, f"{path}: monitor"))
    reject_unknown(monitor, ("score", "persistence_steps", "calibration"), f"{path}: monitor")
    persistence = monitor.get("persistence_steps", 3)
    if isinstance(persistence, bool) or not isinstance(persistence, int) or persistence < 1:
        raise ValueError(f"{path}: monitor.persistence_steps must be an int >= 1, got {persistence!r}")
    if "change" not in data:
        raise ValueError(f"{path}: missing section 'change' (the step and kind of the system change)")
    return PaperConfig(
        env=DmcEnvConfig.from_dict(data.get("env") or {}),
        change=DmcChange.from_dict(data["change"]),
        train=EnvTrainConfig.from_dict(data.get("train") or {}),
        tracker=strict_dataclass(TrackerConfig, monitor.get("score") or {}, "monitor.score"),
        persistence_steps=persistence,
        calibration=strict_dataclass(CalibrationConfig, monitor.get("calibration") or {}, "monitor.calibration"),
        reproduce=strict_dataclass(ReproduceConfig, data.get("reproduce") or {}, "reproduce"))


def obtain_agent(cfg: PaperConfig, out: Path, quick: bool, train: bool, model: Optional[str],
                 layout_env: DmcEnv) -> tuple:
    """(agent, model path, trained here?): ``model`` if given, else the shipped model unless
    ``quick``/``train``, else a model trained now into ``out``."""
    shipped = Path(cfg.reproduce.model) if cfg.reproduce.model else None
    if shipped is not None and not shipped.is_absolute():
        shipped = REPO_ROOT / shipped
    path = Path(model) if model else (shipped if shipped is not None and shipped.is_file()
                                      and not (quick or train) else None)
    trained = path is None
    if trained:
        print(f"training {cfg.env.name} from scratch into {out} ...", file=sys.stderr)
        path = train_env(cfg.train, lambda: DmcEnv(cfg.env), out,
                         {"env": cfg.env.name, "env_config": json.dumps(asdict(cfg.env), sort_keys=True)},
                         progress=not quick)
    agent = load_agent(path, layout_env.layout, act_dim=layout_env.act_dim)
    return agent, path, trained


def draw_figure(path: Path, trace: EpisodeTrace, score: np.ndarray, trip: Optional[int], cfg: PaperConfig,
                agent: Agent, dt: float, error_threshold: float) -> Path:
    """The paper's figure (``evaluation.flight_figure``) of one changed episode: predicted vs measured
    for ``reproduce.figure_variables``, eq. 1 and eq. 2 smoothed (at their base steps), the early
    score with its threshold, the change and the stop marked."""
    steps = trace.measured.shape[0]

    def at_base(series: np.ndarray) -> np.ndarray:  # (T - n + 1,) per base step -> (T + 1,)
        out = np.full(steps, np.nan)
        out[: series.size] = smoothed(series, cfg.reproduce.figure_ema_alpha)
        return out

    data = FlightFigureData(
        time=np.arange(steps) * dt, names=list(agent.layout.monitored_names), measured=trace.measured,
        predicted=trace.predicted, obs_error=at_base(trace.eq1), reward_error=at_base(trace.eq2), score=score,
        score_threshold=error_threshold, fault_intervals=[(cfg.change.at_step * dt, None)],
        stop_time=None if trip is None else trip * dt, horizon_label=f"{cfg.reproduce.figure_age} steps ahead")
    title = (f"{cfg.env.name}: {cfg.change.kind} x{cfg.change.factor:g} from step {cfg.change.at_step} "
             f"(seed {trace.seed})")
    return Path(draw_flight_figure(data, str(path), cfg.reproduce.figure_variables, title))


def reproduce(env_name: str, out: Path, quick: bool = False, train: bool = False,
              model: Optional[str] = None, config: Optional[Path] = None) -> dict:
    """Run one reproduction; writes ``out``/results.json and ``out``/figure.png; returns the results."""
    if env_name not in PAPER_ENVS:
        raise ValueError(f"--env must be one of {sorted(PAPER_ENVS)}, got {env_name!r}")
    config = config or REPO_ROOT / "config" / PAPER_ENVS[env_name]
    cfg = load_paper_config(config, quick)
    missing = [v for v in cfg.reproduce.figure_variables if v not in DmcEnv(cfg.env).layout.monitored_names]
    if missing:
        raise ValueError(f"reproduce.figure_variables {missing} are not monitored variables")
    if cfg.reproduce.figure_age > cfg.tracker.horizon:
        raise ValueError(f"reproduce.figure_age {cfg.reproduce.figure_age} exceeds monitor.score.horizon "
                         f"{cfg.tracker.horizon}")
    out.mkdir(parents=True, exist_ok=True)
    nominal_env, changed_env = DmcEnv(cfg.env), DmcEnv(cfg.env, cfg.change)
    agent, model_path, trained = obtain_agent(cfg, out, quick, train, model, nominal_env)
    dt, rep = nominal_env.dt, cfg.reproduce

    def episodes(env: DmcEnv, offset: int, count: int) -> List[EpisodeTrace]:
        return [run_episode(agent, env, EVAL_SEED_BASE + offset + i, cfg.tracker, rep.figure_age)
                for i in range(count)]

    calib = calibrate(episodes(nominal_env, CALIBRATION_SEEDS, rep.calibration_episodes), agent, cfg.tracker,
                      cfg.persistence_steps, 1.0 / dt, cfg.calibration)
    decision = DecisionConfig(calib.warn_threshold, calib.error_threshold, calib.persistence_steps)
    groups = {"nominal": episodes(nominal_env, NOMINAL_SEEDS, rep.nominal_episodes),
              "changed": episodes(changed_env, CHANGED_SEEDS, rep.changed_episodes)}
    records: Dict[str, list] = {}
    trips: Dict[str, list] = {}
    scores: Dict[str, np.ndarray] = {}
    for kind, traces in groups.items():
        records[kind], trips[kind] = [], []
        for trace in traces:
            score, trip = early_trip(trace, calib, cfg.tracker, decision, dt)
            scores.setdefault(kind, score)
            trips[kind].append(trip)
            records[kind].append({"seed": trace.seed, "return": trace.ret, "steps": int(trace.measured.shape[0] - 1),
                                  "eq1": finite_list(trace.eq1), "eq2": finite_list(trace.eq2),
                                  "early_score": finite_list(score), "trip_step": trip})
    figure = draw_figure(out / "figure.png", groups["changed"][0], scores["changed"], trips["changed"][0], cfg,
                         agent, dt, calib.error_threshold)
    prov = agent.provenance
    results = {
        "env": cfg.env.name, "quick": quick, "config": str(config), "dt_s": dt,
        "horizon": cfg.tracker.horizon, "episode_steps": cfg.env.episode_steps,
        "change": {"at_step": cfg.change.at_step, "kind": cfg.change.kind, "factor": cfg.change.factor},
        "monitored": list(agent.layout.monitored_names),
        "model": {"path": str(model_path), "trained_here": trained, "env_steps": prov.get("env_steps"),
                  "updates": prov.get("updates"), "wall_time_s": prov.get("wall_time_s"),
                  "eval_return": _finite(prov.get("metrics", {}).get("eval_return"))},
        "calibration": {"seeds": list(calib.seeds), "warn_threshold": calib.warn_threshold,
                        "error_threshold": calib.error_threshold, "persistence_steps": calib.persistence_steps},
        "episodes": records,
        "detection": detection_numbers(trips["nominal"], trips["changed"], cfg.change.at_step, dt,
                                       sum(r["steps"] for r in records["nominal"])),
        "figure": figure.name,
    }
    with open(out / "results.json", "w", encoding="utf-8") as stream:
        json.dump(results, stream, indent=1, allow_nan=False)
    return results


def _finite(value: Any) -> Optional[float]:
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Console script ``reproduce_paper``."""
    parser = argparse.ArgumentParser(description="Reproduce the paper's other systems (train, monitor, detect).")
    parser.add_argument("--env", required=True, choices=sorted(PAPER_ENVS), help="which system")
    parser.add_argument("--out", required=True, help="output folder (results.json, figure.png, model.pt)")
    parser.add_argument("--quick", action="store_true", help="tiny end-to-end run (tests; not a result)")
    parser.add_argument("--train", action="store_true", help="train from scratch even if a model is shipped")
    parser.add_argument("--model", help="load this checkpoint instead of training")
    parser.add_argument("--config", help="the reproduction's YAML (default: config/paper_<env>.yaml)")
    args = parser.parse_args(argv)
    results = reproduce(args.env, Path(args.out), args.quick, args.train, args.model,
                        Path(args.config) if args.config else None)
    det = results["detection"]
    print(f"{results['env']}: detected {det['detected']}/{det['changed_episodes']} changes, delays "
          f"{det['delay_s']} s, false alarms {det['false_alarms_before_change']} before the change and "
          f"{det['nominal_false_alarms']} on {det['nominal_episodes']} nominal episodes -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
