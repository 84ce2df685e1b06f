"""Import real scenario files (WOMD TFRecords, GPUDrive / Nocturne JSON) into a scenario store.

Orchestration only; the formats live in `sim.data.womd` and `sim.data.gpudrive_json`:
- discovery: sources may be files, directories (searched recursively for `*.json`, `*.tfrecord`
  and WOMD shard names such as `training.tfrecord-00000-of-01000`) or glob patterns;
- format: `auto` picks by file name, then by content (JSON starts with `{`);
- problems: an unreadable / truncated / corrupted file, a message that does not parse, a JSON file
  that is not JSON or lacks required keys, a scenario that fails validation (NaN/inf in a valid
  state, no valid agent, ...), fewer steps than `min_steps`, a repeated scenario id: each is
  recorded once as a `Problem` naming the file (and scenario id where known) and the import goes
  on; with `strict` the first problem raises `ImportFailedError` and nothing is written;
- workers: conversion runs in worker processes (records are read and CRC-checked in the main
  process, converted in batches); results are consumed in input order, so the store does not
  depend on the worker count;
- stand-in ego: a scene whose source flags no SDC gets a stand-in ego by `sim.data.stand_in`'s
  rule (recorded as `sdc_source` stand-in);
- output: streamed into `sim.data.store.write_store`, which is atomic (a killed import leaves no
  store) and refuses an existing store unless `overwrite`.
"""

from __future__ import annotations

import glob
import multiprocessing
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

from sim.data import gpudrive_json, womd
from sim.data.scenario import STEPS_WOMD, Scenario
from sim.data.stand_in import with_stand_in_ego
from sim.data.store import write_store
from sim.data.tfrecord import TFRecordError, read_records
from sim.errors import ScenarioError, SourceError, SpicedError

FORMATS = ("auto", "womd", "gpudrive-json")
DEFAULT_MIN_STEPS = STEPS_WOMD
# WOMD records converted per worker task: large enough to amortise inter-process transfer,
# small enough to keep memory bounded (a record is ~1 MiB).
RECORDS_PER_TASK = 8


class ImportFailedError(SpicedError):
    """A strict import met a problem, or no scenario at all could be imported."""


@dataclass(frozen=True)
class Problem:
    """One skipped file or scenario. `message` is one line naming the file (and scenario)."""

    file: str
    reason: str
    message: str


@dataclass
class ImportSummary:
    """What an import did: counts, per-reason skips and every problem, in input order."""

    out: str
    files: int
    files_with_problems: int
    scenarios_written: int
    sources: dict[str, int]
    skipped: dict[str, int]
    problems: list[Problem] = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------- discovery


def _is_data_file(path: Path) -> bool:
    name = path.name
    return (not name.startswith(".") and path.is_file()
            and (name.endswith(".json") or ".tfrecord" in name))


def find_sources(sources: Sequence[str | Path]) -> list[Path]:
    """Expand files, directories and globs into a sorted, de-duplicated list of files."""
    found: dict[Path, None] = {}
    for source in sources:
        for path in _expand(str(source)):
            found.setdefault(path.resolve(), None)
    if not found:
        raise SpicedError(f"no scenario files found in {', '.join(map(str, sources))}")
    return list(found)


def _expand(source: str) -> list[Path]:
    path = Path(source)
    if path.is_dir():
        return sorted(p for p in path.rglob("*") if _is_data_file(p))
    if path.is_file():
        return [path]
    if glob.has_magic(source):
        matches = sorted(Path(p) for p in glob.glob(source, recursive=True))
        if not matches:
            raise SpicedError(f"{source}: pattern matches no file")
        return [p for p in matches if p.is_file()] + [
            q for p in matches if p.is_dir() for q in _expand(str(p))]
    raise SpicedError(f"{source}: no such file or directory")


def detect_format(path: Path) -> str:
    """`womd` or `gpudrive-json`, by file name, else by the first non-blank byte."""
    if path.name.endswith(".json"):
        return "gpudrive-json"
    if ".tfrecord" in path.name:
        return "womd"
    try:
        with path.open("rb") as handle:
            head = handle.read(64).lstrip()
    except OSError:
        return "womd"
    return "gpudrive-json" if head.startswith(b"{") else "womd"


# ----------------------------------------------------------------------------- tasks

# A task is (kind, file, payload, last_of_file): kind "json" (payload None), "womd" (payload:
# list of (record index, bytes)) or "problem" (payload: a Problem). Conversion of a task
# returns [(file, Scenario | Problem), ...].
Task = tuple[str, str, object, bool]


def _tasks(files: list[Path], fmt: str) -> Iterator[Task]:
    for path in files:
        kind = detect_format(path) if fmt == "auto" else fmt
        if kind == "gpudrive-json":
            yield ("json", str(path), None, True)
        else:
            yield from _womd_tasks(path)


def _womd_tasks(path: Path) -> Iterator[Task]:
    batch: list[tuple[int, bytes]] = []
    try:
        for index, record in enumerate(read_records(path)):
            batch.append((index, record))
            if len(batch) == RECORDS_PER_TASK:
                yield ("womd", str(path), batch, False)
                batch = []
    except SpicedError as exc:
        if batch:
            yield ("womd", str(path), batch, False)
            batch = []
        yield ("problem", str(path), _problem(str(path), exc), True)
        return
    yield ("womd", str(path), batch, True)


def _convert(task: Task) -> list[tuple[str, Scenario | Problem]]:
    """Run one task (in a worker process or inline); domain errors become Problems."""
    kind, file, payload, _ = task
    if kind == "problem":
        return [(file, payload)]
    if kind == "json":
        return [(file, _guarded(file, lambda: gpudrive_json.read_json_file(file)))]
    return [(file, _guarded(file, lambda r=record, i=index: womd.convert_record(r, file, i)))
            for index, record in payload]


