"""The sweep's lock: one driver at a time per storage. The lock object (`driver.lock`) holds
the driver's pid, host, command and a heartbeat it rewrites every LOCK_HEARTBEAT_S; a second
driver is refused in one line naming the holder. A lock whose pid no longer runs on this host,
or whose heartbeat is older than LOCK_STALE_S (its machine is gone), is taken over, and the
takeover is said.

On a local filesystem the lock is created atomically (a hard link of a file already holding
its content). An object store has no create-if-absent through pyarrow: a driver writes the
lock, waits, and reads it back, so of two drivers starting together the later writer wins and
the other sees it (a race of half a second, where a filesystem has none).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

from experiments.pipeline import directories as dirs
from sim.errors import SpicedError
from sweeps.storage import TMP_MARK, Storage, StorageError

LOCK_FILE = dirs.LOCK
LOCK_STALE_S = 300.0
LOCK_HEARTBEAT_S = 30.0
OBJECT_STORE_SETTLE_S = 0.5


class SweepError(SpicedError):
    """A sweep cannot be read or run: no or an unreadable plan, a directory held by another
    driver, no Ray cluster, stages that failed."""


class DriverLock:
    """The lock object of one storage; `where` and `shown` name the sweep and the lock in
    messages."""

    def __init__(self, storage: Storage, where: str, shown: str):
        self.storage, self.where, self.shown = storage, where, shown

    @contextlib.contextmanager
    def held(self, command: str, on_note: Callable[[str], None]) -> Iterator[None]:
        """Hold the lock within, its heartbeat rewritten while it is held."""
        mine = {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "token": uuid.uuid4().hex, "heartbeat_unix_s": time.time()}
        self._take(mine, on_note)
        beat = _Heartbeat(self, mine)
        try:
            yield
        finally:
            beat.stop()
            if self.read().get("token") == mine["token"]:
                with contextlib.suppress(StorageError):
                    self.storage.delete(LOCK_FILE)

    def read(self) -> dict:
        holder = self.storage.read_json(LOCK_FILE)
        return holder if isinstance(holder, dict) else {}

    def refresh(self, mine: dict) -> None:
        """Rewrite this driver's heartbeat, if the lock is still its own."""
        if self.read().get("token") == mine["token"]:
            self.storage.write_json(LOCK_FILE, {**mine, "heartbeat_unix_s": time.time()})

    def _take(self, mine: dict, on_note: Callable[[str], None]) -> None:
        for _ in range(3):
            if self._create(mine):
                return
            holder = self.read()
            if not lock_is_stale(holder):
                raise SweepError(f"{self.where} is being run by another driver: "
                                 f"{holder_text(holder)}; wait for it to end or stop it (only "
                                 f"one driver may run a sweep; if none runs, delete "
                                 f"{self.shown})")
            if self._replace(holder, mine):
                on_note(f"taking over the lock of {holder_text(holder)}: {why_stale(holder)}")
                return
        raise SweepError(f"cannot take {self.shown}: other drivers keep taking it")

    def _create(self, mine: dict) -> bool:
        """Create the lock if there is none; -> whether this driver holds it now."""
        if self.storage.is_local:
            path = self.storage.local_path(LOCK_FILE)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{LOCK_FILE}{TMP_MARK}{mine['token']}")
            try:
                tmp.write_text(json.dumps(mine))
                os.link(tmp, path)  # creates the lock with its content, or fails: atomic
                return True
            except FileExistsError:
                return False
            except OSError as exc:
                raise SweepError(f"cannot write {path}: {exc.strerror or exc}") from None
            finally:
                tmp.unlink(missing_ok=True)
        if self.storage.read_bytes(LOCK_FILE) is not None:
            return False
        self.storage.write_json(LOCK_FILE, mine)
        time.sleep(OBJECT_STORE_SETTLE_S)
        return self.read().get("token") == mine["token"]

    def _replace(self, holder: dict, mine: dict) -> bool:
        if self.storage.is_local:
            path = self.storage.local_path(LOCK_FILE)
            stale = path.with_name(f".{LOCK_FILE}{TMP_MARK}stale-{mine['token']}")
            try:
                os.rename(path, stale)
            except FileNotFoundError:
                return False
            if _read_file(stale).get("token") != holder.get("token"):
                os.rename(stale, path)  # another driver took it over first
                return False
            stale.unlink()
            return self._create(mine)
        self.storage.delete(LOCK_FILE)
        return self._create(mine)


class _Heartbeat:
    """Rewrites the driver's lock every LOCK_HEARTBEAT_S while the driver runs."""

    def __init__(self, lock: DriverLock, mine: dict):
        self.lock, self.mine = lock, mine
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True, name="spiced-lock")
        self.thread.start()

    def _run(self) -> None:
        while not self.stopped.wait(LOCK_HEARTBEAT_S):
            with contextlib.suppress(SpicedError, OSError):
                self.lock.refresh(self.mine)

    def stop(self) -> None:
        self.stopped.set()
        self.thread.join(timeout=5)


def _read_file(path: Path) -> dict:
    try:
        payload = json.loads(path.read_bytes())
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    return payload if isinstance(payload, dict) else {}


def lock_is_stale(holder: dict) -> bool:
    """A lock of a process of this host that no longer runs, or whose heartbeat stopped."""
    beat = holder.get("heartbeat_unix_s")
    if isinstance(beat, int | float) and time.time() - beat > LOCK_STALE_S:
        return True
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


def why_stale(holder: dict) -> str:
    beat = holder.get("heartbeat_unix_s")
    if isinstance(beat, int | float) and time.time() - beat > LOCK_STALE_S:
        return f"its heartbeat stopped {time.time() - beat:.0f} s ago"
    return "that process is no longer running"


def holder_text(holder: dict) -> str:
    if not holder:
        return f"unknown (an unreadable {LOCK_FILE})"
    return (f"pid {holder.get('pid')} on {holder.get('host')} since {holder.get('since')} "
            f"({holder.get('command', '?')})")
