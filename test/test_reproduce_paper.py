"""The paper's other systems: the DMC adapters and their change hooks (walker gravity, manipulator
elbow gear), the generic trainer's config, and ``reproduce_paper --env E --quick`` end to end for
walker, manipulator and lunarlander (real dm_control and Box2D, tiny models), timed together."""
import json
import time

import numpy as np
import pytest
import yaml

pytest.importorskip("dm_control")
pytest.importorskip("Box2D")

from wm_monitor.agent.agent import load_agent  # noqa: E402
from wm_monitor.agent.checkpoint import CheckpointError  # noqa: E402
from wm_monitor.envs.dmc import DmcChange, DmcEnv, DmcEnvConfig  # noqa: E402
from wm_monitor.tools.reproduce_paper import PAPER_ENVS, REPO_ROOT, load_paper_config, main  # noqa: E402
from wm_monitor.tools.train_env import EnvTrainConfig  # noqa: E402

WALKER = REPO_ROOT / "config" / "paper_walker.yaml"
SHORT = DmcEnvConfig(episode_steps=30)
MANIPULATOR = DmcEnvConfig(domain="manipulator", task="bring_ball", episode_steps=30,
                           groups=("arm_pos", "arm_vel", "touch", "hand_pos", "object_pos", "object_vel", "target_pos"),
                           monitored=("arm_vel", "touch", "object_vel"))


def test_eq1_change_ratio_is_the_first_second_after_the_change_over_the_nominal_mean():
    from wm_monitor.evaluation.paper_episodes import EpisodeTrace, eq1_change_ratios

    def trace(eq1, change_step=None, seed=0):
        empty = np.zeros((0, 1))
        return EpisodeTrace(seed, empty, empty, np.asarray(eq1, dtype=float), np.zeros(len(eq1)), np.zeros((0, 1, 1)),
                            0.0, change_step)

    nominal = [trace([1.0, 1.0, np.nan]), trace([2.0, 2.0])]  # level: the mean of the finite bases, 1.5
    changed = [trace([1.0, 1.0, 3.0, 6.0, 9.0, 100.0], change_step=2, seed=1),  # window: 3, 6, 9 -> 6 / 1.5
               trace([1.0, 1.0], change_step=2, seed=2)]                         # ended before a base after it
    got = eq1_change_ratios(nominal, changed, window_steps=3, target=2.0)
    assert got["nominal_eq1"] == 1.5 and got["ratios"] == [4.0, None]
    assert got["median_ratio"] == 4.0 and got["reaching_target"] == 1
    with pytest.raises(ValueError, match="no change step"):
        eq1_change_ratios(nominal, [trace([1.0])], window_steps=3, target=2.0)
    with pytest.raises(ValueError, match="no positive eq. 1"):
        eq1_change_ratios([trace([np.nan])], changed, window_steps=3, target=2.0)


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
    (lambda: DmcChange(at_step=5, kind="actuator_gear"), "actuator"),
    (lambda: DmcChange(at_step=5, actuator="elbow"), "actuator"),
    (lambda: DmcEnv(MANIPULATOR, DmcChange(at_step=5, kind="actuator_gear", actuator="knee", factor=3.0)),
     "'knee' is not an actuator of manipulator-bring_ball; it has .*elbow"),
    (lambda: DmcEnvConfig.from_dict({"domian": "walker"}), "domian"),
    (lambda: EnvTrainConfig.from_dict({"update": {"batch": 4}}), "batch"),
    (lambda: EnvTrainConfig.from_dict({"prefill_steps": 10}), "prefill_steps"),
    (lambda: DmcEnv(SHORT).step(np.zeros(5)), "action"),
])
def test_bad_settings_name_what_is_wrong(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_elbow_gear_change_acts_from_its_step_and_reset_restores_it():
    change = DmcChange(at_step=10, kind="actuator_gear", actuator="elbow", factor=3.0)
    nominal, changed = DmcEnv(MANIPULATOR), DmcEnv(MANIPULATOR, change)
    gear = changed.physics.named.model.actuator_gear
    nominal_gear = np.array(gear)
    elbow = list(gear.axes.row.names).index("elbow")
    actions = np.random.default_rng(0).uniform(-1, 1, (MANIPULATOR.episode_steps, nominal.act_dim))
    a, b = [nominal.reset(seed=1)], [changed.reset(seed=1)]
    for k, act in enumerate(actions):
        a.append(nominal.step(act)[0])
        obs, _, _, truncated, info = changed.step(act)
        b.append(obs)
        assert info["changed"] == (k + 1 >= change.at_step)
        expected = nominal_gear.copy()
        if k + 1 >= change.at_step:
            expected[elbow] *= 3.0
        np.testing.assert_array_equal(np.array(gear), expected)  # the elbow's row only, from the step on
    assert truncated
    np.testing.assert_array_equal(np.array(a[:change.at_step]), np.array(b[:change.at_step]))
    elbow_velocity = changed.layout.slice("arm_vel").start + elbow  # arm_vel: root, shoulder, elbow, ...
    assert not np.isclose(a[change.at_step + 1][elbow_velocity], b[change.at_step + 1][elbow_velocity])
    changed.reset(seed=1)
    np.testing.assert_array_equal(np.array(gear), nominal_gear)
    np.testing.assert_array_equal(changed.reset(seed=1), nominal.reset(seed=1))


def test_paper_config_is_strict(tmp_path):
    data = yaml.safe_load(WALKER.read_text())
    data["monitor"]["score"]["horizn"] = 4
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="horizn"):
        load_paper_config(bad)
    with pytest.raises(ValueError, match="image_size"):  # the lander's env section is no DMC env
        load_paper_config(REPO_ROOT / "config" / "paper_lunarlander.yaml", family="dmc")
    with pytest.raises(ValueError, match="family must be one of"):
        load_paper_config(WALKER, family="atari")
    quick = load_paper_config(WALKER, quick=True)
    full = load_paper_config(WALKER)
    assert quick.env.episode_steps < full.env.episode_steps and quick.train.preset == "tiny"
    assert quick.env.groups == full.env.groups  # quick overrides only what it names


