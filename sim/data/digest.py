"""The content digest of a scenario store: a SHA-256 of what its scenarios mean, not of its bytes.

What the digest covers, in a canonical order:
- the store's content version (`CONTENT_VERSION` of its format version: format 2 only adds the
  derived `split` column and the files' column descriptions, so a store keeps its digest when
  written again in format 2);
- per split (train, val, test, in that order) the number of scenarios and, for every column the
  files hold (sorted by name, whatever the schema: a column added later is covered without a
  change here), its logical type and its values row after row in the split's stored order
  (the order "the first N scenarios of a split" follows, so it is part of the meaning). A list
  column contributes each row's length (the shape, with the scalar columns `num_agents` and
  `num_steps`) and its values; a string column each value's length and its UTF-8 bytes;
  numbers and booleans their little-endian values; nulls, if any, their positions.

What it never covers: file bytes, file names, compression, page checksums, row-group or file
layout, the Arrow list-item name, column order in the schema, the files' key-value and field
metadata, the derived columns (`DERIVED_FIELDS`: the `split` column repeats the split, which
the per-split streams cover already), the manifest (its file name,
creation time, sources, counts, importer paths or other metadata). The manifest is read only to
find the files of each split and to check that they hold the scenario ids it lists.

Each (column, level, part) is its own hash stream, fed batch after batch, so the result does
not depend on where batches or row groups begin; the streams' digests are then combined in one
canonical JSON document. Memory stays at one batch of `DIGEST_BATCH_ROWS` scenarios.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from sim.data.scenario import SPLITS
from sim.data.store_schema import DERIVED_FIELDS
from sim.errors import StoreError

if TYPE_CHECKING:
    from sim.data.store import ScenarioStore

DIGEST_FORMAT = "spiced-content-digest/1"
# Store format version -> the version of what its scenarios mean (what the digest covers).
CONTENT_VERSION = {1: 1, 2: 1}
DIGEST_BATCH_ROWS = 64


def content_digest(store: ScenarioStore,
                   on_progress: Callable[[int, int], None] | None = None) -> str:
    """The store's content digest (hex SHA-256); a damaged or inconsistent file -> StoreError."""
    total = sum(len(store.manifest["splits"][name]["ids"]) for name in SPLITS)
    done = 0
    splits = {}
    for name in SPLITS:
        streams = _SplitStreams()
        for target in _split_files(store, name):
            for batch in _batches(target):
                streams.add(batch, target)
                done += batch.num_rows
                if on_progress is not None:
                    on_progress(done, total)
        expected = store.manifest["splits"][name]["ids"]
        if streams.ids != expected:
            raise StoreError(f"{store.path}: the {name} split's files hold other scenarios than "
                             f"the manifest lists")
        splits[name] = streams.summary()
    version = store.manifest["format_version"]
    document = {"digest": DIGEST_FORMAT, "format_version": CONTENT_VERSION.get(version, version),
                "splits": splits}
    return hashlib.sha256(json.dumps(document, sort_keys=True).encode()).hexdigest()


def _split_files(store: ScenarioStore, split: str) -> list[Path]:
    return [store.path / entry["file"] for entry in store.manifest["splits"][split]["files"]]


def _batches(target: Path):
    try:
        # Page CRCs, where the file has them: a flipped byte fails here, never as another digest.
        # No pre-buffering: it reads ahead whole row groups (107 MB of Arrow memory at once on
        # a 2,000-scene store, 17 MB without).
        handle = pq.ParquetFile(target, page_checksum_verification=True, pre_buffer=False)
        yield from handle.iter_batches(batch_size=DIGEST_BATCH_ROWS)
    except (OSError, pa.ArrowException) as exc:
        raise StoreError(f"cannot read {target} (damaged? `spiced data info --check` tells "
                         f"more): {' '.join(str(exc).split())}") from exc


