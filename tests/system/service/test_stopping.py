"""SIGTERM and SIGINT stop ``serve --record`` and ``record`` cleanly: exit status 0, the recording's file closed."""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from pepper_pomdp.runtime.recording import read_recording
from tests.support.processes import Process
from tests.support.zenoh_probe import Probe, free_port

CLI = [sys.executable, "-m", "pepper_pomdp"]


def _one_turn(probe: Probe, robot: str = "r1") -> None:
    """An observation the service answers (a belief snapshot and a command), once the peers have met."""
    time.sleep(1.5)  # the recorder's subscriptions reach the service through its session
    probe.put(robot, "distance", {"band": "far"})
    deadline = time.monotonic() + 10
    while not probe.of(robot, "belief"):
        assert time.monotonic() < deadline, "the service never answered"
        time.sleep(0.05)
    time.sleep(0.5)  # more than the recorder's batch period


def _closed_recording_of_one_turn(directory: Path) -> None:
    (path,) = directory.glob("*.mcap")
    recording = read_recording(path)
    assert recording.complete, recording.problem  # closed with its summary, not cut at a flush
    recorded = {e.key for e in recording.entries}
    assert {"pepper/r1/obs/distance", "pepper/r1/state/belief", "pepper/r1/cmd/action"} <= recorded


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def service(endpoint: str) -> Iterator[Process]:
    proc = Process([*CLI, "serve", "--listen", endpoint], ready="service ready")
    try:
        yield proc
    finally:
        proc.stop()


def test_serve_record_stops_on_sigterm_with_its_recording_closed(tmp_path: Path, endpoint: str) -> None:
    recordings = tmp_path / "recordings"
    served = Process(
        [*CLI, "serve", "--listen", endpoint, "--record", str(recordings), "--log-format", "json"],
        ready='"event": "recording"',
    )
    probe = Probe(endpoint)
    try:
        _one_turn(probe)
        served.proc.send_signal(signal.SIGTERM)
        assert served.proc.wait(10) == 0
    finally:
        probe.close()
        served.stop()
    assert any('"recording stopped"' in line for line in served.lines)
    assert not any("Traceback" in line for line in served.lines)
    _closed_recording_of_one_turn(recordings)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_record_stops_on_a_signal_with_its_file_closed(
    tmp_path: Path, endpoint: str, service: Process, signum: signal.Signals
) -> None:
    recorder = Process([*CLI, "record", "-o", str(tmp_path), "--connect", endpoint], ready="recording pepper/*/**")
    probe = Probe(endpoint)
    try:
        _one_turn(probe)
        recorder.proc.send_signal(signum)
        assert recorder.proc.wait(10) == 0
    finally:
        probe.close()
        recorder.stop()
    said = recorder.wait_line(lambda line: line.startswith("recorded "), 5)
    assert str(next(tmp_path.glob("*.mcap"))) in said
    _closed_recording_of_one_turn(tmp_path)


def test_record_signalled_as_soon_as_it_says_it_records_stops_cleanly(
    tmp_path: Path, endpoint: str, service: Process
) -> None:
    # The line is said once the signals are caught: a SIGTERM right after it is a clean stop, not a kill.
    recorder = Process([*CLI, "record", "-o", str(tmp_path), "--connect", endpoint], ready="recording pepper/*/**")
    try:
        recorder.proc.send_signal(signal.SIGTERM)
        assert recorder.proc.wait(10) == 0
    finally:
        recorder.stop()
    assert recorder.wait_line(lambda line: line.startswith("recorded "), 5) == (
        "recorded 0 messages: no file (nothing heard)"
    )
