"""Recordings of the bus as MCAP files: writing (with rotation) and reading (even a cut-off file).

One MCAP channel per key expression (``pepper/r1/obs/speech``), JSON
messages, and a JSON Schema per channel: the project's own schema files
(``schemas/*.schema.json``) for observations, commands, results and
beliefs, and a small one for liveliness changes (``{"alive": true}``).
Each message's ``log_time`` is its bus time (zenoh's timestamp, or the
recorder's clock for a sample without one) and its ``publish_time`` the
sender's own ``stamp`` from the payload (the bus time when it has none).

A recording made inside the service (``serve --record``) also carries the
service's settings, as MCAP metadata named ``SERVICE_METADATA`` (the
configuration as JSON, under ``config``), so that ``replay --check`` can
run the recorded dialogue again under the settings it ran with.

Crash safety: messages are written in chunks, and the chunk in progress is
closed and flushed to the file at least every ``flush_every`` seconds, so
a recorder killed without warning leaves a file that ``read_recording``
reads up to the last flush (the file then has no summary at its end,
which MCAP allows readers to do without).
"""

from __future__ import annotations

import io
import math
import os
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path
from typing import IO, NamedTuple

from pepper_pomdp.errors import PepperPomdpError
from pepper_pomdp.schemas import keys

__all__ = [
    "SERVICE_METADATA",
    "Entry",
    "Recording",
    "RecordingError",
    "ReadLimits",
    "RecordingWriter",
    "read_recording",
    "recording_files",
]

PROFILE = ""  # no ROS profile: plain JSON messages
SERVICE_METADATA = "pepper-pomdp/service"
_INSTALL = "the mcap package is needed to record and replay: pip install mcap (or pip install pepper-pomdp)"


class RecordingError(PepperPomdpError):
    """Raised when a recording cannot be written or read."""


class Entry(NamedTuple):
    """One recorded message: its bus time, the sender's stamp, its key and payload (Unix seconds)."""

    log_time: float
    publish_time: float
    key: str
    payload: bytes


#: The schema file of each robot key's messages, by (channel, name); "*" for any name.
_SCHEMA_FILES = {
    ("state", "belief"): "belief-snapshot",
    ("state", "bridge"): "bridge-health",
    ("state", "health"): "robot-health",
    ("state", "owner"): "handover",
    ("cfg", "catalogue"): "catalogue",
    ("cmd", "*"): "action-command",
    ("evt", "*"): "action-result",
}


def schema_name(key: str) -> str | None:
    """The schema file (without ``.schema.json``) of a key's messages, None for liveliness."""
    try:
        parsed = keys.parse(key)
    except ValueError:
        return ""  # not a robot's key: recorded without a schema
    if parsed.channel == "alive":
        return None
    if parsed.channel == "obs":
        return f"{parsed.name}-observation"
    found = _SCHEMA_FILES.get((parsed.channel, parsed.name)) or _SCHEMA_FILES.get((parsed.channel, "*"))
    return found if found is not None else f"{parsed.channel}-{parsed.name}"


def _schema(name: str | None) -> tuple[str, bytes]:
    if name is None:  # a token's changes, as the recorder writes them (schemas.Liveliness)
        return "Liveliness", resources.files("pepper_pomdp.schemas").joinpath("liveliness.schema.json").read_bytes()
    try:
        data = resources.files("pepper_pomdp.schemas").joinpath(f"{name}.schema.json").read_bytes()
    except FileNotFoundError:
        return name, b""  # a key of no known kind: recorded without a schema
    return name, data


#: MCAP's times are unsigned 64-bit nanoseconds: up to the year 2554.
_MAX_NS = 2**64 - 1


def _ns(seconds: float) -> int | None:
    """Unix seconds as MCAP's nanoseconds; None for a time it cannot hold (a stamp in ms, say)."""
    if not math.isfinite(seconds):
        return None
    ns = int(round(seconds * 1e9))
    return ns if 0 <= ns <= _MAX_NS else None


