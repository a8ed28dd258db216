"""``reproduce_paper``: the paper's other systems, trained from scratch and monitored (sec. V).

    reproduce_paper --env walker --out DIR            # load the shipped model, or train one
    reproduce_paper --env manipulator|lunarlander --out DIR [--quick]
    reproduce_paper --env walker --out DIR --train    # train from scratch even if a model is shipped
    reproduce_paper --env walker --out DIR --quick    # tiny end-to-end run (tests; not a result)

Trains the agent on the environment (``tools.train_env``: RL in imagination, no demonstrations) or
loads ``reproduce.model``; runs nominal and changed episodes with the monitor (``evaluation.
paper_episodes``); calibrates the early score on other nominal seeds; writes DIR/results.json
(eq. 1 / eq. 2 and early-score series per episode, change step, thresholds, detection numbers) and
DIR/figure.png (``evaluation.flight_figure``: predicted vs measured, eq. 1 and eq. 2 smoothed, early
score, change and stop marked; for an image model ``evaluation.image_figure``: frames, predicted
frames and their per-pixel error heatmaps, and DIR/heatmap.png, the heatmap of the changed episode's
step with the largest eq. 1 after the change, at the frame's size).

Systems: walker (DMC walker-walk, gravity x1.5), manipulator (DMC manipulator-bring_ball, elbow
actuator gear x3), lunarlander (LunarLander-v3 from 64x64 pixels, a push); ``envs.families``.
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
from wm_monitor.common.provenance import git_commit
from wm_monitor.common.strict_config import reject_unknown, require_mapping, require_positive_ints, strict_dataclass
from wm_monitor.agent.presets import OBS_IMAGE
from wm_monitor.envs.families import EnvFamily, families
from wm_monitor.evaluation.flight_figure import FlightFigureData, draw_flight_figure
from wm_monitor.evaluation.image_figure import ImageFigureData, draw_image_figure, error_heatmap, save_heatmap, \
    shown_steps
from wm_monitor.evaluation.paper_episodes import (EpisodeTrace, calibrate, detection_numbers, early_trip,
                                                  eq1_change_ratios, finite_list, run_episode)
from wm_monitor.monitor.calibration import CalibrationConfig
from wm_monitor.monitor.error_tracker import DecisionConfig, TrackerConfig, smooth_trace
from wm_monitor.tools.train import EVAL_SEED_BASE
from wm_monitor.tools.train_env import EnvTrainConfig, train_env

# --env name -> (its config file under config/, its envs.families family)
PAPER_ENVS: Dict[str, tuple] = {"walker": ("paper_walker.yaml", "dmc"),
                                "manipulator": ("paper_manipulator.yaml", "dmc"),
                                "lunarlander": ("paper_lunarlander.yaml", "lunarlander")}
SECTIONS = ("env", "change", "train", "monitor", "reproduce", "quick")
# Seed offsets from EVAL_SEED_BASE: calibration, nominal test and changed episodes never share a seed.
CALIBRATION_SEEDS, NOMINAL_SEEDS, CHANGED_SEEDS = 0, 1_000, 2_000
# The rule for each system, fixed before any trained run: the change raises eq. 1 to >= 2x
# its nominal level within 1 s (the mean eq. 1 of the bases in [change, change + 1 s), per changed
# episode, in the median), and the early score trips on >= 90 % of the changed episodes with no trip
# on >= 20 nominal ones (thresholds calibrated on other nominal seeds).
EQ1_RATIO_TARGET, EQ1_WINDOW_S = 2.0, 1.0
DETECTED_SHARE_TARGET, MIN_NOMINAL_EPISODES = 0.9, 20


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
    # image models: the frames shown, as steps after the change (before it where negative)
    figure_frame_offsets: tuple = (-1, 2, 4, 8)

    def __post_init__(self) -> None:
        require_positive_ints(self, ("calibration_episodes", "nominal_episodes", "changed_episodes", "figure_age"), "reproduce")
        object.__setattr__(self, "figure_variables", tuple(self.figure_variables))
        offsets = self.figure_frame_offsets
        if isinstance(offsets, str) or not all(isinstance(o, int) and not isinstance(o, bool) for o in offsets):
            raise ValueError(f"reproduce.figure_frame_offsets must be a list of ints, got {offsets!r}")
        object.__setattr__(self, "figure_frame_offsets", tuple(offsets))
        if not 0.0 < self.figure_ema_alpha <= 1.0:
            raise ValueError(f"reproduce.figure_ema_alpha must be in (0, 1], got {self.figure_ema_alpha!r}")


@dataclass(frozen=True)
class PaperConfig:
    """One reproduction's settings, every section read strictly."""

    family: EnvFamily
    env: Any  # family.config_type
    change: Any  # family.change_type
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


