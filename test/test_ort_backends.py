"""The onnxruntime inference backends (wm_monitor.agent.ort_kernel) against the numpy reference.

onnxruntime and onnx are pinned dependencies: these tests run (no skip when they are missing)."""
import numpy as np
import pytest
import torch

from backend_helpers import FP32_TOL, agent_pair, assert_matches_reference
from wm_monitor.agent import Agent, preset
from wm_monitor.agent import ort_kernel
from wm_monitor.agent.jit_kernel import BACKENDS, ORT_BACKENDS
from wm_monitor.runtime.node_configs import INFERENCE_BACKENDS
from wm_monitor.task.observation import ActionScaling, default_layout

INT8_OBS_TOL = 1.0  # dynamic int8 quantisation: loose (the accuracy rule judges it, docs/inference_speed.md)
INT8_STATE_TOL = 0.01  # the filter's deterministic state after one update (measured: 0.004 on a Zen 3 CPU)
HORIZON = 16


def test_onnxruntime_is_installed_as_pinned():
    assert ort_kernel.available() is None, ort_kernel.available()


@pytest.mark.parametrize("actor_obs_input", [False, True])
@pytest.mark.parametrize("name", ["tiny", "default"])
def test_ort_fp32_filter_actor_and_imagination_equal_the_reference(actor_obs_input, name):
    assert_matches_reference(*agent_pair(actor_obs_input, "ort_fp32", name), steps=8, horizon=HORIZON)


def test_ort_actor_on_a_state_without_its_observation_decodes_it():
    ref, fast = agent_pair(True, "ort_fp32")
    lr = ref.new_filter().update(np.full(ref.obs_dim, 0.2), np.zeros(4))
    lf = fast.new_filter().update(np.full(ref.obs_dim, 0.2), np.zeros(4))
    zi = fast.fast_kernel().indices(lf.z[0].numpy())
    decoded = fast.fast_kernel().act_index(lf.h[0].numpy(), zi, None)
    k = ref.inference()
    np.testing.assert_allclose(decoded, k.act(lr.h[0].numpy(), None, lr.z[0].numpy()), atol=FP32_TOL)


def test_ort_batched_imagination_and_other_horizons_equal_the_reference():
    ref, fast = agent_pair(True, "ort_fp32")
    rng = np.random.default_rng(1)
    h = torch.as_tensor(rng.normal(size=(3, ref.cfg.deter)), dtype=torch.float32)
    idx = rng.integers(0, ref.cfg.classes, (3, ref.cfg.stoch))
    z = torch.nn.functional.one_hot(torch.as_tensor(idx), ref.cfg.classes).float().flatten(1)
    first = torch.as_tensor(rng.uniform(-1, 1, (3, 4)), dtype=torch.float32)
    for n in (1, 8):
        for a, b in zip(ref.imagine_batch(h, z, n, first), fast.imagine_batch(h, z, n, first)):
            np.testing.assert_allclose(b.numpy(), a.numpy(), rtol=FP32_TOL, atol=FP32_TOL)


def test_ort_int8_runs_and_stays_near_the_reference():
    """int8 on random weights: the filter's state stays near the reference and the first imagined
    steps too; later ones may not, once a categorical latent's argmax flips (the accuracy rule judges
    that on trained models, docs/inference_speed.md)."""
    ref, fast = agent_pair(True, "ort_int8", "default")
    lr = ref.new_filter().update(np.full(ref.obs_dim, 0.1), np.zeros(4))
    lf = fast.new_filter().update(np.full(ref.obs_dim, 0.1), np.zeros(4))
    assert np.abs(lf.h.numpy() - lr.h.numpy()).max() < INT8_STATE_TOL
    assert torch.equal(lf.z, lr.z)  # no flip in the filter's latent
    ir, i_f = ref.imagine(lr, HORIZON, np.zeros(4)), fast.imagine(lf, HORIZON, np.zeros(4))
    assert np.all(np.isfinite(i_f.obs)) and np.all(np.isfinite(i_f.reward))
    assert np.abs(i_f.obs[:2] - ir.obs[:2]).max() < INT8_STATE_TOL * 10
    assert np.abs(fast.act(lf) - ref.act(lr)).max() < INT8_OBS_TOL


@pytest.mark.parametrize("flags, vnni", [("fpu avx2 avx512f avx512_vnni", True), ("fpu avx2 avx_vnni", True),
                                         ("fpu sse4_2 avx2 fma", False)])
def test_int8_weights_are_7_bit_on_a_cpu_without_vnni(tmp_path, flags, vnni):
    info = tmp_path / "cpuinfo"
    info.write_text(f"processor\t: 0\nflags\t\t: {flags}\n")
    assert ort_kernel.cpu_has_vnni(str(info)) is vnni
    assert ort_kernel.cpu_has_vnni(str(tmp_path / "absent")) is False  # unreadable: the safe side


def test_ort_sessions_run_single_threaded():
    _, fast = agent_pair(False, "ort_fp32")
    fast.warm_up(HORIZON)
    sessions = fast.fast_kernel()._sessions
    assert sessions
    for session in sessions.values():
        options = session.get_session_options()
        assert options.intra_op_num_threads == ort_kernel.THREADS == 1
        assert options.inter_op_num_threads == 1


@pytest.mark.parametrize("backend", sorted(ORT_BACKENDS))
def test_ort_backend_without_onnxruntime_raises_naming_the_package(monkeypatch, backend):
    monkeypatch.setattr(ort_kernel, "ORT_ERROR", "onnxruntime / onnx not importable (No module named 'onnxruntime')")
    with pytest.raises(RuntimeError, match=f"inference backend '{backend}'.*onnxruntime"):
        Agent(preset("tiny"), default_layout(), ActionScaling(), backend=backend)


def test_unknown_backend_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="inference backend must be one of .*'ort_fp32', 'ort_int8'"):
        Agent(preset("tiny"), default_layout(), ActionScaling(), backend="ort_fp16")


def test_node_parameter_choices_are_the_backends():
    assert tuple(INFERENCE_BACKENDS) == tuple(BACKENDS)
    assert set(ORT_BACKENDS) <= set(BACKENDS)
