"""Recording, replaying and learning from the command line, with real processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pepper_pomdp.config import parse_config
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.runtime.recording import Entry, RecordingWriter, read_recording
from tests.integration.service.test_service_bus import PAPER_TURNS
from tests.support.processes import ENV, Process
from tests.support.zenoh_probe import Probe, free_port

CLI = [sys.executable, "-m", "pepper_pomdp"]


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, env=ENV)


def swapped_policy(tmp_path: Path, a: str, b: str) -> Path:
    """A policy that does b where the service would do a, and a where it would do b."""
    path = tmp_path / "policy.json"
    trained = run("train", "--method", "qmdp", "-o", str(path))
    assert trained.returncode == 0, trained.stderr
    doc = json.loads(path.read_text())
    dialogue = next(s for s in doc["strata"] if s["stratum"] == "dialogue")
    i, j = dialogue["actions"].index(a), dialogue["actions"].index(b)
    for row in dialogue["Q"]:
        row[i], row[j] = row[j], row[i]
    changed = tmp_path / "changed.json"
    changed.write_text(json.dumps(doc))
    return changed


@pytest.mark.timeout(200)
def test_the_demos_dialogue_recorded_through_the_bus_replays_with_zero_differences(tmp_path: Path) -> None:
    recordings = tmp_path / "recordings"
    demo = run(
        "demo", "--time-scale", "0.5", "--zenoh-port", str(free_port()), "--record", str(recordings), timeout=150
    )
    assert demo.returncode == 0, demo.stdout + demo.stderr
    (path,) = recordings.glob("*.mcap")
    recording = read_recording(path)
    assert recording.complete  # the service closed it on its way out
    assert {e.key.split("/")[2] for e in recording.entries} == {"obs", "cmd", "evt", "state", "alive"}

    same = run("replay", "--check", str(recordings))
    assert same.returncode == 0, same.stdout + same.stderr
    assert "checked 6 turns of 1 robot against the recorded belief snapshots: no difference" in same.stdout

    changed = run("replay", "--check", str(path), "--policy", str(swapped_policy(tmp_path, "Cheer", "Shy")))
    assert changed.returncode == 1, changed.stdout + changed.stderr
    lines = changed.stdout.splitlines()
    assert (
        lines[0].startswith("robot pepper, turn 4: recorded Cheer (dialogue)") and "replayed Shy (dialogue)" in lines[0]
    )
    assert (
        lines[1].startswith("robot pepper, turn 5: recorded Shy (dialogue)") and "replayed Cheer (dialogue)" in lines[1]
    )
    assert lines[-1].endswith(": 2 differing turns")


@pytest.mark.timeout(120)
def test_a_recorder_killed_mid_session_leaves_a_file_replay_reads_to_the_last_flush(tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    service = Process([*CLI, "serve", "--listen", endpoint], ready="service ready")
    recorder = Process(
        [*CLI, "record", "-o", str(tmp_path), "--flush", "0.2", "--connect", endpoint], ready="recording pepper/*/**"
    )
    probe = Probe(endpoint)
    try:
        time.sleep(1.5)  # the peers find each other through the service
        for modality, body in PAPER_TURNS[:3]:  # Call, Speak to, Greet
            probe.put("r1", modality, body)
            time.sleep(0.8)
        time.sleep(1.0)  # the words' turn closes by its window (1.5 s), then more than a flush period
        os.kill(recorder.proc.pid, signal.SIGKILL)
        recorder.proc.wait(10)
        for modality, body in PAPER_TURNS[3:]:
            probe.put("r1", modality, body)
            time.sleep(0.3)
    finally:
        probe.close()
        recorder.stop()
        service.stop()
    (path,) = tmp_path.glob("*.mcap")
    replayed = run("replay", "--check", str(path))
    assert replayed.returncode == 0, replayed.stdout + replayed.stderr
    assert "ends without its summary" in replayed.stderr
    assert "checked 3 turns of 1 robot against the recorded belief snapshots: no difference" in replayed.stdout


@pytest.mark.timeout(200)
def test_synthetic_users_and_learning_from_the_command_line(tmp_path: Path) -> None:
    made = run("simulate-users", "--sessions", "60", "--seed", "1", "-o", str(tmp_path / "users"))
    assert made.returncode == 0, made.stderr
    assert (tmp_path / "users" / "labels.csv").read_text().startswith("robot,turn,stratum,state\n")
    assert "note:" not in made.stderr  # every user turn was one service turn

    checked = run("replay", "--check", str(tmp_path / "users"))
    assert checked.returncode == 0 and ": no difference" in checked.stdout, checked.stdout + checked.stderr
    again = run("simulate-users", "--sessions", "2", "--seed", "2", "-o", str(tmp_path / "users"))
    assert again.returncode == 1 and "already holds simulated users" in again.stderr, again.stderr
    assert len(list((tmp_path / "users").glob("*.mcap"))) == 1  # the first run, alone

    for extra, kind in ((["--labels", str(tmp_path / "users" / "labels.csv")], "with labels"), ([], "without labels")):
        out = tmp_path / f"learned-{len(extra)}.toml"
        learned = run("learn", str(tmp_path / "users"), "--model", "paper", "-o", str(out), *extra)
        assert learned.returncode == 0, learned.stderr
        assert f"T and Z learned {kind}" in learned.stdout
        assert "held-out log-likelihood" in learned.stdout and "T[" in learned.stdout and "Z.speech[" in learned.stdout
        model = load_model(out)  # the same format: serve --config can name it
        assert [s.name for s in model.strata] == ["distance", "dialogue"]

    timing = tmp_path / "timing.toml"
    learned = run("learn", str(tmp_path / "users"), "-o", str(tmp_path / "t.toml"), "--turn-timing", str(timing))
    assert learned.returncode == 0, learned.stderr
    assert f"written to {timing} ([turns.join])" in learned.stdout
    # The synthetic users show one act's modalities 0.03-0.12 s apart: those pairs fit short windows.
    fitted = parse_config(timing.read_bytes(), str(timing)).turns.join
    assert 0.1 < fitted["emotion"]["speech"] < 0.5, learned.stdout
    assert "emotion -> speech: 0.5 s -> " in learned.stdout and "(together, " in learned.stdout

    bad = run("learn", str(tmp_path / "nowhere"), "-o", str(tmp_path / "x.toml"))
    assert bad.returncode == 1 and bad.stderr.strip().endswith("nowhere: no such recording")
    assert "Traceback" not in bad.stderr


def test_replaying_a_recording_of_several_robots_as_one_robot_is_refused(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path) as writer:
        for i, robot in enumerate(["r1", "r2", "r1"]):
            writer.write(Entry(10.0 + i, 10.0 + i, f"pepper/{robot}/obs/distance", b'{"band": "near"}'))
    (path,) = writer.files
    refused = run("replay", str(path), "--robot", "x3", "--fast")
    assert refused.returncode == 1, refused.stdout + refused.stderr
    assert "the recording holds 2 (r1, r2)" in refused.stderr and "Traceback" not in refused.stderr
