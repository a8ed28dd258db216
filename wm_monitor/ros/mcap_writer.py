"""MCAP recording of ROS 2 topics, readable by `ros2 bag` (rosbag2 mcap plugin) and Foxglove.

Pure module (no rclpy import): messages arrive already CDR-serialised (what rclpy hands a raw
subscription, and exactly what rosbag2 stores), so nothing is re-encoded. What is ours is only the
schema text: rosbag2 and Foxglove want the full ``ros2msg`` definition of a type with every nested
type appended after a ``====`` separator, which we build from the ``.msg`` files each message package
installs under ``share/<pkg>/msg/``.
"""
from __future__ import annotations

import importlib
import os
import re
from typing import Callable, Dict, List, Optional, Tuple

from mcap.writer import CompressionType, Writer

SEPARATOR = "=" * 80
# Primitive field types of the ROS 2 IDL (.msg) language; anything else names a message type.
PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string wstring".split()
)


class RecordingError(RuntimeError):
    """A topic or type could not be recorded (unknown type, missing .msg file, closed writer)."""


def message_class(datatype: str) -> type:
    """``pkg/msg/Type`` -> the generated Python message class (to (de)serialise with rclpy)."""
    package, kind, name = _split_type(datatype)
    try:
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise RecordingError(f"message type {datatype!r} is not importable: {exc}") from exc


def _default_share_dir(package: str) -> str:
    from ament_index_python.packages import get_package_share_directory

    return get_package_share_directory(package)


def _field_types(definition: str) -> List[str]:
    """Types of the fields (not constants) of one .msg text, array/bound suffixes removed."""
    types = []
    for raw_line in definition.splitlines():
        line = raw_line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1]:
            continue  # a constant (``int8 FOO=1``) has no nested type worth resolving
        base = re.sub(r"\[.*\]$", "", parts[0])
        base = re.sub(r"<=\d+$", "", base)  # bounded strings: string<=10
        types.append(base)
    return types


def message_definition(datatype: str, share_dir: Callable[[str], str] = _default_share_dir) -> str:
    """Full ros2msg schema text for ``datatype`` (``pkg/msg/Type``), nested types appended."""
    package, _, name = _split_type(datatype)
    root = _read_msg(package, name, share_dir)
    seen: Dict[str, str] = {}
    queue: List[Tuple[str, str]] = [(package, root)]
    while queue:
        context_pkg, text = queue.pop(0)
        for field_type in _field_types(text):
            if field_type in PRIMITIVES:
                continue
            if "/" in field_type:
                dep_pkg, dep_name = field_type.split("/")[0], field_type.split("/")[-1]
            elif field_type == "Header":
                dep_pkg, dep_name = "std_msgs", "Header"
            else:
                dep_pkg, dep_name = context_pkg, field_type
            key = f"{dep_pkg}/{dep_name}"
            if key not in seen:
                seen[key] = _read_msg(dep_pkg, dep_name, share_dir)
                queue.append((dep_pkg, seen[key]))
    parts = [root.rstrip("\n")]
    for key, text in seen.items():
        parts.append(f"{SEPARATOR}\nMSG: {key}\n{text.rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


def _split_type(datatype: str) -> Tuple[str, str, str]:
    pieces = datatype.split("/")
    if len(pieces) != 3 or pieces[1] != "msg" or not all(pieces):
        raise RecordingError(f"message type must look like 'pkg/msg/Type', got {datatype!r}")
    return pieces[0], pieces[1], pieces[2]


def _read_msg(package: str, name: str, share_dir: Callable[[str], str]) -> str:
    try:
        directory = share_dir(package)
    except Exception as exc:  # PackageNotFoundError and friends: say which package
        raise RecordingError(f"message package {package!r} not found: {exc}") from exc
    path = os.path.join(directory, "msg", name + ".msg")
    if not os.path.isfile(path):
        raise RecordingError(f"no message definition {package}/{name}: {path} does not exist")
    with open(path, encoding="utf-8") as handle:
        return handle.read()


class McapRecorder:
    """Writes CDR-serialised ROS 2 messages to an MCAP file with the ``ros2`` profile."""

    def __init__(self, path: str, share_dir: Callable[[str], str] = _default_share_dir) -> None:
        directory = os.path.dirname(os.path.abspath(path))
        os.makedirs(directory, exist_ok=True)
        self.path = path
        self._share_dir = share_dir
        self._file = open(path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="wm_monitor")
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._sequence: Dict[int, int] = {}
        self.message_count = 0
        self._closed = False

    def add_topic(self, topic: str, datatype: str, offered_qos_profiles: str = "") -> int:
        """Register ``topic`` of ``datatype``; returns its channel id (idempotent)."""
        if self._closed:
            raise RecordingError("recorder is closed")
        if topic in self._channels:
            return self._channels[topic]
        if datatype not in self._schemas:
            definition = message_definition(datatype, self._share_dir)
            self._schemas[datatype] = self._writer.register_schema(
                name=datatype, encoding="ros2msg", data=definition.encode()
            )
        metadata = {"offered_qos_profiles": offered_qos_profiles} if offered_qos_profiles else {}
        channel = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[datatype], metadata=metadata
        )
        self._channels[topic] = channel
        self._sequence[channel] = 0
        return channel

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: Optional[int] = None) -> None:
        """Append one serialised message of a registered topic."""
        if self._closed:
            raise RecordingError("recorder is closed")
        if topic not in self._channels:
            raise RecordingError(f"topic {topic!r} was not registered with add_topic()")
        channel = self._channels[topic]
        self._writer.add_message(
            channel_id=channel,
            log_time=int(log_time_ns),
            publish_time=int(publish_time_ns if publish_time_ns is not None else log_time_ns),
            data=bytes(data),
            sequence=self._sequence[channel],
        )
        self._sequence[channel] += 1
        self.message_count += 1

    @property
    def topics(self) -> List[str]:
        return list(self._channels)

    def close(self) -> None:
        """Write the summary and index (the file is only valid after this)."""
        if not self._closed:
            self._writer.finish()
            self._file.close()
            self._closed = True

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
