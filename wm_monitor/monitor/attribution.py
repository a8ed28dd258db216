"""Which variable group the monitor blames: the group whose variables carry the largest normalised
error when the stop trips (the paper used the per-variable errors this way to find flipped frames
and latency; a user reading ``/diagnostics`` after a stop wants to know where to look first)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import numpy as np


@dataclass(frozen=True)
class Blame:
    """The blamed group and its mean normalised per-variable score (the early score's units)."""

    group: str
    score: float


def blame(per_variable_score: np.ndarray, group_columns: Mapping[str, Sequence[int]]) -> Optional[Blame]:
    """The group with the largest mean of its variables' finite normalised scores (the early score is
    the mean over the variables, so the groups' means are comparable); None when no group has a
    finite score."""
    scores = np.asarray(per_variable_score, dtype=np.float64)
    best: Optional[Blame] = None
    for group, cols in group_columns.items():
        values = scores[list(cols)]
        values = values[np.isfinite(values)]
        if values.size == 0:
            continue
        mean = float(values.mean())
        if best is None or mean > best.score:
            best = Blame(group, mean)
    return best


__all__ = ["Blame", "blame"]
