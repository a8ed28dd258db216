"""The one entry-point shape every node of the suite uses (the Jazzy idiom, once).

    rclpy.init(); try: spin except (KeyboardInterrupt, ExternalShutdownException): pass
    finally: destroy_node(); rclpy.try_shutdown()

plus start-up errors (a bad parameter, a missing or corrupt checkpoint, a bad fault schedule) as one
fatal log line naming the problem and exit status 2, instead of a traceback.
"""
from __future__ import annotations

from typing import Any, Callable, Dict, Iterable, Optional, Sequence, Tuple, Type

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import get_logger
from rclpy.node import Node

RCLError = _rclpy.RCLError
STARTUP_ERROR_STATUS = 2
WARN_THROTTLE_S = 1.0
"""At most one warning per second per kind of input problem (a broken sender floods)."""


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (torch errors span several), for start-up failures."""
    return " ".join(str(exc).split()) or type(exc).__name__


def run_node(
    factory: Callable[[], Node],
    name: str,
    startup_errors: Tuple[Type[BaseException], ...] = (ValueError, OSError),
    args: Optional[Sequence[str]] = None,
) -> None:
    """Create the node with ``factory`` and spin it until Ctrl-C or an external shutdown."""
    rclpy.init(args=args)
    node: Optional[Node] = None
    try:
        try:
            node = factory()
        except startup_errors as exc:
            get_logger(name).fatal(f"cannot start: {one_line(exc)}")
            raise SystemExit(STARTUP_ERROR_STATUS) from None
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # a SIGTERM / Ctrl-C shut the context down while a callback was publishing: a shutdown,
        # not a failure (the exit status must say the node stopped cleanly)
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


class EventLogger:
    """Logs a runtime's ``LogEvent`` s (level, kind, text) on a node's logger, each kind of warning at
    most once per ``throttle_s`` of the caller's clock; errors and infos always."""

    def __init__(self, logger: Any, throttle_s: float = WARN_THROTTLE_S) -> None:
        self.logger = logger
        self.throttle_s = throttle_s
        self._last: Dict[str, float] = {}

    def log(self, events: Iterable[Any], now_s: float) -> None:
        for event in events:
            if event.level == "warning":
                if now_s - self._last.get(event.kind, -self.throttle_s) < self.throttle_s:
                    continue
                self._last[event.kind] = now_s
            # One call site per severity: rclpy ties a log call's severity to its source line.
            if event.level == "error":
                self.logger.error(event.text)
            elif event.level == "warning":
                self.logger.warning(event.text)
            else:
                self.logger.info(event.text)
