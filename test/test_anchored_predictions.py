"""Anchored predictions (ModelConfig.anchor_groups) and the reconstruction-difference loss
(ModelConfig.decoder_diff_scale)."""
import dataclasses

import numpy as np
import pytest
import torch

from backend_helpers import filtered_starts
from wm_monitor.agent import Agent, preset
from wm_monitor.agent.agent import anchor_columns, load_agent
from wm_monitor.agent.checkpoint import CheckpointError
from wm_monitor.agent.presets import ModelConfig
from wm_monitor.task.observation import ActionScaling, default_layout

ANCHORED = ("position", "velocity")


def agent_pair(actor_obs_input: bool = True):
    """The same weights without and with anchoring."""
    torch.manual_seed(5)
    plain = Agent(preset("tiny", actor_obs_input=actor_obs_input), default_layout(), ActionScaling())
    anchored = Agent(preset("tiny", actor_obs_input=actor_obs_input, anchor_groups=list(ANCHORED)),
                     default_layout(), ActionScaling())
    for a, b in zip(plain.modules().values(), anchored.modules().values()):
        b.load_state_dict(a.state_dict())
    return plain, anchored


def base_reconstruction(agent: Agent, h: torch.Tensor, z: torch.Tensor) -> np.ndarray:
    """D(s_t) in raw units, through the training modules."""
    with torch.no_grad():
        return agent.wm.denormalise(agent.wm.decoder(agent.wm.features(h, z))).numpy()


@pytest.mark.parametrize("actor_obs_input", [False, True])
def test_anchored_groups_shift_by_the_base_reconstruction_error_and_nothing_else(actor_obs_input):
    plain, anchored = agent_pair(actor_obs_input)
    cols = anchor_columns(anchored.cfg, anchored.layout)
    layout = anchored.layout
    assert list(cols) == [i for g in ANCHORED for i in range(*layout.slice(g).indices(layout.size))]
    rng = np.random.default_rng(0)
    fp, fa = plain.new_filter(), anchored.new_filter()
    for _ in range(5):
        obs = rng.normal(0.0, 0.5, plain.obs_dim)
        act = rng.uniform(-1.0, 1.0, 4)
        lp, la = fp.update(obs, act), fa.update(obs, act)
        ip, ia = plain.imagine(lp, 6, act), anchored.imagine(la, 6, act)
        offset = obs - base_reconstruction(plain, lp.h, lp.z)[0]
        expected = ip.obs.copy()
        expected[:, cols] += offset[cols]
        np.testing.assert_allclose(ia.obs, expected, atol=1e-5)
        others = np.setdiff1d(np.arange(plain.obs_dim), cols)
        assert np.array_equal(ia.obs[:, others], ip.obs[:, others])  # bit-identical elsewhere
        np.testing.assert_array_equal(ia.action, ip.action)  # the actor reads the unanchored decode
        np.testing.assert_array_equal(ia.reward, ip.reward)


@pytest.mark.parametrize("actor_anchored_input", [False, True])
def test_anchoring_agrees_across_single_batched_and_training_code_paths(actor_anchored_input):
    _, agent = agent_pair(True)
    agent.set_anchor_groups(ANCHORED, actor_anchored_input)
    rng = np.random.default_rng(1)
    filt = agent.new_filter()
    lat, obs = [], []
    for _ in range(4):
        x = rng.normal(0.0, 0.5, agent.obs_dim).astype(np.float32)
        lat.append(filt.update(x, rng.uniform(-1, 1, 4)))
        obs.append(x)
    h = torch.cat([l.h for l in lat])
    z = torch.cat([l.z for l in lat])
    start = torch.as_tensor(np.stack(obs))
    batched = agent.imagine_batch(h, z, 5, start_obs=start)
    reference = agent.imagine_reference(h, z, 5, start_obs=start)
    for a, b in zip(batched, reference):
        assert torch.allclose(a, b, atol=1e-5)
    for k, l in enumerate(lat):
        single = agent.imagine(l, 5)
        np.testing.assert_allclose(single.obs, batched[0][:, k].numpy(), atol=1e-5)


