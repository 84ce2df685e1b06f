"""TFRecord framing: round trip, the published CRC32C check values, every damaged-file rule."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from sim.data.tfrecord import (
    TFRecordError,
    encode_record,
    masked_crc32c,
    read_records,
    write_records,
)
from tests.paths import SHARED_DATA

DATA = SHARED_DATA
PAYLOADS = [b"", b"a", b"hello tfrecord", bytes(range(256)) * 40]


def _mask(crc: int) -> int:
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def test_crc32c_matches_the_published_check_values():
    # RFC 3720 B.4 / the CRC catalogue: CRC-32C("123456789") = 0xE3069283, 32 zero bytes ->
    # 0x8A9136AA; the mask is TensorFlow's.
    assert masked_crc32c(b"123456789") == _mask(0xE3069283)
    assert masked_crc32c(bytes(32)) == _mask(0x8A9136AA)


def test_round_trip(tmp_path):
    path = tmp_path / "x.tfrecord"
    assert write_records(path, PAYLOADS) == len(PAYLOADS)
    assert list(read_records(path)) == PAYLOADS
    expected = sum(8 + 4 + len(p) + 4 for p in PAYLOADS)
    assert path.stat().st_size == expected


def test_record_layout_is_length_crc_payload_crc():
    record = encode_record(b"xyz")
    length, length_crc = struct.unpack("<QI", record[:12])
    assert length == 3 and length_crc == masked_crc32c(record[:8])
    assert record[12:15] == b"xyz"
    assert struct.unpack("<I", record[15:])[0] == masked_crc32c(b"xyz")


def test_empty_file_has_no_records(tmp_path):
    path = tmp_path / "empty.tfrecord"
    path.write_bytes(b"")
    assert list(read_records(path)) == []


def _damaged(tmp_path, edit) -> Path:
    data = bytearray(b"".join(encode_record(p) for p in PAYLOADS))
    path = tmp_path / "damaged.tfrecord"
    path.write_bytes(bytes(edit(data)))
    return path


def _flip(data: bytearray, at: int) -> bytearray:
    data[at] ^= 0x40
    return data


# Offsets into the concatenation of PAYLOADS' records: record 2 starts after 16 + 17 bytes.
_R2 = 16 + 17


@pytest.mark.parametrize("edit, fragment, good", [
    (lambda d: d[:_R2 + 5], "truncated header", 2),
    (lambda d: d[:_R2 + 12 + 4], "truncated payload", 2),
    (lambda d: d[:_R2 + 12 + 14 + 2], "truncated payload CRC", 2),
    (lambda d: _flip(d, _R2 + 12 + 3), "payload CRC32C mismatch", 2),
    (lambda d: _flip(d, _R2 + 1), "length CRC32C mismatch", 2),
    (lambda d: _flip(d, _R2 + 9), "length CRC32C mismatch", 2),
    (lambda d: _flip(d, len(d) - 1), "payload CRC32C mismatch", 3),
])
def test_damaged_files_fail_at_the_bad_record(tmp_path, edit, fragment, good):
    path = _damaged(tmp_path, edit)
    records = read_records(path)
    for expected in PAYLOADS[:good]:
        assert next(records) == expected
    with pytest.raises(TFRecordError) as info:
        next(records)
    message = str(info.value)
    assert fragment in message and str(path) in message and f"record {good}" in message


def test_crc_checks_can_be_skipped(tmp_path):
    path = _damaged(tmp_path, lambda d: _flip(d, _R2 + 12 + 3))
    assert len(list(read_records(path, check_crc=False))) == len(PAYLOADS)


def test_impossible_length_is_refused_before_reading(tmp_path):
    length = struct.pack("<Q", 1 << 40)
    path = tmp_path / "huge.tfrecord"
    path.write_bytes(length + struct.pack("<I", masked_crc32c(length)) + b"abc")
    with pytest.raises(TFRecordError, match="impossible record length"):
        list(read_records(path))


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(TFRecordError, match="cannot open"):
        list(read_records(tmp_path / "absent.tfrecord"))


@pytest.mark.shared_data
@pytest.mark.skipif(not (DATA / "womd").is_dir(), reason="../shared/data/womd is absent")
def test_real_shards_frame_one_record_each_and_rewrite_identically(tmp_path):
    for path in sorted((DATA / "womd").glob("*.tfrecord")):
        records = list(read_records(path))
        assert len(records) == 1
        copy = tmp_path / path.name
        write_records(copy, records)
        assert copy.read_bytes() == path.read_bytes()
