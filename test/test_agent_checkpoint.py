"""Checkpoint round trip and one test per kind of bad checkpoint (each names its problem)."""
import os

import numpy as np
import pytest
import torch

from wm_monitor.agent import Agent, CheckpointError, load_agent, preset
from wm_monitor.agent.checkpoint import save_checkpoint
from wm_monitor.task.observation import ActionScaling, ObservationLayout, default_layout

CFG = preset("tiny")
PROVENANCE = {"git_commit": "abc", "env_steps": 10, "updates": 2, "seed": 0, "wall_time_s": 1.5,
              "metrics": {"val_completion": 0.5}}


@pytest.fixture()
def saved(tmp_path):
    torch.manual_seed(0)
    agent = Agent(CFG, default_layout(), ActionScaling(max_body_rate=(2.0, 2.0, 1.0)))
    n = agent.obs_dim
    agent.wm.set_normaliser(torch.linspace(-1, 1, n), torch.linspace(0.1, 1, n))
    path = agent.save(tmp_path / "agent.pt", PROVENANCE)
    return agent, path


def _payload(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def test_round_trip_same_predictions(saved):
    agent, path = saved
    loaded = load_agent(path)
    assert loaded.cfg == agent.cfg
    assert loaded.layout == agent.layout
    assert loaded.action_scaling == agent.action_scaling
    assert loaded.provenance["metrics"]["val_completion"] == 0.5
    assert torch.equal(loaded.wm.obs_std, agent.wm.obs_std)  # normalisation travels with it
    rng = np.random.default_rng(0)
    f1, f2 = agent.new_filter(), loaded.new_filter()
    for _ in range(3):
        obs, act = rng.normal(size=agent.obs_dim), rng.uniform(-1, 1, 4)
        l1, l2 = f1.update(obs, act), f2.update(obs, act)
    assert np.array_equal(agent.act(l1), loaded.act(l2))
    assert np.array_equal(agent.imagine(l1, 8).obs, loaded.imagine(l2, 8).obs)
    # the file is plain tensors / primitives: weights_only loading works
    assert _payload(path)["schema_version"] == 1


def test_atomic_write_leaves_no_temp_files(saved, tmp_path):
    agent, path = saved
    agent.save(path, PROVENANCE)  # overwrite in place
    assert sorted(os.listdir(tmp_path)) == ["agent.pt"]


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(CheckpointError, match="no such file"):
        load_agent(tmp_path / "nope.pt")
    with pytest.raises(CheckpointError, match="not a file"):
        load_agent(tmp_path)


def test_truncated_file(saved, tmp_path):
    _, path = saved
    data = path.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_agent(cut)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match="truncated"):
        load_agent(empty)


def test_not_a_wm_monitor_checkpoint(tmp_path):
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, other)
    with pytest.raises(CheckpointError, match="not a wm_monitor checkpoint"):
        load_agent(other)
    text = tmp_path / "text.pt"
    text.write_text("hello, I am not a checkpoint\n")
    with pytest.raises(CheckpointError, match="not a wm_monitor checkpoint"):
        load_agent(text)


class Evil:
    """An arbitrary object: refused by weights_only loading."""


def test_arbitrary_pickled_objects_are_refused(saved, tmp_path):
    _, path = saved
    payload = _payload(path)
    payload["provenance"]["extra"] = Evil()
    bad = tmp_path / "evil.pt"
    torch.save(payload, bad)
    with pytest.raises(CheckpointError, match="weights_only"):
        load_agent(bad)


def test_schema_version_mismatch(saved, tmp_path):
    _, path = saved
    payload = _payload(path)
    payload["schema_version"] = 99
    bad = save_checkpoint(payload, tmp_path / "v99.pt")
    with pytest.raises(CheckpointError, match="schema version mismatch: file has 99"):
        load_agent(bad)


def test_missing_keys(saved, tmp_path):
    _, path = saved
    payload = _payload(path)
    del payload["provenance"]
    with pytest.raises(CheckpointError, match=r"missing key\(s\) \['provenance'\]"):
        load_agent(save_checkpoint(payload, tmp_path / "a.pt"))
    payload = _payload(path)
    del payload["weights"]["critic"]
    with pytest.raises(CheckpointError, match="weights.critic"):
        load_agent(save_checkpoint(payload, tmp_path / "b.pt"))
    payload = _payload(path)
    key = next(iter(payload["weights"]["actor"]))
    del payload["weights"]["actor"][key]
    with pytest.raises(CheckpointError, match=f"missing key.*weights.actor.*{key}"):
        load_agent(save_checkpoint(payload, tmp_path / "c.pt"))


def test_shape_mismatch_against_config(saved, tmp_path):
    _, path = saved
    payload = _payload(path)
    payload["model_config"]["deter"] = CFG.deter * 2  # config no longer matches the weights
    with pytest.raises(CheckpointError, match="shape mismatch against the config at weights"):
        load_agent(save_checkpoint(payload, tmp_path / "shape.pt"))
    payload = _payload(path)
    payload["model_config"]["no_such_option"] = 1
    with pytest.raises(CheckpointError, match="bad model_config.*no_such_option"):
        load_agent(save_checkpoint(payload, tmp_path / "cfg.pt"))


def test_layout_mismatch(saved, tmp_path):
    _, path = saved
    reordered = ObservationLayout(groups=tuple(reversed(default_layout().groups)))
    with pytest.raises(CheckpointError, match="layout mismatch"):
        load_agent(path, expected_layout=reordered)
    payload = _payload(path)
    payload["layout"]["groups"][0]["size"] = 7
    with pytest.raises(CheckpointError, match="bad layout"):
        load_agent(save_checkpoint(payload, tmp_path / "layout.pt"))


def test_non_finite_weights(saved, tmp_path):
    _, path = saved
    payload = _payload(path)
    key = next(iter(payload["weights"]["world_model"]))
    payload["weights"]["world_model"][key] = payload["weights"]["world_model"][key] * np.nan
    with pytest.raises(CheckpointError, match="non-finite"):
        load_agent(save_checkpoint(payload, tmp_path / "nan.pt"))


def test_wrong_normalisation(saved, tmp_path):
    _, path = saved
    payload = _payload(path)
    payload["normalisation"]["observation"] = "symlog"
    with pytest.raises(CheckpointError, match="normalisation must name observation"):
        load_agent(save_checkpoint(payload, tmp_path / "norm.pt"))
    payload = _payload(path)
    payload["weights"]["world_model"]["obs_std"] = torch.zeros_like(
        payload["weights"]["world_model"]["obs_std"])
    with pytest.raises(CheckpointError, match="obs_std must be > 0"):
        load_agent(save_checkpoint(payload, tmp_path / "std.pt"))


def test_shipped_model_loads_and_is_small():
    from wm_monitor.common.paths import REPO_ROOT, SHIPPED_MODEL

    shipped = REPO_ROOT / SHIPPED_MODEL
    assert shipped.stat().st_size < 10 * 1024 * 1024
    agent = load_agent(shipped)
    assert agent.layout == default_layout()
    prov = agent.provenance
    for key in ("git_commit", "env_steps", "updates", "seed", "wall_time_s", "metrics",
                "train_config"):
        assert key in prov, key
    latent = agent.new_filter().update(np.zeros(agent.obs_dim), np.zeros(4))
    imag = agent.imagine(latent, 16)
    assert imag.obs.shape == (16, agent.obs_dim) and np.all(np.isfinite(imag.obs))
