"""The recorder when the disk is full: in a child process whose files may not grow past 16 KiB."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from pepper_pomdp.runtime.recording import read_recording
from tests.support.zenoh_probe import free_port

FULL_DISK = """
import json, resource, secrets, signal, sys, time
import zenoh
from pepper_pomdp.runtime.recorder import Recorder
from pepper_pomdp.runtime.recording import RecordingWriter
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG), as on a full disk
writer = RecordingWriter(sys.argv[1], chunk_size=4096)
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("scouting/multicast/enabled", "false")
config.insert_json5("listen/endpoints", json.dumps([sys.argv[2]]))
recorder = Recorder.open(config, writer)
resource.setrlimit(resource.RLIMIT_FSIZE, (16384, resource.RLIM_INFINITY))
sender = zenoh.open(zenoh.Config.from_json5(json.dumps({"mode": "peer", "scouting": {"multicast": {"enabled": False}},
                                                         "connect": {"endpoints": [sys.argv[2]]}})))
health = []
sender_health = sender.declare_subscriber("pepper/@recorder/*", lambda s: health.append(json.loads(s.payload.to_bytes())))
time.sleep(0.5)
for i in range(400):
    sender.put("pepper/r1/obs/speech", json.dumps({"text": secrets.token_hex(200), "seq": i}))  # no compressing it
    time.sleep(0.001)
time.sleep(0.5)
recorder.stop()  # must not raise
time.sleep(0.3)
print(json.dumps({"error": str(recorder.error), "closed": recorder.session.is_closed(), "messages": writer.messages,
                  "lost": recorder.lost, "health": health[-1] if health else None}))
sender.close()
"""


def test_a_full_disk_stops_the_recording_cleanly_and_closes_its_session(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(tmp_path), f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["closed"] is True and "File too large" in result["error"], result
    assert done.stdout.count("recording failed") == 1  # said once, as it happened (structlog prints to stdout here)
    (path,) = list(tmp_path.glob("*.mcap"))
    recording = read_recording(path)  # cut short, but read up to its last flush
    assert not recording.complete and 0 < len(recording.entries) < 400


def test_a_full_disk_counts_what_it_could_not_write(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(tmp_path), f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["lost"] > 0 and result["messages"] + result["lost"] == 400, result
    # The last health report and the last log line say how many were lost.
    health = result["health"]
    assert health is not None and health["recording"] is False and health["lost"] == result["lost"], health
    assert "File too large" in health["error"]
    last = [line for line in done.stdout.splitlines() if "recording stopped" in line][-1]
    assert "after a failed write" in last and f"lost={result['lost']}" in last.replace('"lost": ', "lost="), last