QUICK_BUDGET_S = 120.0  # the three quick reproductions together (issue 15)


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    """``reproduce_paper --env E --quick`` for each system once: E -> (out dir, wall seconds)."""
    runs = {}
    for env_name in PAPER_ENVS:
        out = tmp_path_factory.mktemp(env_name)
        start = time.monotonic()
        assert main(["--env", env_name, "--quick", "--out", str(out)]) == 0
        runs[env_name] = (out, time.monotonic() - start)
    return runs


def test_quick_reproductions_fit_the_budget(quick_runs):
    walls = {name: round(wall, 1) for name, (_, wall) in quick_runs.items()}
    assert sum(walls.values()) < QUICK_BUDGET_S, walls


def check_quick_results(out, env_name):
    """What every quick reproduction's results.json states; returns (results, cfg)."""
    config_file, family = PAPER_ENVS[env_name]
    cfg = load_paper_config(REPO_ROOT / "config" / config_file, quick=True, family=family)
    results = json.loads((out / "results.json").read_text())
    steps, n = cfg.env.episode_steps, cfg.tracker.horizon
    assert results["env"] == cfg.env.name and results["quick"] is True and results["horizon"] == n
    assert len(results["git_commit"].removesuffix("-dirty")) == 40 or results["git_commit"] == "unknown"
    assert results["change"] == cfg.change.to_dict()
    assert results["model"]["trained_here"] is True and results["model"]["env_steps"] == cfg.train.total_env_steps
    episodes = results["episodes"]
    assert len(episodes["nominal"]) == cfg.reproduce.nominal_episodes
    assert len(episodes["changed"]) == cfg.reproduce.changed_episodes
    for record in episodes["nominal"] + episodes["changed"]:
        taken = record["steps"]  # a lander's episode may end early (landed, crashed)
        assert taken == steps if family == "dmc" else 0 < taken <= steps
        assert len(record["eq1"]) == len(record["eq2"]) == taken - n + 1  # bases 0 .. T - n
        assert all(isinstance(v, float) and v >= 0 for v in record["eq1"])
        assert len(record["early_score"]) == taken + 1
        assert record["early_score"][:cfg.tracker.warmup_steps] == [None] * cfg.tracker.warmup_steps
        assert record["trip_step"] is None or 0 <= record["trip_step"] <= taken
    seeds = [set(r["seed"] for r in episodes[k]) for k in ("nominal", "changed")]
    assert not seeds[0] & seeds[1] and not set(results["calibration"]["seeds"]) & (seeds[0] | seeds[1])
    calib = results["calibration"]
    assert calib["warn_threshold"] <= calib["error_threshold"] and calib["persistence_steps"] == 3
    det = results["detection"]
    assert det["detected"] + det["missed"] + det["false_alarms_before_change"] == det["changed_episodes"]
    assert len(det["delay_steps"]) == det["detected"] and all(d >= 0 for d in det["delay_steps"])
    assert isinstance(det["nominal_false_alarms"], int) and det["nominal_episodes"] == 1
    nominal_steps = sum(r["steps"] for r in episodes["nominal"])
    assert det["nominal_hours"] == pytest.approx(nominal_steps * results["dt_s"] / 3600.0)
    assert (out / results["figure"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ratio, targets = results["eq1_ratio"], results["targets"]
    assert ratio["window_steps"] == max(1, round(1.0 / results["dt_s"])) and ratio["nominal_eq1"] > 0
    assert len(ratio["ratios"]) == det["changed_episodes"] and ratio["target"] == 2.0
    assert targets["no_false_alarm_met"] is False  # one nominal episode is fewer than the rule's 20
    assert targets["eq1_ratio_met"] == (ratio["median_ratio"] is not None and ratio["median_ratio"] >= 2.0)
    return results, cfg


@pytest.mark.parametrize("env_name, monitored, act_dim, change", [
    ("walker", 24, 6, {"kind": "gravity", "factor": 1.5}),
    ("manipulator", 44, 5, {"kind": "actuator_gear", "actuator": "elbow", "factor": 3.0})])
def test_quick_dmc_reproduction_writes_results_and_figure(quick_runs, env_name, monitored, act_dim, change):
    out = quick_runs[env_name][0]
    results, cfg = check_quick_results(out, env_name)
    assert results["change"] == {"at_step": cfg.change.at_step, **change}
    assert len(results["monitored"]) == monitored and "heatmap" not in results
    calib = results["calibration"]
    assert 0 < calib["warn_threshold"]
    env = DmcEnv(cfg.env)
    agent = load_agent(out / "model.pt", env.layout, act_dim=env.act_dim)
    assert agent.act_dim == act_dim and agent.provenance["env"] == cfg.env.name
    with pytest.raises(CheckpointError, match=f"act_dim {act_dim}, expected 4"):
        load_agent(out / "model.pt", env.layout)
    with pytest.raises(CheckpointError, match="layout mismatch"):
        load_agent(out / "model.pt", act_dim=act_dim)  # the quadcopter's layout


def test_quick_lunarlander_reproduction_writes_frames_and_heatmap(quick_runs):
    from PIL import Image

    from wm_monitor.envs.lunar_lander import LanderEnv

    out = quick_runs["lunarlander"][0]
    results, cfg = check_quick_results(out, "lunarlander")
    size = cfg.env.image_size
    assert results["change"] == {"at_step": cfg.change.at_step, "kind": "push", "impulse": list(cfg.change.impulse)}
    assert len(results["monitored"]) == size * size * 3
    heatmap = results["heatmap"]
    assert heatmap["seed"] == results["episodes"]["changed"][0]["seed"]
    with Image.open(out / heatmap["file"]) as image:
        assert image.size == (size, size) and image.mode == "RGB"  # the frame's size
    env = LanderEnv(cfg.env)
    agent = load_agent(out / "model.pt", env.layout, act_dim=env.act_dim)
    assert agent.cfg.obs_kind == "image" and agent.torch_path and agent.provenance["env"] == "LunarLander-v3"
    env.close()


def test_unknown_env_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--env", "cheetah", "--out", str(tmp_path)])
    assert "walker" in capsys.readouterr().err
