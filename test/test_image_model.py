"""The world model's image path (``ModelConfig.obs_kind == "image"``): CNN shapes, the torch
inference path, the kernels' refusal, checkpoints, and that vector models are untouched."""
import numpy as np
import pytest
import torch

from wm_monitor.agent.agent import Agent, load_agent
from wm_monitor.agent.conv import ConvDecoder, ConvEncoder, image_normaliser
from wm_monitor.agent.networks import MLP
from wm_monitor.agent.presets import ModelConfig, preset
from wm_monitor.task.observation import ActionScaling, vector_layout

SHAPE = (64, 64, 3)
PIXELS = vector_layout({"pixels": 64 * 64 * 3}, ["pixels"])


def image_agent(seed: int = 0) -> Agent:
    torch.manual_seed(seed)
    agent = Agent(preset("image_tiny"), PIXELS, ActionScaling(), 2)
    agent.wm.set_normaliser(*image_normaliser(PIXELS.size))
    for module in agent.modules().values():
        module.eval()
    return agent


def test_vector_models_keep_their_mlps():
    assert ModelConfig().obs_kind == "vector"
    for name in ("tiny", "default"):
        agent = Agent(preset(name), vector_layout({"x": 7}, ["x"]), ActionScaling(), 3)
        assert isinstance(agent.wm.encoder, MLP) and isinstance(agent.wm.decoder, MLP)
        assert not agent.torch_path
        assert "obs_kind" in agent.cfg.to_dict()  # saved, and absent (= vector) in older checkpoints


def test_cnn_shapes_follow_dreamerv3():
    enc = ConvEncoder(SHAPE, depth=16, layers=4)
    convs = [m for m in enc.body if isinstance(m, torch.nn.Conv2d)]
    assert [c.stride for c in convs] == [(2, 2)] * 4 and [c.out_channels for c in convs] == [16, 32, 64, 128]
    x = torch.rand(2, 5, 64 * 64 * 3)
    assert enc(x).shape == (2, 5, 128 * 4 * 4) == (2, 5, enc.out_dim)
    dec = ConvDecoder(40, SHAPE, depth=16, layers=4)
    assert dec(torch.rand(2, 5, 40)).shape == (2, 5, 64 * 64 * 3)
    # the decoder's pixel order is the observation's (row, column, channel): one output pixel's
    # three channels come from one spatial position of the last transposed convolution
    assert isinstance(dec.body[-1], torch.nn.ConvTranspose2d) and dec.body[-1].out_channels == 3


def test_wrong_image_sizes_are_refused():
    with pytest.raises(ValueError, match="needs obs_dim 12288, got 100"):
        Agent(preset("image"), vector_layout({"pixels": 100}, ["pixels"]), ActionScaling(), 2)
    with pytest.raises(ValueError, match="image_size 60 must be divisible by 2 \\*\\* cnn_layers = 16"):
        preset("image", image_size=60)
    with pytest.raises(ValueError, match="obs_kind must be one of"):
        preset("default", obs_kind="pixels")
    with pytest.raises(ValueError, match="actor_obs_input and anchor_groups need vector"):
        preset("image", actor_obs_input=True)
    with pytest.raises(ValueError, match="expected last dimension 12288"):
        ConvEncoder(SHAPE, 4, 4)(torch.rand(3, 1000))


def test_numpy_and_compiled_kernels_refuse_image_models():
    agent = image_agent()
    with pytest.raises(RuntimeError, match="obs_kind 'image'.*runs through torch"):
        agent.inference()
    with pytest.raises(RuntimeError, match="jit_fp32.*obs_kind 'image'"):
        agent.set_backend("jit_fp32")


def test_torch_path_filters_acts_and_imagines_in_step():
    agent = image_agent()
    filt = agent.new_filter()
    rng = np.random.default_rng(0)
    frames = rng.random((2, PIXELS.size), dtype=np.float32)
    latent = filt.update(frames[0], np.ones(2))  # the first step ignores the previous action
    latent = filt.update(frames[1], np.array([0.5, -0.5]))
    action = agent.act(latent)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    imag = agent.imagine(latent, 4, first_action=np.array([1.0, 0.0]))
    assert imag.obs.shape == (4, PIXELS.size) and imag.reward.shape == (4,) and imag.action.shape == (4, 2)
    np.testing.assert_array_equal(imag.action[0], [1.0, 0.0])
    wm = agent.wm
    with torch.no_grad():  # imag.obs[0] is x_{t+1}: the prior after a_t, decoded
        h1 = wm.rssm.sequence(latent.h, latent.z, torch.tensor([[1.0, 0.0]]))
        z1, _ = wm.rssm.prior(h1, mode=True)
        x1 = wm.denormalise(wm.decoder(wm.features(h1, z1)))
    np.testing.assert_allclose(imag.obs[0], x1[0].numpy(), rtol=1e-5, atol=1e-6)
    again = agent.new_filter()
    again.update(frames[0], np.zeros(2))
    np.testing.assert_array_equal(again.update(frames[1], np.array([0.5, -0.5])).h, latent.h)  # deterministic


def test_cnn_world_model_learns(tmp_path):
    torch.manual_seed(0)
    agent = Agent(preset("image_tiny"), PIXELS, ActionScaling(), 2)
    agent.wm.set_normaliser(*image_normaliser(PIXELS.size))
    frames = torch.zeros(2, 8, *SHAPE)
    frames[:, :, 20:30, 10:40] = torch.tensor([0.5, 0.4, 1.0])  # a lander-like blob on black
    batch = {"obs": frames.reshape(2, 8, -1), "prev_action": torch.zeros(2, 8, 2),
             "reward": torch.zeros(2, 8), "is_first": torch.zeros(2, 8, dtype=torch.bool),
             "is_terminal": torch.zeros(2, 8, dtype=torch.bool)}
    opt = torch.optim.Adam(agent.wm.parameters(), lr=3e-3)
    first = None
    for _ in range(15):
        losses, _ = agent.wm.loss(batch)
        opt.zero_grad()
        losses.total.backward()
        opt.step()
        first = losses.decoder if first is None else first
    assert losses.decoder < 0.3 * first
    path = agent.save(tmp_path / "image.pt", {"env": "test"})
    loaded = load_agent(path, PIXELS, act_dim=2)
    assert loaded.torch_path and loaded.backend == "numpy"
    frame = np.random.default_rng(1).random(PIXELS.size, dtype=np.float32)
    for module in agent.modules().values():
        module.eval()
    a, b = agent.new_filter().update(frame, np.zeros(2)), loaded.new_filter().update(frame, np.zeros(2))
    np.testing.assert_array_equal(agent.imagine(a, 3).obs, loaded.imagine(b, 3).obs)
    with pytest.raises(RuntimeError, match="obs_kind 'image'"):
        load_agent(path, PIXELS, act_dim=2, backend="jit_fp32")
