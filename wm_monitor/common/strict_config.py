"""Strict configs: the one reader of YAML mappings for every config of the package.

It rejects unknown keys (typos) and wrong basic types, naming the section and key, e.g.
``unknown key(s) in config section 'model': ['detr']; known keys: [...]`` or
``suite.grace_s must be a number, got 'soon'``. Each reader passes its own ``error`` class (a
``ValueError`` subclass such as ``CalibrationError``) so callers keep catching what they did.
"""
from __future__ import annotations

import dataclasses
import math
import os
import types
import typing
from pathlib import Path
from typing import Any, Collection, Dict, Mapping, Optional, Tuple, Type, Union

import yaml

ErrorType = Type[Exception]


class _Required:
    """Marker: the key has no default and must be given."""

    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()


def require_positive_ints(obj: Any, names: Collection[str], section: str) -> None:
    """ValueError naming ``section.name`` for the first attribute of ``obj`` in ``names`` that is not
    an int >= 1 (bool is not an int here)."""
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{section}.{name} must be an int >= 1, got {value!r}")


def require_mapping(data: Any, where: str, error: ErrorType = ValueError) -> Mapping[str, Any]:
    """``data`` itself, or ``error`` naming ``where`` when it is not a mapping."""
    if not isinstance(data, Mapping):
        raise error(f"config section {where!r} must be a mapping, got {type(data).__name__}")
    return data


def reject_unknown(data: Mapping[str, Any], known: Collection[str], where: str, *, what: str = "key",
                   error: ErrorType = ValueError) -> None:
    """Raise ``error`` listing the keys of ``data`` not in ``known`` (``where`` says which mapping)."""
    unknown = sorted(set(data) - set(known), key=str)
    if unknown:
        raise error(f"unknown {what}(s) in {where}: {unknown}; known {what}s: {sorted(known)}")


def read_value(value: Any, kind: type, label: str, *, item: Optional[type] = None, finite: bool = False,
               error: ErrorType = ValueError) -> Any:
    """``value`` checked to be of ``kind`` (bool, int, float, str, list, tuple or dict), or ``error``.

    int is accepted for float (YAML writes ``1`` for ``1.0``) and converted; bool is never a number.
    A list or tuple (either is accepted for both) has every element checked as ``item`` when given.
    ``finite`` also rejects NaN and infinite numbers.
    """
    if kind is bool:
        if not isinstance(value, bool):
            raise error(f"{label} must be a bool, got {value!r}")
        return value
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise error(f"{label} must be a number, got {value!r}")
        if kind is int and not isinstance(value, int):
            raise error(f"{label} must be an integer, got {value!r}")
        if finite and not math.isfinite(value):
            raise error(f"{label} must be a finite number, got {value!r}")
        return float(value) if kind is float else value
    if kind is str:
        if not isinstance(value, str):
            raise error(f"{label} must be a string, got {value!r}")
        return value
    if kind in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise error(f"{label} must be a list, got {value!r}")
        if item is not None:
            value = [read_value(v, item, f"{label}[{k}]", finite=finite, error=error) for k, v in enumerate(value)]
        return kind(value)
    if kind is dict:
        return dict(require_mapping(value, label, error))
    raise TypeError(f"read_value: unsupported kind {kind!r} for {label}")


def read_key(data: Mapping[str, Any], key: str, kind: type, where: str, default: Any = REQUIRED, *,
             item: Optional[type] = None, finite: bool = False, error: ErrorType = ValueError) -> Any:
    """``data[key]`` checked as :func:`read_value`; ``default`` when absent (``error`` if REQUIRED)."""
    label = f"{where}.{key}" if where else key
    if key not in data:
        if default is REQUIRED:
            raise error(f"missing field {label!r}")
        return default
    return read_value(data[key], kind, label, item=item, finite=finite, error=error)


_BASIC = (bool, int, float, str)


def _field_kind(cls: type, f: dataclasses.Field, hints: Dict[str, Any]) -> Optional[type]:
    """The basic type a field's value must have, or None when it is not checked here.

    Taken from the default (so ``x: float = 1`` reads as float) or, for ``Optional[X] = None``,
    from the annotation; other fields (tuples, mappings) are left to the dataclass's own checks.
    """
    if f.default is not dataclasses.MISSING and isinstance(f.default, _BASIC):
        return type(f.default)
    hint = hints.get(f.name)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):  # Optional[X] or X | None
        basic = [a for a in typing.get_args(hint) if a in _BASIC]
        return basic[0] if len(basic) == 1 else None
    return hint if hint in _BASIC else None


def strict_dataclass(cls: type, data: Mapping[str, Any], section: str, *, finite: bool = False,
                     error: ErrorType = ValueError) -> Any:
    """Build dataclass ``cls`` from ``data``, rejecting unknown keys and wrong basic types.

    A field without a default must be given. ``None`` is accepted where the default is ``None``.
    """
    require_mapping(data, section, error)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    reject_unknown(data, fields, f"config section {section!r}", error=error)
    try:
        hints = typing.get_type_hints(cls)
    except (NameError, TypeError):  # an annotation that does not resolve: check defaults only
        hints = {}
    kwargs = {}
    for name, f in fields.items():
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise error(f"missing field {section + '.' + name!r}")
            continue
        value = data[name]
        kind = _field_kind(cls, f, hints)
        if kind is not None and not (value is None and f.default is None):
            value = read_value(value, kind, f"{section}.{name}", finite=finite, error=error)
        kwargs[name] = value
    return cls(**kwargs)




def merge_mappings(base: Mapping[str, Any], override: Mapping[str, Any]) -> Dict[str, Any]:
    """``base`` with ``override`` on top: mappings merged key by key, anything else replaced."""
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge_mappings(merged[key], value)
        else:
            merged[key] = value
    return merged


def read_layered_yaml(path: Union[str, os.PathLike], *, error: ErrorType = ValueError,
                      _chain: Tuple[Path, ...] = ()) -> Dict[str, Any]:
    """The YAML mapping at ``path``; when it names another file under the top-level key
    ``extends`` (relative to ``path``'s folder), that file's mapping with this one merged on top
    (:func:`merge_mappings`), recursively. Why: a run that changes a few settings of another says
    only those, so the recipe is written once. A missing file, a non-mapping or a cycle raises
    ``error`` naming the files."""
    path = Path(path).resolve()
    if path in _chain:
        raise error(f"config 'extends' cycle: {' -> '.join(str(p) for p in _chain + (path,))}")
    try:
        with open(path, "r", encoding="utf-8") as stream:
            data = yaml.safe_load(stream)
    except FileNotFoundError:
        where = f" (extended by {_chain[-1]})" if _chain else ""
        raise error(f"config file {path} not found{where}") from None
    if not isinstance(data, Mapping):
        raise error(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    data = dict(data)
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str) or not parent:
        raise error(f"{path}: 'extends' must be the path of another config file, got {parent!r}")
    return merge_mappings(read_layered_yaml(path.parent / parent, error=error, _chain=_chain + (path,)), data)


__all__ = ["REQUIRED", "merge_mappings", "read_key", "read_layered_yaml", "read_value", "reject_unknown",
           "require_mapping", "strict_dataclass"]
