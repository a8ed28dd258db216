"""The open-loop prediction loss (agent/open_loop.py) and fine-tuning from trained weights
(``train.init_from``)."""
import dataclasses

import pytest
import torch

from wm_monitor.agent import load_agent
from wm_monitor.agent.actor_critic import actor_input, imagine
from wm_monitor.agent.agent import Agent
from wm_monitor.agent.open_loop import open_loop_loss, open_loop_starts
from wm_monitor.agent.presets import preset
from wm_monitor.task.observation import ActionScaling, default_layout
from test_agent_train import tiny, weights
from wm_monitor.tools.train import TrainConfig, Trainer, default_env_factory, train

HORIZON = 5


def _agent(**model) -> Agent:
    torch.manual_seed(3)
    return Agent(preset("tiny", actor_obs_input=True, **model), default_layout(), ActionScaling())


def _batch(agent: Agent, batch: int = 3, steps: int = 12) -> dict:
    gen = torch.Generator().manual_seed(5)
    obs = torch.randn(batch, steps, agent.obs_dim, generator=gen)
    is_first = torch.zeros(batch, steps, dtype=torch.bool)
    is_first[:, 0] = True
    is_first[1, 6] = True  # an episode starts inside window 1
    return {"obs": obs, "prev_action": torch.rand(batch, steps, agent.act_dim, generator=gen) * 2 - 1,
            "is_first": is_first}


@pytest.mark.parametrize("anchored", [False, True])
def test_open_loop_predictions_are_the_imagined_ones_with_the_actions_taken(anchored):
    agent = _agent(anchor_groups=["position", "velocity"] if anchored else [])
    wm = agent.wm
    batch = _batch(agent)
    with torch.no_grad():
        out = wm.rssm.observe(wm.embed(batch["obs"]), batch["prev_action"], batch["is_first"])
        b, t = torch.tensor([0, 2, 1]), torch.tensor([2, 4, 3])
        cols = agent.anchor_columns_tensor()
        loss, per_k, action = open_loop_loss(wm, out, batch, b, t, HORIZON, cols)
        # the same predictions through the inference path's imagination, given the actions taken
        actions = torch.stack([batch["prev_action"][b, t + k] for k in range(1, HORIZON + 1)])
        traj = imagine(wm, agent.ac.actor, out["h"][b, t], out["z"][b, t], HORIZON, mode=True, actions=actions)
        decoded = wm.decoder(traj["feat"])  # (H + 1, K, O)
        targets = torch.stack([wm.normalise(batch["obs"][b, t + k]) for k in range(HORIZON + 1)])
        err = decoded - targets
        if anchored:
            err[1:, :, cols] -= err[0, :, cols]
        # window 1 starts an episode at step 6: its start (t = 3) is valid for k = 1, 2 only
        valid = torch.ones(HORIZON, 3)
        valid[2:, 2] = 0
        sq = err[1:].pow(2).sum(-1) * valid
    assert torch.allclose(per_k, sq.sum(1) / valid.sum(1), rtol=1e-5)
    assert torch.allclose(loss, sq.sum() / valid.sum(), rtol=1e-5)
    assert anchored == (cols is not None) and action is None


def test_open_loop_loss_trains_every_part_of_the_prediction_path():
    agent = _agent(anchor_groups=["position"])
    wm = agent.wm
    batch = _batch(agent)
    out = wm.rssm.observe(wm.embed(batch["obs"]), batch["prev_action"], batch["is_first"])
    informed = torch.ones(3, 12, dtype=torch.bool)
    b, t = open_loop_starts(informed, HORIZON, 4)
    assert len(b) == 4 and bool((t <= 12 - 1 - HORIZON).all())
    loss = open_loop_loss(wm, out, batch, b, t, HORIZON, agent.anchor_columns_tensor()).prediction
    loss.backward()
    for name in ("rssm.gru", "rssm.prior_net", "rssm.img_in", "decoder", "encoder", "rssm.post_net"):
        grads = [p.grad for n, p in wm.named_parameters() if n.startswith(name)]
        assert grads and all(g is not None and bool(g.abs().sum() > 0) for g in grads), name
    with pytest.raises(ValueError, match="seq_len > 12"):
        open_loop_starts(informed, 12, 4)


