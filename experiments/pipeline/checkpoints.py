"""Checkpoints: weights + resolved spec + observation layout + action grid + versions, atomic.

A checkpoint records what the network was trained against (the simulator's observation layout and
action grid, as plain dicts). Loading it against a simulator whose layout or grid differs fails
with a clear message instead of silently feeding a policy inputs it never saw.
"""

from __future__ import annotations

import io
import platform
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim.errors import SpicedError
from sim.files import atomic_path

FORMAT_VERSION = 1


class CheckpointError(SpicedError):
    """A checkpoint is missing, unreadable, or does not fit the simulator it is used with."""


class UnreadableCheckpointError(CheckpointError):
    """A checkpoint file that cannot be read at all (cut, corrupted, not a checkpoint)."""


@dataclass(frozen=True)
class Checkpoint:
    """What a checkpoint file holds (tensors stay on the CPU until the caller moves them)."""

    kind: str
    state_dict: dict
    spec: dict
    obs_layout: dict
    action_grid: dict
    versions: dict
    extra: dict


def package_versions() -> dict[str, str]:
    """Versions that matter for reproducing a run, plus the git revision when available."""
    import numpy
    import torch

    versions = {"python": platform.python_version(), "torch": str(torch.__version__),
                "numpy": numpy.__version__}
    try:
        import numba

        versions["numba"] = str(numba.__version__)
    except ImportError:
        pass
    versions["git_revision"] = git_revision()
    return versions


def git_revision() -> str:
    """The project's current commit (with `-dirty` when the tree has changes), or 'unknown'."""
    rev, dirty = git_state()
    return rev + ("-dirty" if dirty else "")


def git_state() -> tuple[str, bool]:
    """(the project's current commit or 'unknown', whether tracked files differ from it)."""
    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=5).stdout
        return rev, bool(dirty.strip())
    except (OSError, subprocess.SubprocessError):
        return "unknown", False


def save_checkpoint(path: str | Path, *, kind: str, state_dict: Mapping, spec: Mapping,
                    obs_layout: Mapping, action_grid: Mapping,
                    extra: Mapping[str, Any] | None = None) -> Path:
    """Write a checkpoint atomically (temporary file in the same folder, then rename)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format_version": FORMAT_VERSION, "kind": kind, "state_dict": dict(state_dict),
        "spec": dict(spec), "obs_layout": dict(obs_layout), "action_grid": dict(action_grid),
        "versions": package_versions(), "extra": dict(extra or {}),
    }
    # Serialised in memory first: torch's own file writer reports a full disk as a
    # RuntimeError naming no file; a plain write raises OSError(ENOSPC) naming `path`.
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getbuffer())
    return path


def load_checkpoint(path: str | Path, *, kind: str | None = None,
                    obs_layout: Mapping | None = None,
                    action_grid: Mapping | None = None) -> Checkpoint:
    """Read a checkpoint; check its kind, layout and grid against the caller's when given."""
    import torch

    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a directory, not a checkpoint file")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        raise UnreadableCheckpointError(f"cannot read checkpoint {path}: "
                                   f"{_unreadable_reason(path, exc)}") from exc
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        raise UnreadableCheckpointError(f"{path} is not a spiced checkpoint of format "
                                   f"{FORMAT_VERSION}")
    if kind is not None and payload["kind"] != kind:
        raise CheckpointError(f"{path} is a {payload['kind']!r} checkpoint, expected {kind!r}")
    _check_same(path, "observation layout", payload["obs_layout"], obs_layout)
    _check_same(path, "action grid", payload["action_grid"], action_grid)
    _check_finite(path, payload["state_dict"])
    return Checkpoint(kind=payload["kind"], state_dict=payload["state_dict"],
                      spec=payload["spec"], obs_layout=payload["obs_layout"],
                      action_grid=payload["action_grid"], versions=payload["versions"],
                      extra=payload["extra"])


ZIP_MAGIC = b"PK\x03\x04"  # torch.save writes a zip archive


def _unreadable_reason(path: Path, exc: Exception) -> str:
    """Why torch could not read a file, in words (torch's own advice to load with
    `weights_only=False`, i.e. to run any pickle the file holds, is not passed on)."""
    with open(path, "rb") as f:
        head = f.read(4)
    if head != ZIP_MAGIC:
        return "not a checkpoint (torch.save writes a zip archive; this file is not one)"
    if "weights only" in str(exc).lower() or type(exc).__name__ == "UnpicklingError":
        return "it holds objects other than tensors and plain values, which are not loaded"
    text = " ".join(str(exc).split())
    first = text.split(". ")[0] if text else type(exc).__name__
    return f"the file is damaged (cut or corrupted: {first})"


def _check_finite(path: Path, state_dict: Mapping) -> None:
    """Refuse weights that hold NaN or infinity (a diverged run): a policy or anchor built from
    them acts on NaN logits, and a KL toward such an anchor is NaN for the whole run."""
    import torch

    for name, value in state_dict.items():
        if (isinstance(value, torch.Tensor) and value.is_floating_point()
                and not bool(torch.isfinite(value).all())):
            raise CheckpointError(f"checkpoint {path}: its weights {name} hold NaN or infinite "
                                  f"values (the run that wrote it diverged); it cannot be used")


def _check_same(path: Path, what: str, stored: Mapping, expected: Mapping | None) -> None:
    if expected is None or dict(stored) == dict(expected):
        return
    keys = sorted(set(stored) | set(expected))
    diff = [k for k in keys if stored.get(k) != expected.get(k)]
    raise CheckpointError(f"{path}: its {what} differs from the simulator's "
                          f"(fields {', '.join(diff)}); it was trained on another {what}")
