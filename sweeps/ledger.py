"""The sweep's records: the plan and one folder per stage key, and what counts as done (the
file names: experiments.pipeline.directories).

    sweep.json          the plan (sweeps.grids.Plan), rewritten atomically when extended
    driver.lock         the running driver (pid, host, command, heartbeat); one at a time
    rerun.json          open --rerun requests (sweeps.rerun)
    stages/KEY/
        stage.json      kind, spec, input keys (what the folder is for)
        out/            the stage's outputs (their layout: experiments.pipeline.directories)
        log.txt         what the stage printed
        progress.json   the running stage's last progress report
        failed.json     why the last attempt failed
        done.json       written last: output digests and sizes, the digests of what it read
                        of its inputs, final metrics, git revision, package versions, duration

These records live in **storage** (sweeps.storage: a folder, S3, GCS, HDFS), the record of
truth. The sweep directory given as `--out` is the **working copy** where stages run: their
outputs are written there, then published to storage before `done.json`. Without `--storage`
the sweep directory is its own storage and nothing is copied.

A stage is done iff `done.json` exists, every output it lists is in storage (with its digest:
checked in full on a local filesystem, by size on an object store, and in full when a worker
fetches it) and every input it read still holds what it read then. A stage killed half-way has
no `done.json`; an input retrained since makes it stale ("input KEY changed"), so it runs again.
`Ledger.state` is the one reading of a stage: the driver, `spiced sweep status` and the reports
(sweeps.results) take their stage states from it.

Storage keeps of a finished stage what downstream stages, reports and users read (weights,
records, histories): a PPO checkpoint loses its optimiser and resumable state, outputs that are
recomputed exactly from the store (directories.RECOMPUTED) are kept as digests only, and
directories.WORKING_COPY_ONLY stays in the working copy.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import json
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path

from experiments.pipeline import directories as dirs
from experiments.pipeline.specs import SpecError
from experiments.pipeline.vocabulary import StageStatus
from sim.files import atomic_path, hash_file
from sweeps.grids import Plan, StageNode
from sweeps.lock import DriverLock, SweepError
from sweeps.storage import Storage, StorageError

Status = StageStatus  # done, stale, failed, partial or missing (experiments.pipeline.vocabulary)
PLAN_FILE = dirs.PLAN
LOCK_FILE = dirs.LOCK
# Outputs storage keeps gzip-compressed (as NAME.gz; their digests are of the plain bytes):
# JSON-lines histories, a third of a small-scale PPO stage's bytes in plain text.
COMPRESSED_SUFFIXES = (".jsonl",)
GZ = ".gz"


def write_json_atomic(path: Path, payload: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=1, default=float))


def file_digest(path: Path) -> str:
    return hash_file(path, hashlib.sha256()).hexdigest()


def output_digests(out: Path) -> dict[str, str]:
    """sha256 of every file under an output folder, by path relative to it."""
    return {p.relative_to(out).as_posix(): file_digest(p)
            for p in sorted(out.rglob("*")) if p.is_file() and not p.is_symlink()}


def consumed_digest(record: Mapping) -> str:
    """One digest of everything a done stage holds (its outputs, recomputed ones included):
    what dependents recorded of their inputs before they recorded what they read (`read_of`);
    such records are still checked against it."""
    held = {"outputs": record.get("outputs") or {}, "recomputed": record.get("recomputed") or {}}
    return hashlib.sha256(json.dumps(held, sort_keys=True).encode()).hexdigest()[:16]


def read_of(record: Mapping) -> dict[str, str]:
    """The digests of what dependents read of a done stage (directories.READ_BY_DEPENDENTS
    of its kind, recomputed outputs included; every output for a kind not listed)."""
    held = {**(record.get("outputs") or {}), **(record.get("recomputed") or {})}
    read = dirs.READ_BY_DEPENDENTS.get(str(record.get("kind")))
    return held if read is None else {rel: d for rel, d in held.items() if _under(rel, read)}


def _stored_name(rel: str, compressed: Sequence[str]) -> str:
    """The name storage keeps an output under."""
    return f"{rel}{GZ}" if rel in compressed else rel


def _gzip(data: bytes) -> bytes:
    """gzip without a timestamp: the same output gives the same object (a storage committed
    to git does not change when a stage is published again)."""
    return gzip.compress(data, compresslevel=9, mtime=0)


def _under(rel: str, prefixes: Sequence[str]) -> bool:
    return any(rel == p or rel.startswith(f"{p}/") for p in prefixes)


class Ledger:
    """Reads and writes one sweep's records in storage, with a working copy at `root`."""

    def __init__(self, root: str | Path, storage: Storage | None = None):
        self.root = Path(root)
        self.storage = storage if storage is not None else Storage(self.root)
        self.remote = not self.storage.same_folder(self.root)

    @property
    def where(self) -> str:
        """How a message names the sweep: its storage URI, or the directory."""
        return self.storage.uri if self.remote else str(self.root.resolve())

    # ------------------------------------------------------------------ the plan

    @property
    def plan_path(self) -> Path:
        return self.root / PLAN_FILE

    def load_plan(self) -> Plan | None:
        """The stored plan, None when storage holds none; unreadable -> SweepError."""
        data = self.storage.read_bytes(PLAN_FILE)
        if data is None:
            return None
        try:
            payload = json.loads(data)
            if not isinstance(payload, dict):
                raise ValueError("not a JSON object")
            return Plan.from_json(payload)
        except (ValueError, KeyError, TypeError, AttributeError, SpecError) as exc:
            raise SweepError(f"{self._name(PLAN_FILE)} is not a readable sweep plan: "
                             f"{' '.join(str(exc).split())[:300]}") from exc

    def require_plan(self) -> Plan:
        """The stored plan; storage without one -> SweepError."""
        plan = self.load_plan()
        if plan is None:
            raise SweepError(f"{self.where} is not a sweep directory (no {PLAN_FILE})")
        return plan

    def holds_other_things(self) -> bool:
        """Storage holds objects but no plan (not a sweep's storage)."""
        return bool(self.storage.children("")) and self.storage.read_bytes(PLAN_FILE) is None

    def save_plan(self, plan: Plan) -> None:
        """Write the plan atomically, only once it reads back (every stage spec valid)."""
        payload = plan.to_json()
        Plan.from_json(json.loads(json.dumps(payload)))
        self.root.mkdir(parents=True, exist_ok=True)
        if not self.remote:
            (self.root / dirs.STAGES).mkdir(exist_ok=True)
        self.storage.write_json(PLAN_FILE, payload)

    def read_object(self, name: str) -> dict | None:
        """A JSON object at the top of the sweep's storage (rerun.json), None when absent."""
        payload = self.storage.read_json(name)
        return payload if isinstance(payload, dict) else None

    def write_object(self, name: str, payload: dict) -> None:
        self.storage.write_json(name, payload)

    def delete_object(self, name: str) -> None:
        self.storage.delete(name)

    def _name(self, rel: str) -> str:
        return f"{self.storage.uri.rstrip('/')}/{rel}" if self.remote else str(self.root / rel)

    # ------------------------------------------------------------------ the driver's lock

    @contextlib.contextmanager
    def driver_lock(self, command: str,
                    on_note: Callable[[str], None] = lambda line: None) -> Iterator[None]:
        """Hold the sweep's lock within (sweeps.lock: one driver at a time, a dead one's lock
        taken over). A local directory the lock had to make is removed again when it is still
        empty at the end."""
        made = not self.remote and not self.root.exists()
        if not self.remote:
            self.root.mkdir(parents=True, exist_ok=True)
        try:
            with DriverLock(self.storage, self.where, self._name(LOCK_FILE)).held(command,
                                                                                on_note):
                yield
        finally:
            if made:
                with contextlib.suppress(OSError):
                    self.root.rmdir()  # only when empty: nothing but the lock was written

    # ------------------------------------------------------------------ stage folders

    def stage_dir(self, key: str) -> Path:
        """The stage's folder in the working copy."""
        return self.root / dirs.STAGES / key

    def out_dir(self, key: str) -> Path:
        return self.stage_dir(key) / dirs.STAGE_OUT

    def log_path(self, key: str) -> Path:
        return self.stage_dir(key) / dirs.STAGE_LOG

    @staticmethod
    def _rel(key: str, name: str = "") -> str:
        return f"{dirs.STAGES}/{key}/{name}" if name else f"{dirs.STAGES}/{key}"

    @classmethod
    def _out_rel(cls, key: str, rel: str = "") -> str:
        return cls._rel(key, f"{dirs.STAGE_OUT}/{rel}" if rel else dirs.STAGE_OUT)

    def _read_record(self, key: str, name: str) -> dict | None:
        payload = self.storage.read_json(self._rel(key, name))
        return payload if isinstance(payload, dict) else None

    def done_record(self, key: str) -> dict | None:
        return self._read_record(key, dirs.DONE)

    def stage_keys(self) -> list[str]:
        """Every stage folder storage holds (planned or not)."""
        return self.storage.children(dirs.STAGES)

    def status(self, key: str, required: Sequence[str] = ()) -> Status:
        """The stage's status (see `Status`); `required`: outputs (relative to out/) a done
        stage must list, or it is stale."""
        return self.state(key, required)[0]

    def state(self, key: str, required: Sequence[str] = ()) -> tuple[Status, str]:
        """(status, why it is not done in one line; '' when done)."""
        done = self.storage.read_bytes(self._rel(key, dirs.DONE))
        if done is not None:
            record = _object_of(done)
            if record is None:
                return "stale", f"{dirs.DONE} unreadable"
            damage = self._output_damage(key, record, required) or self._changed_input(record)
            return ("stale", damage) if damage else ("done", "")
        if self.storage.info(self._rel(key, dirs.FAILED)) is not None:
            return "failed", _last_error_line(self.failure(key))
        if self.storage.sizes(self._out_rel(key)) or self._local_outputs(key):
            return "partial", "not finished (outputs of an interrupted attempt)"
        return "missing", "not finished"

    def _local_outputs(self, key: str) -> bool:
        out = self.out_dir(key)
        return self.remote and out.is_dir() and any(out.iterdir())

    def _output_damage(self, key: str, record: dict, required: Sequence[str]) -> str:
        """'' when every listed output is intact and every required one listed; else why."""
        outputs = record.get("outputs") or {}
        held = {**outputs, **(record.get("recomputed") or {}),
                **(record.get("working_copy_only") or {})}
        if not isinstance(outputs, dict) or not held:
            return f"{dirs.DONE} lists no outputs"
        for rel in required:
            if rel not in held:
                return f"{dirs.STAGE_OUT}/{rel} is missing"
        sizes = self.storage.sizes(self._out_rel(key))
        recorded_sizes = record.get("sizes") or {}
        compressed = record.get("compressed") or ()
        for rel, digest in outputs.items():
            stored = _stored_name(rel, compressed)
            if stored not in sizes:
                return f"{dirs.STAGE_OUT}/{stored} is missing"
            if rel in recorded_sizes and recorded_sizes[rel] != sizes[stored]:
                return f"{dirs.STAGE_OUT}/{stored} differs from its size in {dirs.DONE}"
            if self.storage.is_local and self._stored_digest(key, rel, compressed) != digest:
                return f"{dirs.STAGE_OUT}/{stored} differs from its digest in {dirs.DONE}"
        return ""

    def _stored_digest(self, key: str, rel: str, compressed: Sequence[str]) -> str | None:
        """sha256 of an output's plain bytes as storage holds it."""
        if rel not in compressed:
            return self.storage.digest(self._out_rel(key, rel))
        data = self.storage.read_bytes(self._out_rel(key, rel + GZ))
        try:
            return None if data is None else hashlib.sha256(gzip.decompress(data)).hexdigest()
        except (OSError, EOFError):
            return None

    def _changed_input(self, record: dict) -> str:
        """'' when every input still holds what the stage read of it (records written before
        stages recorded their inputs are taken as they are); else which input changed."""
        consumed = record.get("inputs")
        if not isinstance(consumed, dict):
            return ""
        for role, seen in sorted(consumed.items()):
            if not isinstance(seen, dict) or "key" not in seen:
                continue
            now = self.done_record(seen["key"])
            if now is None:
                return f"input {seen['key']} ({role}) is not done"
            changed = (read_of(now) != seen["read"] if isinstance(seen.get("read"), dict)
                       else consumed_digest(now) != seen.get("held"))
            if changed:
                return f"input {seen['key']} ({role}) changed"
        return ""

    def prepare(self, node: StageNode) -> Path:
        """Make a stage ready for a (new) attempt: stale records and outputs of an earlier
        attempt go, except what the kind resumes from (unless an input was retrained since:
        then nothing of the old attempt is kept); storage's resumable state, if any, replaces
        the working copy's. -> the output folder in the working copy."""
        record = self.done_record(node.key)
        retrained_input = record is not None and bool(self._changed_input(record))
        for name in dirs.ATTEMPT_RECORDS:
            self.storage.delete(self._rel(node.key, name))
        keep = () if retrained_input else dirs.KEEP_ON_RETRY.get(node.kind, ())
        out = self.out_dir(node.key)
        if self.remote:
            for rel in self.storage.sizes(self._out_rel(node.key)):
                if not _under(rel, keep):
                    self.storage.delete(self._out_rel(node.key, rel))
        if out.exists():
            for child in out.iterdir():
                if child.name not in keep or child.is_symlink():
                    _remove(child)
        out.mkdir(parents=True, exist_ok=True)
        if self.remote:
            self._fetch_resumable(node)
        self.storage.write_json(self._rel(node.key, dirs.STAGE_RECORD),
                                {"key": node.key, **node.to_json()})
        return out

    def _fetch_resumable(self, node: StageNode) -> None:
        """The resumable state storage holds replaces the working copy's (storage is the record
        of truth: a working copy's unpublished state may belong to another attempt)."""
        names = dirs.RESUMABLE.get(node.kind, ())
        if not names:
            return
        held = self.storage.sizes(self._out_rel(node.key))
        for rel in names:
            local = self.out_dir(node.key) / rel
            if rel in held:
                self.storage.get_file(self._out_rel(node.key, rel), local)
            else:
                local.unlink(missing_ok=True)

    def publish_resumable(self, key: str, kind: str) -> None:
        """Copy a running stage's resumable state to storage (history first, checkpoint last)."""
        if not self.remote:
            return
        for rel in dirs.RESUMABLE.get(kind, ()):
            local = self.out_dir(key) / rel
            if local.is_file():
                self.storage.put_file(local, self._out_rel(key, rel))

    def mark_done(self, node: StageNode, metrics: dict, duration_s: float,
                  provenance: dict) -> dict:
        """Publish the outputs as they are now, then write `done.json` last, with their
        digests and sizes and the digests of what the stage read of its inputs."""
        out = self.out_dir(node.key)
        digests = output_digests(out)
        recomputed, local_only = {}, {}
        if self.remote:
            recomputed = {rel: d for rel, d in digests.items()
                          if _under(rel, dirs.RECOMPUTED.get(node.kind, ()))
                          and Path(rel).name not in dirs.VOLATILE}
            local_only = {rel: d for rel, d in digests.items()
                          if _under(rel, dirs.WORKING_COPY_ONLY.get(node.kind, ()))}
            digests = {rel: d for rel, d in digests.items()
                       if not _under(rel, dirs.RECOMPUTED.get(node.kind, ()))
                       and rel not in local_only}
        compressed = sorted(rel for rel in digests if self.remote
                            and rel.endswith(COMPRESSED_SUFFIXES))
        sizes = {rel: (out / rel).stat().st_size for rel in digests}
        if self.remote:
            for rel in digests:
                target = self._out_rel(node.key, _stored_name(rel, compressed))
                if rel in compressed:
                    packed = _gzip((out / rel).read_bytes())
                    self.storage.write_bytes(target, packed)
                    sizes[rel] = len(packed)
                else:
                    self.storage.put_file(out / rel, target)
            stored = {_stored_name(rel, compressed) for rel in digests}
            for rel in set(self.storage.sizes(self._out_rel(node.key))) - stored:
                self.storage.delete(self._out_rel(node.key, rel))  # an earlier attempt's
            self.publish_log(node.key)
        record = {"key": node.key, "kind": node.kind, "outputs": digests, "sizes": sizes,
                  **({"compressed": compressed} if compressed else {}),
                  **({"recomputed": recomputed} if recomputed else {}),
                  **({"working_copy_only": local_only} if local_only else {}),
                  "inputs": self._consumed(node), "metrics": metrics,
                  "duration_s": round(duration_s, 3),
                  "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                  **provenance}
        self.storage.write_json(self._rel(node.key, dirs.DONE), record)
        self.storage.delete(self._rel(node.key, dirs.PROGRESS))  # the attempt is over
        return record

    def _consumed(self, node: StageNode) -> dict:
        """What the stage read of each input: the digests of the input's outputs that
        dependents read (inputs run before their dependents, so each has a done record; one
        without is left unrecorded)."""
        return {role: {"key": key, "read": read_of(record)}
                for role, key in sorted(node.inputs.items())
                if (record := self.done_record(key)) is not None}

    def publish_log(self, key: str) -> None:
        if self.remote and self.log_path(key).is_file():
            self.storage.put_file(self.log_path(key), self._rel(key, dirs.STAGE_LOG))

    def mark_failed(self, node: StageNode, error: str) -> None:
        """Record why a stage failed (by the stage itself, or by the driver when its task
        died before it could)."""
        if not self.remote:
            self.stage_dir(node.key).mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(StorageError):
            self.publish_log(node.key)
        self.storage.write_json(self._rel(node.key, dirs.FAILED),
                                {"key": node.key, "kind": node.kind, "error": error,
                                 "log": self._name(self._rel(node.key, dirs.STAGE_LOG))})

    def mark_paused(self, node: StageNode) -> None:
        """A stage stopped at the budget: its resumable state is published, its records go."""
        self.publish_resumable(node.key, node.kind)
        with contextlib.suppress(StorageError):
            self.publish_log(node.key)
        self.storage.delete(self._rel(node.key, dirs.PROGRESS))

    def failure(self, key: str) -> dict | None:
        return self._read_record(key, dirs.FAILED)

    def progress(self, key: str) -> dict | None:
        return self._read_record(key, dirs.PROGRESS)

    def clear_progress(self, key: str) -> None:
        self.storage.delete(self._rel(key, dirs.PROGRESS))

    def report_progress(self, key: str, row: dict) -> None:
        self.storage.write_json(self._rel(key, dirs.PROGRESS), {**row, "at": time.time()})

    def forget(self, key: str) -> None:
        """A stage's results go: its done record first (a kill then leaves a stage missing or
        partial, never one done with half its outputs), then its outputs and other records."""
        self.storage.delete(self._rel(key, dirs.DONE))
        if self.remote:
            self.storage.delete_tree(self._out_rel(key))
        folder = self.stage_dir(key)
        out = self.out_dir(key)
        for leftover in folder.glob(".out.forgotten-*"):
            shutil.rmtree(leftover, ignore_errors=True)
        aside = folder / f".out.forgotten-{uuid.uuid4().hex[:8]}"
        if out.exists():
            out.rename(aside)
        for name in dirs.ATTEMPT_RECORDS:
            self.storage.delete(self._rel(key, name))
        shutil.rmtree(aside, ignore_errors=True)

    def stored_bytes(self, key: str) -> int:
        """What storage holds of a stage, in bytes (a link counts as nothing: on a local
        filesystem its target is not the stage's)."""
        if self.storage.is_local:
            return _tree_bytes(self.storage.local_path(self._rel(key)))
        return sum(self.storage.sizes(self._rel(key)).values())

    # ------------------------------------------------------------------ the working copy

    def fetch_outputs(self, key: str, recompute: Callable[[Path], None] | None = None) -> Path:
        """Make the working copy hold a done stage's outputs as its record lists them (fetched
        from storage and checked against their digests); recomputed outputs are computed by
        `recompute(out)` where they are missing or differ, and must match their digests
        (without `recompute` they are left out: a report or a tracking view needs none).
        -> the output folder."""
        record = self.done_record(key)
        if record is None:
            raise SweepError(f"stage {key} is not done in {self.where}")
        out = self.out_dir(key)
        if not self.remote:
            return out
        compressed = record.get("compressed") or ()
        for rel, digest in sorted((record.get("outputs") or {}).items()):
            local = out / rel
            if local.is_file() and file_digest(local) == digest:
                continue
            stored = self._out_rel(key, _stored_name(rel, compressed))
            self.storage.get_file(stored, local)
            if rel in compressed:
                _gunzip_in_place(local)
            if not local.is_file() or file_digest(local) != digest:
                local.unlink(missing_ok=True)
                raise SweepError(f"{self._name(stored)} differs from its digest in "
                                 f"{dirs.DONE} (damaged in storage): rerun stage {key} "
                                 f"(`--rerun {record.get('kind')}`)")
        wanted = record.get("recomputed") or {}
        if wanted and recompute is not None and _digests_differ(out, wanted):
            self._recompute(key, out, wanted, recompute)
        return out

    def _recompute(self, key: str, out: Path, wanted: Mapping[str, str],
                   recompute: Callable[[Path], None]) -> None:
        scratch = out.parent / f".out.recompute-{uuid.uuid4().hex[:8]}"
        try:
            scratch.mkdir(parents=True)
            recompute(scratch)
            differ = _digests_differ(scratch, wanted)
            if differ:
                raise SweepError(f"recomputing stage {key}'s {differ} gave other bytes than "
                                 f"its record in {dirs.DONE} (another store, or other code): "
                                 f"rerun the stage (`--rerun`) or use the store it was run on")
            out.mkdir(parents=True, exist_ok=True)
            for top in _tops(wanted):
                target = out / top
                if target.exists():
                    _remove(target)
                os.replace(scratch / top, target)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)


