"""Shared fixtures for tests that talk DDS: built workspace, ROS domain per test, rclpy context.

- ``built_workspace`` (session): runs ``make build`` once if the colcon install is missing or out of
  date, and, when the tests were not started from a sourced shell (plain ``pytest``), sources
  ``activate.bash`` (install/ on top of the venv underlay) exactly as the Makefile's ``test`` target does.
- ``ros_domain_id``: a ROS_DOMAIN_ID in 1..100 that no other test, here or in another pytest run on
  this machine, holds at the same time (an flock'ed file per id), so concurrent runs never cross-talk.
- ``ros_env``: environment for node processes (domain id, localhost-only discovery).
- ``rclpy_context``: an initialised rclpy ``Context`` on that domain, shut down after the test.
"""
from __future__ import annotations

import fcntl
import itertools
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Dict, Iterator

import pytest

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "install"
PACKAGE = "wm_monitor"
BUILD_LOCK = Path(tempfile.gettempdir()) / "wm_monitor_colcon_build.lock"
BUILD_TIMEOUT_S = 900

_counter = itertools.count()


def _package_found() -> bool:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        return Path(get_package_prefix(PACKAGE)).resolve() == (INSTALL / PACKAGE).resolve()
    except (PackageNotFoundError, EnvironmentError):  # EnvironmentError: AMENT_PREFIX_PATH unset
        return False


def _sourced_environment() -> Dict[str, str]:
    """The environment after the Makefile's ``RUN`` prefix, ``source activate.bash`` (venv underlay +
    install overlay + the package's executables on PATH)."""
    script = f'source "{REPO}/activate.bash" && env -0'
    out = subprocess.run(["bash", "-c", script], check=True, capture_output=True, cwd=REPO).stdout
    pairs = (item.split("=", 1) for item in out.decode().split("\0") if "=" in item)
    return {k: v for k, v in pairs}


@pytest.fixture(scope="session")
def built_workspace() -> Iterator[Path]:
    """The colcon install prefix of wm_monitor, built if needed and on the ament index."""
    with open(BUILD_LOCK, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one build at a time across concurrent pytest runs
        up_to_date = (INSTALL / PACKAGE).is_dir() and subprocess.run(
            ["make", "-q", "build"], cwd=REPO, capture_output=True
        ).returncode == 0
        if not up_to_date:
            result = subprocess.run(["make", "build"], cwd=REPO, capture_output=True, text=True,
                                    timeout=BUILD_TIMEOUT_S)
            if result.returncode != 0:
                pytest.fail(f"`make build` failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    patch = pytest.MonkeyPatch()
    if not _package_found():
        for key, value in _sourced_environment().items():
            if os.environ.get(key) != value:
                patch.setenv(key, value)
        assert _package_found(), "wm_monitor still not on the ament index after sourcing install/"
    yield INSTALL / PACKAGE
    patch.undo()


@pytest.fixture
def ros_domain_id() -> Iterator[int]:
    """A ROS_DOMAIN_ID (1..100) held exclusively by this test (and from any demo run meanwhile)."""
    from wm_monitor.tools.launching import LaunchError, reserve_domain_id

    try:
        with reserve_domain_id(os.getpid() * 7 + next(_counter)) as domain:
            yield domain
    except LaunchError as exc:
        pytest.fail(str(exc))


@pytest.fixture
def ros_env(ros_domain_id: int, built_workspace: Path, monkeypatch: pytest.MonkeyPatch) -> Dict[str, str]:
    """Variables for node processes; also applied to this process (for its rclpy context)."""
    env = {"ROS_DOMAIN_ID": str(ros_domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    return env


@pytest.fixture
def rclpy_context(ros_env: Dict[str, str], ros_domain_id: int):
    """An initialised rclpy Context on this test's domain (no signal handlers: pytest owns them)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        context.try_shutdown()
