"""Shared by the DDS tests that run node processes: spin a test-side executor until a condition holds,
failing at once (with the node's log) when a node process exits, or with every log on a timeout."""
from __future__ import annotations

import time
from typing import Any, Callable, Iterable, Sequence

LOG_TAIL = 3000  # characters of a node's log shown in a failure


def append_unless_repeat(recorded: list, msg: Any) -> bool:
    """Append ``msg`` to ``recorded`` unless it has the stamp of the last one there (the lock-step
    bridge re-sends its first state until the first step, and the nodes answer it again); True
    when it was such a repeat. A test's lists then hold the flight's timeline, one per stamp."""
    if recorded and recorded[-1].header.stamp == msg.header.stamp:
        return True
    recorded.append(msg)
    return False


def spin_until(executor: Any, condition: Callable[[], bool], timeout_s: float, what: str,
               procs: Sequence[Any], may_exit: Iterable[str] = ()) -> None:
    """Spin ``executor`` until ``condition()``; ``procs`` are NodeProcesses that must stay up (except
    those named in ``may_exit``, e.g. a bridge that finishes its flight)."""
    allowed = set(may_exit)
    deadline = time.monotonic() + timeout_s
    while not condition():
        for p in procs:
            if not p.running and p.name not in allowed:
                raise AssertionError(f"{p.name} exited ({p.returncode}) while waiting for {what}:\n"
                                     f"{p.read_log()[-LOG_TAIL:]}")
        if time.monotonic() > deadline:
            logs = "\n".join(f"--- {p.name}\n{p.read_log()[-LOG_TAIL // 2:]}" for p in procs)
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}\n{logs}")
        executor.spin_once(timeout_sec=0.05)


class WatcherNode:
    """A test-side rclpy node with its own executor (subclasses add their subscriptions)."""

    def __init__(self, context: Any, name: str) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.context = context
        self.node = Node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin_until(self, condition: Callable[[], bool], timeout_s: float, what: str, procs: Sequence[Any],
                   may_exit: Iterable[str] = ()) -> None:
        spin_until(self.executor, condition, timeout_s, what, procs, may_exit)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