def load_paper_config(path: Path, quick: bool = False, family: str = "dmc") -> PaperConfig:
    """Read a reproduction's YAML of an ``envs.families`` family (``quick``: with its ``quick``
    overrides); errors name the key."""
    known = families()
    if family not in known:
        raise ValueError(f"env family must be one of {sorted(known)}, got {family!r}")
    kind = known[family]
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
        family=kind,
        env=kind.config_type.from_dict(data.get("env") or {}),
        change=kind.change_type.from_dict(data["change"]),
        train=EnvTrainConfig.from_dict(data.get("train") or {}),
        tracker=strict_dataclass(TrackerConfig, monitor.get("score") or {}, "monitor.score"),
        persistence_steps=persistence,
        calibration=strict_dataclass(CalibrationConfig, monitor.get("calibration") or {}, "monitor.calibration"),
        reproduce=strict_dataclass(ReproduceConfig, data.get("reproduce") or {}, "reproduce"))


def obtain_agent(cfg: PaperConfig, out: Path, quick: bool, train: bool, model: Optional[str],
                 layout_env: Any) -> tuple:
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
        path = train_env(cfg.train, lambda: cfg.family.make(cfg.env, None), out,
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
        out[: series.size] = smooth_trace(series, cfg.reproduce.figure_ema_alpha)
        return out

    data = FlightFigureData(
        time=np.arange(steps) * dt, names=list(agent.layout.monitored_names), measured=trace.measured,
        predicted=trace.predicted, obs_error=at_base(trace.eq1), reward_error=at_base(trace.eq2), score=score,
        score_threshold=error_threshold, fault_intervals=[(cfg.change.at_step * dt, None)],
        stop_time=None if trip is None else trip * dt, horizon_label=f"{cfg.reproduce.figure_age} steps ahead")
    title = f"{cfg.env.name}: {cfg.change.describe()} (seed {trace.seed})"
    return Path(draw_flight_figure(data, str(path), cfg.reproduce.figure_variables, title))


def draw_frames(out: Path, trace: EpisodeTrace, trip: Optional[int], cfg: PaperConfig, agent: Agent,
                dt: float) -> tuple:
    """An image model's figure (``evaluation.image_figure``) of one changed episode, and the heatmap
    of its step with the largest eq. 1 after the change (or anywhere, if the episode ended before
    it) as out/heatmap.png; returns (figure path, heatmap path, that step)."""
    steps = trace.measured.shape[0]
    eq1 = np.full(steps, np.nan)
    eq1[: trace.eq1.size] = smooth_trace(trace.eq1, cfg.reproduce.figure_ema_alpha)
    data = ImageFigureData(shape=agent.cfg.image_shape, measured=trace.measured, predicted=trace.predicted,
                           eq1=eq1, dt=dt, change_step=trace.change_step if trace.change_step is not None
                           and trace.change_step < steps else None,
                           stop_step=trip, horizon_label=f"{cfg.reproduce.figure_age} steps ahead")
    covered = [s for s in range(steps) if np.isfinite(trace.predicted[s]).all()]
    if not covered:
        raise ValueError(f"changed episode (seed {trace.seed}) ended after {steps - 1} steps, before a prediction "
                         f"{cfg.reproduce.figure_age} steps ahead (reproduce.figure_age) covered any step")
    after = [s for s in covered if s >= cfg.change.at_step] or covered
    errors = {s: float(np.abs(trace.predicted[s] - trace.measured[s]).mean()) for s in after}
    worst = max(errors, key=errors.get)
    heatmap = save_heatmap(error_heatmap(data.frame("measured", worst), data.frame("predicted", worst)),
                           out / "heatmap.png")
    title = f"{cfg.env.name}: {cfg.change.describe()} (seed {trace.seed})"
    figure = draw_image_figure(data, out / "figure.png", shown_steps(data, cfg.reproduce.figure_frame_offsets),
                               title)
    return Path(figure), Path(heatmap), worst


def reproduce(env_name: str, out: Path, quick: bool = False, train: bool = False,
              model: Optional[str] = None, config: Optional[Path] = None) -> dict:
    """Run one reproduction; writes ``out``/results.json and ``out``/figure.png; returns the results."""
    if env_name not in PAPER_ENVS:
        raise ValueError(f"--env must be one of {sorted(PAPER_ENVS)}, got {env_name!r}")
    config_file, family = PAPER_ENVS[env_name]
    config = config or REPO_ROOT / "config" / config_file
    cfg = load_paper_config(config, quick, family)
    nominal_env, changed_env = cfg.family.make(cfg.env, None), cfg.family.make(cfg.env, cfg.change)
    missing = [v for v in cfg.reproduce.figure_variables if v not in nominal_env.layout.monitored_names]
    if missing:
        raise ValueError(f"reproduce.figure_variables {missing} are not monitored variables")
    if cfg.reproduce.figure_age > cfg.tracker.horizon:
        raise ValueError(f"reproduce.figure_age {cfg.reproduce.figure_age} exceeds monitor.score.horizon "
                         f"{cfg.tracker.horizon}")
    out.mkdir(parents=True, exist_ok=True)
    agent, model_path, trained = obtain_agent(cfg, out, quick, train, model, nominal_env)
    dt, rep = nominal_env.dt, cfg.reproduce

    def episodes(env: Any, offset: int, count: int) -> List[EpisodeTrace]:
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
    heatmap = None
    if agent.cfg.obs_kind == OBS_IMAGE:
        figure, heatmap_path, heatmap_step = draw_frames(out, groups["changed"][0], trips["changed"][0], cfg, agent,
                                                         dt)
        heatmap = {"file": heatmap_path.name, "step": heatmap_step, "seed": groups["changed"][0].seed}
    else:
        figure = draw_figure(out / "figure.png", groups["changed"][0], scores["changed"], trips["changed"][0], cfg,
                             agent, dt, calib.error_threshold)
    for env in (nominal_env, changed_env):
        env.close()
    prov = agent.provenance
    detection = detection_numbers(trips["nominal"], trips["changed"], cfg.change.at_step, dt,
                                  sum(r["steps"] for r in records["nominal"]))
    eq1_ratio = eq1_change_ratios(groups["nominal"], groups["changed"], max(1, round(EQ1_WINDOW_S / dt)),
                                  EQ1_RATIO_TARGET)
    targets = {
        "eq1_ratio_median_at_least": EQ1_RATIO_TARGET,
        "eq1_ratio_met": eq1_ratio["median_ratio"] is not None and eq1_ratio["median_ratio"] >= EQ1_RATIO_TARGET,
        "detected_share_at_least": DETECTED_SHARE_TARGET,
        "detected_share_met": detection["detected"] >= DETECTED_SHARE_TARGET * detection["changed_episodes"],
        "nominal_episodes_at_least": MIN_NOMINAL_EPISODES,
        "no_false_alarm_met": (detection["nominal_episodes"] >= MIN_NOMINAL_EPISODES
                               and detection["nominal_false_alarms"] == 0
                               and detection["false_alarms_before_change"] == 0),
    }
    results = {
        "env": cfg.env.name, "quick": quick, "config": str(config), "git_commit": git_commit(), "dt_s": dt,
        "horizon": cfg.tracker.horizon, "episode_steps": cfg.env.episode_steps,
        "change": cfg.change.to_dict(),
        "monitored": list(agent.layout.monitored_names),
        "model": {"path": str(model_path), "trained_here": trained, "env_steps": prov.get("env_steps"),
                  "updates": prov.get("updates"), "wall_time_s": prov.get("wall_time_s"),
                  "eval_return": _finite(prov.get("metrics", {}).get("eval_return"))},
        "calibration": {"seeds": list(calib.seeds), "warn_threshold": calib.warn_threshold,
                        "error_threshold": calib.error_threshold, "persistence_steps": calib.persistence_steps},
        "episodes": records,
        "detection": detection,
        "eq1_ratio": eq1_ratio,
        "targets": targets,
        "figure": figure.name,
    }
    if heatmap is not None:
        results["heatmap"] = heatmap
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
    det, ratio = results["detection"], results["eq1_ratio"]
    print(f"{results['env']}: detected {det['detected']}/{det['changed_episodes']} changes, delays "
          f"{det['delay_s']} s, false alarms {det['false_alarms_before_change']} before the change and "
          f"{det['nominal_false_alarms']} on {det['nominal_episodes']} nominal episodes; eq. 1 in the first "
          f"{EQ1_WINDOW_S:g} s after the change / nominal: median {ratio['median_ratio']} "
          f"({ratio['reaching_target']}/{len(ratio['ratios'])} >= {EQ1_RATIO_TARGET:g}); targets {results['targets']} "
          f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
