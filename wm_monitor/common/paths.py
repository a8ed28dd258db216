"""Where the package's files are: the source tree, and the installed share/ folder (no rclpy)."""
from __future__ import annotations

import os
from pathlib import Path

PACKAGE = "wm_monitor"
REPO_ROOT = Path(__file__).resolve().parents[2]
"""The source tree (symlink-installed builds resolve here too)."""
SHIPPED_MODEL = "models/envelope_ai.pt"
COURSE_FILE = "config/course.yaml"


def repo_path(path: "str | os.PathLike[str]") -> Path:
    """A path from a config: absolute as given, else relative to the repository root."""
    p = Path(path)
    return p if p.is_absolute() else REPO_ROOT / p


def recorded_path(path: "str | os.PathLike[str]") -> str:
    """A path as a result file records it: relative to the repository root when inside it (a result
    written in a worktree or clone then names the file every checkout has), else absolute."""
    p = repo_path(path).resolve()
    try:
        return str(p.relative_to(REPO_ROOT.resolve()))
    except ValueError:
        return str(p)


def package_file(relative: str) -> Path:
    """``share/wm_monitor/<relative>`` of the installed package (ament index) when it exists
    there, else the source tree's copy (running from the repo without a build)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            installed = Path(get_package_share_directory(PACKAGE)) / relative
        except (PackageNotFoundError, EnvironmentError):  # not built / AMENT_PREFIX_PATH unset
            installed = None
    except ImportError:
        installed = None
    if installed is not None and installed.is_file():
        return installed
    return REPO_ROOT / relative


def default_model_path() -> Path:
    """The shipped checkpoint (``SHIPPED_MODEL``), installed or in the repo."""
    return package_file(SHIPPED_MODEL)


def resolve_model_path(model_path: str) -> Path:
    """Parameter ``model_path`` -> file; empty means the shipped model."""
    return Path(model_path).expanduser() if model_path else default_model_path()
