"""Declaring a node's parameters from a config dataclass (one parameter per field), as
``sim_bridge`` does: default = the field default, a description, read-only (the node builds its
pipeline once, so a change at run time would not apply), dynamic typing (``10`` for a float is
fine; the dataclass checks types and its error names the field, which is the parameter name)."""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node


def declare_config(node: Node, cls: type, descriptions: Mapping[str, str]) -> Any:
    """Declare every field of dataclass ``cls`` on ``node``; return ``cls`` built from the values.

    Raises:
        ValueError ``"parameter <name>: <problem>"`` when the dataclass rejects a value.
    """
    values = {}
    for f in dataclasses.fields(cls):
        descriptor = ParameterDescriptor(description=descriptions.get(f.name, f.name),
                                         read_only=True, dynamic_typing=True)
        value = node.declare_parameter(f.name, f.default, descriptor).value
        if isinstance(f.default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        values[f.name] = value
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"parameter {exc}") from None


__all__ = ["declare_config"]
