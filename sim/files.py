"""Files: atomic replacement (write under a temporary name in the same folder, then rename),
output folders made for one write, append-only JSON-lines files, streamed hashing, write probes
of output folders (a real write and the free space), and the rule that an output never overlaps
an input.

A killed or failed write never leaves a half-written file in place of an older good one, never
leaves its temporary behind when the writer fails with an exception, and names the file it
failed on (an OSError of a full disk names none by itself).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from sim.errors import SpicedError


def nearest_existing(path: str | Path) -> Path:
    """`path` (made absolute) or its closest ancestor that exists: where creating `path` and
    its missing folders would first write."""
    path = Path(path).resolve()
    while not path.exists():
        path = path.parent
    return path


class OverlapError(SpicedError):
    """An output that is one of a command's inputs, lies inside one or holds one."""


def refuse_overlap(output: str | Path, inputs: Iterable[str | Path], flag: str,
                   role: str = "input") -> None:
    """An output is never an input, a path inside one, nor a folder holding one: writing it
    would replace what the command reads, or nest new files into a dataset (which Parquet
    readers of the folder then read as data). `flag` names the output ("OUT", "--out");
    `role` what the inputs are. Paths are compared resolved, so links and `..` do not hide an
    overlap."""
    target = Path(output).resolve()
    for source in inputs:
        resolved = Path(source).resolve()
        if target == resolved:
            raise OverlapError(f"{flag} {output} is an input of this command ({source}); "
                               f"choose another output")
        if target.is_relative_to(resolved):
            raise OverlapError(f"{flag} {output} is inside {role} {source}; choose an output "
                               f"outside it")
        if resolved.is_relative_to(target):
            raise OverlapError(f"{flag} {output} holds {role} {source}; choose an output that "
                               f"does not contain it")


# Below this much free space a disk is full for any output written here (a checkpoint, a
# store's first row group, MLflow's database): the probe refuses it before the work starts.
MIN_FREE_BYTES = 1 << 20


def probe_writable(folder: str | Path, need_bytes: int | None = None) -> None:
    """Create and remove a temporary file in `folder`, then check that its disk has
    `need_bytes` free (default `MIN_FREE_BYTES`); raises OSError when either fails. A real
    write, because `os.access` says yes to root even on a read-only mount; a free-space check,
    because an empty file fits on a full disk."""
    with tempfile.TemporaryFile(dir=folder, prefix=".spiced-write-probe-"):
        pass
    need = MIN_FREE_BYTES if need_bytes is None else need_bytes
    free = shutil.disk_usage(folder).free
    if free < need:
        raise OSError(errno.ENOSPC, f"No space left on device ({free:,} bytes free, "
                                    f"{need:,} needed)", str(folder))


def hash_file(path: str | Path, digest):
    """Feed a file's bytes into a hashlib object, 1 MiB at a time; -> the same object."""
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest


@contextmanager
def naming_path(path: str | Path, *aliases: str | Path) -> Iterator[None]:
    """Within: an OSError that names no file (a write's "No space left on device", pyarrow's
    I/O errors) or names one of `aliases` (a hidden temporary) is given `path`, so its one
    `error:` line says where the write failed."""
    try:
        yield
    except OSError as exc:
        if exc.filename is None or str(exc.filename) in {str(a) for a in aliases}:
            exc.filename = str(path)
        raise


@contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """A temporary path next to `path` to write to; it replaces `path` when the block ends
    without an exception and is removed otherwise. `suffix` keeps an extension that writers
    read the format from (matplotlib: ".png"). A failed write names `path` (`naming_path`)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}{suffix}")
    try:
        with naming_path(path, tmp):
            yield tmp
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextmanager
def made_directory(path: str | Path) -> Iterator[Path]:
    """Make the directory `path` if absent (its parent must exist); a failure within removes it
    again, with what was written into it, when this made it, so a retry does not find a
    half-written output that it must refuse as existing. A folder that existed is kept."""
    path = Path(path)
    made = not path.exists()
    with naming_path(path):
        path.mkdir(exist_ok=True)
    try:
        yield path
    except BaseException:
        if made:
            shutil.rmtree(path, ignore_errors=True)
        raise


class JsonLinesError(SpicedError):
    """A JSON-lines file holds a damaged line other than a last line cut by a kill."""


class JsonLines:
    """An append-only JSON-lines file, one JSON object per line, each appended and flushed as
    it comes (a training curve that a reader sees grow and that survives a kill).

    The one policy for a line cut by a kill: an append writes a whole line with its newline, so
    a kill can cut only the last line, which then lacks its newline. Readers leave such a last
    line out, and opening the file to append removes it first (the next row then starts a line
    of its own). Blank lines are skipped; any other line that is not a JSON object is damage:
    `JsonLinesError` naming the file and line.
    """

    def __init__(self, path: str | Path, fresh: bool = False,
                 keep: Callable[[dict], bool] | None = None):
        """Open for appending: `fresh` starts an empty file; `keep` keeps only the rows it
        accepts (a resumed run drops the rows it trains again). Rewrites are atomic."""
        self.path = Path(path)
        if fresh:
            self._rewrite([])
            return
        text = self.path.read_text() if self.path.exists() else ""
        rows = self._parse(text, self.path)
        if keep is not None:
            self._rewrite([row for row in rows if keep(row)])
        elif text and not text.endswith("\n"):
            self._rewrite(rows)

    def append(self, row: Mapping) -> None:
        with naming_path(self.path), self.path.open("a") as f:
            f.write(json.dumps(dict(row), default=float) + "\n")

    @classmethod
    def read(cls, path: str | Path) -> list[dict]:
        """The rows of a JSON-lines file ([] when it does not exist), without a cut last line."""
        path = Path(path)
        return cls._parse(path.read_text(), path) if path.exists() else []

    @staticmethod
    def _parse(text: str, path: Path | None = None) -> list[dict]:
        lines = text.split("\n")
        cut = lines.pop()  # "" after a final newline; otherwise a last line without one
        rows = [_json_object(line, number, path) for number, line in enumerate(lines, 1)
                if line.strip()]
        if cut.strip():
            try:
                rows.append(_json_object(cut, len(lines) + 1, path))
            except JsonLinesError:
                pass  # a last line cut by a kill: left out
        return rows

    def _rewrite(self, rows: list[dict]) -> None:
        with atomic_path(self.path) as tmp:
            tmp.write_text("".join(json.dumps(row, default=float) + "\n" for row in rows))


def _json_object(line: str, number: int, path: Path | None) -> dict:
    try:
        row = json.loads(line)
    except ValueError:
        row = None
    if not isinstance(row, dict):
        raise JsonLinesError(f"{path}:{number}: not a JSON object")
    return row
