"""Integrated predictions (ModelConfig.integrated_groups): a group predicted as the trapezoid integral
of another group's prediction from the last measurement, in every code path, on every backend."""
import numpy as np
import pytest
import torch

from backend_helpers import filtered_starts
from wm_monitor.agent import Agent, preset
from wm_monitor.agent.agent import integrated_columns, load_agent
from wm_monitor.agent.checkpoint import CheckpointError
from wm_monitor.agent.jit_kernel import backend_unavailable
from wm_monitor.agent.presets import ModelConfig
from wm_monitor.task.observation import ActionScaling, default_layout

DT = 1.0 / 30.0
PAIRS = [["position", "velocity"]]
ANCHORED = ["position", "velocity"]


def agent_pair(backend: str = "numpy"):
    """The same weights (anchored position and velocity, the actor reading the observation) with the
    position decoded and with it integrated from the predicted velocity."""
    torch.manual_seed(7)
    kw = dict(actor_obs_input=True, anchor_groups=ANCHORED)
    decoded = Agent(preset("tiny", **kw), default_layout(), ActionScaling(), backend=backend)
    integrated = Agent(preset("tiny", integrated_groups=PAIRS, integration_dt=DT, **kw), default_layout(),
                       ActionScaling(), backend=backend)
    for a, b in zip(decoded.modules().values(), integrated.modules().values()):
        b.load_state_dict(a.state_dict())
    return decoded, integrated


def test_the_integrated_group_is_the_trapezoid_of_the_predicted_rate_and_nothing_else_changes():
    decoded, integrated = agent_pair()
    (p_cols, v_cols), = integrated_columns(integrated.cfg, integrated.layout)
    layout = integrated.layout
    assert list(p_cols) == list(range(layout.size))[layout.slice("position")]
    lat, _, _, obs = filtered_starts(decoded)
    for la, x in zip(lat, obs.numpy()):
        d, i = decoded.imagine(la, 6), integrated.imagine(la, 6)
        # by hand: p_{t+k} = p_t + dt * sum_{j<=k} (v_{t+j-1} + v_{t+j}) / 2, v_t measured
        v = np.vstack([x[v_cols], d.obs[:, v_cols]]).astype(np.float64)
        p = x[p_cols] + DT * np.cumsum(0.5 * (v[1:] + v[:-1]), axis=0)
        np.testing.assert_allclose(i.obs[:, p_cols], p, rtol=0, atol=1e-6)
        others = np.setdiff1d(np.arange(decoded.obs_dim), p_cols)
        assert np.array_equal(i.obs[:, others], d.obs[:, others])  # bit-identical elsewhere
        np.testing.assert_array_equal(i.action, d.action)  # the actor reads the decode, as trained
        np.testing.assert_array_equal(i.reward, d.reward)


def test_single_batched_and_training_code_paths_agree():
    _, agent = agent_pair()
    lat, h, z, start = filtered_starts(agent)
    batched = agent.imagine_batch(h, z, 5, start_obs=start)
    reference = agent.imagine_reference(h, z, 5, start_obs=start)
    for a, b in zip(batched, reference):
        assert torch.allclose(a, b, atol=1e-5)
    for k, la in enumerate(lat):
        np.testing.assert_allclose(agent.imagine(la, 5).obs, batched[0][:, k].numpy(), atol=1e-6)


@pytest.mark.skipif(backend_unavailable("jit_fp32") is not None, reason="numba unavailable")
def test_a_compiled_backend_integrates_as_the_reference():
    _, ref = agent_pair("numpy")
    _, fast = agent_pair("jit_fp32")
    lat, h, z, start = filtered_starts(ref)
    for a, b in zip(ref.imagine_batch(h, z, 16, start_obs=start), fast.imagine_batch(h, z, 16, start_obs=start)):
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-4)


def test_set_integrated_groups_predicts_as_a_model_built_with_them():
    decoded, integrated = agent_pair()
    lat, h, z, start = filtered_starts(decoded)
    decoded.set_integrated_groups(PAIRS, DT)
    for a, b in zip(decoded.imagine_batch(h, z, 4, start_obs=start), integrated.imagine_batch(h, z, 4, start_obs=start)):
        assert torch.equal(a, b)
    decoded.set_integrated_groups([])
    assert decoded.cfg.integrated_groups == ()


