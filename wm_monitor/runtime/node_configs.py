"""Parameters of the ``policy`` and ``world_model`` nodes as dataclasses (pure; names = ROS names)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from sim_bridge.quadcopter import SimConfig
from wm_monitor.runtime.stamps import DEFAULT_PAIRING_DEPTH


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class PolicyNodeConfig:
    """Parameters of the ``policy`` node (config/policy.yaml); names = ROS parameter names.

    Attributes:
        model_path: checkpoint file; empty = the shipped model (share/wm_monitor/models).
        course_file: YAML with a ``course`` section; empty = the package's config/course.yaml.
        gravity: nominal g (m/s^2) to turn the IMU's specific force into world acceleration.
        pairing_depth: odometry / IMU messages kept per topic while waiting for their partner.
        inference_backend: ``numpy`` (the fp32 reference), ``jit_fp32``, ``jit_int16``, ``jit_int8``,
            ``ort_fp32`` or ``ort_int8`` (wm_monitor.agent.jit_kernel, ort_kernel;
            docs/inference_speed.md); empty = the default there.
    """

    model_path: str = ""
    course_file: str = ""
    gravity: float = SimConfig.gravity
    pairing_depth: int = DEFAULT_PAIRING_DEPTH
    inference_backend: str = ""

    def __post_init__(self) -> None:
        _check_common(self)


@dataclass(frozen=True)
class WorldModelNodeConfig:
    """Parameters of the ``world_model`` node (config/world_model.yaml).

    Attributes:
        model_path, course_file, gravity, pairing_depth, inference_backend: as :class:`PolicyNodeConfig`.
        horizon: predicted steps n per base step (paper: 16).
        control_hz: control rate; the prediction's time_from_start of row i is (i + 1) / control_hz.
        command_wait_s: wall seconds to wait for the command stamped t after state t before
            predicting with the actor's own action instead (counted). The next state ends the
            wait too. Why wall time: in lock-step, sim time stands still while the command is late.
        publish_path: also publish the predicted positions as nav_msgs/Path (RViz).
    """

    model_path: str = ""
    course_file: str = ""
    gravity: float = SimConfig.gravity
    pairing_depth: int = DEFAULT_PAIRING_DEPTH
    horizon: int = 16
    control_hz: float = float(SimConfig.control_hz)
    command_wait_s: float = 0.05
    publish_path: bool = True
    inference_backend: str = ""

    def __post_init__(self) -> None:
        _check_common(self)
        if not isinstance(self.horizon, int) or isinstance(self.horizon, bool) or self.horizon < 1:
            raise ValueError(f"horizon: must be an integer >= 1, got {self.horizon!r}")
        _check_positive("control_hz", self.control_hz)
        _check_positive("command_wait_s", self.command_wait_s)
        if not isinstance(self.publish_path, bool):
            raise ValueError(f"publish_path: must be a bool, got {self.publish_path!r}")


INFERENCE_BACKENDS = ("numpy", "jit_fp32", "jit_int16", "jit_int8", "jit_int16_imagination", "ort_fp32", "ort_int8")
"""= wm_monitor.agent.jit_kernel.BACKENDS (not imported here: this module stays free of numba and
onnxruntime; test_inference_backends checks that the two agree)."""
INFERENCE_BACKEND_DESCRIPTION = (f"numpy (fp32 reference) | {' | '.join(INFERENCE_BACKENDS[1:])}; empty: the default "
                                 "(docs/inference_speed.md)")
"""The ``inference_backend`` parameter's description (policy and world-model nodes)."""


def _check_common(cfg: Any) -> None:
    for name in ("model_path", "course_file", "inference_backend"):
        if not isinstance(getattr(cfg, name), str):
            raise ValueError(f"{name}: must be a string, got {getattr(cfg, name)!r}")
    if cfg.inference_backend and cfg.inference_backend not in INFERENCE_BACKENDS:
        raise ValueError(f"inference_backend: must be empty or one of {list(INFERENCE_BACKENDS)}, "
                         f"got {cfg.inference_backend!r}")
    _check_positive("gravity", cfg.gravity)
    depth = cfg.pairing_depth
    if not isinstance(depth, int) or isinstance(depth, bool) or depth < 1:
        raise ValueError(f"pairing_depth: must be an integer >= 1, got {depth!r}")
