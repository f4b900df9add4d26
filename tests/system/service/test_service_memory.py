"""Memory stays bounded whatever the senders send: a real `serve` process, its RSS measured.

Before, valid observations padded to 1 MB were kept whole in the duplicate
memory (300 of them took the service from 59 MB to 869 MB). Now a payload
over its modality's cap is not even copied out of zenoh, and one under it is
remembered by a fixed-size hash.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from tests.support.zenoh_probe import free_port, peer_config

MB = 1 << 20


def rss(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


def serve(tmp_path: Path, extra: str) -> tuple[str, subprocess.Popen[str]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "service.toml"
    config.write_text(f'robots = ["r1"]\n[zenoh]\nlisten = ["{endpoint}"]\n[log]\nformat = "json"\n{extra}')
    proc = subprocess.Popen(
        [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(config)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    for line in proc.stderr:
        if '"service ready"' in line:
            threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep the pipe drained
            return endpoint, proc
    raise AssertionError(f"the service did not start: {proc.wait()}")


BODIES = {
    "distance": lambda n: {"band": ("far", "near")[n % 2], "seq": n},
    "speech": lambda n: {"text": "hello", "seq": n},
    "emotion": lambda n: {"label": ("sad", "happy")[n % 2], "seq": n},
    "touch": lambda n: {"part": "head", "seq": n},
}


@pytest.mark.parametrize("caps", ["default", "lifted"])
def test_300_one_megabyte_padded_payloads_grow_the_service_by_under_20_mb(tmp_path: Path, caps: str) -> None:
    # Lifted caps: the payloads are taken and decoded; the duplicate memory must not keep them.
    extra = "[limits.payload_bytes]\n" + "".join(f"{m} = {2 * MB}\n" for m in BODIES) if caps == "lifted" else ""
    endpoint, proc = serve(tmp_path, extra)
    try:
        with zenoh.open(peer_config(connect=endpoint)) as session:
            publishers = {
                m: session.declare_publisher(f"pepper/r1/obs/{m}", congestion_control=zenoh.CongestionControl.BLOCK)
                for m in BODIES
            }
            time.sleep(1.0)

            def warm(n: int) -> None:
                for m, body in BODIES.items():
                    publishers[m].put(json.dumps(body(n)))

            for n in range(20):  # every path once with small payloads, so the baseline is warm
                warm(n)
            # and zenoh's own: receiving 1 MB samples (fragments reassembled, then freed) lifts
            # the process by a one-off ~20 MB on this machine, the same after 20 as after 600.
            for n in range(20):
                publishers["touch"].put(json.dumps(BODIES["touch"](100 + n)) + " " * MB)
                time.sleep(0.005)
            time.sleep(1.5)
            before = rss(proc.pid)
            for n in range(300):
                modality = list(BODIES)[n % 4]
                body = BODIES[modality](n)
                del body["seq"]  # remembered by content, as before: the case that kept payloads whole
                padded = json.dumps({**body, "stamp": time.time()}) + " " * MB
                publishers[modality].put(padded)
                time.sleep(0.005)
            time.sleep(2.0)
            after = rss(proc.pid)
            assert proc.poll() is None
        grown = (after - before) / MB
        assert grown < 20, f"the service grew by {grown:.1f} MB ({before / MB:.0f} → {after / MB:.0f} MB)"
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        if proc.stderr is not None:
            proc.stderr.close()