class RecordingWriter:
    """Writes entries into MCAP files in ``directory``, starting a new file by size or age."""

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        prefix: str = "pepper",
        max_bytes: int | None = None,
        max_seconds: float | None = None,
        flush_every: float = 1.0,
        chunk_size: int = 256 * 1024,
        clock: Callable[[], float] = time.monotonic,
        metadata: dict[str, dict[str, str]] | None = None,
    ) -> None:
        try:
            from mcap.writer import Writer  # noqa: F401
        except ImportError:
            raise RecordingError(_INSTALL) from None
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(f"{self.directory}: cannot make the recording directory: {exc.strerror}") from None
        self.prefix = prefix
        self.max_bytes = max_bytes
        self.max_seconds = max_seconds
        self.flush_every = flush_every
        self.chunk_size = chunk_size
        self.clock = clock
        #: MCAP metadata records written at the start of every file (name -> string map).
        self.metadata = dict(metadata or {})
        self.files: list[Path] = []
        self.messages = 0
        self._file: _OpenFile | None = None

    def write(self, entry: Entry) -> None:
        now = self.clock()
        current = self._file
        if current is not None and self._due_rotation(current, now):
            self._finish()
            current = None
        if current is None:
            current = self._file = self._open(now)
        current.add(entry)
        self.messages += 1
        if now - current.flushed >= self.flush_every:
            current.flush(now)

    def tick(self) -> None:
        """Flush what is waiting if it is due (call this when no message has come for a while)."""
        now = self.clock()
        if self._file is not None:
            if self._due_rotation(self._file, now):
                self._finish()
            elif now - self._file.flushed >= self.flush_every:
                self._file.flush(now)

    def close(self) -> None:
        self._finish()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _due_rotation(self, current: _OpenFile, now: float) -> bool:
        if self.max_seconds is not None and now - current.opened >= self.max_seconds:
            return True
        return self.max_bytes is not None and current.size() >= self.max_bytes

    def _open(self, now: float) -> _OpenFile:
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        path = self.directory / f"{self.prefix}-{stamp}-{len(self.files) + 1:03d}.mcap"
        try:
            stream = open(path, "xb")
        except OSError as exc:
            raise RecordingError(f"{path}: cannot create the recording: {exc.strerror}") from None
        self.files.append(path)
        return _OpenFile(path, stream, self.chunk_size, now, self.metadata)

    def _finish(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class _OpenFile:
    def __init__(
        self, path: Path, stream: IO[bytes], chunk_size: int, now: float, metadata: dict[str, dict[str, str]]
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = path
        self.stream = stream
        self.writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="pepper-pomdp")
        for name, values in metadata.items():
            self.writer.add_metadata(name, values)
        self.channels: dict[str, int] = {}
        self.schemas: dict[str | None, int] = {}
        self.sequence = 0
        self.opened = now
        self.flushed = now
        self.writer.flush()  # the header is on disk at once: even an empty recording is readable

    def size(self) -> int:
        return self.stream.tell()

    def add(self, entry: Entry) -> None:
        channel = self.channels.get(entry.key)
        if channel is None:
            name = schema_name(entry.key)
            schema = self.schemas.get(name)
            if schema is None:
                title, data = _schema(name)
                schema = self.schemas[name] = self.writer.register_schema(title, "jsonschema", data) if data else 0
            channel = self.channels[entry.key] = self.writer.register_channel(entry.key, "json", schema)
        self.sequence += 1
        # Checked before anything is written: a time MCAP cannot hold would fail half-way
        # through the record and leave the chunk, and the messages in it, unreadable.
        log_time = _ns(entry.log_time) or 0
        publish_time = _ns(entry.publish_time)
        self.writer.add_message(
            channel, log_time, entry.payload, log_time if publish_time is None else publish_time, self.sequence
        )

    def flush(self, now: float) -> None:
        self.writer.flush()
        self.flushed = now

    def close(self) -> None:
        try:
            self.writer.finish()
        finally:
            self.stream.close()


@dataclass
class Recording:
    """What a file holds: its entries in file order, and whether it ended before its summary."""

    path: Path
    entries: list[Entry] = field(default_factory=list)
    complete: bool = True
    problem: str = ""
    #: The file's MCAP metadata records, by name (e.g. ``SERVICE_METADATA``).
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def messages(self) -> Iterator[tuple[float, str, bytes]]:
        """(bus time, key, payload) of every entry: the form ``dialogue`` reads."""
        for e in self.entries:
            yield e.log_time, e.key, e.payload


#: Robots one recording file may hold: the service serves 1,000 robots at once by default
#: (``[limits] robots``), and a recorder beside it sees no more in one file; a file that
#: claims far more (50,000 robots in a few megabytes) is made up, and every robot costs
#: a dialogue to replay. ``--max-robots`` lifts it.
MAX_ROBOTS = 1000
#: Channels per robot allowed (a robot uses about a dozen: its observations, command,
#: result, belief, health and liveliness keys).
CHANNELS_PER_ROBOT = 64
#: Records (messages, channels, ...) a file may hold whatever its size: a few seconds of
#: replaying or learning. Beyond it, one record per 8 bytes of the file: our recorder's
#: messages take about 50 bytes each once compressed (a dialogue recorded 20 times over,
#: in 256 KiB chunks), so a real file is far within it, while a compressed bomb's
#: millions of records in kilobytes are not. ``--max-messages`` sets a fixed number instead.
MIN_RECORDS = 100_000
BYTES_PER_RECORD = 8
#: A file may unpack to this many times its size, or to the cap on files read whole
#: (``PEPPER_POMDP_MAX_FILE_BYTES``, 64 MiB) if more. JSON compresses 3 to 10 times;
#: a compressed bomb unpacks thousands of times its size.
MAX_EXPANSION = 64


@dataclass(frozen=True, slots=True)
class ReadLimits:
    """What one recording file may hold; None: derived from the file's size (see the constants)."""

    robots: int = MAX_ROBOTS
    records: int | None = None
    unpacked_bytes: int | None = None

    def for_file(self, size: int) -> tuple[int, int]:
        """(records, unpacked bytes) allowed for a file of ``size`` bytes."""
        from pepper_pomdp.files import max_file_bytes

        records = self.records if self.records is not None else max(MIN_RECORDS, size // BYTES_PER_RECORD)
        unpacked = (
            self.unpacked_bytes if self.unpacked_bytes is not None else max(max_file_bytes(), MAX_EXPANSION * size)
        )
        return records, unpacked


_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")


class _Reading:
    """One file's records, counted against its limits as they come."""

    def __init__(self, out: Recording, limits: ReadLimits, size: int) -> None:
        self.out = out
        self.limits = limits
        self.max_records, self.max_unpacked = limits.for_file(size)
        self.records = 0
        self.unpacked = 0
        self.topics: dict[int, str] = {}
        self.robots: set[str] = set()

    def over(self, what: str, flag: str) -> RecordingError:
        return RecordingError(f"{self.out.path}: {what} ({flag}); not read further")

    def count(self) -> None:
        self.records += 1
        if self.records > self.max_records:
            raise self.over(f"more than {self.max_records} records for a file of its size", "--max-messages lifts it")

    def channel(self, channel_id: int, topic: str) -> None:
        if channel_id not in self.topics and len(self.topics) >= self.limits.robots * CHANNELS_PER_ROBOT:
            raise self.over(
                f"more than {self.limits.robots * CHANNELS_PER_ROBOT} channels "
                f"({CHANNELS_PER_ROBOT} per robot allowed)",
                "--max-robots lifts it",
            )
        try:
            robot = keys.robot_of(topic)
        except ValueError:
            robot = None  # not a robot's key
        if robot is not None and robot not in self.robots:
            if len(self.robots) >= self.limits.robots:
                raise self.over(f"more than {self.limits.robots} robots", "--max-robots lifts it")
            self.robots.add(robot)
        self.topics[channel_id] = topic

    def message(self, channel_id: int, log_time: int, publish_time: int, payload: bytes) -> None:
        topic = self.topics.get(channel_id)
        if topic is not None:
            self.out.entries.append(Entry(log_time / 1e9, publish_time / 1e9, topic, payload))

    def chunk(self, compression: str, data: bytes, size: int) -> None:
        """A chunk's records: its declared size checked against what is left before it is unpacked."""
        if size > self.max_unpacked - self.unpacked:
            raise self.over(
                f"unpacks to more than {self.max_unpacked} bytes ({MAX_EXPANSION} times its size, or the cap on files)",
                "set PEPPER_POMDP_MAX_FILE_BYTES to allow more",
            )
        self.unpacked += size
        if compression == "zstd":
            import zstandard

            # Read up to one byte past the declared size, whatever the frame says of itself.
            reader = zstandard.ZstdDecompressor().stream_reader(data)
            parts: list[bytes] = []
            got = 0
            while got <= size and (piece := reader.read(size + 1 - got)):
                parts.append(piece)
                got += len(piece)
            unpacked = b"".join(parts)
        elif compression == "lz4":
            import lz4.frame

            unpacked = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
        elif compression == "":
            unpacked = data
        else:
            raise ValueError(f"unknown compression {compression!r}")
        if len(unpacked) != size:
            raise ValueError(f"a chunk unpacks to {len(unpacked)} bytes, not the {size} it declares")
        self.inner(unpacked)

    def inner(self, data: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.opcode import Opcode
        from mcap.records import Channel

        pos, end = 0, len(data)
        while pos < end:
            if pos + _RECORD_HEAD.size > end:
                raise ValueError("a record in a chunk is cut short")
            opcode, length = _RECORD_HEAD.unpack_from(data, pos)
            pos += _RECORD_HEAD.size
            if length > end - pos:
                raise ValueError("a record in a chunk runs past its end")
            self.count()
            if opcode == Opcode.CHANNEL:
                record = Channel.read(ReadDataStream(io.BytesIO(data[pos : pos + length])))
                self.channel(record.id, record.topic)
            elif opcode == Opcode.MESSAGE and length >= _MESSAGE_HEAD.size:
                channel_id, _, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, pos)
                self.message(channel_id, log_time, publish_time, data[pos + _MESSAGE_HEAD.size : pos + length])
            pos += length


def read_recording(path: str | os.PathLike[str], limits: ReadLimits | None = None) -> Recording:
    """Every message of an MCAP file, in file order; a file cut short is read up to where it breaks.

    What a file may hold is bounded (``limits``): over a bound, a ``RecordingError`` says which
    and how to lift it, before what is over it is unpacked or kept.
    """
    try:
        from mcap.exceptions import EndOfFile, InvalidMagic, McapError
        from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata
        from mcap.stream_reader import StreamReader
    except ImportError:
        raise RecordingError(_INSTALL) from None
    path = Path(path)
    out = Recording(path, complete=False)
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size == 0:
                out.problem = "the file is empty"
                return out
            reading = _Reading(out, limits or ReadLimits(), size)
            try:
                # No record is longer than the file: a length that says otherwise is not read.
                for record in StreamReader(f, emit_chunks=True, record_size_limit=size).records:
                    reading.count()
                    if isinstance(record, Chunk):
                        reading.chunk(record.compression, record.data, record.uncompressed_size)
                    elif isinstance(record, Channel):
                        reading.channel(record.id, record.topic)
                    elif isinstance(record, Message):
                        reading.message(record.channel_id, record.log_time, record.publish_time, bytes(record.data))
                    elif isinstance(record, Metadata):
                        out.metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, DataEnd | Footer):
                        out.complete = True
            except InvalidMagic as exc:
                raise RecordingError(f"{path}: not an MCAP file ({exc})") from None
            except EndOfFile:
                out.problem = (
                    "the file ends without its summary (its recorder did not close it); read to the last flush"
                )
            except RecordingError:
                raise
            except (McapError, Exception) as exc:  # a record cut in the middle fails in struct or the decompressor
                out.problem = f"the file ends in the middle of a record ({type(exc).__name__}: {exc}); read up to it"
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read the recording: {exc.strerror}") from None
    if not out.complete and not out.problem:
        out.problem = "the file has no summary (its recorder did not close it); read to its end"
    return out


def recording_files(paths: list[str]) -> list[Path]:
    """The MCAP files named, a directory standing for the ``*.mcap`` files in it (sorted)."""
    files: list[Path] = []
    for name in paths:
        p = Path(name)
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise RecordingError(f"{p}: no .mcap file in this directory")
            files += found
        elif p.exists():
            files.append(p)
        else:
            raise RecordingError(f"{p}: no such recording")
    return files