@pytest.mark.parametrize("actor_anchored", [False, True])
def test_action_consistency_compares_the_actor_on_imagined_and_on_filtered_states(actor_anchored):
    agent = _agent(anchor_groups=["position", "velocity"], actor_anchored_input=actor_anchored)
    wm, actor = agent.wm, agent.ac.actor
    batch = _batch(agent)
    with torch.no_grad():
        out = wm.rssm.observe(wm.embed(batch["obs"]), batch["prev_action"], batch["is_first"])
        b, t = torch.tensor([0, 2, 1]), torch.tensor([2, 4, 3])
        acols = agent.actor_anchor_columns()
        losses = open_loop_loss(wm, out, batch, b, t, HORIZON, agent.anchor_columns_tensor(), actor, acols)
        # what the actor reads on the imagined states of the inference path's rollout (one step
        # longer, so that it also reads the last predicted state), given the actions taken
        actions = torch.stack([batch["prev_action"][b, t + k] for k in range(1, HORIZON + 1)])
        traj = imagine(wm, actor, out["h"][b, t], out["z"][b, t], HORIZON + 1, mode=True, actions=actions,
                       start_obs=batch["obs"][b, t], anchor_cols=acols)
        imagined = actor.mode(traj["actor_in"][1:])  # (H, K, A): steps 1..H
        flown = torch.stack([actor.mode(actor_input(wm, wm.features(out["h"][b, t + k], out["z"][b, t + k]),
                                                    batch["obs"][b, t + k], True))
                             for k in range(1, HORIZON + 1)])
        valid = torch.ones(HORIZON, 3)
        valid[2:, 2] = 0  # window 1's episode start at step 6
        gap = (imagined - flown).pow(2).sum(-1) * valid
    assert losses.action is not None and float(losses.action) > 0
    assert torch.allclose(losses.action, gap.sum() / valid.sum(), rtol=1e-5)
    # the actor reads the anchored decode when it does so in imagination, the bare one otherwise
    bare = open_loop_loss(wm, out, batch, b, t, HORIZON, agent.anchor_columns_tensor(), actor, None).action
    assert actor_anchored != torch.allclose(bare, losses.action)


def test_action_consistency_trains_the_world_model_only():
    agent = _agent(anchor_groups=["position"], actor_anchored_input=True)
    wm, actor = agent.wm, agent.ac.actor
    batch = _batch(agent)
    out = wm.rssm.observe(wm.embed(batch["obs"]), batch["prev_action"], batch["is_first"])
    b, t = open_loop_starts(torch.ones(3, 12, dtype=torch.bool), HORIZON, 4)
    losses = open_loop_loss(wm, out, batch, b, t, HORIZON, agent.anchor_columns_tensor(), actor,
                            agent.actor_anchor_columns())
    losses.action.backward()
    for name in ("rssm.gru", "rssm.prior_net", "rssm.img_in", "decoder", "encoder", "rssm.post_net"):
        grads = [p.grad for n, p in wm.named_parameters() if n.startswith(name)]
        assert grads and all(g is not None and bool(g.abs().sum() > 0) for g in grads), name
    assert all(p.grad is None for p in actor.parameters())
    assert all(p.requires_grad for p in actor.parameters())  # restored after the term


def test_open_loop_settings_are_checked():
    with pytest.raises(ValueError, match="open_loop_horizon >= 1"):
        preset("tiny", open_loop_scale=1.0)
    with pytest.raises(ValueError, match="open_loop_starts"):
        preset("tiny", open_loop_horizon=4, open_loop_starts=0)
    with pytest.raises(ValueError, match="action_consistency_scale 1.0 needs model.open_loop_horizon >= 1"):
        preset("tiny", action_consistency_scale=1.0)
    with pytest.raises(ValueError, match="action_consistency_scale must be >= 0"):
        preset("tiny", open_loop_horizon=4, action_consistency_scale=-1.0)
    model = {"open_loop_horizon": 16, "open_loop_scale": 1.0}
    with pytest.raises(ValueError, match="open_loop_horizon 16 needs train.seq_len > 16, got 16"):
        TrainConfig.from_dict({"preset": "tiny", "model": model, "seq_len": 16})
    TrainConfig.from_dict({"preset": "tiny", "model": model, "seq_len": 17})


def test_fine_tuning_starts_from_the_checkpoint_and_refuses_another_network(tmp_path):
    first = tiny(tmp_path, "first")
    trained = train(first, progress=False)
    # a fine-tune that changes only loss settings, with the open-loop term on
    model = dict(first.model, open_loop_horizon=4, open_loop_scale=1.0, open_loop_starts=8,
                 action_consistency_scale=1.0)
    again = tiny(tmp_path, "again", init_from=str(trained), model=model, total_updates=3, pretrain_updates=0,
                 bc_anneal_end=1.0)
    trainer = Trainer(again, default_env_factory(again))
    trainer.init_from(trained)
    start = load_agent(trained)
    for name, module in trainer.agent.modules().items():
        for key, value in start.modules()[name].state_dict().items():
            assert torch.equal(module.state_dict()[key], value), (name, key)  # incl. the normaliser
    for key, value in start.ac.critic.state_dict().items():
        assert torch.equal(trainer.agent.ac.slow_critic.state_dict()[key], value), key
    out = train(again, progress=False)
    tuned = load_agent(out)
    assert torch.equal(tuned.wm.obs_std, start.wm.obs_std)  # not refitted on the new demonstrations
    assert tuned.cfg.open_loop_scale == 1.0 and not torch.equal(weights(out), weights(trained))
    log = (tmp_path / "again" / "log.csv").read_text().splitlines()
    values = dict(zip(log[0].split(","), log[-1].split(",")))
    assert float(values["loss_open_loop"]) > 0 and float(values["loss_action_consistency"]) > 0
    wider = tiny(tmp_path, "wider", init_from=str(trained), model=dict(first.model, hidden=48))
    with pytest.raises(ValueError, match=r"differs from this run's in \['hidden'\]"):
        train(wider, progress=False)
