"""What the ``policy`` and ``world_model`` nodes do per control step (pure logic, no rclpy).

This module: the policy (:class:`PolicyRuntime`); the world model is in ``runtime.world_model``.

The nodes are glue: they turn messages into arrays, call these classes and publish what comes
back. Everything that decides something lives here, so it is tested without DDS.

Per state t (odometry + IMU of the same stamp, paired by :class:`StampPairer`)::

    policy:       task_t = course.step(p_t)          (reward of reaching x_t; 0 at the first state)
                  x_t = observe(a_{t-1}, course)     (THE observation function, ros_common)
                  latent_t = filter.update(x_t, a_{t-1});  a_t = actor(latent_t);  command(a_t)
    world model:  same course and filter, with a_{t-1} = the command stamped t-1 when it arrived
                  (else its own actor's action for t-1, which is the policy's up to float rounding:
                  same weights, same inputs); then, once the command stamped t is there (or the
                  wait ran out: counted, the actor's action instead), P_t = imagine(latent_t, n, a_t).

Stamps (``runtime.stamps.StampOrder``): a duplicate, an out-of-order stamp or an unconfirmed jump
is skipped and counted; a duplicate of the state answered last is answered again with the same
command and prediction (the lock-step bridge re-sends its first state while no answer came: an
answer sent before its writer matched the bridge's reader reached nobody; ``sim_bridge.stepping``);
a stamp back at the start of time (or a confirmed backward jump) means a new flight (the sim
restarted): filter and course are reset, as at an episode's start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np

from wm_monitor.runtime.stamps import StampOrder, StepCounters, count_stamp
from wm_monitor.runtime.task import CourseTracker, TaskStep
from wm_monitor.task.course import CourseConfig, SquareCourse

Observe = Callable[[np.ndarray, SquareCourse], np.ndarray]
"""(last_action (4,) in [-1, 1], course) -> observation: the node's closure over
``ros_common.observation_from_messages`` and the step's odometry and IMU."""


@dataclass(frozen=True)
class PolicyStep:
    """Outcome of :meth:`PolicyRuntime.step`.

    ``skipped`` is None when the step ran; else why it was not (``duplicate``, or the ValueError
    message of a non-finite input). A duplicate of the state answered last carries that answer's
    ``action`` and ``command`` again (nothing else: the filter and course did not move). ``task``
    is set whenever the course could be updated; ``action`` / ``command`` when an action was chosen
    (not after an emergency stop), with the observation ``obs`` and filtered ``latent`` it was
    chosen from.
    """

    stamp: int
    skipped: Optional[str] = None
    restarted: bool = False
    task: Optional[TaskStep] = None
    action: Optional[np.ndarray] = None
    command: Optional[np.ndarray] = None
    obs: Optional[np.ndarray] = None
    latent: Any = None


class PolicyRuntime:
    """Filter + actor + course of the policy node."""

    def __init__(self, agent: Any, course_config: Optional[CourseConfig] = None) -> None:
        self.agent = agent
        self.filter = agent.new_filter()
        self.tracker = CourseTracker(course_config)
        self.order = StampOrder()
        self.counters = StepCounters()
        self.stopped = False
        self.last_action = np.zeros(agent.act_dim, np.float64)
        self._answer: Optional[PolicyStep] = None  # the step answered last (a re-sent state gets it again)

    def reset(self) -> None:
        """New flight: zero filter state, zero last action, course from its start."""
        self.filter.reset()
        self.tracker.reset()
        self.last_action = np.zeros(self.agent.act_dim, np.float64)
        self._answer = None

    def emergency_stop(self) -> bool:
        """Stop commanding (final). True the first time (the caller logs it once)."""
        first = not self.stopped
        self.stopped = True
        return first

    def step(self, stamp: int, position: np.ndarray, orientation: np.ndarray,
             observe: Observe) -> PolicyStep:
        """One state: course update, observation, filter, actor. Never raises on bad data."""
        order = self.order.classify(stamp)
        skipped = count_stamp(order, self.counters)
        if skipped is not None:
            answer = self._answer
            if order == StampOrder.DUPLICATE and answer is not None and answer.stamp == stamp and not self.stopped:
                return PolicyStep(stamp, skipped=skipped, action=answer.action.copy(), command=answer.command.copy())
            return PolicyStep(stamp, skipped=skipped)
        restarted = order == StampOrder.RESTART
        if restarted:
            self.reset()
        self.counters.states += 1
        try:
            task = self.tracker.step(position, orientation)
        except ValueError as exc:
            self.counters.non_finite += 1
            return PolicyStep(stamp, skipped=str(exc), restarted=restarted)
        if self.stopped:
            return PolicyStep(stamp, restarted=restarted, task=task)
        try:
            obs = observe(self.last_action, self.tracker.course)
        except ValueError as exc:
            self.counters.non_finite += 1
            return PolicyStep(stamp, skipped=str(exc), restarted=restarted, task=task)
        latent = self.filter.update(obs, self.last_action)
        action = np.asarray(self.agent.act(latent), np.float64)
        command = self.agent.action_scaling.to_command(action)
        self.last_action = action
        self._answer = PolicyStep(stamp, restarted=restarted, task=task, action=action, command=command, obs=obs,
                                  latent=latent)
        return self._answer
