"""Declaring a node's parameters, the one way every node of the package does it.

Each parameter is read-only (a node builds its pipeline once, so a change at run time would not
apply) and dynamically typed (``10`` for a float is fine; the config dataclass checks types and
its error names the field, which is the parameter name). :func:`declare_config` declares one
parameter per field of a config dataclass (default = the field default).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from wm_monitor.ros.conversions import StateFrames


def declare_parameter(node: Node, name: str, default: Any, description: str) -> Any:
    """Declare one read-only, dynamically typed parameter; return its value (None: not given)."""
    descriptor = ParameterDescriptor(description=description, read_only=True, dynamic_typing=True)
    return node.declare_parameter(name, default, descriptor).value


def _is_float_tuple(value: Any) -> bool:
    return isinstance(value, tuple) and all(isinstance(v, float) for v in value)


def to_ros(default: Any) -> Any:
    """A dataclass default in the form rclpy declares: a tuple becomes a list (of floats when the
    tuple holds floats, since a ROS double array cannot take ``0``)."""
    if isinstance(default, tuple):
        return [float(v) for v in default] if _is_float_tuple(default) else list(default)
    return default


def from_ros(value: Any, default: Any) -> Any:
    """A parameter value back in the type of the dataclass field's default (int -> float, list -> tuple)."""
    if isinstance(default, tuple) and isinstance(value, (list, tuple)):
        return tuple(float(v) for v in value) if _is_float_tuple(default) else tuple(value)
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def declare_config(node: Node, cls: type, descriptions: Mapping[str, str], prefix: str = "") -> Any:
    """Declare every field of dataclass ``cls`` on ``node`` as ``prefix + field``; return ``cls``
    built from the values. ``descriptions`` is keyed by the parameter name (with the prefix).

    Raises:
        ValueError ``"parameter <prefix><name>: <problem>"`` when the dataclass rejects a value.
    """
    values = {}
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        value = declare_parameter(node, name, to_ros(f.default), descriptions.get(name, name))
        values[f.name] = from_ros(value, f.default)
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        message = str(exc)
        own = f"{cls.__name__}."  # "SimConfig.seed: ..." -> "parameter seed: ..."
        message = message[len(own):] if message.startswith(own) else message
        raise ValueError(f"parameter {prefix}{message}") from None


FRAME_DESCRIPTIONS = {
    "odom_frame_id": "frame id the odometry pose must carry (others are dropped, counted)",
    "base_frame_id": "frame id of the odometry child, the imu and commands (others are dropped, counted)",
}


def declare_state_frames(node: Node) -> StateFrames:
    """Declare ``odom_frame_id`` and ``base_frame_id`` (the bridge's parameters of the same names)
    on a node that consumes the state; return the frames its messages must carry."""
    default = StateFrames()
    odom = declare_parameter(node, "odom_frame_id", default.odom, FRAME_DESCRIPTIONS["odom_frame_id"])
    base = declare_parameter(node, "base_frame_id", default.base, FRAME_DESCRIPTIONS["base_frame_id"])
    for name, value in (("odom_frame_id", odom), ("base_frame_id", base)):
        if not isinstance(value, str) or not value:
            raise ValueError(f"parameter {name}: must be a non-empty frame id, got {value!r}")
    return StateFrames(odom, base)


__all__ = ["FRAME_DESCRIPTIONS", "declare_config", "declare_parameter", "declare_state_frames", "from_ros", "to_ros"]
