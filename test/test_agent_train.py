"""The ``train`` command end to end on the tiny config (real FlightEnv), resume, determinism."""
import dataclasses
import json
from pathlib import Path

import pytest
import torch
import yaml

from wm_monitor.agent import load_agent
from wm_monitor.evaluation.evaluate_agent import evaluate
from wm_monitor.task.flight_env import FlightEnv
from wm_monitor.tools.train import REPO_ROOT, TrainConfig, load_config, main, resolve_device, train

TINY = REPO_ROOT / "config" / "train_tiny.yaml"


def tiny(tmp_path: Path, name: str = "run", **overrides) -> TrainConfig:
    cfg = load_config(TINY)
    return dataclasses.replace(cfg, run_dir=str(tmp_path / name),
                               output=str(tmp_path / name / "model.pt"), **overrides)


def weights(path: Path) -> torch.Tensor:
    data = torch.load(path, map_location="cpu", weights_only=True)
    return torch.cat([t.flatten().float() for group in data["weights"].values()
                      for t in group.values()])


def test_tiny_train_checkpoint_load_and_evaluate(tmp_path):
    cfg = tiny(tmp_path)
    out = train(cfg, progress=False)
    agent = load_agent(out)
    prov = agent.provenance
    assert prov["updates"] == cfg.total_updates and prov["seed"] == cfg.seed
    assert prov["env_steps"] > 0 and prov["wall_time_s"] > 0 and "val_completion" in prov["metrics"]
    assert json.loads(prov["train_config"])["preset"] == "tiny"
    assert prov["device"] == "cpu" and json.loads(prov["train_config"])["device"] == "cpu"
    run = Path(cfg.run_dir)
    assert (run / "log.csv").is_file() and (run / "curves.png").is_file()
    assert (run / "train_state.pt").is_file()
    header = (run / "log.csv").read_text().splitlines()[0].split(",")
    for column in ("loss_model", "loss_bc", "loss_critic", "updates_per_s", "env_steps"):
        assert column in header
    result = evaluate(agent, lambda: FlightEnv(episode_seconds=2.0), episodes=1, seed_base=7,
                      horizons=(1, 4), n=4)
    assert set(result["mae"]) == {"1", "4"} and len(result["mae"]["1"]) == agent.obs_dim
    assert len(result["eq1"]) == agent.obs_dim and result["eq1_mean"] >= 0.0


def test_resume_continues_counters(tmp_path):
    cfg = tiny(tmp_path)
    train(cfg, progress=False)
    more = dataclasses.replace(cfg, total_updates=cfg.total_updates + 4)
    out = train(more, resume=True, progress=False)
    assert load_agent(out).provenance["updates"] == cfg.total_updates + 4
    with pytest.raises(FileNotFoundError, match="no training state"):
        train(tiny(tmp_path, "fresh"), resume=True, progress=False)


def test_same_seed_same_checkpoint(tmp_path):
    a = train(tiny(tmp_path, "a"), progress=False)
    b = train(tiny(tmp_path, "b"), progress=False)
    c = train(tiny(tmp_path, "c", seed=1), progress=False)
    assert torch.equal(weights(a), weights(b))
    assert not torch.equal(weights(a), weights(c))


def test_config_is_strict(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"train": {"total_update": 5}}))
    with pytest.raises(ValueError, match=r"unknown key\(s\) in config section 'train'"):
        load_config(bad)
    bad.write_text(yaml.safe_dump({"train": {"batch_size": "big"}}))
    with pytest.raises(ValueError, match="train.batch_size must be a number"):
        load_config(bad)
    bad.write_text(yaml.safe_dump({"train": {"pretrain_updates": 10, "total_updates": 5}}))
    with pytest.raises(ValueError, match="pretrain_updates"):
        load_config(bad)
    shipped = sorted((REPO_ROOT / "config").glob("train_*.yaml"))
    assert len(shipped) >= 12
    for path in shipped:
        load_config(path)  # the shipped configs parse, those that extend another too


def test_config_extends_another_file(tmp_path):
    base = {"train": {"seed": 3, "total_updates": 40, "pretrain_updates": 0, "model": {"deter": 32, "hidden": 32}}}
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(base))
    (tmp_path / "sub").mkdir()
    child = tmp_path / "sub" / "child.yaml"
    child.write_text(yaml.safe_dump({"extends": "../base.yaml", "train": {"seed": 4, "model": {"hidden": 48}}}))
    cfg = load_config(child)
    # the child's keys win, nested mappings are merged key by key, the rest is the base's
    assert (cfg.seed, cfg.total_updates, cfg.model) == (4, 40, {"deter": 32, "hidden": 48})
    grandchild = tmp_path / "grandchild.yaml"
    grandchild.write_text(yaml.safe_dump({"extends": "sub/child.yaml", "train": {"total_updates": 50}}))
    assert (load_config(grandchild).seed, load_config(grandchild).total_updates) == (4, 50)
    # a shipped fine-tuning config: its parent's recipe with its own changes
    ol, ac = (load_config(REPO_ROOT / "config" / f"train_envelope_{n}.yaml").to_dict() for n in ("ol2", "ac"))
    assert ac["model"] == dict(ol["model"], action_consistency_scale=300.0)
    assert {k for k in ac if ac[k] != ol[k]} == {"model", "run_dir", "output"}
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(dict(base, extends="grandchild.yaml")))
    with pytest.raises(ValueError, match="'extends' cycle: .*grandchild.yaml -> .*child.yaml -> .*base.yaml -> "
                                         ".*grandchild.yaml"):
        load_config(grandchild)
    child.write_text(yaml.safe_dump({"extends": "missing.yaml", "train": {}}))
    with pytest.raises(ValueError, match=r"missing.yaml not found \(extended by .*child.yaml\)"):
        load_config(child)
    child.write_text(yaml.safe_dump({"extends": 5, "train": {}}))
    with pytest.raises(ValueError, match="'extends' must be the path of another config file, got 5"):
        load_config(child)


