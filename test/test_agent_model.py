"""Shapes of the world model, actor-critic and inference API; training on a tiny data set."""
import numpy as np
import pytest
import torch

from wm_monitor.agent import Agent, preset
from wm_monitor.agent.actor_critic import actor_input, imagine
from wm_monitor.agent.presets import ModelConfig
from wm_monitor.agent.replay import ReplayBuffer
from wm_monitor.agent.rssm import categorical_kl, sample_onehot
from wm_monitor.task.observation import ActionScaling, default_layout

CFG = preset("tiny")


def make_agent(seed: int = 0) -> Agent:
    torch.manual_seed(seed)
    return Agent(CFG, default_layout(), ActionScaling())


def synthetic_replay(seed: int = 0, steps: int = 600) -> ReplayBuffer:
    """Episodes of a damped linear system driven by a smooth expert action (a trivial env)."""
    rng = np.random.default_rng(seed)
    obs_dim, act_dim = default_layout().size, 4
    mix = rng.normal(0.0, 0.3, (obs_dim, act_dim))
    replay = ReplayBuffer(steps, obs_dim, act_dim)
    x = np.zeros(obs_dim)
    prev = np.zeros(act_dim)
    for t in range(steps):
        first = t % 150 == 0
        if first:
            x = rng.normal(0.0, 1.0, obs_dim)
            prev = np.zeros(act_dim)
        else:
            x = 0.9 * x + mix @ prev
        expert = np.tanh(-x[:act_dim])
        replay.add(x, prev, float(-np.abs(x[:3]).sum()), first, False, expert)
        prev = expert
    return replay


def test_observe_and_heads_shapes():
    agent = make_agent()
    batch = synthetic_replay().sample(3, 10, np.random.default_rng(0))
    losses, out = agent.wm.loss(batch)
    assert out["h"].shape == (3, 10, CFG.deter)
    assert out["z"].shape == (3, 10, CFG.stoch_flat)
    assert out["post"].shape == out["prior"].shape == (3, 10, CFG.stoch, CFG.classes)
    assert losses.total.ndim == 0 and torch.isfinite(losses.total)
    traj = imagine(agent.wm, agent.ac.actor, out["h"][:, -1], out["z"][:, -1], 5)
    assert traj["feat"].shape == (6, 3, CFG.feat_dim)
    assert traj["action"].shape == (5, 3, 4)
    assert traj["action"].abs().max() <= 1.0


def test_onehot_sampling_is_straight_through_and_unimixed():
    logits = torch.zeros(2, 3, 4, requires_grad=True)
    sample = sample_onehot(logits)
    assert torch.allclose(sample.detach().sum(-1), torch.ones(2, 3))
    (sample * torch.arange(4.0)).sum().backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0
    agent = make_agent()
    _, lp = agent.wm.rssm.prior(torch.randn(5, CFG.deter) * 100.0)
    # unimix: no class below unimix / classes even for extreme inputs
    assert lp.exp().min() >= CFG.unimix / CFG.classes - 1e-6
    assert torch.allclose(categorical_kl(lp, lp), torch.zeros(5), atol=1e-6)


def test_inference_api_shapes_and_validation():
    agent = make_agent()
    filt = agent.new_filter()
    obs = np.zeros(agent.obs_dim, np.float32)
    latent = filt.update(obs, np.zeros(4))
    assert latent.h.shape == (1, CFG.deter) and latent.z.shape == (1, CFG.stoch_flat)
    action = agent.act(latent)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)
    imag = agent.imagine(latent, n=16)
    assert imag.obs.shape == (16, agent.obs_dim)
    assert imag.reward.shape == (16,) and imag.action.shape == (16, 4)
    # the first imagined action is the actor's unless the caller gives the one actually taken
    assert np.allclose(imag.action[0], action, atol=1e-6)
    forced = agent.imagine(latent, n=4, first_action=np.array([0.5, -0.5, 0.0, 0.1]))
    assert np.allclose(forced.action[0], [0.5, -0.5, 0.0, 0.1])
    # deterministic: same inputs, same prediction
    again = agent.imagine(latent, n=16)
    assert np.array_equal(again.obs, imag.obs)
    with pytest.raises(ValueError, match="obs must have shape"):
        filt.update(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="prev_action has non-finite"):
        filt.update(obs, np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="horizon n"):
        agent.imagine(latent, n=0)
    filt.reset()
    assert filt.latent is None


def _train_tiny(seed: int, updates: int) -> tuple:
    agent = make_agent(seed)
    replay = synthetic_replay(seed)
    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(agent.wm.parameters(), lr=3e-3)
    aopt = torch.optim.Adam(agent.ac.actor.parameters(), lr=3e-3)
    first = last = None
    for i in range(updates):
        batch = replay.sample(8, 16, rng)
        losses, out = agent.wm.loss(batch)
        opt.zero_grad()
        losses.total.backward()
        opt.step()
        feat = agent.wm.features(out["h"], out["z"]).reshape(-1, CFG.feat_dim)
        bc = agent.ac.bc_loss(feat, batch["expert_action"].reshape(-1, 4))
        aopt.zero_grad()
        bc.backward()
        aopt.step()
        if i == 0:
            first = (losses.decoder, bc.item())
        last = (losses.decoder, bc.item())
    return agent, first, last


