"""The scenario store: a directory holding a Parquet dataset of scenarios and a JSON manifest.

Layout of a store directory:
    _manifest.json           format version, sources, counts, split fractions, per-split index
    <split>-<k>.parquet      one row per scenario, list columns, zstd, page CRCs; row groups of
                             `ROW_GROUP_SCENARIOS` scenarios, so a partial read touches only the
                             row groups it needs; a `split` column; every column's unit, meaning
                             and code labels in the file's metadata (`sim.data.store_schema`)

The manifest's name starts with an underscore so that Parquet dataset readers (pandas,
pyarrow.dataset, duckdb) skip it and read the folder as one table; stores written before that
(`manifest.json`) still open. polars refuses a folder holding any file that is not Parquet
(`scan_parquet(STORE)` fails on the manifest): give it the files, `scan_parquet(f"{STORE}/
*.parquet")`. Stores of format version 1 (no `split` column, no descriptions) still open and
keep their content digest.

Each scenario goes to a split by a stable hash of its id (`split_of`), so the same scene lands in
the same split in every store, whatever else the store holds. The manifest lists, per split, the
scenario ids in file order; reading the first N of a split opens only the first row groups.

Writes are atomic: everything is written into a hidden temporary directory beside the target,
which is renamed into place only when complete. A killed write leaves no store (only a hidden
`.<name>.tmp-*` directory that the next write cleans up).
"""

from __future__ import annotations

import bisect
import hashlib
import json
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sim.data.digest import content_digest
from sim.data.scenario import SPLITS, AgentType, RoadType, Scenario
from sim.data.store_places import MANIFEST, STORE_FORMAT, manifest_path, refuse_inside_store
from sim.data.store_schema import ARRAY_FIELDS as _ARRAY_FIELDS
from sim.data.store_schema import SCALAR_FIELDS as _SCALAR_FIELDS
from sim.data.store_schema import TRACK_FIELDS as _TRACK_FIELDS
from sim.data.store_schema import store_schema
from sim.errors import ScenarioError, StoreError

FORMAT_VERSION = 2
# Versions this code reads: 1 lacks the `split` column and the files' column descriptions.
READABLE_VERSIONS = (1, 2)
DEFAULT_FRACTIONS = (0.8, 0.1, 0.1)
ROW_GROUP_SCENARIOS = 16
FILE_SCENARIOS = 4096

# Scalar columns a store written before they existed may lack (read as derived defaults).
_OPTIONAL_SCALARS = ("sdc_source",)
SCHEMA = store_schema(FORMAT_VERSION)


def split_of(scenario_id: str, fractions: Sequence[float] = DEFAULT_FRACTIONS) -> str:
    """The split of a scenario id: a stable hash mapped to [0, 1) against cumulative fractions."""
    digest = hashlib.blake2b(scenario_id.encode(), digest_size=8).digest()
    u = int.from_bytes(digest, "little") / 2**64
    cumulative = np.cumsum(fractions)
    for name, edge in zip(SPLITS, cumulative, strict=True):
        if u < edge:
            return name
    return SPLITS[-1]


def _check_fractions(fractions: Sequence[float]) -> tuple[float, float, float]:
    if len(fractions) != 3 or any(f < 0 for f in fractions) or abs(sum(fractions) - 1) > 1e-9:
        raise StoreError(f"split fractions must be three non-negative numbers summing to 1, "
                         f"got {list(fractions)}")
    return tuple(float(f) for f in fractions)


# ----------------------------------------------------------------------------- counts