def _guarded(file: str, convert: Callable[[], Scenario]) -> Scenario | Problem:
    try:
        return convert()
    except SpicedError as exc:
        return _problem(file, exc)


def _problem(file: str, exc: SpicedError) -> Problem:
    return Problem(file=file, reason=_reason(exc), message=str(exc))


def _reason(exc: SpicedError) -> str:
    """A short category for the summary; the full reason stays in the message."""
    text = str(exc)
    if isinstance(exc, TFRecordError):
        return "truncated" if "truncated" in text else "bad-crc" if "CRC" in text else "bad-framing"
    if isinstance(exc, ScenarioError):
        if "no valid agent" in text:
            return "no-valid-agent"
        return "non-finite" if "non-finite" in text else "invalid-scenario"
    if isinstance(exc, SourceError):
        for key, reason in (("not a WOMD Scenario", "unparseable"), ("not valid JSON", "not-json"),
                            ("missing", "missing-keys"), ("lacks", "missing-keys"),
                            ("cannot", "unreadable")):
            if key in text:
                return reason
        return "malformed"
    return "error"


def _run_ordered(tasks: Iterable[Task], workers: int) -> Iterator[tuple[Task, list]]:
    """Convert tasks, `workers` processes at a time, yielding results in task order."""
    if workers <= 1:
        for task in tasks:
            yield task, _convert(task)
        return
    # spawn: the parent may hold pyarrow / numba threads, which fork would copy half-locked.
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    pending: deque = deque()
    try:
        for task in tasks:
            pending.append((task, pool.submit(_convert, task)))
            if len(pending) >= 2 * workers:
                head, future = pending.popleft()
                yield head, future.result()
        while pending:
            head, future = pending.popleft()
            yield head, future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# ----------------------------------------------------------------------------- import


@dataclass
class _Run:
    """Mutable state of one import while the store consumes its scenarios."""

    min_steps: int
    strict: bool
    on_progress: Callable[[int, int], None] | None
    total_files: int
    files_done: int = 0
    written: int = 0
    problems: list[Problem] = field(default_factory=list)
    sources: Counter = field(default_factory=Counter)
    first_file_of: dict[str, str] = field(default_factory=dict)

    def report(self, problem: Problem) -> None:
        if self.strict:
            raise ImportFailedError(f"{problem.message} (--strict: nothing written)")
        self.problems.append(problem)

    def accept(self, file: str, s: Scenario) -> bool:
        if s.num_steps < self.min_steps:
            self.report(Problem(file, "too-few-steps",
                                f"{file}: scenario {s.scenario_id!r}: {s.num_steps} steps, "
                                f"fewer than --min-steps {self.min_steps}"))
            return False
        if s.scenario_id in self.first_file_of:
            self.report(Problem(file, "duplicate-id",
                                f"{file}: scenario {s.scenario_id!r}: duplicate id (already "
                                f"imported from {self.first_file_of[s.scenario_id]})"))
            return False
        self.first_file_of[s.scenario_id] = file
        self.written += 1
        self.sources[s.source] += 1
        return True


def _scenarios(run: _Run, tasks: Iterable[Task], workers: int) -> Iterator[Scenario]:
    for task, results in _run_ordered(tasks, workers):
        for file, item in results:
            if isinstance(item, Problem):
                run.report(item)
            elif run.accept(file, item):
                yield with_stand_in_ego(item)
        if task[3]:
            run.files_done += 1
            if run.on_progress is not None:
                run.on_progress(run.files_done, run.total_files)
    if run.written == 0:
        first = f"; first: {run.problems[0].message}" if run.problems else ""
        raise ImportFailedError(f"no scenario could be imported from {run.total_files} file(s) "
                                f"({len(run.problems)} problem(s)), nothing written{first}")


def import_scenarios(
    sources: Sequence[str | Path],
    out: str | Path,
    *,
    fmt: str = "auto",
    min_steps: int = DEFAULT_MIN_STEPS,
    strict: bool = False,
    workers: int = 1,
    overwrite: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> ImportSummary:
    """Import every scenario of `sources` into a new store at `out`; return the summary.

    `on_progress(files_done, files_total)` is called after each file. Raises `ImportFailedError`
    (strict mode, or nothing importable) and `StoreError` (existing `out` without `overwrite`)
    before anything is written at `out`.
    """
    if fmt not in FORMATS:
        raise SpicedError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if min_steps < 1 or workers < 1:
        raise SpicedError("--min-steps and --workers must be at least 1")
    if Path(out).exists() and not overwrite:
        raise SpicedError(f"{out} already exists (use --overwrite to replace it)")
    # A store inside a source folder must not be read back as input (its manifest is JSON).
    inside_out = Path(out).resolve()
    files = [f for f in find_sources(sources) if inside_out not in f.parents]
    if not files:
        raise SpicedError(f"no scenario files found outside the output store {out}")
    started = time.perf_counter()
    run = _Run(min_steps=min_steps, strict=strict, on_progress=on_progress,
               total_files=len(files))
    metadata = {"importer": {"format": fmt, "min_steps": min_steps,
                             "sources": [str(s) for s in sources],
                             "stand_in_ego": "sim.data.stand_in (scenes without an SDC flag)"}}
    write_store(_scenarios(run, _tasks(files, fmt), workers), out, overwrite=overwrite,
                metadata=metadata)
    return ImportSummary(
        out=str(out), files=len(files),
        files_with_problems=len({p.file for p in run.problems}),
        scenarios_written=run.written, sources=dict(run.sources),
        skipped=dict(Counter(p.reason for p in run.problems)), problems=run.problems,
        seconds=time.perf_counter() - started)
