"""Strict configs: a dataclass built from a YAML mapping, rejecting unknown keys (typos) and wrong
basic types, naming the section and key (one helper for every config of the package)."""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping


def strict_dataclass(cls: type, data: Mapping[str, Any], section: str) -> Any:
    """Build dataclass ``cls`` from ``data``, rejecting unknown keys and wrong basic types."""
    if not isinstance(data, Mapping):
        raise ValueError(f"config section {section!r} must be a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown key(s) in config section {section!r}: {unknown}; "
                         f"known keys: {sorted(fields)}")
    kwargs = {}
    for key, value in data.items():
        default = getattr(cls, key, None) if fields[key].default is not dataclasses.MISSING else None
        if isinstance(default, bool) and not isinstance(value, bool):
            raise ValueError(f"{section}.{key} must be a bool, got {value!r}")
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{section}.{key} must be a number, got {value!r}")
            value = type(default)(value) if isinstance(default, float) else value
            if isinstance(default, int) and not isinstance(value, int):
                raise ValueError(f"{section}.{key} must be an integer, got {value!r}")
        kwargs[key] = value
    return cls(**kwargs)


__all__ = ["strict_dataclass"]