def scenario_counts(s: Scenario) -> dict[str, int]:
    """The per-scenario counts the manifest sums (the keys of `spiced data info`)."""
    return {
        "scenarios": 1,
        "scenario_steps": s.num_steps,
        "agents": s.num_agents,
        "vehicles": s.count_agents(AgentType.VEHICLE),
        "pedestrians": s.count_agents(AgentType.PEDESTRIAN),
        "cyclists": s.count_agents(AgentType.CYCLIST),
        "lanes": s.count_roads(RoadType.LANE),
        "road_lines": s.count_roads(RoadType.ROAD_LINE),
        "road_edges": s.count_roads(RoadType.ROAD_EDGE),
        "crosswalks": s.count_roads(RoadType.CROSSWALK),
        "stop_signs": s.count_roads(RoadType.STOP_SIGN),
        "speed_bumps": s.count_roads(RoadType.SPEED_BUMP),
        "driveways": s.count_roads(RoadType.DRIVEWAY),
        "traffic_light_lanes": int(s.tl_lane_id.shape[0]),
        "scenarios_with_sdc": int(s.sdc_index >= 0),
        "scenarios_with_logged_sdc": int(s.sdc_source == "logged"),
        "scenarios_with_stand_in_sdc": int(s.sdc_source == "stand-in"),
        "scenarios_with_traffic_lights": int(s.tl_lane_id.shape[0] > 0),
    }


# ----------------------------------------------------------------------------- writing


def _table(scenarios: list[Scenario], split: str) -> pa.Table:
    scalars = {
        "scenario_id": [s.scenario_id for s in scenarios],
        "source": [s.source for s in scenarios],
        "num_agents": [s.num_agents for s in scenarios],
        "num_steps": [s.num_steps for s in scenarios],
        "sdc_index": [int(s.sdc_index) for s in scenarios],
        "current_time_index": [int(s.current_time_index) for s in scenarios],
        "dt_s": [float(s.dt_s) for s in scenarios],
        "sdc_source": [s.sdc_source for s in scenarios],
    }
    columns = {k: pa.array(v, type=_SCALAR_FIELDS[k]) for k, v in scalars.items()}
    for name, dtype in {**_TRACK_FIELDS, **_ARRAY_FIELDS}.items():
        flats = [getattr(s, name).reshape(-1) for s in scenarios]
        offsets = np.zeros(len(flats) + 1, np.int32)
        offsets[1:] = np.cumsum([f.size for f in flats])
        values = np.concatenate(flats).astype(dtype, copy=False) if flats else np.zeros(0, dtype)
        columns[name] = pa.ListArray.from_arrays(pa.array(offsets), pa.array(values))
    columns["split"] = pa.array([split] * len(scenarios), pa.string())
    return pa.table(columns, schema=SCHEMA)