def test_loss_falls_on_tiny_data_set():
    _, first, last = _train_tiny(0, 60)
    assert last[0] < 0.5 * first[0], f"decoder loss {first[0]:.3f} -> {last[0]:.3f}"
    assert last[1] < first[1] - 1.0, f"BC loss {first[1]:.3f} -> {last[1]:.3f}"


def test_actor_critic_loss_runs_and_updates_critic():
    agent = make_agent()
    batch = synthetic_replay().sample(4, 8, np.random.default_rng(1))
    _, out = agent.wm.loss(batch)
    h = out["h"].reshape(-1, CFG.deter)
    z = out["z"].reshape(-1, CFG.stoch_flat)
    feat = agent.wm.features(h, z)
    losses = agent.ac.loss(agent.wm, h, z, 1.0, feat, batch["expert_action"].reshape(-1, 4), 1.0)
    (losses.actor + losses.critic).backward()
    assert all(p.grad is not None for p in agent.ac.actor.parameters())
    assert any(p.grad.abs().sum() > 0 for p in agent.ac.critic.parameters())
    assert losses.return_scale >= 1.0
    before = [p.clone() for p in agent.ac.slow_critic.parameters()]
    with torch.no_grad():
        for p in agent.ac.critic.parameters():
            p.add_(1.0)
    agent.ac.update_slow_critic()
    moved = [(a - b).abs().max().item() for a, b in
             zip(agent.ac.slow_critic.parameters(), before)]
    assert max(moved) == pytest.approx(CFG.slow_critic_fraction, rel=1e-3)


def test_same_seed_same_result():
    a, _, _ = _train_tiny(3, 5)
    b, _, _ = _train_tiny(3, 5)
    c, _, _ = _train_tiny(4, 5)
    wa = torch.cat([p.flatten() for p in a.wm.parameters()])
    wb = torch.cat([p.flatten() for p in b.wm.parameters()])
    wc = torch.cat([p.flatten() for p in c.wm.parameters()])
    assert torch.equal(wa, wb)
    assert not torch.equal(wa, wc)


def test_presets_and_strict_config():
    assert preset("default").deter == 256 and preset("default").stoch_flat == 256
    assert preset("gpu").deter > preset("default").deter
    with pytest.raises(ValueError, match="unknown model preset"):
        preset("huge")
    with pytest.raises(ValueError, match=r"unknown key\(s\) in config section 'model': \['detr'\]"):
        ModelConfig.from_dict({"detr": 3})
    with pytest.raises(ValueError, match="model.deter must be an integer"):
        ModelConfig.from_dict({"deter": 2.5})


def test_replay_windows_respect_write_head():
    replay = ReplayBuffer(10, 2, 1)
    for t in range(25):  # wraps twice: holds steps 15..24
        replay.add(np.full(2, t), np.zeros(1), 0.0, False, False)
    batch = replay.sample(50, 4, np.random.default_rng(0))
    first_col = batch["obs"][:, :, 0]
    assert torch.all(first_col[:, 1:] - first_col[:, :-1] == 1)  # consecutive, never across
    assert first_col.min() >= 15
    assert torch.all(batch["is_first"][:, 0])
    restored = ReplayBuffer(10, 2, 1)
    restored.load_state_dict(replay.state_dict())
    assert np.array_equal(restored.sample(5, 4, np.random.default_rng(1))["obs"],
                          replay.sample(5, 4, np.random.default_rng(1))["obs"])


def test_imagination_with_given_actions_takes_them_and_the_actor_after_them():
    agent = make_agent()
    h = torch.randn(3, CFG.deter) * 0.5
    z = torch.zeros(3, CFG.stoch_flat)
    own = agent.imagine_reference(h, z, 6)
    # the actor's own actions, given: the same rollout
    same = agent.imagine_reference(h, z, 6, actions=own[2])
    for a, b in zip(own, same):
        assert torch.equal(a, b)
    given = torch.rand(4, 3, 4) * 2 - 1
    obs, _, actions = agent.imagine_reference(h, z, 6, actions=given)
    assert torch.equal(actions[:4], given)
    assert not torch.allclose(obs, own[0])
    # G = 1 is first_action
    first = agent.imagine_reference(h, z, 6, first_action=given[0])
    for a, b in zip(first, agent.imagine_reference(h, z, 6, actions=given[:1])):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="not both"):
        agent.imagine_reference(h, z, 6, first_action=given[0], actions=given)
    with pytest.raises(ValueError, match=r"G <= 6"):
        agent.imagine_reference(h, z, 6, actions=torch.zeros(7, 3, 4))


