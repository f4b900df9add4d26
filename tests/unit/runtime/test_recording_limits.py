"""What one recording file may hold: robots, channels, records and unpacked bytes, checked as it is read."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
import zstandard

from pepper_pomdp.runtime.recording import (
    Entry,
    ReadLimits,
    RecordingError,
    RecordingWriter,
    read_recording,
)


def _robots(directory: Path, n: int) -> Path:
    with RecordingWriter(directory) as writer:
        for i in range(n):
            writer.write(Entry(10.0 + i, 10.0 + i, f"pepper/r{i}/obs/distance", b'{"band": "near"}'))
    return writer.files[0]


def test_a_file_of_more_robots_than_allowed_is_refused(tmp_path: Path) -> None:
    path = _robots(tmp_path, 5)
    assert len(read_recording(path, ReadLimits(robots=5)).entries) == 5
    with pytest.raises(RecordingError, match=r"more than 4 robots \(--max-robots lifts it\)"):
        read_recording(path, ReadLimits(robots=4))


def test_a_file_of_more_records_than_allowed_is_refused(tmp_path: Path) -> None:
    path = _robots(tmp_path, 50)
    with pytest.raises(RecordingError, match=r"more than 20 records .*--max-messages lifts it"):
        read_recording(path, ReadLimits(records=20))


def test_a_file_that_unpacks_to_more_than_allowed_is_refused_before_unpacking(tmp_path: Path) -> None:
    path = _robots(tmp_path, 50)
    with pytest.raises(RecordingError, match="unpacks to more than 100 bytes"):
        read_recording(path, ReadLimits(unpacked_bytes=100))


def _one_chunk(path: Path, inner: bytes, declared: int) -> None:
    def record(opcode: int, body: bytes) -> bytes:
        return struct.pack("<BQ", opcode, len(body)) + body

    def string(text: str) -> bytes:
        return struct.pack("<I", len(text)) + text.encode()

    data = zstandard.ZstdCompressor().compress(inner)
    chunk = record(0x06, struct.pack("<QQQI", 0, 0, declared, 0) + string("zstd") + struct.pack("<Q", len(data)) + data)
    magic = b"\x89MCAP0\r\n"
    path.write_bytes(
        magic
        + record(0x01, string("") + string("x"))
        + chunk
        + record(0x0F, struct.pack("<I", 0))
        + record(0x02, struct.pack("<QQI", 0, 0, 0))
        + magic
    )


def test_a_chunk_that_unpacks_to_more_than_it_declares_is_not_unpacked_further(tmp_path: Path) -> None:
    path = tmp_path / "lies.mcap"
    _one_chunk(path, b"\0" * (10 << 20), declared=1000)  # says 1000 bytes, holds 10 MiB
    recording = read_recording(path)
    assert not recording.entries and "not the 1000 it declares" in recording.problem


def test_an_empty_file_is_said_to_be_empty(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    assert read_recording(path).problem == "the file is empty"


def test_the_default_limits_grow_with_the_file() -> None:
    limits = ReadLimits()
    small, large = limits.for_file(1000), limits.for_file(100 << 20)
    assert small == (100_000, 64 << 20)
    assert large == ((100 << 20) // 8, 64 * (100 << 20))