def test_integration_needs_the_start_observation_known_groups_and_a_period():
    _, agent = agent_pair()
    plain = Agent(preset("tiny", integrated_groups=PAIRS, integration_dt=DT), default_layout(), ActionScaling())
    h, z = torch.zeros(2, plain.cfg.deter), torch.zeros(2, plain.cfg.stoch_flat)
    with pytest.raises(ValueError, match="start_obs"):
        plain.imagine_batch(h, z, 3)
    with pytest.raises(ValueError, match="start_obs"):
        plain.imagine_reference(h, z, 3)
    with pytest.raises(ValueError, match=r"integrated_groups \['rotor_speed'\]"):
        Agent(preset("tiny", integrated_groups=[["rotor_speed", "velocity"]], integration_dt=DT), default_layout(),
              ActionScaling())
    with pytest.raises(ValueError, match="position has 3 values, attitude 4"):
        agent.set_integrated_groups([["position", "attitude"]])
    for bad, message in (([["position", "velocity"]], "integration_dt > 0"),
                         ("position", "pairs"), ([["position"]], "pairs"),
                         ([["position", "velocity"], ["velocity", "acceleration"]], "no chains"),
                         ([["position", "velocity"], ["position", "acceleration"]], "twice")):
        with pytest.raises(ValueError, match=message):
            preset("tiny", integrated_groups=bad, integration_dt=0.0 if message == "integration_dt > 0" else DT)
    with pytest.raises(ValueError, match="integration_dt"):
        preset("tiny", integration_dt=-0.1)


def test_integrated_groups_survive_a_checkpoint_old_ones_read_without_and_a_bad_one_is_refused(tmp_path):
    _, agent = agent_pair()
    path = agent.save(tmp_path / "a.pt", {"note": "test"})
    loaded = load_agent(path, warm_up=False)
    assert loaded.cfg == agent.cfg and loaded.cfg.integrated_groups == (("position", "velocity"),)
    data = ModelConfig().to_dict()
    del data["integrated_groups"], data["integration_dt"]
    assert ModelConfig.from_dict(data).integrated_groups == ()
    payload = torch.load(path, weights_only=True)
    payload["model_config"]["integrated_groups"] = [["position", "rotor_speed"]]
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="integrated_groups"):
        load_agent(tmp_path / "bad.pt", warm_up=False)


def test_derive_model_writes_the_same_weights_with_its_own_identity(tmp_path):
    from wm_monitor.agent.checkpoint import model_id
    from wm_monitor.tools.derive_model import main

    decoded, _ = agent_pair()
    parent = decoded.save(tmp_path / "parent.pt", {"git_commit": "abc", "created_utc": "2026-01-01T00:00:00Z"})
    out = tmp_path / "derived.pt"
    assert main(["--model", str(parent), "--out", str(out), "--integrate", "position:velocity",
                 "--control-hz", "30"]) == 0
    derived = load_agent(out, warm_up=False)
    assert derived.cfg.integrated_groups == (("position", "velocity"),) and derived.cfg.integration_dt == DT
    assert model_id(derived.provenance) not in ("", "2026-01-01T00:00:00Z@abc")
    assert derived.provenance["derived_from"]["model_id"] == "2026-01-01T00:00:00Z@abc"
    for a, b in zip(decoded.modules().values(), derived.modules().values()):
        for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
            assert ka == kb and torch.equal(va, vb)
    assert main(["--model", str(parent), "--out", str(parent), "--integrate", "position:velocity"]) == 2
    assert main(["--model", str(parent), "--out", str(out), "--integrate", "position"]) == 2
    assert main(["--model", str(parent), "--out", str(out), "--integrate", "position:rotor_speed"]) == 2


def test_the_world_model_runtime_refuses_an_integrating_model_at_another_control_rate():
    from wm_monitor.runtime.world_model import WorldModelRuntime

    _, agent = agent_pair()
    WorldModelRuntime(agent, control_hz=30.0)  # its own rate
    with pytest.raises(ValueError, match=r"over 0.0333333 s steps .* control_hz 50"):
        WorldModelRuntime(agent, control_hz=50.0)
    WorldModelRuntime(agent_pair()[0], control_hz=50.0)  # a model that decodes every group: any rate
