"""Flat ring replay buffer of environment steps, sampled as fixed-length windows.

Step t stores: obs x_t, prev_action a_{t-1} (zeros at an episode's first step), reward r_t
(received on arriving at x_t), is_first, is_terminal, and, where known, the scripted
controller's action for x_t (``expert_action``, with ``has_expert``) for behaviour cloning.
Windows may cross episode boundaries; ``is_first`` resets the RSSM there.
"""
from __future__ import annotations

import numpy as np
import torch

FIELDS_FLOAT = ("obs", "prev_action", "reward", "expert_action")
FIELDS_BOOL = ("is_first", "is_terminal", "has_expert")


class ReplayBuffer:
    """Fixed-capacity FIFO of steps; ``sample`` returns torch tensors (B, T, ...)."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.data = {
            "obs": np.zeros((capacity, obs_dim), np.float32),
            "prev_action": np.zeros((capacity, act_dim), np.float32),
            "reward": np.zeros((capacity,), np.float32),
            "expert_action": np.zeros((capacity, act_dim), np.float32),
            "is_first": np.zeros((capacity,), bool),
            "is_terminal": np.zeros((capacity,), bool),
            "has_expert": np.zeros((capacity,), bool),
        }
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, obs: np.ndarray, prev_action: np.ndarray, reward: float, is_first: bool,
            is_terminal: bool, expert_action: np.ndarray | None = None) -> None:
        """Append one step (see module docstring for the meaning of each field)."""
        i = self.pos
        d = self.data
        d["obs"][i] = obs
        d["prev_action"][i] = prev_action
        d["reward"][i] = reward
        d["is_first"][i] = is_first
        d["is_terminal"][i] = is_terminal
        d["has_expert"][i] = expert_action is not None
        d["expert_action"][i] = expert_action if expert_action is not None else 0.0
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch: int, length: int, rng: np.random.Generator) -> dict:
        """``batch`` windows of ``length`` consecutive steps, never across the write head."""
        if self.size < length:
            raise ValueError(f"replay holds {self.size} steps, fewer than a window of {length}")
        if self.size < self.capacity:
            starts = rng.integers(0, self.size - length + 1, size=batch)
        else:
            starts = (self.pos + rng.integers(0, self.capacity - length + 1, size=batch)) \
                % self.capacity
        index = (starts[:, None] + np.arange(length)[None, :]) % self.capacity  # (B, T)
        out = {}
        for key, arr in self.data.items():
            out[key] = torch.from_numpy(arr[index])
        # the real episode starts, before the window start is marked as one too (burn-in masks)
        out["episode_start"] = out["is_first"].clone()
        # a window starts from the zero state, so its first step is treated as an episode start
        out["is_first"][:, 0] = True
        out["prev_action"][:, 0] = 0.0
        return out

    def state_dict(self) -> dict:
        """Tensors and ints only (for torch.save / weights_only load)."""
        state = {key: torch.from_numpy(arr[: self.size].copy()) if self.size < self.capacity
                 else torch.from_numpy(np.roll(arr, -self.pos, axis=0).copy())
                 for key, arr in self.data.items()}
        state["size"] = self.size
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` wrote (oldest step first)."""
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"replay state has {size} steps, capacity is {self.capacity}")
        for key, arr in self.data.items():
            arr[:size] = state[key].numpy()
        self.size = size
        self.pos = size % self.capacity
