"""``FlightEnv``: quadcopter sim + square course + observation layout, gym-like (pure logic, no rclpy).

Step timeline (one control step at ``control_hz``)::

    obs_0 = reset(seed)                      # last_action part of obs_0 is zeros
    obs_{t+1}, r_t, term, trunc, info = step(a_t)
        command = scaling.to_command(a_t) -> sim.step(command) -> state_{t+1}
        r_t  = course.update(state_{t+1}.position)  (- termination_penalty if term)
        term = course.termination(state_{t+1}) is not None
        trunc = (t + 1 == max_steps) and not term
        obs_{t+1} = layout.build(sensed(state_{t+1}), a_t, course)   # waypoints after this step's update

The observation is built from what the vehicle's odometry + IMU carry (``task.sensed_state``), the
same function the ROS nodes apply to the messages: acceleration is rebuilt from the IMU's specific
force with the nominal g, so an accelerometer fault or a gravity change reaches the agent and the
monitor exactly as it does over ROS.

The course and termination use the *reported* state (what the agent sees), so a sensor fault can
make the reward and termination wrong: the same as on a real vehicle.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from sim_bridge.quadcopter import LandingPhase, QuadcopterSim, SimConfig, VehicleState
from wm_monitor.task.course import CourseConfig, SquareCourse, TerminationReason, load_course_yaml
from wm_monitor.task.observation import ACTION_SIZE, OBS_DTYPE, ActionScaling, ObservationLayout
from wm_monitor.task.course_envelope import CourseEnvelope
from wm_monitor.task.sensed_state import SensedState, sensed_from_vehicle

DEFAULT_EPISODE_SECONDS = 60.0


def default_episode_seconds() -> float:
    """``env.episode_seconds`` of config/course.yaml."""
    return float(load_course_yaml().get("env", {}).get("episode_seconds", DEFAULT_EPISODE_SECONDS))


class FlightEnv:
    """The square-course flight task, gym-like: ``reset(seed) -> obs``, ``step(action) -> 5-tuple``.

    Args:
        sim_config: sim parameters (``SimConfig()`` when ``None``).
        course_config: course parameters (``CourseConfig()`` when ``None``).
        faults: a ``FaultSchedule`` (or ``None``) handed to ``QuadcopterSim``.
        episode_seconds: truncation time; 60 s is 1800 steps at 30 Hz.
        layout: observation layout (the default 26-variable one when ``None``).
        scaling: action scaling (from ``sim_config.max_body_rate`` when ``None``).
        course_envelope: draw each episode's course and start (near its first corner) from this
            envelope by the episode's seed (``task.course_envelope``); ``course_config`` is then unused.
    """

    def __init__(
        self,
        sim_config: Optional[SimConfig] = None,
        course_config: Optional[CourseConfig] = None,
        faults: Any = None,
        episode_seconds: float = DEFAULT_EPISODE_SECONDS,
        layout: Optional[ObservationLayout] = None,
        scaling: Optional[ActionScaling] = None,
        course_envelope: Optional[CourseEnvelope] = None,
    ) -> None:
        self.sim_config = sim_config if sim_config is not None else SimConfig()
        self.course = SquareCourse(course_config)
        self.course_envelope = course_envelope
        self.layout = layout if layout is not None else ObservationLayout()
        self.scaling = scaling if scaling is not None else ActionScaling.from_sim_config(self.sim_config)
        if not episode_seconds > 0.0:
            raise ValueError(f"episode_seconds must be > 0, got {episode_seconds}")
        self.episode_seconds = float(episode_seconds)
        self.max_steps = int(round(self.episode_seconds * self.sim_config.control_hz))
        self.sim = QuadcopterSim(self.sim_config, faults=faults)
        self.state: Optional[VehicleState] = None
        self.steps = 0
        self.last_action = np.zeros(ACTION_SIZE, dtype=np.float64)
        self._done = True

    @property
    def obs_dim(self) -> int:
        """Length of the observation vector."""
        return self.layout.size

    @property
    def action_dim(self) -> int:
        """Length of the action vector (4)."""
        return ACTION_SIZE

    @property
    def sensed(self) -> SensedState:
        """The current state as its odometry + IMU messages carry it (what every observer sees)."""
        if self.state is None:
            raise RuntimeError("FlightEnv.sensed before reset()")
        return sensed_from_vehicle(self.state, self.sim_config.gravity)

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return 1.0 / float(self.sim_config.control_hz)

    def reset(self, seed: Optional[int] = None) -> np.ndarray:
        """Start an episode (``seed=None``: the sim config's seed); returns the first observation."""
        start = None
        if self.course_envelope is not None:
            course, start = self.course_envelope.sample(self.sim_config.seed if seed is None else seed)
            self.course = SquareCourse(course)
        self.state = self.sim.reset(seed=seed, start_position=start)
        self.course.reset(self.state.position)
        self.steps = 0
        self.last_action = np.zeros(ACTION_SIZE, dtype=np.float64)
        self._done = False
        return self.layout.build(self.sensed, self.last_action, self.course)

    def step(self, action: Sequence[float]) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        """Apply a normalised action in [-1, 1]^4 for one control step.

        Returns ``(obs, reward, terminated, truncated, info)``; ``info`` has ``state`` (the
        ``VehicleState``), ``progress`` (``SquareCourse.progress()``), ``termination_reason`` (str or
        ``None``), ``active_faults`` (list of names) and ``command`` (the sim command sent).

        Raises:
            RuntimeError: stepping a finished (or never reset) episode.
            ValueError: a non-finite or out-of-range action (names the element).
        """
        return self.step_command(self.scaling.to_command(action))

    def step_command(self, command: Sequence[float]) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        """As :meth:`step`, with the sim command itself (rates rad/s, thrust), as a vehicle bridge
        receives it: flown bit for bit, as the ROS bridge flies a received command."""
        if self._done:
            raise RuntimeError("FlightEnv.step called on a finished episode: call reset() first")
        command = np.asarray(command, dtype=np.float64)
        action_arr = self.scaling.to_action(command)  # the clipped action actually applied
        self.state = self.sim.step(command)
        self.steps += 1
        reward = self.course.update(self.state.position)
        # during an emergency landing the sim judges the touchdown (hard = collided); the course's
        # minimum altitude would otherwise end the landing as a "crash" just before the ground
        landing = self.sim.landing_phase is not LandingPhase.FLYING
        reason = self.course.termination(self.state.position, self.state.orientation, bool(self.state.collided),
                                         landing=landing)
        terminated = reason is not None
        if terminated:
            reward -= self.course.config.termination_penalty
        truncated = (not terminated) and self.steps >= self.max_steps
        self._done = terminated or truncated
        self.last_action = action_arr
        obs = self.layout.build(self.sensed, action_arr, self.course)
        info = {
            "state": self.state,
            "progress": self.course.progress(),
            "termination_reason": reason.value if reason is not None else None,
            "active_faults": list(self.sim.active_faults),
            "command": command,
        }
        return obs, float(reward), terminated, truncated, info

    def close(self) -> None:
        """Release the sim (pybullet client)."""
        self.sim.close()


@dataclass
class Rollout:
    """One episode as arrays. ``T`` steps; ``obs[t + 1]`` follows ``actions[t]``.

    Attributes:
        obs: (T + 1, obs_dim) float32, ``obs[0]`` from reset.
        actions: (T, 4) float64 normalised actions applied.
        rewards: (T,) float64.
        terminations: (T,) bool, True only at a terminating step.
        truncations: (T,) bool, True only at the time-limit step.
        fault_active: (T,) bool, any fault active at step t's end (``sim.active_faults`` non-empty).
        termination_reason: ``TerminationReason`` value, or ``None`` when not terminated.
        corners_reached: corners reached in order.
        completed_square: all four corners reached in order.
        positions: (T + 1, 3) reported positions (convenient for plots).
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    fault_active: np.ndarray
    termination_reason: Optional[str]
    corners_reached: int
    completed_square: bool
    positions: np.ndarray

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    @property
    def crashed(self) -> bool:
        """Ended by any termination (crash, out of bounds, tilt)."""
        return self.termination_reason is not None


def rollout(
    env: FlightEnv,
    policy_fn: Callable[[np.ndarray], Sequence[float]],
    seed: Optional[int] = None,
    max_steps: Optional[int] = None,
) -> Rollout:
    """Run one episode of ``policy_fn(obs) -> action`` from ``env.reset(seed)``.

    Stops at termination, truncation or after ``max_steps`` steps (whichever first). A stateful
    policy (e.g. an agent filter) should be reset by the caller before the call.
    """
    obs = env.reset(seed=seed)
    limit = env.max_steps if max_steps is None else min(int(max_steps), env.max_steps)
    obs_list: List[np.ndarray] = [obs]
    actions: List[np.ndarray] = []
    rewards: List[float] = []
    terms: List[bool] = []
    truncs: List[bool] = []
    faults: List[bool] = []
    positions: List[np.ndarray] = [np.asarray(env.state.position, dtype=np.float64).copy()]
    reason: Optional[str] = None
    for _ in range(limit):
        obs, reward, terminated, truncated, info = env.step(policy_fn(obs))
        obs_list.append(obs)
        actions.append(env.last_action.copy())
        rewards.append(reward)
        terms.append(terminated)
        truncs.append(truncated)
        faults.append(bool(info["active_faults"]))
        positions.append(np.asarray(info["state"].position, dtype=np.float64).copy())
        if terminated or truncated:
            reason = info["termination_reason"]
            break
    return Rollout(
        obs=np.asarray(obs_list, dtype=OBS_DTYPE),
        actions=np.asarray(actions, dtype=np.float64).reshape(-1, ACTION_SIZE),
        rewards=np.asarray(rewards, dtype=np.float64),
        terminations=np.asarray(terms, dtype=bool),
        truncations=np.asarray(truncs, dtype=bool),
        fault_active=np.asarray(faults, dtype=bool),
        termination_reason=reason,
        corners_reached=env.course.corners_reached,
        completed_square=env.course.completed_square,
        positions=np.asarray(positions, dtype=np.float64),
    )


__all__ = ["FlightEnv", "Rollout", "TerminationReason", "default_episode_seconds", "rollout"]
