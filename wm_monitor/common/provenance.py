"""Where a result came from: the commit of the source tree and the digest of an input file (one
helper each for every tool)."""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path
from typing import Any, Dict, Sequence

from wm_monitor.common.paths import REPO_ROOT

GIT_TIMEOUT_S = 10.0
DIRTY_SUFFIX = "-dirty"
"""Appended to the commit when tracked files differ from it: a result made then is not a committed one."""


def git_commit(paths: Sequence[str] = ()) -> str:
    """HEAD of the repository, + '-dirty' when tracked files (under ``paths``, default all)
    differ from it; 'unknown' outside a git checkout."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True,
                              timeout=GIT_TIMEOUT_S, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", *paths],
                               cwd=REPO_ROOT, capture_output=True, text=True, timeout=GIT_TIMEOUT_S,
                               check=True).stdout.strip()
        return head + (DIRTY_SUFFIX if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def file_sha256(path: "str | os.PathLike[str]") -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_result(path: "str | os.PathLike[str]", result: Dict[str, Any], command: Sequence[str]) -> None:
    """Write a benchmark's ``result`` as JSON to ``path``, stamped with the code's commit and the
    ``command`` that made it (program and arguments), and say so."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    stamped = {**result, "git_commit": git_commit(), "command": " ".join(command)}
    out.write_text(json.dumps(stamped, indent=2), encoding="utf-8")
    print(f"wrote {out}")
