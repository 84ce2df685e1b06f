"""A sweep's record of truth behind a URI (`--storage`), through `pyarrow.fs`: a local folder
or `file://`, `s3://bucket/prefix` (endpoint, region and credentials from the usual AWS
environment variables, `AWS_ENDPOINT_URL` for MinIO, R2 or Ceph), `gs://`, `hdfs://`.

Objects are named by paths relative to the storage root with `/` separators, the sweep
directory's own layout (sweeps.ledger). Every write is whole or absent: on a local filesystem
it goes to a temporary name beside its target (`.NAME.tmp-TOKEN`, git-ignored) and is renamed;
an object store makes a single object visible only once its upload completes. Streams are
opened with `compression=None` (pyarrow would otherwise (de)compress by the name's extension).
Every failure of the filesystem becomes a `StorageError` of one line naming the URI and the
object.
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from pathlib import Path

import pyarrow.fs as pafs

from sim.errors import SpicedError
from sim.files import hash_file

TMP_MARK = ".tmp-"  # in every temporary name; listings leave such objects out
BLOCK_BYTES = 1 << 20


class StorageError(SpicedError):
    """Storage cannot be reached, read or written."""


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300]


class Storage:
    """One storage root: a filesystem and a base path in it."""

    def __init__(self, uri: str | Path):
        self.uri = str(uri)
        try:
            if "://" in self.uri:
                self.fs, base = pafs.FileSystem.from_uri(self.uri)
            else:  # a folder: named by its absolute path, wherever the command ran
                self.fs, base = pafs.LocalFileSystem(), str(Path(self.uri).resolve())
                self.uri = base
        except (OSError, ValueError, TypeError) as exc:
            raise StorageError(f"storage {self.uri}: {_one_line(exc)}") from None
        self.base = base.rstrip("/")
        self.is_local = isinstance(self.fs, pafs.LocalFileSystem)

    def __repr__(self) -> str:
        return f"Storage({self.uri!r})"

    def same_folder(self, folder: Path) -> bool:
        """Whether this storage is the local folder `folder` itself (no --storage)."""
        return self.is_local and Path(self.base) == Path(folder).resolve()

    def path(self, rel: str) -> str:
        return f"{self.base}/{rel}" if rel else self.base

    def local_path(self, rel: str) -> Path:
        """The file behind `rel` on a local filesystem (is_local only)."""
        return Path(self.path(rel))

    # ------------------------------------------------------------------ reading

    def read_bytes(self, rel: str) -> bytes | None:
        """An object's bytes, None when it does not exist."""
        return self._read(rel, lambda stream: stream.read())

    def _read(self, rel: str, consume):
        """`consume(stream)` of an object opened for reading; None when it does not exist."""
        try:
            with self.fs.open_input_stream(self.path(rel), compression=None) as stream:
                return consume(stream)
        except FileNotFoundError:
            return None
        except OSError as exc:
            if _not_found(exc):
                return None
            raise StorageError(f"cannot read {rel} from storage {self.uri}: "
                               f"{_one_line(exc)}") from None

    def read_json(self, rel: str) -> object | None:
        """A JSON object's value; None when it does not exist or is not valid JSON."""
        data = self.read_bytes(rel)
        if data is None:
            return None
        try:
            return json.loads(data)
        except (ValueError, UnicodeDecodeError):
            return None

    def exists(self, rel: str) -> bool:
        return self.info(rel) is not None

    def info(self, rel: str) -> int | None:
        """An object's size in bytes; None when it does not exist (or is a folder)."""
        try:
            info = self.fs.get_file_info(self.path(rel))
        except OSError as exc:
            raise StorageError(f"cannot reach {rel} in storage {self.uri}: "
                               f"{_one_line(exc)}") from None
        return info.size if info.type == pafs.FileType.File else None

    def sizes(self, prefix: str) -> dict[str, int]:
        """Every object under `prefix` (relative to it) with its size; temporary names are
        left out; a prefix that does not exist holds none."""
        selector = pafs.FileSelector(self.path(prefix), recursive=True, allow_not_found=True)
        try:
            infos = self.fs.get_file_info(selector)
        except OSError as exc:
            raise StorageError(f"cannot list {prefix or '/'} in storage {self.uri}: "
                               f"{_one_line(exc)}") from None
        root = self.path(prefix).rstrip("/") + "/"
        return {info.path[len(root):]: info.size for info in infos
                if info.type == pafs.FileType.File and TMP_MARK not in info.base_name}

    def children(self, prefix: str) -> list[str]:
        """Names directly under `prefix` (objects and folders)."""
        selector = pafs.FileSelector(self.path(prefix), recursive=False, allow_not_found=True)
        try:
            return sorted(info.base_name for info in self.fs.get_file_info(selector)
                          if TMP_MARK not in info.base_name)
        except OSError as exc:
            raise StorageError(f"cannot list {prefix} in storage {self.uri}: "
                               f"{_one_line(exc)}") from None

    def digest(self, rel: str) -> str | None:
        """sha256 of an object's bytes, streamed; None when it does not exist."""
        if self.is_local:
            path = self.local_path(rel)
            return hash_file(path, hashlib.sha256()).hexdigest() if path.is_file() else None
        def stream_digest(stream) -> str:
            sha = hashlib.sha256()
            for block in iter(lambda: stream.read(BLOCK_BYTES), b""):
                sha.update(block)
            return sha.hexdigest()

        return self._read(rel, stream_digest)

    # ------------------------------------------------------------------ writing

    def write_bytes(self, rel: str, data: bytes) -> None:
        """Write one object whole (or leave the old one in place)."""
        self._write(rel, lambda stream: stream.write(data))

    def write_json(self, rel: str, payload) -> None:
        self.write_bytes(rel, json.dumps(payload, indent=1, default=float).encode())

    def put_file(self, local: Path, rel: str) -> None:
        """Upload a local file to `rel`, whole or not at all."""
        def copy(stream) -> None:
            with open(local, "rb") as source:
                for block in iter(lambda: source.read(BLOCK_BYTES), b""):
                    stream.write(block)
        self._write(rel, copy)

    def get_file(self, rel: str, local: Path) -> None:
        """Download `rel` to a local file (a temporary name, then renamed)."""
        local.parent.mkdir(parents=True, exist_ok=True)
        tmp = local.with_name(f".{local.name}{TMP_MARK}{uuid.uuid4().hex[:8]}")
        try:
            with self.fs.open_input_stream(self.path(rel), compression=None) as stream, \
                    open(tmp, "wb") as sink:
                for block in iter(lambda: stream.read(BLOCK_BYTES), b""):
                    sink.write(block)
            os.replace(tmp, local)
        except OSError as exc:
            raise StorageError(f"cannot fetch {rel} from storage {self.uri} to {local}: "
                               f"{_one_line(exc)}") from None
        finally:
            tmp.unlink(missing_ok=True)

    def _write(self, rel: str, fill) -> None:
        target = self.path(rel)
        try:
            if not self.is_local:  # an object appears only when its upload completes
                with self.fs.open_output_stream(target, compression=None) as stream:
                    fill(stream)
                return
            parent, name = target.rsplit("/", 1)
            self.fs.create_dir(parent, recursive=True)
            tmp = f"{parent}/.{name}{TMP_MARK}{uuid.uuid4().hex[:8]}"
            try:
                with self.fs.open_output_stream(tmp, compression=None) as stream:
                    fill(stream)
                self.fs.move(tmp, target)
            finally:
                _delete_quietly(self.fs, tmp)
        except OSError as exc:
            raise StorageError(f"cannot write {rel} to storage {self.uri}: "
                               f"{_one_line(exc)}") from None

    def delete(self, rel: str) -> None:
        """Remove an object if it exists."""
        try:
            self.fs.delete_file(self.path(rel))
        except FileNotFoundError:
            pass
        except OSError as exc:
            if not _not_found(exc):
                raise StorageError(f"cannot delete {rel} in storage {self.uri}: "
                                   f"{_one_line(exc)}") from None

    def delete_tree(self, prefix: str) -> None:
        """Remove everything under `prefix` (never following links: a link is removed, not
        its target)."""
        if self.is_local:
            _remove_local_tree(self.local_path(prefix))
            return
        for rel in self.sizes(prefix):
            self.delete(f"{prefix}/{rel}")

    def check_writable(self) -> None:
        """Write, read back and delete a probe object: storage unreachable or not writable ->
        StorageError (nothing is left behind)."""
        rel = f".spiced-probe{TMP_MARK}{uuid.uuid4().hex[:8]}"
        token = uuid.uuid4().hex.encode()
        self.write_bytes(rel, token)
        try:
            if self.read_bytes(rel) != token:
                raise StorageError(f"storage {self.uri} does not read back what was written")
        finally:
            self.delete(rel)


