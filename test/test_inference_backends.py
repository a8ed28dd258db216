"""The compiled inference backends (wm_monitor.agent.jit_kernel) against the numpy reference."""
import numpy as np
import pytest
import torch

from backend_helpers import FP32_TOL, agent_pair, assert_matches_reference
from wm_monitor.agent import Agent, preset
from wm_monitor.agent.agent import resolve_backend
from wm_monitor.agent import jit_kernel
from wm_monitor.agent.jit_kernel import DEFAULT_BACKEND, available
from wm_monitor.task.observation import ActionScaling, default_layout

pytestmark = pytest.mark.skipif(available() is not None, reason=f"numba: {available()}")


@pytest.mark.parametrize("actor_obs_input", [False, True])
@pytest.mark.parametrize("name", ["tiny", "default"])
def test_jit_fp32_filter_actor_and_imagination_equal_the_reference(actor_obs_input, name):
    assert_matches_reference(*agent_pair(actor_obs_input, "jit_fp32", name), steps=12, horizon=16)


def test_jit_batched_imagination_equals_the_reference():
    ref, fast = agent_pair(True, "jit_fp32")
    rng = np.random.default_rng(1)
    h = torch.as_tensor(rng.normal(size=(5, ref.cfg.deter)), dtype=torch.float32)
    idx = rng.integers(0, ref.cfg.classes, (5, ref.cfg.stoch))
    z = torch.nn.functional.one_hot(torch.as_tensor(idx), ref.cfg.classes).float().flatten(1)
    first = torch.as_tensor(rng.uniform(-1, 1, (5, 4)), dtype=torch.float32)
    for a, b in zip(ref.imagine_batch(h, z, 8, first), fast.imagine_batch(h, z, 8, first)):
        np.testing.assert_allclose(b.numpy(), a.numpy(), rtol=FP32_TOL, atol=FP32_TOL)


@pytest.mark.parametrize("name", ["tiny", "default"])
def test_jit_fp32_actor_reading_the_anchored_prediction_equals_the_reference(name):
    """model.actor_anchored_input (the shipped model's actor): the compiled rollout shifts the
    actor's input as the reference does, single and batched; and the shift changes what it imagines."""
    groups = ("position", "velocity")
    ref, fast = agent_pair(True, "jit_fp32", name)
    bare = agent_pair(True, "jit_fp32", name)[1]
    for agent in (ref, fast):
        agent.set_anchor_groups(groups, True)
    bare.set_anchor_groups(groups, False)
    assert_matches_reference(ref, fast, steps=8, horizon=16)
    rng = np.random.default_rng(2)
    filters = [a.new_filter() for a in (ref, fast, bare)]
    lats, starts = [], []
    for _ in range(5):
        obs = rng.normal(0.0, 0.5, ref.obs_dim).astype(np.float32)
        act = rng.uniform(-1.0, 1.0, 4)
        lats.append([f.update(obs, act) for f in filters])
        starts.append(obs)
    h = torch.cat([l[0].h for l in lats])
    z = torch.cat([l[0].z for l in lats])
    start = torch.as_tensor(np.stack(starts))
    for a, b in zip(ref.imagine_batch(h, z, 8, start_obs=start), fast.imagine_batch(h, z, 8, start_obs=start)):
        np.testing.assert_allclose(b.numpy(), a.numpy(), rtol=FP32_TOL, atol=FP32_TOL)
    anchored = fast.imagine(lats[-1][1], 8).action
    unanchored = bare.imagine(lats[-1][2], 8).action
    assert np.array_equal(anchored[0], unanchored[0])  # the first action reads the measurement in both
    assert np.abs(anchored[1:] - unanchored[1:]).max() > 1e-3
    with pytest.raises(ValueError, match="actor_offset"):
        fast.fast_kernel().rollout_index(h[0].numpy(), fast.fast_kernel().indices(z[0].numpy()), None, 4,
                                         start[0].numpy())


def test_onnxruntime_refuses_an_actor_reading_the_anchored_prediction():
    ref, _ = agent_pair(True, "numpy")
    ref.set_anchor_groups(("position",), True)
    with pytest.raises(RuntimeError, match="actor_anchored_input"):
        jit_kernel.make_kernel(ref.inference(), "ort_fp32")


def test_int16_imagination_is_fp32_in_the_filter_and_actor_and_int16_in_the_imagination():
    ref, split = agent_pair(True, "jit_int16_imagination", "default")
    fp32 = jit_kernel.JitKernel(ref.inference())
    int16 = jit_kernel.JitKernel(ref.inference(), quantise=np.int16)
    kernel = split.fast_kernel()
    rng = np.random.default_rng(3)
    h = rng.normal(size=fp32.deter).astype(np.float32)
    zi = np.arange(fp32.stoch) * fp32.classes + rng.integers(0, fp32.classes, fp32.stoch)
    obs = rng.normal(size=fp32.obs_dim).astype(np.float32)
    action = rng.uniform(-1, 1, fp32.act_dim).astype(np.float32)
    for got, want in zip(kernel.filter_step(h, zi, action, obs), fp32.filter_step(h, zi, action, obs)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(kernel.act_index(h, zi, obs), fp32.act_index(h, zi, obs))
    for got, want in zip(kernel.rollout_index(h, zi, action, 16, obs), int16.rollout_index(h, zi, action, 16, obs)):
        np.testing.assert_array_equal(got, want)
    assert not np.array_equal(kernel.rollout_index(h, zi, action, 16, obs)[0], fp32.rollout_index(h, zi, action, 16, obs)[0])
    assert kernel.weight_bytes == fp32.weight_bytes + int16.weight_bytes


@pytest.mark.parametrize("backend", ["jit_int16", "jit_int8", "jit_int16_imagination"])
def test_quantised_backends_run_and_stay_near_the_reference(backend):
    ref, fast = agent_pair(True, backend, "default")
    lr = ref.new_filter().update(np.full(ref.obs_dim, 0.1), np.zeros(4))
    lf = fast.new_filter().update(np.full(ref.obs_dim, 0.1), np.zeros(4))
    ir, i_f = ref.imagine(lr, 16, np.zeros(4)), fast.imagine(lf, 16, np.zeros(4))
    assert np.all(np.isfinite(i_f.obs)) and np.all(np.isfinite(i_f.reward))
    assert np.abs(i_f.obs - ir.obs).max() < 1.0  # weight-only quantisation: loose (see the accuracy rule)


def test_backend_resolution_and_unknown_backend(monkeypatch):
    monkeypatch.delenv("WM_MONITOR_INFERENCE", raising=False)
    assert resolve_backend(None) == DEFAULT_BACKEND
    assert resolve_backend("jit_fp32") == "jit_fp32"
    monkeypatch.setenv("WM_MONITOR_INFERENCE", "jit_int8")
    assert resolve_backend("") == "jit_int8"
    with pytest.raises(ValueError, match="inference backend must be one of"):
        Agent(preset("tiny"), default_layout(), ActionScaling(), backend="fp8")


def test_onehot_of_one_state_equals_the_batched_form():
    """The filter's one-state onehot (plain index assignment) is put_along_axis's result."""
    agent = Agent(preset("tiny"), default_layout(), ActionScaling())
    kernel = agent.inference()
    rng = np.random.default_rng(0)
    index = kernel.z_index(rng.normal(size=(3, agent.cfg.stoch * agent.cfg.classes)).astype(np.float32))
    batched = kernel.onehot(index)
    for row, want in zip(index, batched):
        got = kernel.onehot(row)
        assert got.dtype == want.dtype and np.array_equal(got, want)
        assert got.sum() == agent.cfg.stoch
