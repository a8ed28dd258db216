"""Find the executables of a built ament package and run nodes as processes (no rclpy).

``find_executable`` resolves a name exactly as ``ros2 run <package> <name>`` does: the package
prefix from the ament index (``ament_index_python.get_package_prefix``, i.e. AMENT_PREFIX_PATH),
then ``<prefix>/lib/<package>/<name>``, which must be an executable file.

``NodeProcess`` starts one node as its own process with ROS arguments (parameter files, parameter
overrides, remappings), an environment (e.g. ROS_DOMAIN_ID) and its output in a log file, and stops
it like a terminal would: SIGINT (rclpy shuts down cleanly), then SIGKILL if it does not exit.
"""
from __future__ import annotations

import atexit
import contextlib
import fcntl
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
import weakref
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_prefix

PACKAGE = "wm_monitor"
SIGINT_TIMEOUT_S = 10.0
"""How long ``stop`` waits after SIGINT before it kills: rclpy nodes shut down well within it."""
KILL_TIMEOUT_S = 5.0
LOG_POLL_S = 0.05

PathLike = Union[str, Path]
DOMAIN_IDS = range(1, 101)
"""ROS_DOMAIN_IDs handed out by ``reserve_domain_id``: 0 is everyone's default, ids above ~230
overflow the DDS port range."""
DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "wm_monitor_ros_domains"
# util-linux's setpriv sets PR_SET_PDEATHSIG and execs the node (kept across exec): SIGTERM when the
# launching process dies. Without setpriv (not Linux) nodes still stop at the parent's normal exit.
_SETPRIV = shutil.which("setpriv")
# A parent that dies before setpriv's prctl sends no signal (the kernel only signals deaths after
# it), so a shell, started after the prctl, checks that its parent is still the launcher and
# exits otherwise, then execs the node in its place (same pid).
_PARENT_CHECK = '[ "$PPID" = "$0" ] || exit 143; exec "$@"'


def _die_with_parent(argv: Sequence[str]) -> List[str]:
    """``argv`` wrapped so the node gets SIGTERM when this process dies, however it dies."""
    if not _SETPRIV:
        return list(argv)
    return [_SETPRIV, "--pdeathsig", "TERM", "--", "sh", "-c", _PARENT_CHECK, str(os.getpid()),
            *argv]


class LaunchError(RuntimeError):
    """An executable cannot be found or a node process cannot be started or stopped."""


@contextlib.contextmanager
def reserve_domain_id(seed: int = 0):
    """Hold a ROS_DOMAIN_ID in ``DOMAIN_IDS`` that no other holder on this machine (a test, a demo)
    has at the same time (one flock'ed file per id), so concurrent flights never cross-talk.
    ``seed`` spreads concurrent callers over the range. Raises LaunchError when all are taken."""
    DOMAIN_LOCK_DIR.mkdir(exist_ok=True)
    n = len(DOMAIN_IDS)
    for offset in range(n):
        domain = DOMAIN_IDS[(seed + offset) % n]
        handle = open(DOMAIN_LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        try:
            yield domain
        finally:
            handle.close()  # releases the lock
        return
    raise LaunchError(f"all ROS domain ids {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1} are held")


def _not_built_hint(package: str) -> str:
    return (
        f"build and source it first: `make build && source activate.bash` "
        f"(AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '<unset>')!r})"
    )


def package_lib_dir(package: str = PACKAGE) -> Path:
    """``<prefix>/lib/<package>``, where ``ros2 run`` looks for the package's executables."""
    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, EnvironmentError):  # EnvironmentError: AMENT_PREFIX_PATH unset
        raise LaunchError(f"package {package!r} is not in the ament index; {_not_built_hint(package)}") from None
    return Path(prefix) / "lib" / package


def list_executables(package: str = PACKAGE) -> List[str]:
    """Names of the executables ``ros2 run`` would offer for ``package``, sorted."""
    lib = package_lib_dir(package)
    if not lib.is_dir():
        return []
    return sorted(p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK))


