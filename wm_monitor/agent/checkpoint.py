"""One-file agent checkpoints: weights, config, layouts, normalisation, schema, provenance.

The file is a dict of tensors and primitive types only, so ``torch.load(weights_only=True)`` reads
it; it is written atomically (temp file in the same folder + ``os.replace``). Loading validates
everything and raises :class:`CheckpointError` naming what is wrong.

Top-level keys (schema version 1):
    format           "wm_monitor.agent"
    schema_version   1
    model_config     ModelConfig.to_dict()
    obs_dim, act_dim int
    layout           ObservationLayout.to_dict()
    action_scaling   ActionScaling.to_dict()
    normalisation    {"observation": "standardise_symlog", "obs_mean", "obs_std" (tensors, also in
                      weights.world_model), "reward": "symlog_twohot", "return": {low, high, ...}}
    weights          {"world_model": state_dict, "actor": state_dict, "critic": state_dict}
    provenance       {"git_commit", "env_steps", "updates", "seed", "wall_time_s", "machine",
                      "created_utc", "metrics": {...}, ...}
"""
from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Mapping

import torch

FORMAT = "wm_monitor.agent"
SCHEMA_VERSION = 1
REQUIRED_KEYS = ("format", "schema_version", "model_config", "obs_dim", "act_dim", "layout",
                 "action_scaling", "normalisation", "weights", "provenance")
WEIGHT_GROUPS = ("world_model", "actor", "critic")


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message names the file and the problem."""


def model_id(provenance: Mapping[str, Any]) -> str:
    """The identity of a training run, ``<created_utc>@<git_commit>`` from a checkpoint's
    provenance ("" when it records neither): what a calibration records as the model it was made
    for, and what the world model node announces (``world_model/model``)."""
    created, commit = provenance.get("created_utc"), provenance.get("git_commit")
    if not created and not commit:
        return ""
    return f"{created or '?'}@{commit or '?'}"


def save_checkpoint(payload: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Write ``payload`` to ``path`` atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a model file is meant to be shared
    try:
        with os.fdopen(fd, "wb") as stream:
            torch.save(dict(payload), stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_checkpoint(path: str | os.PathLike) -> dict:
    """Load a file with ``weights_only=True`` and check its envelope (format, schema, keys).

    Shapes and layout are checked by :func:`wm_monitor.agent.agent.load_agent`, which knows the
    networks the config describes.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such file")
    if not path.is_file():
        raise CheckpointError(f"{path}: not a file")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: empty file (truncated checkpoint)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (zipfile.BadZipFile, EOFError, RuntimeError) as exc:
        if zipfile.is_zipfile(path) or "zip" in str(exc).lower() or isinstance(exc, EOFError):
            raise CheckpointError(f"{path}: truncated or corrupt file ({exc})") from None
        raise CheckpointError(f"{path}: not a wm_monitor checkpoint (cannot be read by torch.load: "
                              f"{exc})") from None
    except Exception as exc:  # unpickling errors: not a torch file, or unsafe (non-weights) content
        raise CheckpointError(f"{path}: not a wm_monitor checkpoint (torch.load(weights_only=True) "
                              f"failed: {type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f"{path}: not a wm_monitor checkpoint (format {found!r}, "
                              f"expected {FORMAT!r})")
    if data.get("schema_version") != SCHEMA_VERSION:
        raise CheckpointError(f"{path}: schema version mismatch: file has "
                              f"{data.get('schema_version')!r}, this code reads {SCHEMA_VERSION}")
    missing = [key for key in REQUIRED_KEYS if key not in data]
    if missing:
        raise CheckpointError(f"{path}: missing key(s) {missing}")
    weights = data["weights"]
    if not isinstance(weights, dict):
        raise CheckpointError(f"{path}: 'weights' must be a dict, got {type(weights).__name__}")
    missing = [f"weights.{group}" for group in WEIGHT_GROUPS if group not in weights]
    if missing:
        raise CheckpointError(f"{path}: missing key(s) {missing}")
    return data


def check_state_dict(path: Path, group: str, expected: Mapping[str, torch.Tensor],
                     found: Mapping[str, Any]) -> None:
    """Every expected tensor present with the shape the config implies; no extra ones."""
    missing = [key for key in expected if key not in found]
    if missing:
        raise CheckpointError(f"{path}: missing key(s) in weights.{group}: {missing[:5]}"
                              + (f" (+{len(missing) - 5} more)" if len(missing) > 5 else ""))
    extra = [key for key in found if key not in expected]
    if extra:
        raise CheckpointError(f"{path}: unexpected key(s) in weights.{group}: {extra[:5]} "
                              "(checkpoint from a different network definition?)")
    for key, ref in expected.items():
        value = found[key]
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f"{path}: weights.{group}.{key} is {type(value).__name__}, "
                                  "not a tensor")
        if tuple(value.shape) != tuple(ref.shape):
            raise CheckpointError(
                f"{path}: shape mismatch against the config at weights.{group}.{key}: file has "
                f"{tuple(value.shape)}, model_config implies {tuple(ref.shape)}")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise CheckpointError(f"{path}: weights.{group}.{key} has non-finite values")
