"""TFRecord framing: read and write records with their CRC32C checks, without TensorFlow.

A TFRecord file is a sequence of records, each laid out as
    uint64 length (little-endian) | uint32 masked CRC32C of the 8 length bytes |
    payload (length bytes)        | uint32 masked CRC32C of the payload
where masked(c) = ((c >> 15) | (c << 17)) + 0xA282EAD8 (mod 2**32), as in TensorFlow's
`tensorflow/core/lib/hash/crc32c.h`. Readers stream one record at a time, so a shard of any
size is read in constant memory (one record at a time).

Public API (reused by the importers and the realism metric):
    read_records(path, check_crc=True) -> Iterator[bytes]
    write_records(path, records)       -> number of records written
    masked_crc32c(data)                -> int
Any framing problem raises `TFRecordError` naming the file, the record index and the byte offset.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

import google_crc32c

from sim.errors import SourceError

_MASK_DELTA = 0xA282EAD8
_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")
# A length above this is certainly a corrupt header, not a record: refuse it before allocating.
MAX_RECORD_BYTES = 1 << 31


class TFRecordError(SourceError):
    """A TFRecord file is truncated, has a bad CRC, or has an impossible record length."""


def masked_crc32c(data: bytes) -> int:
    """TensorFlow's masked CRC32C of `data` (uint32)."""
    crc = google_crc32c.value(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def starts_like_tfrecord(path: str | Path) -> bool:
    """Whether a file's first record header checks (an empty file counts: no records).
    Tells a file of another format (JSON, a store's parquet) from a damaged TFRecord file."""
    with Path(path).open("rb") as handle:
        header = handle.read(_HEADER.size)
    if not header:
        return True
    return len(header) == _HEADER.size and masked_crc32c(header[:8]) == _HEADER.unpack(header)[1]


def read_records(path: str | Path, check_crc: bool = True) -> Iterator[bytes]:
    """Yield each record's payload in file order; raise `TFRecordError` at the first bad record.

    Records before a bad one are yielded normally, so a caller can tell how far a damaged file
    was readable. `check_crc=False` skips both CRC checks (framing is still checked).
    """
    path = Path(path)
    try:
        handle = path.open("rb")
    except OSError as exc:
        raise TFRecordError(f"{path}: cannot open ({exc.strerror})") from exc
    with handle:
        index, offset = 0, 0
        while True:
            header = handle.read(_HEADER.size)
            if not header:
                return
            payload = _read_one(handle, header, check_crc, _Where(path, index, offset))
            offset += _HEADER.size + len(payload) + _FOOTER.size
            index += 1
            yield payload


class _Where:
    """Where a record starts, for error messages."""

    def __init__(self, path: Path, index: int, offset: int) -> None:
        self.path, self.index, self.offset = path, index, offset

    def fail(self, reason: str) -> TFRecordError:
        return TFRecordError(f"{self.path}: record {self.index} at byte {self.offset}: {reason}")


def _read_one(handle, header: bytes, check_crc: bool, where: _Where) -> bytes:
    if len(header) < _HEADER.size:
        raise where.fail(f"truncated header ({len(header)} of {_HEADER.size} bytes)")
    length, length_crc = _HEADER.unpack(header)
    if check_crc and masked_crc32c(header[:8]) != length_crc:
        raise where.fail("length CRC32C mismatch (corrupted header)")
    if length > MAX_RECORD_BYTES:
        raise where.fail(f"impossible record length {length}")
    payload = handle.read(length)
    if len(payload) < length:
        raise where.fail(f"truncated payload ({len(payload)} of {length} bytes)")
    footer = handle.read(_FOOTER.size)
    if len(footer) < _FOOTER.size:
        raise where.fail("truncated payload CRC")
    if check_crc and masked_crc32c(payload) != _FOOTER.unpack(footer)[0]:
        raise where.fail("payload CRC32C mismatch (corrupted data)")
    return payload


def encode_record(payload: bytes) -> bytes:
    """One framed record: header, payload, footer."""
    length = struct.pack("<Q", len(payload))
    return (length + struct.pack("<I", masked_crc32c(length)) + payload
            + _FOOTER.pack(masked_crc32c(payload)))


def write_records(path: str | Path, records: Iterable[bytes]) -> int:
    """Write payloads as a TFRecord file at `path` (replacing it); return how many were written."""
    count = 0
    with Path(path).open("wb") as handle:
        for payload in records:
            handle.write(encode_record(bytes(payload)))
            count += 1
    return count
