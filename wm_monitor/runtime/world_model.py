"""What the ``world_model`` node does per control step (pure logic, no rclpy); timeline in
``runtime.policy``."""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Optional, Tuple

import numpy as np

from wm_monitor.runtime.node_configs import WorldModelNodeConfig
from wm_monitor.runtime.policy import Observe
from wm_monitor.runtime.stamps import StampOrder, StepCounters, count_stamp
from wm_monitor.runtime.task import CourseTracker, TaskStep
from wm_monitor.task.course import CourseConfig


@dataclass(frozen=True)
class Prediction:
    """One n-step prediction of base step ``stamp`` (raw units).

    Attributes:
        obs: (n, obs_dim) predicted observations of steps t+1..t+n.
        reward: (n,) predicted rewards of those steps.
        first_action: the action a_t the rollout started from.
        used_command: a_t was the received command (else the actor's own action).
    """

    stamp: int
    obs: np.ndarray
    reward: np.ndarray
    first_action: np.ndarray
    used_command: bool


@dataclass
class PendingBase:
    """A filtered state waiting for its command before it is imagined from."""

    stamp: int
    latent: Any


def check_integration_rate(cfg: Any, control_hz: Optional[float]) -> None:
    """A model that integrates predicted rates (``ModelConfig.integrated_groups``) integrates over its
    ``integration_dt``: run at another control rate its predictions would be wrong, so refuse it."""
    if control_hz is None or not getattr(cfg, "integrated_groups", ()):
        return
    if abs(cfg.integration_dt * control_hz - 1.0) > 1e-6:
        raise ValueError(f"the model integrates {[list(p) for p in cfg.integrated_groups]} over "
                         f"{cfg.integration_dt:.6g} s steps (1 / {1.0 / cfg.integration_dt:.6g} Hz), but runs at "
                         f"control_hz {control_hz:g}")


class WorldModelRuntime:
    """Filter + course + imagination of the world-model node (independent of the policy node).

    Call order per state: :meth:`observe` (state t), then :meth:`predict` once the command stamped t
    is known (:meth:`add_command`) or the wait ran out; :meth:`observe` of the next state first
    completes a still-pending prediction with the actor's action.
    """

    def __init__(self, agent: Any, course_config: Optional[CourseConfig] = None,
                 horizon: int = WorldModelNodeConfig.horizon,
                 command_depth: int = WorldModelNodeConfig.pairing_depth,
                 control_hz: Optional[float] = None) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        check_integration_rate(agent.cfg, control_hz)
        self.agent = agent
        self.horizon = horizon
        self.filter = agent.new_filter()
        self.tracker = CourseTracker(course_config)
        self.order = StampOrder()
        self.counters = StepCounters()
        self._depth = command_depth
        self._commands: "OrderedDict[int, np.ndarray]" = OrderedDict()  # stamp -> action
        # (stamp, action, from the command?) of the last predicted base: a_{t-1} for the next update
        self._taken: Optional[Tuple[int, np.ndarray, bool]] = None
        self.pending: Optional[PendingBase] = None
        self.last_task: Optional[TaskStep] = None
        self.last_prediction: Optional[Prediction] = None

    def reset(self) -> None:
        """New flight: zero filter state, course from its start, no pending step or commands."""
        self.filter.reset()
        self.tracker.reset()
        self._commands.clear()
        self._taken = None
        self.pending = None
        self.last_prediction = None

    # ---------------------------------------------------------------- commands
    def add_command(self, stamp: int, command: np.ndarray) -> Optional[str]:
        """Record the command stamped ``stamp`` (rad/s, thrust). Returns None, or why it was not
        usable (out of the action range): then it is counted and ignored."""
        try:
            action = self.agent.action_scaling.to_action(command)
        except ValueError as exc:
            self.counters.commands_bad += 1
            return str(exc)
        if self._taken is not None and stamp == self._taken[0] and not self._taken[2]:
            # Arrived after its base was predicted with the actor's action: still used as a_t
            # in the next filter update (``_previous_action`` prefers a received command).
            self.counters.commands_late += 1
        self._commands[stamp] = action
        self._commands.move_to_end(stamp)
        while len(self._commands) > self._depth:
            self._commands.popitem(last=False)
        return None

    def command_ready(self) -> bool:
        """A pending base step whose command has arrived."""
        return self.pending is not None and self.pending.stamp in self._commands

    def repeat(self, stamp: int) -> Optional[Prediction]:
        """The prediction to send again for a re-sent state stamped ``stamp`` (a duplicate): the
        last one made, if it is that state's (``runtime.policy``, "Stamps"); else None."""
        last = self.last_prediction
        return last if last is not None and last.stamp == stamp else None

    # ---------------------------------------------------------------- states
    def observe(self, stamp: int, position: np.ndarray, orientation: np.ndarray,
                observe: Observe) -> Tuple[Optional[str], Optional[Prediction]]:
        """Fold in state t. Returns (skipped, completed): ``skipped`` None when the state was
        taken (then it is pending), else why not; ``completed``: the previous base's prediction
        if it was still waiting for its command (made now with the actor's action)."""
        order = self.order.classify(stamp)
        skipped = count_stamp(order, self.counters)
        if skipped is not None:
            return skipped, None
        completed = self.predict() if self.pending is not None else None
        if order == StampOrder.RESTART:
            self.reset()
        self.counters.states += 1
        prev_action = self._previous_action()
        try:
            self.last_task = self.tracker.step(position, orientation)
            obs = observe(prev_action, self.tracker.course)
        except ValueError as exc:
            self.counters.non_finite += 1
            return str(exc), completed
        latent = self.filter.update(obs, prev_action)
        self.pending = PendingBase(stamp, latent)
        return None, completed

    def _previous_action(self) -> np.ndarray:
        if self._taken is None:
            return np.zeros(self.agent.act_dim, np.float64)
        stamp, action, _ = self._taken
        return self._commands.get(stamp, action)

    def predict(self) -> Optional[Prediction]:
        """Imagine from the pending base step: with its command when it has arrived, else with
        the actor's action (counted). None (counted) if the output is not finite."""
        pending, self.pending = self.pending, None
        if pending is None:
            return None
        command = self._commands.get(pending.stamp)
        if command is None:
            self.counters.commands_missing += 1
        else:
            self.counters.commands_used += 1
        imag = self.agent.imagine(pending.latent, self.horizon, first_action=command)
        first = np.asarray(imag.action[0], np.float64)
        self._taken = (pending.stamp, first if command is None else np.asarray(command, np.float64),
                       command is not None)
        if not (np.all(np.isfinite(imag.obs)) and np.all(np.isfinite(imag.reward))):
            self.counters.predictions_non_finite += 1
            return None
        self.counters.predictions += 1
        self.last_prediction = Prediction(stamp=pending.stamp, obs=imag.obs, reward=imag.reward,
                                          first_action=first, used_command=command is not None)
        return self.last_prediction