def _gunzip_in_place(path: Path) -> None:
    """Replace a fetched gzip file by its plain bytes (removed when it is not gzip)."""
    try:
        data = gzip.decompress(path.read_bytes())
    except (OSError, EOFError):
        path.unlink(missing_ok=True)
        return
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _tops(rels: Mapping[str, str]) -> set[str]:
    return {rel.split("/", 1)[0] for rel in rels}


def _digests_differ(out: Path, wanted: Mapping[str, str]) -> str:
    """The first file under `out` whose digest is not the wanted one ('' when all match)."""
    for rel, digest in sorted(wanted.items()):
        path = out / rel
        if not path.is_file() or file_digest(path) != digest:
            return rel
    return ""


def _tree_bytes(folder: Path) -> int:
    """Bytes of the regular files under a folder, links not followed."""
    if folder.is_symlink() or not folder.is_dir():
        return 0
    total = 0
    for parent, _subfolders, files in os.walk(folder):  # os.walk does not follow links
        for name in files:
            path = Path(parent) / name
            if not path.is_symlink():
                total += path.lstat().st_size
    return total


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def _object_of(data: bytes) -> dict | None:
    try:
        payload = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    return payload if isinstance(payload, dict) else None


def _last_error_line(failure: dict | None) -> str:
    if failure is None:
        return f"{dirs.FAILED} unreadable"
    lines = str(failure.get("error", "")).strip().splitlines()
    return lines[-1] if lines else ""
