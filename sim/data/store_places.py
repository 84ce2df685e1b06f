"""Where a scenario store is, and where an output may go: the store's manifest names, the
stores that hold a path, and the overlap rule every command applies to its outputs.

Light on purpose (no pyarrow), so the CLI applies the rule before it loads anything heavy.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from sim.files import refuse_overlap

MANIFEST = "_manifest.json"
OLD_MANIFEST = "manifest.json"
STORE_FORMAT = "spiced-scenario-store"


def manifest_path(path: Path) -> Path | None:
    """The manifest file of a store directory (the old name `manifest.json` too), or None."""
    for name in (MANIFEST, OLD_MANIFEST):
        if (path / name).is_file():
            return path / name
    return None


def is_store(path: Path) -> bool:
    """Whether `path` is a store directory: its manifest says so (a stray `manifest.json` of
    another tool in a folder does not make it one)."""
    mpath = manifest_path(path) if path.is_dir() else None
    try:
        return mpath is not None and json.loads(mpath.read_text()).get("format") == STORE_FORMAT
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return False


def enclosing_stores(path: str | Path) -> list[Path]:
    """The scenario stores that hold `path` (its existing ancestors that are stores): a file
    written there would be read as part of that store by a Parquet reader of the folder."""
    return [p for p in Path(path).resolve().parents if is_store(p)]


def refuse_inside_store(path: str | Path, flag: str = "OUT") -> None:
    """No output goes inside a scenario store (see `enclosing_stores`)."""
    refuse_overlap(path, enclosing_stores(path), flag, role="scenario store")


def refuse_overlapping_output(path: str | Path, inputs: Iterable[str | Path],
                              flag: str) -> None:
    """The overlap rule every command applies to each output before any work: not an input,
    not inside one nor holding one, and not inside any scenario store."""
    refuse_overlap(path, inputs, flag)
    refuse_inside_store(path, flag)