def find_executable(name: str, package: str = PACKAGE) -> Path:
    """Path of executable ``name`` of ``package``, as ``ros2 run package name`` finds it.

    Raises:
        LaunchError naming the package and the executables it does have.
    """
    if not name or os.sep in name:
        raise LaunchError(f"executable name must be a plain file name, got {name!r}")
    path = package_lib_dir(package) / name
    if not (path.is_file() and os.access(path, os.X_OK)):
        available = list_executables(package)
        raise LaunchError(
            f"package {package!r} has no executable {name!r} in {path.parent}; "
            f"it has {available or 'none'} (a new entry point needs `make build`)"
        )
    return path


def format_params_file(parameters: Mapping[str, Any], node_name: str = "/**") -> str:
    """ROS parameter-file YAML setting ``parameters`` on ``node_name`` (default: every node)."""
    for key in parameters:
        if not isinstance(key, str) or not key:
            raise ValueError(f"parameter names must be non-empty strings, got {key!r}")
    return yaml.safe_dump({node_name: {"ros__parameters": dict(parameters)}}, default_flow_style=False)


def ros_arguments(
    params_files: Sequence[PathLike] = (),
    remappings: Optional[Mapping[str, str]] = None,
    log_level: Optional[str] = None,
) -> List[str]:
    """``--ros-args`` part of a node command line (empty when there is nothing to pass)."""
    args: List[str] = []
    for path in params_files:
        args += ["--params-file", str(path)]
    for src, dst in (remappings or {}).items():
        args += ["-r", f"{src}:={dst}"]
    if log_level:
        args += ["--log-level", log_level]
    return ["--ros-args"] + args if args else []


_LIVE: "weakref.WeakSet[NodeProcess]" = weakref.WeakSet()


@atexit.register
def _stop_leftovers() -> None:
    # A test or tool that forgot to stop its nodes must not leave them running.
    for proc in list(_LIVE):
        proc.stop()


