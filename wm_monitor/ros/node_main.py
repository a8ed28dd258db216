"""The one entry-point shape every node of the suite uses (the Jazzy idiom, once).

    rclpy.init(); try: spin except (KeyboardInterrupt, ExternalShutdownException): pass
    finally: destroy_node(); rclpy.try_shutdown()

plus start-up errors (a bad parameter, a missing or corrupt checkpoint, a bad fault schedule) as one
fatal log line naming the problem and exit status 2, instead of a traceback.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence, Tuple, Type

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node

STARTUP_ERROR_STATUS = 2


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
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
