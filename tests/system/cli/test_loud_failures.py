"""Commands that used to pass when they did nothing: replays nobody answers, learning that made the model worse."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.transitions import dense
from pepper_pomdp.runtime.recording import Entry, RecordingWriter
from tests.support.processes import ENV
from tests.support.zenoh_probe import free_port, peer_config

CLI = [sys.executable, "-m", "pepper_pomdp"]


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, env=ENV)


def _recording(directory: Path, observations: int = 6) -> Path:
    """Observations, each answered by the recorded service (a snapshot: only counted by a replay)."""
    with RecordingWriter(directory) as writer:
        for i in range(observations):
            writer.write(Entry(10.0 + i, 10.0 + i, "pepper/r1/obs/distance", b'{"band": "near"}'))
            writer.write(Entry(10.5 + i, 10.5 + i, "pepper/r1/state/belief", b"{}"))
    return writer.files[0]


def test_replay_with_no_service_on_the_bus_fails_within_seconds(tmp_path: Path) -> None:
    path = _recording(tmp_path)
    start = time.monotonic()
    done = run("replay", "--fast", str(path), "-e", f"tcp/127.0.0.1:{free_port()}")
    elapsed = time.monotonic() - start
    assert done.returncode == 1, done.stdout + done.stderr
    assert done.stderr.strip().splitlines() == [
        "pepper-pomdp replay: error: no service on the bus: no pepper/@service/* liveliness token within 5 s "
        "(is `pepper-pomdp serve` running, and reachable with these zenoh settings?)"
    ]
    assert elapsed < 15, elapsed  # 5 s of looking, plus starting Python and zenoh


@pytest.mark.timeout(90)
def test_replay_that_nothing_answers_says_so_and_fails(tmp_path: Path) -> None:
    """A service token on the bus, but nothing answers the robot: said after 5 s, given up after 3 x 5 s."""
    path = _recording(tmp_path)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    silent = zenoh.open(peer_config(listen=endpoint))
    token = silent.liveliness().declare_token("pepper/@service/silent")
    try:
        start = time.monotonic()
        done = run("replay", "--fast", str(path), "-e", endpoint)
        elapsed = time.monotonic() - start
    finally:
        token.undeclare()
        silent.close()
    assert done.returncode == 1, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert lines[0].startswith("note: nothing has answered the ") and "in the last 5 s" in lines[0], lines
    assert lines[-1].startswith("pepper-pomdp replay: error: no answer from the service: 3 observations of r1"), lines
    assert elapsed < 40, elapsed  # 3 x 5 s of waiting, plus starting


@pytest.mark.timeout(200)
def test_learn_keeps_the_starting_tables_when_the_learned_ones_are_worse(tmp_path: Path) -> None:
    made = run("simulate-users", "--sessions", "50", "-o", str(tmp_path / "users"))
    assert made.returncode == 0, made.stderr
    # No prior weight and half the episodes held out: EM fits the other half too closely.
    settings = ["--strength", "0", "--held-out", "0.5", "--restarts", "1"]
    kept = tmp_path / "kept.toml"
    learned = run("learn", str(tmp_path / "users"), "-o", str(kept), *settings)
    assert learned.returncode == 0, learned.stderr
    warnings = [line for line in learned.stderr.splitlines() if line.startswith("warning: stratum ")]
    assert warnings and all("keeping the starting tables (--keep-worse writes the learned ones)" in w for w in warnings)
    worse = {w.split()[2].rstrip(":") for w in warnings}
    paper, written = load_model("paper"), load_model(kept)
    for name in worse:
        assert np.allclose(dense(written.stratum(name).T), dense(paper.stratum(name).T), atol=1e-5), name  # 6 decimals
    assert "the hand-set tables were written" in learned.stdout

    anyway = tmp_path / "anyway.toml"
    learned = run("learn", str(tmp_path / "users"), "-o", str(anyway), *settings, "--keep-worse")
    assert learned.returncode == 0 and "writing them anyway (--keep-worse)" in learned.stderr, learned.stderr
    forced = load_model(anyway)
    assert any(not np.allclose(dense(forced.stratum(n).T), dense(paper.stratum(n).T), atol=1e-3) for n in worse)


@pytest.mark.timeout(90)
def test_replay_at_the_recorded_pace_that_nothing_answers_says_so_and_fails(tmp_path: Path) -> None:
    path = _recording(tmp_path, observations=8)  # 7 s at the recorded pace
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    silent = zenoh.open(peer_config(listen=endpoint))
    token = silent.liveliness().declare_token("pepper/@service/silent")
    try:
        done = run("replay", str(path), "-e", endpoint)
    finally:
        token.undeclare()
        silent.close()
    assert done.returncode == 1, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith("note: nothing has answered the "), lines
    assert lines[1] == (
        "pepper-pomdp replay: error: the service never answered: no belief snapshot of r1 for 8 observations"
    ), lines


def test_replay_of_a_recording_without_observations_fails(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    done = run("replay", "--fast", str(empty), "-e", f"tcp/127.0.0.1:{free_port()}")
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        f"pepper-pomdp replay: error: nothing to replay: {empty} held no message; {empty}: the file is empty"
    ]