class NodeProcess:
    """One node (or any command) as a child process with its output in a log file.

    Args:
        command: the executable path (see ``find_executable``) or a full argv list.
        params_files: ROS parameter files, in order (later ones override earlier).
        parameters: parameter overrides, written to a params file applied after ``params_files``.
        remappings: topic/node remappings ``{"from": "to"}``.
        env: variables set on top of this process's environment (e.g. ``ROS_DOMAIN_ID``).
        log_path: where stdout+stderr go; a temporary file when None.
        log_level: ROS log level of the node (e.g. ``"debug"``).
    """

    def __init__(
        self,
        command: Union[PathLike, Sequence[PathLike]],
        *,
        params_files: Sequence[PathLike] = (),
        parameters: Optional[Mapping[str, Any]] = None,
        remappings: Optional[Mapping[str, str]] = None,
        env: Optional[Mapping[str, str]] = None,
        log_path: Optional[PathLike] = None,
        log_level: Optional[str] = None,
    ) -> None:
        argv = [str(command)] if isinstance(command, (str, Path)) else [str(c) for c in command]
        if not argv or not argv[0]:
            raise LaunchError("NodeProcess needs a command")
        self._workdir = tempfile.TemporaryDirectory(prefix="wm_monitor_node_")
        files = [str(p) for p in params_files]
        for path in files:
            if not Path(path).is_file():
                raise LaunchError(f"params file {path!r} does not exist")
        if parameters:
            override = Path(self._workdir.name) / "overrides.yaml"
            override.write_text(format_params_file(parameters), encoding="utf-8")
            files.append(str(override))
        self.argv: List[str] = argv + ros_arguments(files, remappings, log_level)
        self.env: Dict[str, str] = dict(os.environ)
        self.env.update({str(k): str(v) for k, v in (env or {}).items()})
        # Unbuffered, uncoloured output: the log is read while the node runs.
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.log_path = Path(log_path) if log_path else Path(self._workdir.name) / "output.log"
        self._proc: Optional[subprocess.Popen] = None
        self._log_file = None

    @property
    def name(self) -> str:
        return Path(self.argv[0]).name

    @property
    def pid(self) -> Optional[int]:
        return self._proc.pid if self._proc else None

    @property
    def returncode(self) -> Optional[int]:
        """Exit status once it has exited (negative: killed by that signal), else None."""
        return self._proc.poll() if self._proc else None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> "NodeProcess":
        """Start the process (once)."""
        if self._proc is not None:
            raise LaunchError(f"{self.name} was already started")
        self._log_file = open(self.log_path, "wb")
        try:
            # Own session: a Ctrl-C in the terminal reaches the parent only, which then stops its
            # nodes in order instead of all of them racing their own shutdown. And a death signal:
            # a parent killed outright (SIGKILL: atexit never runs) must not leave its nodes flying
            # on a ROS domain id it no longer holds, where the next flight would cross-talk with them.
            self._proc = subprocess.Popen(
                _die_with_parent(self.argv), env=self.env, stdout=self._log_file,
                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True,
            )
        except OSError as exc:
            self._log_file.close()
            raise LaunchError(f"cannot start {self.argv[0]}: {exc}") from None
        _LIVE.add(self)
        return self

    def stop(self, sigint_timeout_s: float = SIGINT_TIMEOUT_S) -> Optional[int]:
        """SIGINT, wait up to ``sigint_timeout_s``, then SIGKILL; returns the exit status."""
        if self._proc is None:
            return None
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGINT)
            try:
                self._proc.wait(timeout=sigint_timeout_s)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                try:
                    self._proc.wait(timeout=KILL_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    raise LaunchError(f"{self.name} (pid {self._proc.pid}) survived SIGKILL") from None
        if self._log_file and not self._log_file.closed:
            self._log_file.close()
        _LIVE.discard(self)
        return self._proc.returncode

    def wait(self, timeout_s: float) -> int:
        """Wait for the process to exit on its own; LaunchError with the log tail if it does not."""
        if self._proc is None:
            raise LaunchError(f"{self.name} was never started")
        try:
            return self._proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise LaunchError(f"{self.name} still running after {timeout_s} s:\n{self.read_log()[-4000:]}") from None

    def read_log(self) -> str:
        """Everything the process has written so far."""
        if not self.log_path.exists():
            return ""
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def wait_for_log(self, pattern: str, timeout_s: float) -> re.Match:
        """Wait until the log matches regex ``pattern``; LaunchError with the log tail otherwise."""
        deadline = time.monotonic() + timeout_s
        regex = re.compile(pattern)
        while True:
            match = regex.search(self.read_log())
            if match:
                return match
            if not self.running:
                raise LaunchError(f"{self.name} exited ({self.returncode}) before logging {pattern!r}:\n"
                                  f"{self.read_log()[-4000:]}")
            if time.monotonic() > deadline:
                raise LaunchError(f"{self.name} did not log {pattern!r} in {timeout_s} s:\n"
                                  f"{self.read_log()[-4000:]}")
            time.sleep(LOG_POLL_S)

    def __enter__(self) -> "NodeProcess":
        return self.start() if self._proc is None else self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f"NodeProcess({self.argv!r}, pid={self.pid}, returncode={self.returncode})"


def start_node(
    executable: str,
    package: str = PACKAGE,
    **kwargs: Any,
) -> NodeProcess:
    """``find_executable`` + ``NodeProcess(...).start()``; keyword arguments as ``NodeProcess``."""
    return NodeProcess(find_executable(executable, package), **kwargs).start()


__all__ = [
    "DOMAIN_IDS", "LaunchError", "NodeProcess", "PACKAGE", "find_executable", "format_params_file",
    "list_executables", "package_lib_dir", "reserve_domain_id", "ros_arguments", "start_node",
]
