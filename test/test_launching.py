"""launching: executables found as `ros2 run` finds them; node processes started and stopped."""
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from ament_index_python.packages import get_package_prefix

from wm_monitor.tools.launching import LaunchError, NodeProcess, find_executable, list_executables, start_node

PRINT_ARGV = "import sys, os; print(sys.argv[1:]); print('DOMAIN', os.environ['ROS_DOMAIN_ID'])"
IGNORE_SIGINT = ("import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                 "print('ready', flush=True); time.sleep(60)")


def test_finds_executables_like_ros2_run(built_workspace):
    path = find_executable("sim_bridge")
    assert path == Path(get_package_prefix("wm_monitor")) / "lib" / "wm_monitor" / "sim_bridge"
    assert path.resolve().is_relative_to(built_workspace.resolve())
    assert "sim_bridge" in list_executables()


def test_unknown_executable_lists_what_exists(built_workspace):
    with pytest.raises(LaunchError, match=r"no executable 'no_such_node'.*sim_bridge"):
        find_executable("no_such_node")


def test_unbuilt_package_says_how_to_fix(monkeypatch, tmp_path):
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    with pytest.raises(LaunchError, match=r"'wm_monitor' is not in the ament index.*make build"):
        find_executable("sim_bridge")


def test_command_line_carries_params_files_overrides_and_remaps(tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text("sim_bridge:\n  ros__parameters:\n    seed: 1\n")
    proc = NodeProcess([sys.executable, "-c", PRINT_ARGV], params_files=[params],
                       parameters={"seed": 3, "lock_step": False}, remappings={"odom": "/x/odom"},
                       env={"ROS_DOMAIN_ID": "42"})
    argv = proc.argv[3:]
    assert argv[:3] == ["--ros-args", "--params-file", str(params)]
    assert argv[3] == "--params-file" and argv[5:] == ["-r", "odom:=/x/odom"]
    assert yaml.safe_load(Path(argv[4]).read_text()) == {"/**": {"ros__parameters": {"seed": 3, "lock_step": False}}}
    with proc:
        proc.wait_for_log("DOMAIN 42", timeout_s=10)
        # Let it exit on its own: leaving the block while it is still exiting would SIGINT it.
        assert proc.wait(timeout_s=10) == 0


def test_missing_params_file_is_an_error(tmp_path):
    with pytest.raises(LaunchError, match="does not exist"):
        NodeProcess([sys.executable], params_files=[tmp_path / "nope.yaml"])


def test_stop_kills_a_process_that_ignores_sigint():
    proc = NodeProcess([sys.executable, "-c", IGNORE_SIGINT]).start()
    proc.wait_for_log("ready", timeout_s=10)
    assert proc.stop(sigint_timeout_s=0.5) == -9


def test_node_stops_cleanly_on_sigint(ros_env):
    with start_node("sim_bridge", env=ros_env, parameters={"require_monitor": False}) as proc:
        proc.wait_for_log("lock-step sim at 30 Hz", timeout_s=20)
    assert proc.returncode == 0, proc.read_log()


@pytest.mark.parametrize("name,value,message", [
    ("timeout_fallback", "land", "parameter timeout_fallback: must be one of hover, hold_last"),
    ("seed", -1, "parameter seed: must be a non-negative integer"),
    ("covariance.pose", [1.0], "parameter covariance.pose needs 6 values"),
])
def test_bad_parameter_exits_naming_it(ros_env, name, value, message):
    proc = start_node("sim_bridge", env=ros_env, parameters={name: value})
    try:
        assert proc.wait(timeout_s=20) == 2
    finally:
        proc.stop()
    assert f"cannot start: {message}" in proc.read_log()


def test_shipped_params_file_matches_the_declared_defaults(built_workspace):
    """config/sim_bridge.yaml lists every bridge parameter once, with the code's defaults."""
    import dataclasses

    from sim_bridge.quadcopter import SimConfig
    from sim_bridge.stepping import BridgeConfig
    from wm_monitor.ros.conversions import StateCovariance

    def flat(d, prefix=""):
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
        return out

    path = find_executable("sim_bridge").parents[2] / "share" / "wm_monitor" / "config" / "sim_bridge.yaml"
    shipped = flat(yaml.safe_load(path.read_text())["sim_bridge"]["ros__parameters"])
    expected = {"odom_frame_id": "odom", "base_frame_id": "base_link"}
    for cls, prefix in ((SimConfig, ""), (BridgeConfig, ""), (StateCovariance, "covariance.")):
        for f in dataclasses.fields(cls):
            default = f.default
            expected[prefix + f.name] = list(default) if isinstance(default, tuple) else default
    assert sorted(shipped) == sorted(expected)
    for name, value in expected.items():
        assert shipped[name] == (pytest.approx(value) if isinstance(value, (float, list)) else value), name


def test_nodes_die_with_a_launcher_that_is_killed_outright(tmp_path):
    """A launcher SIGKILLed (no atexit) must not leave its nodes running on a domain it no longer
    holds: they get SIGTERM from the kernel (PR_SET_PDEATHSIG via setpriv)."""
    if not shutil.which("setpriv"):
        pytest.skip("no setpriv on this machine")
    pid_file = tmp_path / "child.pid"
    launcher = textwrap.dedent(f"""
        import sys, time
        from wm_monitor.tools.launching import NodeProcess
        proc = NodeProcess([sys.executable, "-c", "import time; time.sleep(60)"]).start()
        open({str(pid_file)!r}, "w").write(str(proc.pid))
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", launcher])
    deadline = time.monotonic() + 30.0
    while not (pid_file.is_file() and pid_file.read_text()) and time.monotonic() < deadline:
        time.sleep(0.05)
    child = int(pid_file.read_text())
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait(timeout=10)
    deadline = time.monotonic() + 10.0
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child), "the node outlived its launcher"


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"  # a zombie has exited (its parent, init, reaps it)


def test_a_node_whose_launcher_died_before_the_death_signal_was_armed_does_not_start():
    """The kernel only signals parent deaths after the prctl: a node whose parent is no longer the
    launcher when the death signal is armed must exit instead of running unwatched."""
    if not shutil.which("setpriv"):
        pytest.skip("no setpriv on this machine")
    from wm_monitor.tools.launching import _die_with_parent

    marker = "started"
    wrapped = _die_with_parent([sys.executable, "-c", f"print({marker!r})"])
    # Run through an intermediate shell: the parent is then not this (the launching) process.
    orphaned = subprocess.run(["sh", "-c", '"$@"', "sh", *wrapped], capture_output=True, text=True,
                              timeout=30)
    assert orphaned.returncode == 143 and marker not in orphaned.stdout
    direct = subprocess.run(wrapped, capture_output=True, text=True, timeout=30)
    assert direct.returncode == 0 and marker in direct.stdout
