"""What recording costs the service: observation -> command latency with and without a recorder.

Run: .venv/bin/python benchmarks/recording_overhead.py [--samples N] [--rounds R]

Three set-ups, each a fresh service process on loopback, measured in
alternating rounds so that the machine's load falls on all of them alike:

- no recording;
- ``serve --record DIR``: the recorder inside the service's process, on a
  zenoh session of its own;
- ``pepper-pomdp record`` as a process of its own beside the service;
- for comparison, a bare zenoh subscriber to the same keys, a client of
  the service as the recorders are, that does nothing with what it gets:
  what any other listener on the bus costs.

Each sample publishes a distance band change (which closes a turn at once)
and times until the service's command arrives. Printed: the median and p99
of each set-up over every round, and the ratio of the medians to the
unrecorded one (the goal: under 5 % more); the unrecorded set-up is measured
twice, and the two show how much of a difference is the machine's noise.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import zenoh

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from tests.support.zenoh_probe import free_port, peer_config  # noqa: E402

CLI = [sys.executable, "-m", "pepper_pomdp"]
BARE = """
import json, sys, time, zenoh
c = zenoh.Config()
for k, v in {"mode": '"client"', "scouting/multicast/enabled": "false", "connect/endpoints": json.dumps([sys.argv[1]])}.items():
    c.insert_json5(k, v)
with zenoh.open(c) as s:
    sub = s.declare_subscriber("pepper/**", lambda sample: None)
    print("recording pepper/ (bare)", file=sys.stderr, flush=True)
    while True:
        time.sleep(1)
"""
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _wait_line(proc: subprocess.Popen[str], marker: str) -> None:
    assert proc.stderr is not None
    for line in proc.stderr:
        if marker in line:
            threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep the pipe drained
            return
    raise RuntimeError(f"{proc.args}: exited before {marker!r}")


@contextlib.contextmanager
def service(kind: str, tmp: Path) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp / f"{kind}.toml"
    config.write_text(f'robots = ["*"]\n[zenoh]\nlisten = ["{endpoint}"]\n[log]\nformat = "json"\nlevel = "warning"\n')
    record = ["--record", str(tmp / f"rec-{kind}-{time.monotonic_ns()}")] if kind == "serve --record" else []
    procs = [
        subprocess.Popen(
            [*CLI, "--log-level", "info", "serve", "--config", str(config), *record],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
        )
    ]
    try:
        _wait_line(procs[0], "service ready")
        if kind == "record process":
            procs.append(
                subprocess.Popen(
                    [*CLI, "record", "-o", str(tmp / f"rec-{time.monotonic_ns()}"), "--connect", endpoint],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                    text=True,
                    env=ENV,
                )
            )
            _wait_line(procs[1], "recording pepper/")
        elif kind == "bare subscriber":
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", BARE, endpoint],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                    text=True,
                    env=ENV,
                )
            )
            _wait_line(procs[1], "recording pepper/")
        yield endpoint
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(timeout=20)


def round_trips(endpoint: str, n: int, robot: str) -> list[float]:
    config = peer_config(listen="tcp/127.0.0.1:0", connect=endpoint)
    arrived = threading.Event()
    times: list[float] = []
    with zenoh.open(config) as session:
        sub = session.declare_subscriber(f"pepper/{robot}/cmd/action", lambda _s: arrived.set())
        pub = session.declare_publisher(f"pepper/{robot}/obs/distance", encoding=zenoh.Encoding.APPLICATION_JSON)
        time.sleep(1.5)  # every peer has found every other one
        for i in range(n + 20):
            arrived.clear()
            t0 = time.perf_counter()
            pub.put(json.dumps({"band": "far" if i % 2 == 0 else "none"}).encode())
            if not arrived.wait(5.0):
                raise RuntimeError("no command")
            if i >= 20:  # the first ones warm up the caches
                times.append(time.perf_counter() - t0)
            time.sleep(0.002)
        sub.undeclare()
        pub.undeclare()
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=400, help="round trips per set-up and round")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    # The unrecorded set-up twice: how far apart two identical set-ups land is this machine's noise.
    kinds = ["no recording", "serve --record", "record process", "bare subscriber", "no recording (2)"]
    results: dict[str, list[float]] = {k: [] for k in kinds}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for kind in kinds:
                with service(kind, Path(tmp)) as endpoint:
                    results[kind] += round_trips(endpoint, args.samples, f"bench{r}")
        sizes = sum(f.stat().st_size for f in Path(tmp).rglob("*.mcap"))

    def us(x: float) -> str:
        return f"{x * 1e6:7.0f} µs"

    base = statistics.median(results["no recording"])
    print(f"observation -> command on loopback, {args.rounds} rounds x {args.samples} samples per set-up, one run")
    for kind in kinds:
        m = statistics.median(results[kind])
        print(
            f"  {kind:<16} median {us(m)}   p99 {us(percentile(results[kind], 0.99))}   "
            f"ratio {m / base:.3f} ({(m / base - 1) * 100:+.1f} %)"
        )
    print(f"  recordings written: {sizes / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
