"""What the paper systems' environments share: the step count, the last action, whether the change
has happened, and when it is due (a change acts from its ``at_step``: state x_{at_step} is the first
state under it)."""
from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

from wm_monitor.task.observation import ObservationLayout, finite_vector


class ChangedEpisodes:
    """Episode bookkeeping of an environment whose episodes may carry one change.

    Subclasses set ``layout``, ``act_dim``, ``change`` (with ``at_step``, or None) and
    ``config.episode_steps`` before calling :meth:`_start_episode`."""

    layout: ObservationLayout
    act_dim: int
    change: Optional[Any]
    config: Any

    def _start_episode(self) -> None:
        self.last_action = np.zeros(self.act_dim, dtype=np.float64)
        self.step_count = 0
        self.changed = False

    @property
    def obs_dim(self) -> int:
        """Length of the observation vector."""
        return self.layout.size

    def _action(self, action: Sequence[float]) -> np.ndarray:
        """``action`` checked (finite, act_dim) and clipped to the actor's range [-1, 1]."""
        return np.clip(finite_vector(action, self.act_dim, "action"), -1.0, 1.0)

    def _change_due(self) -> bool:
        """True on the step that produces x_{at_step} (apply the change before it)."""
        return self.change is not None and self.step_count + 1 == self.change.at_step

    def _end_step(self, action: np.ndarray, ended: bool) -> bool:
        """Count the step; returns truncated (the env ended it, or ``episode_steps`` reached)."""
        self.step_count += 1
        self.last_action = action
        return bool(ended) or self.step_count >= self.config.episode_steps
