"""The monitor's trip, persisted so that it survives a restart (pure logic, no rclpy).

A latched stop that a crash or a restart of the monitor forgets is a stop that fails open: the
vehicle-side handler would see a fresh monitor's "false" and fly again. With ``latch_file`` set,
the monitor writes its trip here when it trips, reads it back at start-up (a file that says
tripped brings the monitor back tripped, publishing ``true``) and clears it on ``monitor/reset``.

File format (YAML, one mapping)::

    schema_version: 1
    tripped: true            # false after monitor/reset (or before the first trip)
    reason: "stale: no prediction covers the state for 0.533 s (limit 0.5 s); ..."
    trip_step: 321           # null when unknown
    trip_time: 10.7          # s (state stamp / node clock), null when unknown

Writes are atomic (temporary file in the same folder, fsync, ``os.replace``, fsync of the folder),
so a reader sees the old or the new record, never half of one. Reading fails safe: a file that
cannot be read or parsed, or has the wrong shape, reads as *tripped*, with the problem as reason.
Only a missing file reads as not tripped (the first start of a deployment).
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from typing import Any, Dict, Optional

import yaml

LATCH_SCHEMA_VERSION = 1


@dataclass(frozen=True)
class LatchRecord:
    """What the file says. ``problem``: why the file could not be trusted ("" when it could);
    a record with a problem is always tripped (fail safe)."""

    tripped: bool
    reason: str = ""
    trip_step: Optional[int] = None
    trip_time: Optional[float] = None
    problem: str = ""


NOT_TRIPPED = LatchRecord(False)


def _unsafe(path: str, problem: str) -> LatchRecord:
    return LatchRecord(True, f"latch file {path} unusable ({problem}): assumed tripped", problem=problem)


def read_latch(path: str) -> LatchRecord:
    """The record in ``path``: NOT_TRIPPED when the file does not exist; tripped (with
    ``problem`` set) when it exists but cannot be read, parsed or has the wrong shape."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except FileNotFoundError:
        return NOT_TRIPPED
    except (OSError, UnicodeDecodeError) as exc:
        return _unsafe(path, f"cannot read: {exc}")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        return _unsafe(path, f"not YAML: {str(exc).splitlines()[0]}")
    if not isinstance(doc, dict):
        return _unsafe(path, f"not a mapping: {type(doc).__name__}")
    if doc.get("schema_version") != LATCH_SCHEMA_VERSION:
        return _unsafe(path, f"schema_version {doc.get('schema_version')!r}, expected {LATCH_SCHEMA_VERSION}")
    tripped = doc.get("tripped")
    if not isinstance(tripped, bool):
        return _unsafe(path, f"tripped must be true or false, got {tripped!r}")
    if not tripped:
        return NOT_TRIPPED
    step, when, reason = doc.get("trip_step"), doc.get("trip_time"), doc.get("reason", "")
    if step is not None and (isinstance(step, bool) or not isinstance(step, int)):
        step = None  # the trip itself is what matters; a damaged detail does not untrip it
    if when is not None and (isinstance(when, bool) or not isinstance(when, (int, float)) or not math.isfinite(when)):
        when = None
    return LatchRecord(True, str(reason), step, None if when is None else float(when))


def _document(record: LatchRecord) -> Dict[str, Any]:
    return {"schema_version": LATCH_SCHEMA_VERSION, "tripped": bool(record.tripped), "reason": record.reason,
            "trip_step": record.trip_step, "trip_time": record.trip_time}


def write_latch(path: str, record: LatchRecord) -> None:
    """Write ``record`` to ``path`` atomically (temp file + fsync + os.replace). Raises OSError."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".latch-", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            yaml.safe_dump(_document(record), fh, sort_keys=False)
            fh.flush()
            os.fsync(fh.fileno())  # the data is on disk before the name points at it
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # and the rename itself survives a power cut
    finally:
        os.close(dir_fd)


def clear_latch(path: str) -> None:
    """Record "not tripped" (``monitor/reset``). Raises OSError."""
    write_latch(path, NOT_TRIPPED)


__all__ = ["LATCH_SCHEMA_VERSION", "LatchRecord", "NOT_TRIPPED", "clear_latch", "read_latch", "write_latch"]