def test_anchoring_needs_the_start_observation_and_known_groups():
    _, agent = agent_pair(False)
    h, z = torch.zeros(2, agent.cfg.deter), torch.zeros(2, agent.cfg.stoch_flat)
    with pytest.raises(ValueError, match="start_obs"):
        agent.imagine_batch(h, z, 3)
    with pytest.raises(ValueError, match="start_obs"):
        agent.imagine_reference(h, z, 3)
    with pytest.raises(ValueError, match=r"anchor_groups \['rotor_speed'\]"):
        Agent(preset("tiny", anchor_groups=["rotor_speed"]), default_layout(), ActionScaling())
    for bad in ("position", [""], ["position", "position"], [3]):
        with pytest.raises(ValueError, match="anchor_groups"):
            preset("tiny", anchor_groups=bad)
    with pytest.raises(ValueError, match="decoder_diff_scale"):
        preset("tiny", decoder_diff_scale=-1.0)


def test_anchor_groups_survive_a_checkpoint_and_a_bad_one_is_refused(tmp_path):
    _, agent = agent_pair(True)
    path = agent.save(tmp_path / "a.pt", {"note": "test"})
    loaded = load_agent(path, warm_up=False)
    assert loaded.cfg.anchor_groups == ANCHORED
    assert loaded.cfg == agent.cfg
    payload = torch.load(path, weights_only=True)
    payload["model_config"]["anchor_groups"] = ["rotor_speed"]
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="anchor_groups"):
        load_agent(tmp_path / "bad.pt", warm_up=False)


def test_old_configs_read_without_the_new_fields():
    data = ModelConfig().to_dict()
    del data["anchor_groups"], data["decoder_diff_scale"], data["actor_anchored_input"]
    cfg = ModelConfig.from_dict(data)
    assert cfg.anchor_groups == () and cfg.decoder_diff_scale == 0.0 and not cfg.actor_anchored_input


def test_an_actor_reading_the_anchored_prediction_acts_on_what_is_published():
    """With actor_anchored_input the actor's input at imagined step k is the normalised anchored
    prediction of that step (the monitor's numbers), not the bare decode; without it, the decode."""
    from wm_monitor.agent.actor_critic import imagine

    _, agent = agent_pair(True)
    _, h, z, start = filtered_starts(agent)
    cols = torch.from_numpy(anchor_columns(agent.cfg, agent.layout))
    obs_dim = agent.obs_dim
    for reads in (False, True):
        agent.set_anchor_groups(ANCHORED, reads)
        obs, _, action = agent.imagine_reference(h, z, 5, start_obs=start)
        with torch.no_grad():
            traj = imagine(agent.wm, agent.ac.actor, h, z, 5, mode=True, start_obs=start,
                           anchor_cols=agent.actor_anchor_columns())
            read = traj["actor_in"][1:, :, -obs_dim:]  # what the actor read at steps 1..4
            decode = agent.wm.decoder(traj["feat"][1:5])
        assert torch.equal(traj["action"], action)
        if reads:
            torch.testing.assert_close(read, agent.wm.normalise(obs[:4]), atol=1e-5, rtol=1e-5)
            assert not torch.allclose(read[..., cols], decode[..., cols], atol=1e-3)
        else:  # the decoder on a batch of 4 against one state at a time: float32 rounding of
            # another GEMM kernel on some CPUs (an AMD EPYC here), not another input
            torch.testing.assert_close(read, decode, atol=1e-6, rtol=1e-6)
        # step 0 reads the measured observation either way
        torch.testing.assert_close(traj["actor_in"][0, :, -obs_dim:], agent.wm.normalise(start))
    plain_actions = agent_pair(True)[1].imagine_reference(h, z, 5, start_obs=start)[2]
    assert not torch.allclose(action[1:], plain_actions[1:], atol=1e-4)  # it changes what is imagined


def test_an_actor_reading_the_anchored_prediction_needs_the_start_observation():
    _, agent = agent_pair(True)
    agent.set_anchor_groups(ANCHORED, True)
    h, z = torch.zeros(2, agent.cfg.deter), torch.zeros(2, agent.cfg.stoch_flat)
    with pytest.raises(ValueError, match="start_obs"):
        agent.inference().rollout(h.numpy(), z.numpy(), None, 3)
    with pytest.raises(ValueError, match="start_obs"):
        agent.imagine_reference(h, z, 3)
    plain, _ = agent_pair(False)  # without observation input (or groups) there is nothing to read
    with pytest.raises(ValueError, match="actor_anchored_input needs"):
        plain.set_anchor_groups(ANCHORED, True)
    with pytest.raises(ValueError, match="actor_anchored_input needs"):
        agent.set_anchor_groups((), True)
    agent.set_anchor_groups(())  # dropping the groups drops the anchored actor input with them
    assert not agent.cfg.actor_anchored_input and agent.actor_anchor_columns() is None


