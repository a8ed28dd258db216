"""Cascaded controller flying the square in mode 0 (body rates + thrust), from the observation alone.

Used for demonstrations (seeding the RL replay buffer, behaviour-cloning the actor) and in tests. It
reads only the observation vector (position, velocity, attitude, waypoint_1), so an actor network
with the same input can imitate it, and it is smooth: every saturation is a tanh or a norm scaling,
never a switch.

Cascade, per control step::

    e      = waypoint_1 - position
    v_des  = sat(kp_pos * e, max_speed)                      (horizontal norm / vertical separately)
    a_des  = sat(kp_vel * (v_des - velocity), max_accel) + [0, 0, i_z]
    f      = a_des + [0, 0, g]          (desired specific thrust, world; tilt limited to max_tilt)
    z_d    = f / |f|                    (desired body z axis)
    thrust = hover_thrust * sqrt(max(f . z_b, 0) / g)      (PyFlyt thrust ~ throttle^2)
    w_xy   = k_att * (R^T (z_b x z_d))_xy                  (attitude P loop -> body rates)
    w_z    = -k_yaw * yaw                                  (yaw held at 0)
    action = ActionScaling.to_action(sat(w), thrust)  (+ optional correlated exploration noise)

``i_z`` is a slow integral of the altitude error (clipped), which absorbs a wrong ``hover_thrust``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from wm_monitor.common.geometry import rotation_matrix
from wm_monitor.task.observation import ACTION_SIZE, ActionScaling, ObservationLayout
from wm_monitor.common.strict_config import strict_dataclass


@dataclass(frozen=True)
class ControllerParams:
    """Gains and limits of the scripted controller (SI units; rates in 1/s unless stated).

    Attributes:
        kp_pos_xy: horizontal position error -> desired velocity gain.
        kp_pos_z: vertical position error -> desired velocity gain.
        max_speed_xy: limit on the desired horizontal speed (m/s); the limit is smooth (tanh of norm).
        max_speed_z: limit on the desired vertical speed (m/s).
        kp_vel_xy: horizontal velocity error -> desired acceleration gain.
        kp_vel_z: vertical velocity error -> desired acceleration gain.
        max_accel_xy: limit on the desired horizontal acceleration (m/s^2).
        max_accel_z: limit on the desired vertical acceleration (m/s^2).
        ki_z: altitude-error integral gain (1/s^3: m of error -> m/s^2 per s).
        max_integral_z: clip of the integral term (m/s^2).
        max_tilt: limit on the desired tilt (rad).
        k_att: attitude error (rad) -> roll/pitch rate gain.
        k_yaw: yaw error (rad) -> yaw rate gain.
        rate_limit_fraction: commanded rates saturate smoothly at this fraction of max_body_rate.
        hover_thrust: normalised thrust command that holds altitude (the cf2x sim's nominal value;
            ``make_controller`` takes it from the sim).
        gravity: m/s^2.
        control_hz: control rate (for the integral).
        noise_std: std of the exploration noise added to the normalised rate actions (0: none).
        thrust_noise_std: std of the noise on the normalised thrust action (0: none). Separate and
            much smaller: thrust goes with throttle^2 and hover is ~0.3 of full throttle, so 0.2 on
            the action (0.1 on throttle) would be +-70 % of the weight.
        noise_correlation: AR(1) coefficient of the noise per step (0: white, towards 1: smooth).
    """

    kp_pos_xy: float = 1.6
    kp_pos_z: float = 2.0
    max_speed_xy: float = 0.8
    max_speed_z: float = 0.8
    kp_vel_xy: float = 3.0
    kp_vel_z: float = 4.0
    max_accel_xy: float = 3.0
    max_accel_z: float = 4.0
    ki_z: float = 0.8
    max_integral_z: float = 3.0
    max_tilt: float = 0.5
    k_att: float = 8.0
    k_yaw: float = 2.0
    rate_limit_fraction: float = 0.9
    hover_thrust: float = 0.3
    gravity: float = 9.81
    control_hz: float = 30.0
    noise_std: float = 0.0
    thrust_noise_std: float = 0.0
    noise_correlation: float = 0.8

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = float(getattr(self, f.name))
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"ControllerParams.{f.name} must be finite and >= 0, got {value}")
            object.__setattr__(self, f.name, value)
        for name in ("max_speed_xy", "max_speed_z", "max_accel_xy", "max_accel_z", "max_tilt",
                     "hover_thrust", "gravity", "control_hz", "rate_limit_fraction"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"ControllerParams.{name} must be > 0, got {getattr(self, name)}")
        if self.max_tilt >= math.pi / 2.0:
            raise ValueError(f"ControllerParams.max_tilt must be < pi/2, got {self.max_tilt}")
        if self.rate_limit_fraction > 1.0 or self.hover_thrust >= 1.0 or self.noise_correlation >= 1.0:
            raise ValueError(
                "ControllerParams: rate_limit_fraction must be <= 1, hover_thrust < 1 and "
                f"noise_correlation < 1, got {self.rate_limit_fraction}, {self.hover_thrust}, "
                f"{self.noise_correlation}"
            )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ControllerParams":
        """Build from a mapping; unknown keys raise ``ValueError`` naming them."""
        return strict_dataclass(cls, data, "controller")


def _smooth_norm_limit(vec: np.ndarray, limit: float) -> np.ndarray:
    """Scale ``vec`` so its norm is ``limit * tanh(|vec| / limit)``: linear when small, smooth cap."""
    norm = float(np.linalg.norm(vec))
    if norm < 1e-12:
        return vec.copy()
    return vec * (limit * math.tanh(norm / limit) / norm)


class ScriptedController:
    """Policy ``obs -> action in [-1, 1]^4`` flying towards ``waypoint_1`` of the observation.

    Stateful only through the altitude integral and the exploration noise: call ``reset(seed)`` at
    the start of every episode. Callable, so it can be passed to ``flight_env.rollout`` directly.
    """

    def __init__(
        self,
        scaling: ActionScaling,
        params: Optional[ControllerParams] = None,
        layout: Optional[ObservationLayout] = None,
        seed: Optional[int] = None,
    ) -> None:
        self.params = params if params is not None else ControllerParams()
        self.layout = layout if layout is not None else ObservationLayout()
        self.scaling = scaling
        needed = ("position", "velocity", "attitude", "waypoint_1")
        missing = [g for g in needed if g not in self.layout.groups]
        if missing:
            raise ValueError(f"ScriptedController needs observation group(s) {missing}")
        self._rng = np.random.default_rng(seed)
        self._integral_z = 0.0
        self._noise = np.zeros(ACTION_SIZE)

    def reset(self, seed: Optional[int] = None) -> None:
        """Clear the integral and the noise state; ``seed`` reseeds the noise generator."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._integral_z = 0.0
        self._noise = np.zeros(ACTION_SIZE)

    def __call__(self, obs: Sequence[float]) -> np.ndarray:
        return self.act(obs)

    def command(self, obs: Sequence[float]) -> np.ndarray:
        """The noiseless sim command (roll, pitch, yaw rate rad/s, thrust) for ``obs``; updates the integral."""
        p = self.params
        obs_arr = np.asarray(obs, dtype=np.float64)
        if obs_arr.shape != (self.layout.size,):
            raise ValueError(f"obs must have shape ({self.layout.size},), got {obs_arr.shape}")
        bad = np.flatnonzero(~np.isfinite(obs_arr))
        if bad.size:
            raise ValueError(f"obs has non-finite variable(s) {[self.layout.names[i] for i in bad]}")
        parts = self.layout.split(obs_arr)
        pos, vel, quat, target = parts["position"], parts["velocity"], parts["attitude"], parts["waypoint_1"]

        # Outer loop: position error -> desired velocity (smoothly limited).
        err = target - pos
        v_des = np.empty(3)
        v_des[:2] = _smooth_norm_limit(p.kp_pos_xy * err[:2], p.max_speed_xy)
        v_des[2] = p.max_speed_z * math.tanh(p.kp_pos_z * err[2] / p.max_speed_z)

        # Middle loop: velocity error -> desired acceleration, plus the altitude integral.
        dt = 1.0 / p.control_hz
        self._integral_z = float(np.clip(self._integral_z + p.ki_z * err[2] * dt,
                                         -p.max_integral_z, p.max_integral_z))
        a_des = np.empty(3)
        a_des[:2] = _smooth_norm_limit(p.kp_vel_xy * (v_des[:2] - vel[:2]), p.max_accel_xy)
        a_des[2] = p.max_accel_z * math.tanh(p.kp_vel_z * (v_des[2] - vel[2]) / p.max_accel_z)
        a_des[2] += self._integral_z

        # Desired specific thrust; its vertical part stays positive (max_accel_z < g) and the tilt
        # is limited by scaling the horizontal part.
        f = a_des + np.array([0.0, 0.0, p.gravity])
        f[2] = max(f[2], p.gravity - p.max_accel_z - p.max_integral_z, 1e-3)
        f[:2] = _smooth_norm_limit(f[:2], f[2] * math.tan(p.max_tilt))

        rot = rotation_matrix(quat)
        z_body = rot[:, 2]
        z_des = f / np.linalg.norm(f)

        # Thrust: the part of f along the current body z, through thrust ~ throttle^2.
        along = max(float(f @ z_body), 0.0)
        thrust = p.hover_thrust * math.sqrt(along / p.gravity)

        # Attitude P loop: rotate body z towards z_des; hold yaw at 0.
        err_body = rot.T @ np.cross(z_body, z_des)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        rates = np.array([p.k_att * err_body[0], p.k_att * err_body[1], -p.k_yaw * yaw])
        rate_cap = np.asarray(self.scaling.max_body_rate) * p.rate_limit_fraction
        rates = rate_cap * np.tanh(rates / rate_cap)
        thrust = float(np.clip(thrust, self.scaling.thrust_min, self.scaling.thrust_max))
        return np.array([rates[0], rates[1], rates[2], thrust])

    def act(self, obs: Sequence[float]) -> np.ndarray:
        """Normalised action in [-1, 1]^4 for ``obs`` (plus exploration noise if its std is > 0)."""
        action = self.scaling.to_action(self.command(obs))
        p = self.params
        if p.noise_std > 0.0 or p.thrust_noise_std > 0.0:
            # AR(1) noise with stationary std noise_std (rates) / thrust_noise_std (thrust): smooth,
            # diverse demonstrations.
            std = np.array([p.noise_std, p.noise_std, p.noise_std, p.thrust_noise_std])
            innovation = self._rng.normal(0.0, 1.0, ACTION_SIZE) * std
            self._noise = (p.noise_correlation * self._noise
                           + math.sqrt(1.0 - p.noise_correlation ** 2) * innovation)
            action = np.clip(action + self._noise, -1.0, 1.0)
        return action


