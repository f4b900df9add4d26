"""Start-up times, printed: from exec to READY=1 (systemd's notify protocol), and `--help`.

Run: .venv/bin/python benchmarks/startup.py [--runs N]

Paths, measured interleaved (one run of each in turn, N rounds), medians:

- ``--help``: ``python -m pepper_pomdp --help`` to exit;
- ``serve, policy file``: exec to ``READY=1`` with ``policy =`` set;
- ``serve, cached policy``: no policy file, the trained policy in the cache;
- ``serve, cold cache``: no policy file, an empty cache: Q-learning at start;
- ``raw zenoh token``: a Python process that opens a zenoh session and
  declares a liveliness token, then notifies: the floor for any service.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from tests.support.zenoh_probe import free_port  # noqa: E402

RAW = """
import os, socket, sys, zenoh
c = zenoh.Config()
for k, v in {"mode": '"peer"', "scouting/multicast/enabled": "false", "listen/endpoints": '["%s"]' % sys.argv[1]}.items():
    c.insert_json5(k, v)
s = zenoh.open(c)
t = s.liveliness().declare_token("bench/raw/alive")
with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as n:
    n.connect(os.environ["NOTIFY_SOCKET"]); n.sendall(b"READY=1")
import time; time.sleep(30)
"""


def until_ready(argv: list[str], env: dict[str, str], notify: socket.socket, timeout: float = 60.0) -> float:
    start = time.perf_counter()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        notify.settimeout(timeout)
        while True:
            message = notify.recv(4096)
            if b"READY=1" in message:
                return time.perf_counter() - start
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args()
    python = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        tmpdir = Path(tmp)
        address = str(tmpdir / "notify")
        notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        notify.bind(address)
        policy = tmpdir / "policy.json"
        subprocess.run(
            [python, "-m", "pepper_pomdp", "train", "-o", str(policy)],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        cache = tmpdir / "cache"

        def config(name: str, policy_line: str) -> Path:
            path = tmpdir / f"{name}.toml"
            path.write_text(f'robots = ["*"]\n{policy_line}\n[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n')
            return path

        with_policy = config("with-policy", f'policy = "{policy}"')
        without = config("without", "")
        env = {**os.environ, "NOTIFY_SOCKET": address, "XDG_CACHE_HOME": str(cache)}
        serve = [python, "-m", "pepper_pomdp", "serve", "--config"]
        paths = {
            "--help": None,
            "serve, policy file": serve + [str(with_policy)],
            "serve, cached policy": serve + [str(without)],
            "serve, cold cache": serve + [str(without)],
            "raw zenoh token": [python, "-c", RAW, f"tcp/127.0.0.1:{free_port()}"],
        }
        times: dict[str, list[float]] = {name: [] for name in paths}
        for _ in range(args.runs):
            for name, argv in paths.items():
                if argv is None:
                    start = time.perf_counter()
                    subprocess.run([python, "-m", "pepper_pomdp", "--help"], check=True, stdout=subprocess.DEVNULL)
                    times[name].append(time.perf_counter() - start)
                    continue
                if name == "serve, cold cache":
                    for f in cache.rglob("*.json"):
                        f.unlink()
                times[name].append(until_ready(argv, env, notify))
        print(f"start-up, median of {args.runs} interleaved runs (min–max), {os.cpu_count()} CPUs:")
        for name, values in times.items():
            print(
                f"  {name:<22} {statistics.median(values) * 1000:7.0f} ms  ({min(values) * 1000:.0f}–{max(values) * 1000:.0f})"
            )


if __name__ == "__main__":
    main()