def _not_found(exc: OSError) -> bool:
    text = str(exc)
    return "Path does not exist" in text or "NoSuchKey" in text or "not found" in text.lower()


def _delete_quietly(fs, path: str) -> None:
    try:
        fs.delete_file(path)
    except OSError:
        pass


def _remove_local_tree(path: Path) -> None:
    """rmtree that removes links instead of following them, and names what it cannot remove."""
    if path.is_symlink() or path.is_file():
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise StorageError(f"cannot remove {path}: {exc.strerror or exc}") from None
        return
    if not path.exists():
        return
    for child in path.iterdir():
        _remove_local_tree(child)
    try:
        path.rmdir()
    except OSError as exc:
        raise StorageError(f"cannot remove {path}: {exc.strerror or exc}") from None


def storage_cache(uri: str) -> Path:
    """The local folder where commands that only read a sweep's storage (status, log, gc,
    reports) keep what they fetch, one per storage URI."""
    return Path("runs") / "storage-cache" / hashlib.sha256(uri.encode()).hexdigest()[:12]


def open_storage(uri: str | Path | None, work: Path) -> Storage:
    """The storage of a sweep: `uri`, or the working copy itself when there is none."""
    return Storage(uri if uri is not None else work)


def fetch_tree(uri: str, local: Path, check=None) -> Path:
    """Every object under `uri` copied into the folder `local` (once: a folder already there
    is used as it is); `check(folder)` vets the copy before it takes its name. -> `local`."""
    if local.is_dir():
        return local
    source = Storage(uri)
    files = source.sizes("")
    if not files:
        raise StorageError(f"{uri} holds nothing (or cannot be listed)")
    scratch = local.with_name(f".{local.name}{TMP_MARK}{uuid.uuid4().hex[:8]}")
    try:
        for rel in sorted(files):
            source.get_file(rel, scratch / rel)
        if check is not None:
            check(scratch)
        os.replace(scratch, local)
    finally:
        if scratch.exists():
            _remove_local_tree(scratch)
    return local
