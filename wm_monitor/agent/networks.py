"""Building blocks: LayerNorm + SiLU MLPs and the output heads of DreamerV3."""
from __future__ import annotations

import torch
from torch import nn

from wm_monitor.agent.dreamer_math import twohot_loss, twohot_mean


class MLP(nn.Module):
    """``layers`` x (Linear -> LayerNorm -> SiLU), then an optional linear output layer."""

    def __init__(self, in_dim: int, hidden: int, layers: int, out_dim: int | None = None,
                 zero_out: bool = False) -> None:
        super().__init__()
        blocks: list = []
        dim = in_dim
        for _ in range(layers):
            blocks += [nn.Linear(dim, hidden), nn.LayerNorm(hidden), nn.SiLU()]
            dim = hidden
        self.body = nn.Sequential(*blocks)
        self.out = None
        if out_dim is not None:
            self.out = nn.Linear(dim, out_dim)
            if zero_out:
                # DreamerV3 zero-initialises reward and critic outputs: predictions start at 0
                # instead of random large values that would dominate early returns.
                nn.init.zeros_(self.out.weight)
                nn.init.zeros_(self.out.bias)
        self.out_dim = out_dim if out_dim is not None else dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., in_dim) -> (..., out_dim)."""
        x = self.body(x)
        return self.out(x) if self.out is not None else x


class TwoHotHead(nn.Module):
    """Scalar head predicting a categorical over symlog bins (reward, critic)."""

    def __init__(self, in_dim: int, hidden: int, layers: int, bins: torch.Tensor) -> None:
        super().__init__()
        self.net = MLP(in_dim, hidden, layers, bins.shape[0], zero_out=True)
        self.register_buffer("bins", bins.clone(), persistent=False)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """(..., F) -> logits (..., K)."""
        return self.net(feat)

    def mean(self, feat: torch.Tensor) -> torch.Tensor:
        """(..., F) -> expected value in raw units (...,)."""
        return twohot_mean(self.net(feat), self.bins)

    def loss(self, feat: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Negative log-likelihood of raw-unit ``target`` (...,) -> (...,)."""
        return twohot_loss(self.net(feat), target, self.bins)


class Actor(nn.Module):
    """Bounded continuous policy: Normal(tanh(mu), std in [min_std, max_std]), samples clipped."""

    def __init__(self, in_dim: int, act_dim: int, hidden: int, layers: int,
                 min_std: float, max_std: float) -> None:
        super().__init__()
        self.act_dim = act_dim
        self.min_std = min_std
        self.max_std = max_std
        self.net = MLP(in_dim, hidden, layers, 2 * act_dim)

    def forward(self, feat: torch.Tensor) -> torch.distributions.Normal:
        """(..., F) -> a Normal over (..., A) whose mean lies in (-1, 1)."""
        out = self.net(feat)
        mean, std_raw = out[..., : self.act_dim], out[..., self.act_dim:]
        mean = torch.tanh(mean)
        # +2 so that a zero-initialised layer starts near the top of the std range (exploration)
        std = (self.max_std - self.min_std) * torch.sigmoid(std_raw + 2.0) + self.min_std
        return torch.distributions.Normal(mean, std)

    def mode(self, feat: torch.Tensor) -> torch.Tensor:
        """Deterministic action (..., A) in (-1, 1)."""
        return torch.tanh(self.net(feat)[..., : self.act_dim])