@dataclass
class _SplitWriter:
    """Buffers scenarios of one split and writes them in row groups, rolling files."""

    directory: Path
    split: str
    ids: list[str] = field(default_factory=list)
    files: list[dict] = field(default_factory=list)
    _buffer: list[Scenario] = field(default_factory=list)
    _writer: pq.ParquetWriter | None = None
    _in_file: int = 0

    def add(self, s: Scenario) -> None:
        self._buffer.append(s)
        self.ids.append(s.scenario_id)
        if len(self._buffer) == ROW_GROUP_SCENARIOS:
            self._flush()

    def _flush(self) -> None:
        if not self._buffer:
            return
        if self._writer is None:
            name = f"{self.split}-{len(self.files):05d}.parquet"
            # Page CRCs let `check_store` find flipped bytes that zstd's raw blocks pass on.
            self._writer = pq.ParquetWriter(self.directory / name, SCHEMA, compression="zstd",
                                            write_page_checksum=True)
            self.files.append({"file": name, "scenarios": 0})
        self._writer.write_table(_table(self._buffer, self.split),
                                row_group_size=len(self._buffer))
        self.files[-1]["scenarios"] += len(self._buffer)
        self._in_file += len(self._buffer)
        self._buffer = []
        if self._in_file >= FILE_SCENARIOS:
            self._close_file()

    def _close_file(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self._writer, self._in_file = None, 0

    def close(self) -> None:
        self._flush()
        self._close_file()


def write_store(
    scenarios: Iterable[Scenario],
    path: str | Path,
    *,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    overwrite: bool = False,
    metadata: dict | None = None,
) -> dict:
    """Write scenarios (validated, unique ids) to a new store at `path`; return its manifest.

    Streams: scenarios are consumed one by one and written in row groups, so an import of many
    files never holds them all in memory. Atomic: the store appears only when complete. Refuses an
    existing path unless `overwrite`, in which case the old store is replaced only after the new
    one is complete.
    """
    path = Path(path)
    fractions = _check_fractions(fractions)
    refuse_inside_store(path)
    if path.exists() and not overwrite:
        raise StoreError(f"{path} already exists (use --overwrite to replace it)")
    refuse_replacing_non_store(path)
    if not path.parent.exists():
        raise StoreError(f"parent directory {path.parent} does not exist")
    _remove_stale_temporaries(path)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        manifest = _write_into(scenarios, tmp, fractions, metadata or {})
        replace_directory(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def _write_into(scenarios: Iterable[Scenario], tmp: Path, fractions, metadata: dict) -> dict:
    writers = {name: _SplitWriter(tmp, name) for name in SPLITS}
    seen: set[str] = set()
    totals: dict[str, int] = {}
    sources: dict[str, dict[str, int]] = {}
    steps: set[int] = set()
    for s in scenarios:
        s.validate()
        if s.scenario_id in seen:
            raise ScenarioError(f"duplicate scenario id {s.scenario_id!r}")
        seen.add(s.scenario_id)
        writers[split_of(s.scenario_id, fractions)].add(s)
        counts = scenario_counts(s)
        steps.add(s.num_steps)
        _accumulate(totals, counts)
        _accumulate(sources.setdefault(s.source, {}), counts)
    for w in writers.values():
        w.close()
    if not seen:
        raise StoreError("no scenarios to write")
    manifest = {
        "format": STORE_FORMAT,
        "format_version": FORMAT_VERSION,
        "created_unix_s": time.time(),
        "split_fractions": dict(zip(SPLITS, fractions, strict=True)),
        "counts": totals,
        "steps_per_scenario": {"min": min(steps, default=0), "max": max(steps, default=0)},
        "sources": sources,
        "splits": {name: {"ids": w.ids, "files": w.files} for name, w in writers.items()},
        "metadata": metadata,
    }
    (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return manifest


def _accumulate(into: dict[str, int], counts: dict[str, int]) -> None:
    for k, v in counts.items():
        into[k] = into.get(k, 0) + v


def refuse_replacing_non_store(path: Path, flag: str = "") -> None:
    """--overwrite replaces a store, never anything else: an existing `path` must be a store
    directory (or an empty one), so a forgotten output argument cannot replace a source."""
    if not path.exists() and not path.is_symlink():
        return
    where = f"{flag} {path}" if flag else str(path)
    if not path.is_dir():
        raise StoreError(f"{where} is a file, not a scenario store; refusing to replace it "
                         f"(is it an input? the output store comes last)")
    if manifest_path(path) is None and any(path.iterdir()):
        raise StoreError(f"{where} is a directory that is not a scenario store (no "
                         f"{MANIFEST}); refusing to replace it")


def replace_directory(tmp: Path, path: Path) -> None:
    """Move a finished directory `tmp` to `path`, replacing any old one only once `tmp` is whole."""
    if not path.exists():
        os.rename(tmp, path)
        return
    old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
    os.rename(path, old)
    os.rename(tmp, path)
    shutil.rmtree(old, ignore_errors=True)


def _remove_stale_temporaries(path: Path) -> None:
    """Clean hidden temporaries of writes that were killed (their process no longer exists)."""
    for p in path.parent.glob(f".{path.name}.tmp-*"):
        pid = p.name.split(".tmp-")[-1].split("-")[0]
        if pid.isdigit() and not _process_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# ----------------------------------------------------------------------------- reading


class ScenarioStore:
    """A read-only handle on a store directory; opening reads only the manifest."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.manifest = _read_manifest(self.path)
        self._locations: dict[str, tuple[str, int]] | None = None
        self._group_starts: dict[str, list[int]] = {}

    @property
    def counts(self) -> dict[str, int]:
        return dict(self.manifest["counts"])

    def ids(self, split: str | None = None) -> list[str]:
        """Scenario ids of a split (or of all splits, train first) in file order."""
        if split is None:
            return [i for name in SPLITS for i in self.ids(name)]
        self._check_split(split)
        return list(self.manifest["splits"][split]["ids"])

    def __len__(self) -> int:
        return len(self.ids())

    def read_split(self, split: str, n: int | None = None) -> list[Scenario]:
        """The first `n` scenarios (all if None) of a split; reads only the row groups needed."""
        ids = self.ids(split)
        return self.read(ids if n is None else ids[: max(0, n)])

    def read(self, ids: Sequence[str]) -> list[Scenario]:
        """Scenarios by id, in the order given; reads only the row groups that hold them."""
        locations = self._locate()
        missing = [i for i in ids if i not in locations]
        if missing:
            raise StoreError(f"scenario {missing[0]!r} is not in store {self.path}")
        wanted: dict[tuple[str, int], list[int]] = {}
        for i in ids:
            file, row = locations[i]
            group, in_group = self._row_group_of(file, row)
            wanted.setdefault((file, group), []).append(in_group)
        by_id: dict[str, Scenario] = {}
        for file, groups in _group_by_file(wanted):
            table = self._read_row_groups(file, groups)
            for s in _scenarios_from_table(table):
                by_id[s.scenario_id] = s
        return [by_id[i] for i in ids]

    def iter_split(self, split: str, batch: int = 64) -> Iterator[Scenario]:
        """Every scenario of a split, `batch` at a time, without holding the rest in memory."""
        ids = self.ids(split)
        for start in range(0, len(ids), batch):
            yield from self.read(ids[start : start + batch])

    def scalar_column(self, split: str, name: str) -> np.ndarray:
        """One scalar column (e.g. `sdc_index`) of a split in id order, read without the rest."""
        self._check_split(split)
        parts = []
        for entry in self.manifest["splits"][split]["files"]:
            target = self.path / entry["file"]
            try:
                table = pq.read_table(target, columns=[name], page_checksum_verification=True)
                parts.append(table.column(name).to_numpy())
            except (OSError, KeyError, pa.ArrowException) as exc:
                raise StoreError(f"cannot read column {name!r} of {target}: "
                                 f"{_one_line(exc)}") from exc
        return np.concatenate(parts) if parts else np.zeros(0)

    def content_digest(self, on_progress: Callable[[int, int], None] | None = None) -> str:
        """SHA-256 of what the store means (`content_digest` has the rule); reads every row
        group once, a batch at a time. `on_progress(done, total)` counts scenarios."""
        return content_digest(self, on_progress)

    def _check_split(self, split: str) -> None:
        if split not in SPLITS:
            raise StoreError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")

    def _locate(self) -> dict[str, tuple[str, int]]:
        """id -> (file, row in the file), from the manifest alone."""
        if self._locations is None:
            loc = {}
            for name in SPLITS:
                ids = iter(self.manifest["splits"][name]["ids"])
                for entry in self.manifest["splits"][name]["files"]:
                    for k in range(entry["scenarios"]):
                        loc[next(ids)] = (entry["file"], k)
            self._locations = loc
        return self._locations

    def _row_group_of(self, file: str, row: int) -> tuple[int, int]:
        """(row group, row in it) of a file's row, from the file's own row-group sizes (a
        store rewritten with other row groups holds the same scenarios); footers are read once,
        only of the files a read needs."""
        if file not in self._group_starts:
            target = self.path / file
            try:
                meta = pq.ParquetFile(target).metadata
            except (OSError, pa.ArrowException) as exc:
                raise StoreError(f"cannot read {target}: {_one_line(exc)}") from exc
            sizes = [meta.row_group(g).num_rows for g in range(meta.num_row_groups)]
            self._group_starts[file] = np.cumsum([0, *sizes]).tolist()
        starts = self._group_starts[file]
        group = bisect.bisect_right(starts, row) - 1
        if group >= len(starts) - 1:
            raise StoreError(f"{self.path / file}: holds {starts[-1]} scenarios, fewer than the "
                             f"manifest lists")
        return group, row - starts[group]

    def _read_row_groups(self, file: str, groups: list[int]) -> pa.Table:
        target = self.path / file
        try:
            # Page CRCs on: a flipped byte that zstd's raw blocks pass on fails here, never
            # reaches a caller as a wrong number.
            handle = pq.ParquetFile(target, page_checksum_verification=True)
            return handle.read_row_groups(groups)
        except (OSError, pa.ArrowException) as exc:
            raise StoreError(f"cannot read {target} (damaged? `spiced data info --check` tells "
                             f"more): {_one_line(exc)}") from exc


def _group_by_file(wanted: dict[tuple[str, int], list[int]]) -> Iterator[tuple[str, list[int]]]:
    files: dict[str, list[int]] = {}
    for file, group in wanted:
        files.setdefault(file, []).append(group)
    yield from ((f, sorted(g)) for f, g in files.items())


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _read_manifest(path: Path) -> dict:
    if not path.exists():
        raise StoreError(f"{path} does not exist")
    if not path.is_dir():
        raise StoreError(f"{path} is not a scenario store (not a directory)")
    mpath = manifest_path(path)
    if mpath is None:
        raise StoreError(f"{path} is not a scenario store (no {MANIFEST})")
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StoreError(f"corrupted manifest {mpath}: {_one_line(exc)}") from exc
    _check_manifest(manifest, mpath)
    return manifest


def _check_manifest(manifest, mpath: Path) -> None:
    if not isinstance(manifest, dict) or manifest.get("format") != STORE_FORMAT:
        raise StoreError(f"corrupted manifest {mpath}: not a spiced scenario store manifest")
    version = manifest.get("format_version")
    if version not in READABLE_VERSIONS:
        raise StoreError(f"{mpath}: store format version {version!r} is not supported "
                         f"(this spiced reads versions "
                         f"{', '.join(map(str, READABLE_VERSIONS))})")
    try:
        for name in SPLITS:
            split = manifest["splits"][name]
            listed = sum(int(f["scenarios"]) for f in split["files"])
            if listed != len(split["ids"]) or not all(isinstance(i, str) for i in split["ids"]):
                raise ValueError(f"split {name} lists {len(split['ids'])} ids but files hold "
                                 f"{listed}")
        dict(manifest["counts"])
    except (KeyError, TypeError, ValueError) as exc:
        raise StoreError(f"corrupted manifest {mpath}: {_one_line(exc)}") from exc


def _scenarios_from_table(table: pa.Table) -> list[Scenario]:
    n = table.num_rows
    scalars = {k: table.column(k).to_pylist() for k in _SCALAR_FIELDS
               if k not in _OPTIONAL_SCALARS or k in table.column_names}
    # Stores from before the column: a flagged SDC is the source's own.
    stand_in = [v == "stand-in" for v in scalars.get("sdc_source", [None] * n)]
    flat: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, dtype in {**_TRACK_FIELDS, **_ARRAY_FIELDS}.items():
        col = table.column(name).combine_chunks()
        values = col.values.to_numpy(zero_copy_only=False).astype(dtype, copy=False)
        flat[name] = (col.offsets.to_numpy(), values)
    out = []
    for i in range(n):
        a, t = scalars["num_agents"][i], scalars["num_steps"][i]

        def get(name: str, flat=flat, i=i) -> np.ndarray:
            off, values = flat[name]
            return values[off[i] : off[i + 1]].copy()

        kwargs = {name: get(name).reshape(a, t) for name in _TRACK_FIELDS}
        kwargs.update({name: get(name) for name in _ARRAY_FIELDS})
        kwargs["goal"] = kwargs["goal"].reshape(a, 2)
        kwargs["road_points"] = kwargs["road_points"].reshape(-1, 3)
        kwargs["tl_stop_point"] = kwargs["tl_stop_point"].reshape(-1, 3)
        kwargs["tl_state"] = kwargs["tl_state"].reshape(kwargs["tl_lane_id"].shape[0], t)
        out.append(Scenario(
            scenario_id=scalars["scenario_id"][i], source=scalars["source"][i],
            sdc_index=scalars["sdc_index"][i], sdc_stand_in=stand_in[i],
            current_time_index=scalars["current_time_index"][i], dt_s=scalars["dt_s"][i],
            **kwargs,
        ))
    return out


def check_store(store: ScenarioStore,
                on_progress: Callable[[int, int], None] | None = None) -> dict:
    """Read every row group of every Parquet file the manifest lists (verifying page CRCs where
    the file carries them), decode its scenarios and check they are
    the ids the manifest lists there; -> {"files", "row_groups", "scenarios"}.
    The first damaged file raises StoreError naming it. `on_progress(done, total)` counts
    row groups."""
    entries = [(name, entry) for name in SPLITS
               for entry in store.manifest["splits"][name]["files"]]
    total = sum(-(-int(e["scenarios"]) // ROW_GROUP_SCENARIOS) for _, e in entries)
    done = scenarios = 0
    for split, entry in entries:
        target = store.path / entry["file"]
        listed = _listed_ids(store, split, entry)
        start = 0
        for group, table in _row_groups(target, entry):
            if "split" in table.column_names and set(table.column("split").to_pylist()) != {
                    split}:
                raise StoreError(f"{target}: row group {group}'s split column is not {split}")
            found = [s.scenario_id for s in _decoded(target, group, table)]
            if found != listed[start:start + len(found)]:
                raise StoreError(f"{target}: row group {group} holds other scenarios than the "
                                 f"manifest lists")
            start += len(found)
            done, scenarios = done + 1, scenarios + len(found)
            if on_progress is not None:
                on_progress(done, max(done, total))
    return {"files": len(entries), "row_groups": done, "scenarios": scenarios}


def _listed_ids(store: ScenarioStore, split: str, entry: dict) -> list[str]:
    start = 0
    for other in store.manifest["splits"][split]["files"]:
        if other is entry:
            break
        start += int(other["scenarios"])
    return store.manifest["splits"][split]["ids"][start:start + int(entry["scenarios"])]


def _row_groups(target: Path, entry: dict) -> Iterator[tuple[int, pa.Table]]:
    if not target.is_file():
        raise StoreError(f"{target} is missing (the manifest lists it)")
    try:
        handle = pq.ParquetFile(target, page_checksum_verification=True)
        groups = handle.num_row_groups
        if handle.metadata.num_rows != int(entry["scenarios"]):
            raise StoreError(f"{target}: holds {handle.metadata.num_rows} scenarios, the "
                             f"manifest lists {entry['scenarios']}")
        for group in range(groups):
            yield group, handle.read_row_group(group)
    except (OSError, pa.ArrowException) as exc:
        raise StoreError(f"{target} is damaged: {_one_line(exc)}") from exc


def _decoded(target: Path, group: int, table: pa.Table) -> list[Scenario]:
    try:
        return _scenarios_from_table(table)
    except (KeyError, ValueError, TypeError, ScenarioError, pa.ArrowException) as exc:
        raise StoreError(f"{target}: row group {group} does not decode: {_one_line(exc)}"
                         ) from exc


def store_info(store: ScenarioStore) -> dict:
    """Summary of a store from its manifest alone (no Parquet read): the `data info` payload."""
    counts = store.counts
    steps = store.manifest["steps_per_scenario"]
    info = {"path": str(store.path.resolve()), "format_version": store.manifest["format_version"]}
    info.update({"scenarios": counts["scenarios"], "steps": steps["max"],
                 "steps_min": steps["min"]})
    info.update({k: v for k, v in counts.items() if k not in ("scenarios", "scenario_steps")})
    info["splits"] = {name: len(store.manifest["splits"][name]["ids"]) for name in SPLITS}
    info["sources"] = {name: {"scenarios": c["scenarios"], "agents": c["agents"]}
                       for name, c in store.manifest["sources"].items()}
    info["metadata"] = store.manifest.get("metadata", {})
    return info
