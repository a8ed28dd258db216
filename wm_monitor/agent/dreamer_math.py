"""Small exact math helpers of DreamerV3: symlog, two-hot, lambda-returns, return normaliser.

Everything here is pure torch and has hand-computed tests in test/test_agent_math.py.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


def symlog(x: torch.Tensor) -> torch.Tensor:
    """sign(x) * log(1 + |x|): compresses large magnitudes, identity-like near zero."""
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(x: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`symlog`: sign(x) * (exp(|x|) - 1)."""
    return torch.sign(x) * torch.expm1(torch.abs(x))


def make_bins(num_bins: int, low: float, high: float) -> torch.Tensor:
    """Equally spaced bin centres in symlog space (DreamerV3 uses 255 bins on [-20, 20])."""
    if num_bins < 2:
        raise ValueError(f"num_bins must be >= 2, got {num_bins}")
    if not high > low:
        raise ValueError(f"bin range must have high > low, got [{low}, {high}]")
    return torch.linspace(low, high, num_bins)


def twohot(values: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Two-hot encode ``values`` (already in bin space, e.g. symlog) onto ``bins``.

    Shape: values (...,) -> (..., K). The weight is split between the two neighbouring bins in
    proportion to closeness, so ``(twohot(v) * bins).sum(-1) == v`` for v inside the bin range;
    values outside the range put all weight on the edge bin.
    """
    num = bins.shape[0]
    clipped = values.clamp(bins[0], bins[-1])
    # index of the right neighbour: first bin >= value (in [1, K-1] so the left one exists)
    above = torch.searchsorted(bins, clipped.contiguous(), right=False).clamp(1, num - 1)
    below = above - 1
    left, right = bins[below], bins[above]
    weight_above = (clipped - left) / (right - left)
    weight_below = 1.0 - weight_above
    out = torch.zeros(values.shape + (num,), dtype=values.dtype, device=values.device)
    out.scatter_add_(-1, below.unsqueeze(-1), weight_below.unsqueeze(-1))
    out.scatter_add_(-1, above.unsqueeze(-1), weight_above.unsqueeze(-1))
    return out


def twohot_mean(logits: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Expected value in raw units of a two-hot head: symexp(sum softmax(logits) * bins)."""
    probs = torch.softmax(logits, dim=-1)
    return symexp((probs * bins).sum(-1))


def twohot_loss(logits: torch.Tensor, target: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of a two-hot head against raw-unit targets (symlogged here). Shape (...,)."""
    soft = twohot(symlog(target), bins)
    return -(soft * torch.log_softmax(logits, dim=-1)).sum(-1)


def lambda_returns(
    reward: torch.Tensor, cont: torch.Tensor, value: torch.Tensor, gamma: float, lam: float
) -> torch.Tensor:
    """TD(lambda) returns over an imagined trajectory (time first).

    reward, cont: (H, ...) for the transitions into steps 1..H; value: (H + 1, ...) for steps 0..H.
    R_H = v_H and R_t = r_{t+1} + gamma * c_{t+1} * ((1 - lam) * v_{t+1} + lam * R_{t+1}).
    Returns (H, ...) for steps 0..H-1.
    """
    horizon = reward.shape[0]
    if value.shape[0] != horizon + 1 or cont.shape[0] != horizon:
        raise ValueError(
            f"lambda_returns shapes: reward {tuple(reward.shape)}, cont {tuple(cont.shape)}, "
            f"value {tuple(value.shape)} (value needs one more step)"
        )
    out = []
    last = value[-1]
    for t in reversed(range(horizon)):
        last = reward[t] + gamma * cont[t] * ((1.0 - lam) * value[t + 1] + lam * last)
        out.append(last)
    return torch.stack(out[::-1])


@dataclass
class ReturnNormaliser:
    """DreamerV3 return scale: EMA of the (high - low) percentile range, floored at ``limit``.

    Advantages are divided by ``max(limit, P_high - P_low)`` so that large returns are scaled down
    while small (sparse) returns are not amplified.
    """

    decay: float = 0.99
    low_percentile: float = 5.0
    high_percentile: float = 95.0
    limit: float = 1.0
    low: float = 0.0
    high: float = 0.0
    initialised: bool = False

    def update(self, returns: torch.Tensor) -> float:
        """Fold a batch of returns into the EMA; returns the current scale."""
        flat = returns.detach().reshape(-1).float()
        lo = torch.quantile(flat, self.low_percentile / 100.0).item()
        hi = torch.quantile(flat, self.high_percentile / 100.0).item()
        if not self.initialised:
            self.low, self.high, self.initialised = lo, hi, True
        else:
            self.low = self.decay * self.low + (1.0 - self.decay) * lo
            self.high = self.decay * self.high + (1.0 - self.decay) * hi
        return self.scale

    @property
    def scale(self) -> float:
        """The divisor for advantages."""
        return max(self.limit, self.high - self.low)

    def state_dict(self) -> dict:
        """Primitive-typed state (safe for torch.load(weights_only=True))."""
        return {"low": float(self.low), "high": float(self.high), "initialised": bool(self.initialised)}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` wrote."""
        self.low = float(state["low"])
        self.high = float(state["high"])
        self.initialised = bool(state["initialised"])