def test_inference_kernel_rollout_matches_training_code_path_and_follows_weight_changes():
    agent = make_agent()
    h = torch.randn(5, CFG.deter) * 0.5
    z = torch.zeros(5, CFG.stoch_flat)
    first = torch.rand(5, 4) * 2 - 1
    for fa in (None, first):
        fast = agent.imagine_batch(h, z, 7, fa)
        ref = agent.imagine_reference(h, z, 7, fa)
        for a, b in zip(fast, ref):
            assert a.shape == b.shape
            assert torch.allclose(a, b, atol=1e-5)
    with torch.no_grad():  # weights changed in place (optimiser, load_state_dict): kernel rebuilt
        for p in agent.wm.decoder.parameters():
            p.mul_(0.5)
    assert torch.allclose(agent.imagine_batch(h, z, 3)[0], agent.imagine_reference(h, z, 3)[0],
                          atol=1e-5)


def test_inference_kernel_filter_and_actor_match_torch_modules():
    cfg = preset("tiny", actor_obs_input=True)
    torch.manual_seed(3)
    agent = Agent(cfg, default_layout(), ActionScaling())
    rng = np.random.default_rng(3)
    filt = agent.new_filter()
    h, z = agent.wm.rssm.initial(1)
    prev = np.zeros(4, np.float32)
    for step in range(6):
        obs = rng.normal(size=agent.obs_dim).astype(np.float32)
        latent = filt.update(obs, prev)
        x = torch.as_tensor(obs)[None]
        with torch.no_grad():  # the training modules, one filter step by hand
            h = agent.wm.rssm.sequence(h, z, torch.as_tensor(prev)[None] * (step > 0))
            z, _ = agent.wm.rssm.posterior(h, agent.wm.embed(x), mode=True)
            feat = agent.wm.features(h, z)
            ref_action = agent.ac.actor.mode(actor_input(agent.wm, feat, x, True))[0].numpy()
        assert torch.allclose(latent.h, h, atol=1e-5)
        assert torch.allclose(latent.z, z, atol=1e-6)  # torch adds straight-through terms
        action = agent.act(latent)
        assert np.allclose(action, ref_action, atol=1e-5)
        prev = action
    # one state as 1-D vectors (the node's path) == the same state in a batch
    single = agent.imagine(latent, n=5, first_action=prev)
    batch = agent.imagine_batch(latent.h.repeat(2, 1), latent.z.repeat(2, 1), 5,
                                torch.as_tensor(prev)[None].repeat(2, 1), latent.obs.repeat(2, 1))
    assert np.allclose(single.obs, batch[0][:, 1].numpy(), atol=1e-5)
    assert np.allclose(single.reward, batch[1][:, 1].numpy(), atol=1e-5)


def test_observation_normaliser_round_trip_and_validation():
    agent = make_agent()
    mean = torch.linspace(-1.0, 1.0, agent.obs_dim)
    std = torch.linspace(0.01, 2.0, agent.obs_dim)
    agent.wm.set_normaliser(mean, std)
    x = torch.randn(7, agent.obs_dim) * 3.0
    assert torch.allclose(agent.wm.denormalise(agent.wm.normalise(x)), x, atol=1e-4)
    # a variable at its mean maps to 0; one std above maps to symlog(1)
    assert torch.allclose(agent.wm.normalise(mean[None])[0], torch.zeros(agent.obs_dim))
    assert torch.allclose(agent.wm.normalise((mean + std)[None])[0],
                          torch.full((agent.obs_dim,), float(np.log(2.0))), atol=1e-6)
    with pytest.raises(ValueError, match="std must be > 0"):
        agent.wm.set_normaliser(mean, torch.zeros(agent.obs_dim))
    with pytest.raises(ValueError, match="shape"):
        agent.wm.set_normaliser(mean[:3], std[:3])
    # the fast inference path sees the normaliser set after it was built
    h, z = torch.randn(2, CFG.deter), torch.zeros(2, CFG.stoch_flat)
    assert torch.allclose(agent.imagine_batch(h, z, 3)[0], agent.imagine_reference(h, z, 3)[0],
                          atol=1e-4)


def test_actor_with_observation_input():
    cfg = preset("tiny", actor_obs_input=True)
    torch.manual_seed(0)
    agent = Agent(cfg, default_layout(), ActionScaling())
    filt = agent.new_filter()
    obs = np.linspace(-1, 1, agent.obs_dim).astype(np.float32)
    latent = filt.update(obs, np.zeros(4))
    action = agent.act(latent)
    imag = agent.imagine(latent, n=5)
    assert np.allclose(imag.action[0], action, atol=1e-6)  # the actor read the real observation
    h, z = latent.h.repeat(3, 1), latent.z.repeat(3, 1)
    start = torch.as_tensor(obs)[None].repeat(3, 1)
    fast = agent.imagine_batch(h, z, 5, start_obs=start)
    ref = agent.imagine_reference(h, z, 5, start_obs=start)
    for a, b in zip(fast, ref):
        assert torch.allclose(a, b, atol=1e-5)
    batch = synthetic_replay().sample(2, 6, np.random.default_rng(0))
    _, out = agent.wm.loss(batch)
    hh = out["h"].reshape(-1, cfg.deter)
    zz = out["z"].reshape(-1, cfg.stoch_flat)
    losses = agent.ac.loss(agent.wm, hh, zz, 1.0, start_obs=batch["obs"].reshape(-1, agent.obs_dim))
    losses.actor.backward()
    assert torch.isfinite(losses.actor)
