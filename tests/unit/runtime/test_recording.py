"""MCAP recordings on disk: what is written, rotation, and files cut short."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import msgspec
import pytest
from mcap.reader import make_reader

from pepper_pomdp.runtime.recording import (
    Entry,
    RecordingError,
    RecordingWriter,
    read_recording,
    recording_files,
)


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def speech(i: int) -> Entry:
    return Entry(
        1000.0 + i, 999.5 + i, "pepper/r1/obs/speech", json.dumps({"text": f"hello {i}", "stamp": 999.0 + i}).encode()
    )


MIXED = [
    Entry(1.0, 0.9, "pepper/r1/alive/bridge", b'{"alive": true}'),
    Entry(2.0, 1.9, "pepper/r1/obs/distance", b'{"band": "far"}'),
    Entry(
        2.1,
        2.05,
        "pepper/r1/cmd/action",
        b'{"id": "c1", "robot": "r1", "turn": 1, "stratum": "distance", "action": "Call"}',
    ),
    Entry(2.2, 2.15, "pepper/r1/evt/action", b'{"id": "c1", "status": "done"}'),
    Entry(2.3, 2.25, "pepper/r2/state/belief", b'{"robot": "r2", "turn": 1, "strata": []}'),
]


def test_every_message_comes_back_with_its_times_and_a_json_schema_per_channel(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path) as writer:
        for entry in MIXED:
            writer.write(entry)
    (path,) = writer.files
    recording = read_recording(path)
    assert recording.complete and recording.problem == ""
    assert recording.entries == MIXED
    with path.open("rb") as f:
        reader = make_reader(f)  # the standard reader, as Foxglove's tools would read it
        summary = reader.get_summary()
        assert summary is not None
        by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        for schema_message in reader.iter_messages():
            schema, channel, message = schema_message
            assert schema is not None and schema.encoding == "jsonschema"
            jsonschema.validate(json.loads(message.data), json.loads(schema.data))
    assert by_topic["pepper/r1/obs/distance"].name == "distance-observation"
    assert by_topic["pepper/r2/state/belief"].name == "belief-snapshot"
    assert by_topic["pepper/r1/alive/bridge"].name == "Liveliness"


def test_a_stamp_mcap_cannot_hold_is_recorded_at_its_arrival_and_spoils_nothing(tmp_path: Path) -> None:
    """A sender stamping in milliseconds: 1.7e12 s is past MCAP's 64-bit nanoseconds."""
    odd = Entry(2.5, 1.7e12, "pepper/r1/obs/speech", b'{"text": "in ms", "stamp": 1.7e12}')
    with RecordingWriter(tmp_path) as writer:
        for entry in [*MIXED[:2], odd, *MIXED[2:]]:
            writer.write(entry)
    (path,) = writer.files
    recording = read_recording(path)
    assert recording.complete and recording.problem == ""
    assert recording.entries == [*MIXED[:2], odd._replace(publish_time=2.5), *MIXED[2:]]


def test_a_robots_health_is_recorded_without_the_snapshots_schema(tmp_path: Path) -> None:
    health = Entry(3.0, 3.0, "pepper/r1/state/health", b'{"robot": "r1", "dropped": {}, "bridge_alive": true}')
    with RecordingWriter(tmp_path) as writer:
        writer.write(MIXED[4])
        writer.write(health)
    (path,) = writer.files
    assert read_recording(path).entries == [MIXED[4], health]
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schema_of = {c.topic: c.schema_id for c in summary.channels.values()}
    assert summary.schemas[schema_of["pepper/r2/state/belief"]].name == "belief-snapshot"
    assert summary.schemas[schema_of["pepper/r1/state/health"]].name == "robot-health"  # not a belief snapshot


def test_files_rotate_by_size(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path, max_bytes=4000, flush_every=0.0) as writer:
        for i in range(300):
            writer.write(speech(i))
    assert len(writer.files) > 2
    read = [e for f in writer.files for e in read_recording(f).entries]
    assert read == [speech(i) for i in range(300)]
    assert all(read_recording(f).complete for f in writer.files)
    assert recording_files([str(tmp_path)]) == sorted(writer.files)


def test_files_rotate_by_age(tmp_path: Path) -> None:
    clock = Clock()
    with RecordingWriter(tmp_path, max_seconds=60.0, clock=clock) as writer:
        for i in range(10):
            clock.now = i * 25.0  # 0, 25, 50 | 75, 100 | ...
            writer.write(speech(i))
    assert [len(read_recording(f).entries) for f in writer.files] == [3, 3, 3, 1]


def test_a_writer_that_dies_leaves_a_file_read_up_to_the_last_flush(tmp_path: Path) -> None:
    clock = Clock()
    writer = RecordingWriter(tmp_path, flush_every=1.0, clock=clock)
    for i in range(50):
        clock.now = i * 0.1  # flushed at t = 1.0, 2.0, ... after the message of that time
        writer.write(speech(i))
    (path,) = writer.files
    # What is on disk now is what a SIGKILL would leave: only what was flushed.
    data = path.read_bytes()
    writer.close()
    dead = tmp_path / "dead.mcap"
    dead.write_bytes(data)
    recording = read_recording(dead)
    assert not recording.complete and "summary" in recording.problem
    assert recording.entries == [speech(i) for i in range(41)]
    # Cut in the middle of a chunk as well: everything before it is still there.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 50])
    partial = read_recording(cut)
    assert partial.problem and partial.entries == [speech(i) for i in range(len(partial.entries))]
    assert len(partial.entries) >= 30


def test_not_a_recording_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("not an mcap file at all")
    with pytest.raises(RecordingError, match=r"notes.mcap: not an MCAP file"):
        read_recording(bad)
    with pytest.raises(RecordingError, match=r"missing.mcap: no such recording"):
        recording_files([str(tmp_path / "missing.mcap")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match=r"no .mcap file in this directory"):
        recording_files([str(tmp_path / "empty")])


def test_the_services_settings_are_kept_in_every_file_and_read_back(tmp_path: Path) -> None:
    from pepper_pomdp.cli.replay import recorded_settings
    from pepper_pomdp.config import parse_config
    from pepper_pomdp.runtime.recording import SERVICE_METADATA

    settings = parse_config(b"[turns]\nwindow = { default = 0.25, speech = 0.75 }\n", "demo.toml")
    clock = Clock()
    meta = {"config": msgspec.json.encode(settings).decode(), "source": settings.source}
    with RecordingWriter(tmp_path, max_seconds=10, clock=clock, metadata={SERVICE_METADATA: meta}) as writer:
        writer.write(speech(1))
        clock.now = 11.0  # a second file: it carries the settings too, read on its own
        writer.write(speech(2))
    recordings = [read_recording(path) for path in writer.files]
    assert len(recordings) == 2 and all(r.metadata[SERVICE_METADATA] == meta for r in recordings)
    again = recorded_settings(recordings[1:])
    assert again is not None and again.turns.window == {"default": 0.25, "speech": 0.75}
    assert again.source == "demo.toml"
    with RecordingWriter(tmp_path / "plain") as plain:  # as `pepper-pomdp record` writes: no settings
        plain.write(speech(3))
    assert recorded_settings([read_recording(p) for p in plain.files]) is None
