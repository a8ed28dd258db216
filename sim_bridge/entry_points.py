"""Console-script entry points of the two sim processes (``sim_bridge``, ``sim_vehicle``).

In them PyFlyt's numba-decorated PID and motor code runs as plain Python (``NUMBA_DISABLE_JIT=1``
before PyFlyt is imported; an explicit ``NUMBA_DISABLE_JIT=0`` keeps the JIT): a node starts without
compiling it and the trajectories are the same (test_bridge_node.py; timings: docs/ARCHITECTURE.md,
"ROS interface"). It is set here, in the process's first module, and not in the node modules: numba
reads the variable again at later decorations, so a module that sets it on import switches the JIT
off half-way through any process that imports it (a test run: PyFlyt's PID jitclass, compiled,
then calls uncompiled functions and fails).
"""
from __future__ import annotations

import os
from typing import List, Optional


def _without_jit() -> None:
    os.environ.setdefault("NUMBA_DISABLE_JIT", "1")


def sim_bridge(args: Optional[list] = None) -> None:
    """Entry point ``sim_bridge``."""
    _without_jit()
    from sim_bridge.bridge_node import main

    main(args)


def sim_vehicle(argv: Optional[List[str]] = None) -> int:
    """Entry point ``sim_vehicle``."""
    _without_jit()
    from sim_bridge.mavlink_vehicle import main

    return main(argv)
