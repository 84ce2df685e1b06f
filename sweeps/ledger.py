"""The sweep directory: the plan and one folder per stage key, and what counts as done (the
file names: experiments.pipeline.directories).

    SWEEP_DIR/sweep.json          the plan (sweeps.grids.Plan), rewritten atomically when extended
    SWEEP_DIR/driver.lock         the running driver (pid, host, command); one driver at a time
    SWEEP_DIR/rerun.json          open --rerun requests (sweeps.rerun)
    SWEEP_DIR/stages/KEY/
        stage.json                kind, spec, input keys (what the folder is for)
        out/                      the stage's outputs (their layout:
                                  experiments.pipeline.directories)
        log.txt                   what the stage printed
        progress.json             the running stage's last progress report
        failed.json               why the last attempt failed
        done.json                 written last, atomically: output digests, final metrics, git
                                  revision, package versions, duration

A stage is done iff `done.json` exists and every output it lists exists with that digest: a
stage killed half-way has no `done.json`, and an output changed later makes the stage stale, so
it runs again. Nothing is marked done before its outputs are complete. `Ledger.state` is the one
reading of a stage folder: the driver, `spiced sweep status` and the reports (sweeps.results)
all take their stage states from it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import socket
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from experiments.pipeline import directories as dirs
from experiments.pipeline.specs import SpecError
from experiments.pipeline.vocabulary import StageStatus
from sim.errors import SpicedError
from sim.files import atomic_path, hash_file
from sweeps.grids import Plan, StageNode

Status = StageStatus  # done, stale, failed, partial or missing (experiments.pipeline.vocabulary)
PLAN_FILE = dirs.PLAN
LOCK_FILE = dirs.LOCK


class SweepError(SpicedError):
    """A sweep cannot be read or run: no or an unreadable plan, a directory held by another
    driver, no Ray cluster, stages that failed."""


def write_json_atomic(path: Path, payload: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=1, default=float))


def file_digest(path: Path) -> str:
    return hash_file(path, hashlib.sha256()).hexdigest()


def output_digests(out: Path) -> dict[str, str]:
    """sha256 of every file under an output folder, by path relative to it."""
    return {p.relative_to(out).as_posix(): file_digest(p)
            for p in sorted(out.rglob("*")) if p.is_file()}


class Ledger:
    """Reads and writes one sweep directory."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    # ------------------------------------------------------------------ the plan

    @property
    def plan_path(self) -> Path:
        return self.root / PLAN_FILE

    def load_plan(self) -> Plan | None:
        """The stored plan, None when the directory holds none; unreadable -> SweepError."""
        if not self.plan_path.exists():
            return None
        try:
            return Plan.from_json(json.loads(self.plan_path.read_text()))
        except (OSError, ValueError, KeyError, TypeError, SpecError) as exc:
            raise SweepError(f"{self.plan_path} is not a readable sweep plan: {exc}") from exc

    def require_plan(self) -> Plan:
        """The stored plan; a directory without one -> SweepError."""
        plan = self.load_plan()
        if plan is None:
            raise SweepError(f"{self.root} is not a sweep directory (no {PLAN_FILE})")
        return plan

    def save_plan(self, plan: Plan) -> None:
        """Write the plan atomically, only once it reads back (every stage spec valid)."""
        payload = plan.to_json()
        Plan.from_json(json.loads(json.dumps(payload)))
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / dirs.STAGES).mkdir(exist_ok=True)
        write_json_atomic(self.plan_path, payload)

    # ------------------------------------------------------------------ the driver's lock

    @contextlib.contextmanager
    def driver_lock(self, command: str,
                    on_note: Callable[[str], None] = lambda line: None) -> Iterator[None]:
        """Hold `driver.lock` within: a second driver is refused in one line naming the holder;
        a lock whose pid is dead on this host is taken over (`on_note` says so). A directory
        the lock had to make is removed again when it is still empty at the end."""
        made = not self.root.exists()
        self.root.mkdir(parents=True, exist_ok=True)
        mine = {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "token": uuid.uuid4().hex}
        self._take_lock(mine, on_note)
        try:
            yield
        finally:
            if _read_lock(self.root / LOCK_FILE).get("token") == mine["token"]:
                (self.root / LOCK_FILE).unlink(missing_ok=True)
            if made:
                with contextlib.suppress(OSError):
                    self.root.rmdir()  # only when empty: nothing but the lock was written

    def _take_lock(self, mine: dict, on_note: Callable[[str], None]) -> None:
        path = self.root / LOCK_FILE
        for _ in range(3):
            tmp = path.with_name(f".{LOCK_FILE}.{mine['token']}")
            tmp.write_text(json.dumps(mine))
            try:
                os.link(tmp, path)  # creates the lock with its content, or fails: atomic
                return
            except FileExistsError:
                holder = _read_lock(path)
            finally:
                tmp.unlink(missing_ok=True)
            if not _lock_is_stale(holder):
                raise SweepError(f"{self.root} is being run by another driver: "
                                f"{_holder_text(holder, path)}; wait for it to end or stop "
                                f"it (only one driver may run a sweep directory; if none "
                                f"runs, delete {path})")
            stale = path.with_name(f".{LOCK_FILE}.stale-{mine['token']}")
            with contextlib.suppress(FileNotFoundError):
                os.rename(path, stale)
                if _read_lock(stale).get("token") != holder.get("token"):
                    os.rename(stale, path)  # another driver took it over first
                    continue
                stale.unlink()
                on_note(f"taking over the lock of {_holder_text(holder, path)}: that process "
                        f"is no longer running")
        raise SweepError(f"cannot take {path}: other drivers keep taking it")

    # ------------------------------------------------------------------ stage folders

    def stage_dir(self, key: str) -> Path:
        return self.root / dirs.STAGES / key

    def out_dir(self, key: str) -> Path:
        return self.stage_dir(key) / dirs.STAGE_OUT

    def log_path(self, key: str) -> Path:
        return self.stage_dir(key) / dirs.STAGE_LOG

    def done_record(self, key: str) -> dict | None:
        path = self.stage_dir(key) / dirs.DONE
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        return record if isinstance(record, dict) else None

    def status(self, key: str, required: Sequence[str] = ()) -> Status:
        """The stage's status (see `Status`); `required`: outputs (relative to out/) a done
        stage must list, or it is stale."""
        return self.state(key, required)[0]

    def state(self, key: str, required: Sequence[str] = ()) -> tuple[Status, str]:
        """(status, why it is not done in one line; '' when done)."""
        folder = self.stage_dir(key)
        if (folder / dirs.DONE).exists():
            record = self.done_record(key)
            if record is None:
                return "stale", f"{dirs.DONE} unreadable"
            damage = self._output_damage(key, record, required)
            return ("stale", damage) if damage else ("done", "")
        if (folder / dirs.FAILED).exists():
            return "failed", _last_error_line(self.failure(key))
        out = self.out_dir(key)
        if out.is_dir() and any(out.iterdir()):
            return "partial", "not finished (outputs of an interrupted attempt)"
        return "missing", "not finished"

    def _output_damage(self, key: str, record: dict, required: Sequence[str]) -> str:
        """'' when every listed output is intact and every required one listed; else why."""
        outputs = record.get("outputs") or {}
        if not isinstance(outputs, dict) or not outputs:
            return f"{dirs.DONE} lists no outputs"
        for rel in required:
            if rel not in outputs:
                return f"{dirs.STAGE_OUT}/{rel} is missing"
        out = self.out_dir(key)
        for rel, digest in outputs.items():
            path = out / rel
            if not path.is_file():
                return f"{dirs.STAGE_OUT}/{rel} is missing"
            if file_digest(path) != digest:
                return f"{dirs.STAGE_OUT}/{rel} differs from its digest in {dirs.DONE}"
        return ""

    def prepare(self, node: StageNode) -> Path:
        """Make a stage's folder ready for a (new) attempt: stale records and outputs of an
        earlier attempt go, except what the kind resumes from; -> the output folder."""
        folder = self.stage_dir(node.key)
        folder.mkdir(parents=True, exist_ok=True)
        for name in dirs.ATTEMPT_RECORDS:
            (folder / name).unlink(missing_ok=True)
        out = self.out_dir(node.key)
        keep = dirs.KEEP_ON_RETRY.get(node.kind, ())
        if out.exists():
            for child in out.iterdir():
                if child.name not in keep:
                    shutil.rmtree(child) if child.is_dir() else child.unlink()
        out.mkdir(exist_ok=True)
        write_json_atomic(folder / dirs.STAGE_RECORD, {"key": node.key, **node.to_json()})
        return out

    def mark_done(self, node: StageNode, metrics: dict, duration_s: float,
                  provenance: dict) -> dict:
        """Write `done.json` last, with the digests of the outputs as they are now."""
        record = {"key": node.key, "kind": node.kind, "outputs": output_digests(self.out_dir(
                  node.key)), "metrics": metrics, "duration_s": round(duration_s, 3),
                  "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                  **provenance}
        write_json_atomic(self.stage_dir(node.key) / dirs.DONE, record)
        return record

    def mark_failed(self, node: StageNode, error: str) -> None:
        """Record why a stage failed (by the stage itself, or by the driver when its task
        died before it could)."""
        folder = self.stage_dir(node.key)
        folder.mkdir(parents=True, exist_ok=True)
        write_json_atomic(folder / dirs.FAILED, {"key": node.key, "kind": node.kind,
                                                 "error": error,
                                                 "log": str(self.log_path(node.key))})

    def failure(self, key: str) -> dict | None:
        return _read_object(self.stage_dir(key) / dirs.FAILED)

    def progress(self, key: str) -> dict | None:
        return _read_object(self.stage_dir(key) / dirs.PROGRESS)

    def report_progress(self, key: str, row: dict) -> None:
        write_json_atomic(self.stage_dir(key) / dirs.PROGRESS, {**row, "at": time.time()})


def _read_object(path: Path) -> dict | None:
    try:
        payload = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return payload if isinstance(payload, dict) else None


def _last_error_line(failure: dict | None) -> str:
    if failure is None:
        return f"{dirs.FAILED} unreadable"
    lines = str(failure.get("error", "")).strip().splitlines()
    return lines[-1] if lines else ""


def _read_lock(path: Path) -> dict:
    try:
        holder = json.loads(path.read_text())
        return holder if isinstance(holder, dict) else {}
    except (OSError, ValueError):
        return {}


def _lock_is_stale(holder: dict) -> bool:
    """A lock of a process of this host that no longer runs (another host's cannot be told)."""
    pid = holder.get("pid")
    if holder.get("host") != socket.gethostname() or not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # alive, another user's
        return False
    return False


def _holder_text(holder: dict, path: Path) -> str:
    if not holder:
        return f"unknown (an unreadable {path.name})"
    return (f"pid {holder.get('pid')} on {holder.get('host')} since {holder.get('since')} "
            f"({holder.get('command', '?')})")