def test_actor_anchored_input_survives_a_checkpoint(tmp_path):
    _, agent = agent_pair(True)
    agent.set_anchor_groups(ANCHORED, True)
    loaded = load_agent(agent.save(tmp_path / "a.pt", {"note": "test"}), warm_up=False)
    assert loaded.cfg.actor_anchored_input and loaded.cfg == agent.cfg
    _, h, z, start = filtered_starts(agent)
    for a, b in zip(agent.imagine_batch(h, z, 4, start_obs=start), loaded.imagine_batch(h, z, 4, start_obs=start)):
        assert torch.equal(a, b)


def _batch(agent: Agent, is_first: torch.Tensor) -> dict:
    torch.manual_seed(0)
    B, T = is_first.shape
    return {"obs": torch.randn(B, T, agent.obs_dim), "prev_action": torch.zeros(B, T, 4),
            "reward": torch.zeros(B, T), "is_first": is_first, "is_terminal": torch.zeros(B, T, dtype=torch.bool)}


def test_decoder_diff_loss_counts_steps_within_an_episode_only_and_weights_the_total():
    torch.manual_seed(2)
    base = Agent(preset("tiny"), default_layout(), ActionScaling())
    weighted = Agent(preset("tiny", decoder_diff_scale=2.0), default_layout(), ActionScaling())
    weighted.wm.load_state_dict(base.wm.state_dict())
    is_first = torch.zeros(2, 6, dtype=torch.bool)
    is_first[:, 0] = True
    batch = _batch(base, is_first)
    torch.manual_seed(9)
    lb, _ = base.wm.loss(batch)
    torch.manual_seed(9)
    lw, _ = weighted.wm.loss(batch)
    assert lb.decoder_diff > 0
    assert lw.total.item() == pytest.approx(lb.total.item() + 2.0 * lb.decoder_diff, rel=1e-5)
    # by hand: the squared change of the reconstruction error, over pairs inside one episode
    with torch.no_grad():
        torch.manual_seed(9)
        out = base.wm.rssm.observe(base.wm.embed(batch["obs"]), batch["prev_action"], batch["is_first"])
        err = base.wm.decoder(base.wm.features(out["h"], out["z"])) - base.wm.normalise(batch["obs"])
    split = is_first.clone()
    split[:, 3] = True  # a new episode at step 3: the pair (2, 3) no longer counts
    d = (err[:, 1:] - err[:, :-1]).pow(2).sum(-1)
    assert lb.decoder_diff == pytest.approx(d.mean().item(), rel=1e-5)
    torch.manual_seed(9)
    ls, _ = base.wm.loss(dict(batch, is_first=split))
    with torch.no_grad():
        torch.manual_seed(9)
        out = base.wm.rssm.observe(base.wm.embed(batch["obs"]), batch["prev_action"], split)
        err = base.wm.decoder(base.wm.features(out["h"], out["z"])) - base.wm.normalise(batch["obs"])
    d = (err[:, 1:] - err[:, :-1]).pow(2).sum(-1)
    d[:, 2] = 0.0
    assert ls.decoder_diff == pytest.approx(d.mean().item(), rel=1e-5)


def test_replace_keeps_the_validation():
    cfg = preset("tiny")
    with pytest.raises(ValueError, match="anchor_groups"):
        dataclasses.replace(cfg, anchor_groups="velocity")


def test_set_anchor_groups_predicts_as_a_model_built_with_them():
    plain, anchored = agent_pair(True)
    plain.set_anchor_groups(ANCHORED)
    assert plain.cfg == anchored.cfg
    h, z = torch.randn(3, plain.cfg.deter) * 0.3, torch.zeros(3, plain.cfg.stoch_flat)
    start = torch.randn(3, plain.obs_dim)
    for a, b in zip(plain.imagine_batch(h, z, 4, start_obs=start), anchored.imagine_batch(h, z, 4, start_obs=start)):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match=r"anchor_groups \['rotor_speed'\]"):
        plain.set_anchor_groups(["rotor_speed"])
    assert plain.cfg.anchor_groups == ANCHORED  # unchanged by the refused call