class _SplitStreams:
    """The hash streams of one split, fed a record batch at a time."""

    def __init__(self):
        self.types: dict[str, str] | None = None
        self.hashes: dict = {}  # stream name -> hashlib.sha256 object
        self.elements: dict[str, int] = {}
        self.ids: list[str] = []
        self.rows = 0

    def add(self, batch: pa.RecordBatch, target: Path) -> None:
        types = {f.name: canonical_type(f.type) for f in batch.schema
                 if f.name not in DERIVED_FIELDS}
        if self.types is None:
            self.types = types
        elif types != self.types:
            raise StoreError(f"{target} has other columns than the split's first file")
        if "scenario_id" in types:
            self.ids += batch.column("scenario_id").to_pylist()
        for name in sorted(types):
            self._feed(name, batch.column(name))
        self.rows += batch.num_rows

    def summary(self) -> dict:
        return {"scenarios": self.rows, "columns": self.types or {},
                "streams": {k: h.hexdigest() for k, h in sorted(self.hashes.items())}}

    def _update(self, stream: str, data) -> None:
        if stream not in self.hashes:
            self.hashes[stream] = hashlib.sha256()
        self.hashes[stream].update(data)

    def _feed(self, path: str, array: pa.Array) -> None:
        """Feed one array (a column, or the values of a list column) into its streams."""
        if pa.types.is_dictionary(array.type):
            array = array.dictionary_decode()
        seen = self.elements.get(path, 0)
        self.elements[path] = seen + len(array)
        if array.null_count:
            nulls = np.flatnonzero(~array.is_valid().to_numpy(zero_copy_only=False)) + seen
            self._update(f"{path}:nulls", nulls.astype("<i8").tobytes())
        kind = array.type
        if _is_list(kind):
            lengths = pc.list_value_length(array).fill_null(0)
            self._update(f"{path}:lengths", _little_endian(
                lengths.to_numpy(zero_copy_only=False), "<i8"))
            self._feed(f"{path}.item", array.flatten())
        elif _is_text(kind):
            values = [v for v in array.to_pylist() if v is not None]
            raw = [v.encode() if isinstance(v, str) else v for v in values]
            self._update(f"{path}:lengths", np.array([len(v) for v in raw], "<i8").tobytes())
            self._update(f"{path}:values", b"".join(raw))
        elif pa.types.is_boolean(kind) or pa.types.is_integer(kind) or pa.types.is_floating(kind):
            values = array.fill_null(False if pa.types.is_boolean(kind) else 0)
            numbers = values.to_numpy(zero_copy_only=False)
            self._update(f"{path}:values", _little_endian(numbers, numbers.dtype.newbyteorder("<")))
        else:  # any other type: its Python values as canonical JSON, one line per element
            text = "".join(json.dumps(v, sort_keys=True, default=str) + "\n"
                           for v in array.to_pylist())
            self._update(f"{path}:values", text.encode())


def canonical_type(kind: pa.DataType) -> str:
    """A column's logical type, the same however it was written: list, large_list and
    fixed-size lists are `list<...>` (item names dropped), string and large_string `string`,
    binary kinds `binary`, a dictionary its value type."""
    if pa.types.is_dictionary(kind):
        return canonical_type(kind.value_type)
    if _is_list(kind):
        return f"list<{canonical_type(kind.value_type)}>"
    if pa.types.is_string(kind) or pa.types.is_large_string(kind):
        return "string"
    if _is_text(kind):
        return "binary"
    return str(kind)


def _is_list(kind: pa.DataType) -> bool:
    return (pa.types.is_list(kind) or pa.types.is_large_list(kind)
            or pa.types.is_fixed_size_list(kind))


def _is_text(kind: pa.DataType) -> bool:
    return (pa.types.is_string(kind) or pa.types.is_large_string(kind)
            or pa.types.is_binary(kind) or pa.types.is_large_binary(kind))


def _little_endian(values: np.ndarray, dtype) -> memoryview:
    return memoryview(np.ascontiguousarray(values, dtype=dtype)).cast("B")
