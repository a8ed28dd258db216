"""What the inference tests share: a reference / backend agent pair with equal weights, the check
that a backend's filter, actor and imagination equal the numpy reference's, and filtered start states."""
import numpy as np
import torch

from wm_monitor.agent import Agent, preset
from wm_monitor.task.observation import ActionScaling, default_layout

FP32_TOL = 1e-4  # float32 rounding in another summation order, through 16 recurrent steps


def agent_pair(actor_obs_input: bool, backend: str, name: str = "tiny"):
    """The numpy reference and the same weights on ``backend``."""
    torch.manual_seed(3)
    ref = Agent(preset(name, actor_obs_input=actor_obs_input), default_layout(), ActionScaling())
    fast = Agent(preset(name, actor_obs_input=actor_obs_input), default_layout(), ActionScaling(), backend=backend)
    for a, b in zip(ref.modules().values(), fast.modules().values()):
        b.load_state_dict(a.state_dict())
    return ref, fast


def assert_matches_reference(ref: Agent, fast: Agent, steps: int, horizon: int, tol: float = FP32_TOL) -> None:
    """``steps`` random filter updates: the same latents, actions and ``horizon``-step imaginations."""
    rng = np.random.default_rng(0)
    fr, ff = ref.new_filter(), fast.new_filter()
    for _ in range(steps):
        obs = rng.normal(0.0, 0.5, ref.obs_dim)
        act = rng.uniform(-1.0, 1.0, 4)
        lr, lf = fr.update(obs, act), ff.update(obs, act)
        np.testing.assert_allclose(lf.h.numpy(), lr.h.numpy(), atol=tol)
        assert torch.equal(lf.z, lr.z)
        np.testing.assert_allclose(fast.act(lf), ref.act(lr), atol=tol)
        for first in (None, act):
            ir, i_f = ref.imagine(lr, horizon, first), fast.imagine(lf, horizon, first)
            np.testing.assert_allclose(i_f.obs, ir.obs, rtol=tol, atol=tol)
            np.testing.assert_allclose(i_f.reward, ir.reward, rtol=tol, atol=tol)
            np.testing.assert_allclose(i_f.action, ir.action, atol=tol)


def filtered_starts(agent: Agent, k: int = 3, seed: int = 3):
    """k filter updates on random observations: the latents, their h (k, deter) and z (k, Z) stacked,
    and the observations (k, O) they were filtered from."""
    rng = np.random.default_rng(seed)
    filt = agent.new_filter()
    lat, obs = [], []
    for _ in range(k):
        x = rng.normal(0.0, 0.5, agent.obs_dim).astype(np.float32)
        lat.append(filt.update(x, rng.uniform(-1, 1, 4)))
        obs.append(x)
    return lat, torch.cat([la.h for la in lat]), torch.cat([la.z for la in lat]), torch.as_tensor(np.stack(obs))