def make_controller(
    env: Any,
    params: Optional[ControllerParams] = None,
    seed: Optional[int] = None,
    hover_from_sim: bool = True,
) -> ScriptedController:
    """A controller matched to a ``FlightEnv``: its scaling, layout and control rate, and (when
    ``hover_from_sim``) the sim's nominal ``hover_thrust`` instead of ``params.hover_thrust``."""
    base = params if params is not None else ControllerParams()
    base = dataclasses.replace(base, control_hz=float(env.sim_config.control_hz))
    if hover_from_sim:
        base = dataclasses.replace(base, hover_thrust=float(env.sim.hover_thrust))
    return ScriptedController(env.scaling, params=base, layout=env.layout, seed=seed)


@dataclass
class CompletionReport:
    """Result of ``evaluate_completion``: per-seed outcomes and the completion rate."""

    seeds: list
    completed: list
    corners_reached: list
    termination_reasons: list
    episode_seconds: float

    @property
    def completion_rate(self) -> float:
        """Fraction of episodes that completed the square without terminating."""
        ok = [c and r is None for c, r in zip(self.completed, self.termination_reasons)]
        return float(np.mean(ok)) if ok else float("nan")


def evaluate_completion(
    seeds: Sequence[int],
    episode_seconds: float = 60.0,
    params: Optional[ControllerParams] = None,
    sim_config: Any = None,
    course_config: Any = None,
    course_envelope: Any = None,
) -> CompletionReport:
    """Fly one full episode per seed; an episode succeeds when it completes the square and never
    crashes, leaves bounds or over-tilts (the episode runs on after completion to check that).
    ``course_envelope``: each seed's course and start drawn from it (``task.course_envelope``)."""
    from wm_monitor.task.flight_env import FlightEnv, rollout  # here: flight_env imports the sim

    env = FlightEnv(sim_config=sim_config, course_config=course_config, episode_seconds=episode_seconds,
                    course_envelope=course_envelope)
    controller = make_controller(env, params)
    report = CompletionReport([], [], [], [], float(episode_seconds))
    try:
        for seed in seeds:
            controller.reset(seed)
            result = rollout(env, controller, seed=int(seed))
            report.seeds.append(int(seed))
            report.completed.append(bool(result.completed_square))
            report.corners_reached.append(int(result.corners_reached))
            report.termination_reasons.append(result.termination_reason)
    finally:
        env.close()
    return report


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m wm_monitor.task.scripted_controller --seeds 20``: completion rate over seeds 0..N-1
    (``--seed-base B``: B..B+N-1; ``--envelope``: each seed's course drawn from config/course.yaml's envelope)."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--seeds", type=int, default=20, help="number of seeds")
    parser.add_argument("--seed-base", type=int, default=0, help="first seed")
    parser.add_argument("--envelope", action="store_true", help="courses drawn from the course envelope")
    parser.add_argument("--episode-seconds", type=float, default=60.0)
    parser.add_argument("--noise-std", type=float, default=0.0, help="exploration noise std, rates")
    parser.add_argument("--thrust-noise-std", type=float, default=0.0, help="exploration noise std, thrust")
    args = parser.parse_args(argv)
    params = ControllerParams(noise_std=args.noise_std, thrust_noise_std=args.thrust_noise_std)
    envelope = None
    if args.envelope:
        from wm_monitor.task.course_envelope import load_course_envelope

        envelope = load_course_envelope()
    report = evaluate_completion(range(args.seed_base, args.seed_base + args.seeds), args.episode_seconds, params,
                                 course_envelope=envelope)
    for seed, done, corners, reason in zip(report.seeds, report.completed, report.corners_reached,
                                           report.termination_reasons):
        print(f"seed {seed:3d}: completed={done} corners={corners} termination={reason}")
    print(f"completion rate: {report.completion_rate:.3f} over {len(report.seeds)} episodes of "
          f"{report.episode_seconds:g} s (noise_std={args.noise_std:g}, "
          f"thrust_noise_std={args.thrust_noise_std:g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