def test_plot_only(tmp_path, capsys):
    cfg = tiny(tmp_path)
    train(cfg, progress=False)
    (Path(cfg.run_dir) / "curves.png").unlink()
    assert main(["--plot", cfg.run_dir]) == 0
    assert (Path(cfg.run_dir) / "curves.png").is_file()


def test_behaviour_cloning_anneals_from_the_end_of_pretraining_to_its_final_weight(tmp_path):
    cfg = tiny(tmp_path, pretrain_updates=10, total_updates=50, bc_weight=2.0, bc_weight_final=0.0,
               bc_anneal_end=0.6)
    assert [cfg.bc_weight_at(u) for u in (1, 10)] == [2.0, 2.0]  # pretraining: the full weight
    assert cfg.bc_weight_at(20) == pytest.approx(1.0)  # half-way from update 10 to 30
    assert [cfg.bc_weight_at(u) for u in (30, 31, 50)] == [0.0, 0.0, 0.0]  # from then on: RL only
    assert tiny(tmp_path).bc_weight_at(50) == tiny(tmp_path).bc_weight  # no schedule: constant
    with pytest.raises(ValueError, match="bc_anneal_end"):
        TrainConfig.from_dict({"pretrain_updates": 600, "total_updates": 1000, "bc_anneal_end": 0.5})
    with pytest.raises(ValueError, match="bc_weight_final"):
        TrainConfig.from_dict({"bc_weight_final": -1.0})


def test_training_on_the_envelope_draws_a_course_per_episode(tmp_path):
    from wm_monitor.tools.train import default_env_factory

    env = default_env_factory(tiny(tmp_path, course_envelope=True))()
    try:
        env.reset(seed=1)
        first = env.course.config
        env.reset(seed=2)
        assert env.course.config != first and env.course_envelope is not None
    finally:
        env.close()


def test_device_option_names_what_cannot_train_here(tmp_path):
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ValueError, match="not a torch device"):
        resolve_device("gpu0")
    with pytest.raises(ValueError, match="only cpu and cuda"):
        resolve_device("meta")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match=r"torch.cuda.is_available\(\) is False"):
            resolve_device("cuda")
        # the command fails before any demonstration is flown (no run folder written)
        cfg = tiny(tmp_path)
        path = tmp_path / "tiny.yaml"
        path.write_text(yaml.safe_dump({"train": cfg.to_dict()}))
        with pytest.raises(ValueError, match="cuda"):
            main(["--config", str(path), "--device", "cuda", "--no-progress"])
        assert not Path(cfg.run_dir).exists()
    else:
        assert resolve_device("cuda").type == "cuda"


def test_an_actor_reading_the_anchored_prediction_is_trained_on_it(tmp_path, monkeypatch):
    """With model.actor_anchored_input the imagination of every actor-critic update gets the anchored
    columns (so training and inference agree), and the checkpoint says so."""
    from wm_monitor.agent.actor_critic import ActorCritic

    seen = []
    loss = ActorCritic.loss

    def spy(self, *args, **kwargs):
        seen.append(kwargs.get("anchor_cols"))
        return loss(self, *args, **kwargs)

    monkeypatch.setattr(ActorCritic, "loss", spy)
    model = {"actor_obs_input": True, "anchor_groups": ["position", "velocity"], "actor_anchored_input": True}
    cfg = tiny(tmp_path, model=model)
    agent = load_agent(train(cfg, progress=False), warm_up=False)
    assert agent.cfg.actor_anchored_input and agent.cfg.anchor_groups == ("position", "velocity")
    assert len(seen) == cfg.total_updates
    expected = agent.actor_anchor_columns()
    assert all(cols is not None and torch.equal(cols, expected) for cols in seen)


def test_evaluate_scores_the_predictions_given_the_actions_flown():
    from wm_monitor.agent.agent import Agent
    from wm_monitor.agent.presets import preset
    from wm_monitor.task.observation import ActionScaling, default_layout

    torch.manual_seed(0)
    agent = Agent(preset("tiny", actor_obs_input=True, anchor_groups=["position"]), default_layout(), ActionScaling())
    result = evaluate(agent, lambda: FlightEnv(episode_seconds=1.0), episodes=1, seed_base=7, horizons=(1, 2, 4),
                      n=4, given_actions=True)
    imagined, given = result["mae"], result["given_actions"]["mae"]
    # both predictions take the action flown at the base step: the first step is the same prediction
    # (numpy kernel against the torch path); after it the actor's imagined actions differ from those flown
    for name, value in imagined["1"].items():
        assert given["1"][name] == pytest.approx(value, rel=1e-3, abs=1e-5), name
    assert any(abs(given["4"][k] - imagined["4"][k]) > 1e-4 for k in result["monitored"])
    assert result["given_actions"]["eq1_mean"] > 0 and "given_actions" not in evaluate(
        agent, lambda: FlightEnv(episode_seconds=1.0), episodes=1, seed_base=7, horizons=(1,), n=4)
