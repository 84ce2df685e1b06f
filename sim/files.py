"""Files: atomic replacement (write under a temporary name in the same folder, then rename),
streamed hashing, and write probes of output folders.

A killed or failed write never leaves a half-written file in place of an older good one, and
never leaves its temporary behind when the writer fails with an exception.
"""

from __future__ import annotations

import os
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def nearest_existing(path: str | Path) -> Path:
    """`path` (made absolute) or its closest ancestor that exists: where creating `path` and
    its missing folders would first write."""
    path = Path(path).resolve()
    while not path.exists():
        path = path.parent
    return path


def probe_writable(folder: str | Path) -> None:
    """Create and remove a temporary file in `folder`; raises OSError when that fails. A real
    write, because `os.access` says yes to root even on a read-only mount."""
    with tempfile.TemporaryFile(dir=folder, prefix=".spiced-write-probe-"):
        pass


def hash_file(path: str | Path, digest):
    """Feed a file's bytes into a hashlib object, 1 MiB at a time; -> the same object."""
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest


@contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """A temporary path next to `path` to write to; it replaces `path` when the block ends
    without an exception and is removed otherwise. `suffix` keeps an extension that writers
    read the format from (matplotlib: ".png")."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
