"""The paper's other systems: the DMC walker adapter, its change hook, the generic trainer's config,
and ``reproduce_paper --env walker --quick`` end to end (real dm_control, tiny model)."""
import json

import numpy as np
import pytest
import yaml

pytest.importorskip("dm_control")

from wm_monitor.agent.agent import load_agent  # noqa: E402
from wm_monitor.agent.checkpoint import CheckpointError  # noqa: E402
from wm_monitor.envs.dmc import DmcChange, DmcEnv, DmcEnvConfig  # noqa: E402
from wm_monitor.tools.reproduce_paper import REPO_ROOT, load_paper_config, main  # noqa: E402
from wm_monitor.tools.train_env import EnvTrainConfig  # noqa: E402

WALKER = REPO_ROOT / "config" / "paper_walker.yaml"
SHORT = DmcEnvConfig(episode_steps=30)


def test_walker_observation_is_flattened_in_the_stated_group_order():
    env = DmcEnv(SHORT)
    obs = env.reset(seed=3)
    raw = env._env.task.get_observation(env.physics)
    assert env.layout.generic and env.obs_dim == 24 and env.act_dim == 6
    np.testing.assert_allclose(obs[env.layout.slice("orientations")], raw["orientations"], rtol=1e-6)
    np.testing.assert_allclose(obs[env.layout.slice("height")], [raw["height"]], rtol=1e-6)
    np.testing.assert_allclose(obs[env.layout.slice("velocity")], raw["velocity"], rtol=1e-6)
    np.testing.assert_array_equal(DmcEnv(SHORT).reset(seed=3), obs)  # seed 3 is the same start anywhere
    assert not np.array_equal(DmcEnv(SHORT).reset(seed=4), obs)


def test_gravity_change_acts_from_its_step_and_reset_restores_it():
    change = DmcChange(at_step=10, factor=1.5)
    nominal, changed = DmcEnv(SHORT), DmcEnv(SHORT, change)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (SHORT.episode_steps, 6))
    a, b = [nominal.reset(seed=1)], [changed.reset(seed=1)]
    gravity = []
    for k, act in enumerate(actions):
        a.append(nominal.step(act)[0])
        obs, _, terminated, truncated, info = changed.step(act)
        b.append(obs)
        gravity.append(changed.physics.model.opt.gravity[2])
        assert info["changed"] == (k + 1 >= change.at_step) and not terminated
    assert truncated  # the 30th step ends the episode
    np.testing.assert_array_equal(np.array(a[:change.at_step]), np.array(b[:change.at_step]))
    assert not np.array_equal(a[change.at_step + 1], b[change.at_step + 1])
    np.testing.assert_allclose(gravity[:change.at_step - 1], -9.81)
    np.testing.assert_allclose(gravity[change.at_step - 1:], -9.81 * 1.5)
    changed.reset(seed=1)
    assert changed.physics.model.opt.gravity[2] == pytest.approx(-9.81)


@pytest.mark.parametrize("build, message", [
    (lambda: DmcEnv(DmcEnvConfig(groups=("orientations", "height", "speed"))), "speed"),
    (lambda: DmcEnv(DmcEnvConfig(groups=("orientations", "height"), monitored=("height",))), "velocity"),
    (lambda: DmcChange(at_step=0), "at_step"),
    (lambda: DmcChange(at_step=5, kind="wind"), "kind"),
    (lambda: DmcChange(at_step=5, factor=-1.0), "factor"),
    (lambda: DmcEnvConfig.from_dict({"domian": "walker"}), "domian"),
    (lambda: EnvTrainConfig.from_dict({"update": {"batch": 4}}), "batch"),
    (lambda: EnvTrainConfig.from_dict({"prefill_steps": 10}), "prefill_steps"),
    (lambda: DmcEnv(SHORT).step(np.zeros(5)), "action"),
])
def test_bad_settings_name_what_is_wrong(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_paper_config_is_strict(tmp_path):
    data = yaml.safe_load(WALKER.read_text())
    data["monitor"]["score"]["horizn"] = 4
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="horizn"):
        load_paper_config(bad)
    quick = load_paper_config(WALKER, quick=True)
    full = load_paper_config(WALKER)
    assert quick.env.episode_steps < full.env.episode_steps and quick.train.preset == "tiny"
    assert quick.env.groups == full.env.groups  # quick overrides only what it names


def test_quick_reproduction_writes_results_and_figure(tmp_path):
    out = tmp_path / "walker"
    assert main(["--env", "walker", "--quick", "--out", str(out)]) == 0
    cfg = load_paper_config(WALKER, quick=True)
    results = json.loads((out / "results.json").read_text())
    steps, n = cfg.env.episode_steps, cfg.tracker.horizon
    assert results["env"] == "walker-walk" and results["quick"] is True and results["horizon"] == n
    assert results["change"] == {"at_step": cfg.change.at_step, "kind": "gravity", "factor": 1.5}
    assert results["model"]["trained_here"] is True and results["model"]["env_steps"] == cfg.train.total_env_steps
    assert len(results["monitored"]) == 24
    episodes = results["episodes"]
    assert len(episodes["nominal"]) == cfg.reproduce.nominal_episodes
    assert len(episodes["changed"]) == cfg.reproduce.changed_episodes
    for record in episodes["nominal"] + episodes["changed"]:
        assert record["steps"] == steps
        assert len(record["eq1"]) == len(record["eq2"]) == steps - n + 1  # bases 0 .. T - n
        assert all(isinstance(v, float) and v >= 0 for v in record["eq1"])
        assert len(record["early_score"]) == steps + 1
        assert record["early_score"][:cfg.tracker.warmup_steps] == [None] * cfg.tracker.warmup_steps
        assert record["trip_step"] is None or 0 <= record["trip_step"] <= steps
    seeds = [set(r["seed"] for r in episodes[k]) for k in ("nominal", "changed")]
    assert not seeds[0] & seeds[1] and not set(results["calibration"]["seeds"]) & (seeds[0] | seeds[1])
    calib = results["calibration"]
    assert 0 < calib["warn_threshold"] <= calib["error_threshold"] and calib["persistence_steps"] == 3
    det = results["detection"]
    assert det["detected"] + det["missed"] + det["false_alarms_before_change"] == det["changed_episodes"]
    assert len(det["delay_steps"]) == det["detected"] and all(d >= 0 for d in det["delay_steps"])
    assert isinstance(det["nominal_false_alarms"], int) and det["nominal_episodes"] == 1
    assert det["nominal_hours"] == pytest.approx(steps * results["dt_s"] / 3600.0)
    assert (out / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    env = DmcEnv(cfg.env)
    agent = load_agent(out / "model.pt", env.layout, act_dim=env.act_dim)
    assert agent.act_dim == 6 and agent.provenance["env"] == "walker-walk"
    with pytest.raises(CheckpointError, match="act_dim 6, expected 4"):
        load_agent(out / "model.pt", env.layout)
    with pytest.raises(CheckpointError, match="layout mismatch"):
        load_agent(out / "model.pt", act_dim=6)  # the quadcopter's layout


def test_unknown_env_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--env", "cheetah", "--out", str(tmp_path)])
    assert "walker" in capsys.readouterr().err
