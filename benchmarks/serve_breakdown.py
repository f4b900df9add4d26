"""Where a serving process's CPU goes per observation, under the bench's load.

Runs ``serve`` (1,000 robots listed) with thread-CPU accounting around the parts
of an observation's way through it, offers ``pepper-pomdp bench``'s load (every
observation a band turn with its command; ``service/cli/bench_load.py``), and
prints the CPU per observation sent: taking samples out of zenoh (``Inbound``),
the fleet's decisions (``Fleet.handle``), the puts, the rest of the taking
thread, and each of the process's other threads (from ``/proc``). The
accounting itself costs a few tenths of a µs a call (``time.thread_time`` is a
system call), so the parts are a little high and their sum a little more than
the process's CPU without it.

    .venv/bin/python benchmarks/serve_breakdown.py
    .venv/bin/python benchmarks/serve_breakdown.py --rate 5000 --duration 8
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pepper_pomdp.cli.bench_load import free_port, load  # noqa: E402

ROBOTS = 1000

#: The child: ``serve`` with the accounting, written out as JSON on exit.
CHILD = r"""
import atexit, collections, json, os, sys, threading, time
from pepper_pomdp import app
from pepper_pomdp.dialogue.fleet import Fleet
from pepper_pomdp.runtime import bus
spent = collections.defaultdict(float)
calls = collections.defaultdict(int)
clock = time.thread_time

def account(owner, name, label):
    inner = getattr(owner, name)
    def accounted(*args, **kwargs):
        t = clock()
        try:
            return inner(*args, **kwargs)
        finally:
            spent[label] += clock() - t
            calls[label] += 1
    setattr(owner, name, accounted)

account(Fleet, "handle", "decisions (Fleet.handle)")
account(bus.Bus, "put", "puts (Bus.put)")
drain = bus.Bus._drain
def accounted_drain(self, handler, inbound):
    def made(sample):
        t = clock()
        try:
            return inbound(sample)
        finally:
            spent["samples taken (Inbound)"] += clock() - t
            calls["samples taken (Inbound)"] += 1
    spent["taking thread, started"] = clock()
    spent["taking thread id"] = threading.get_native_id()
    try:
        return drain(self, handler, made)
    finally:
        spent["taking thread, ended"] = clock()
bus.Bus._drain = accounted_drain
atexit.register(lambda: open(os.environ["BREAKDOWN_OUT"], "w").write(json.dumps({"spent": spent, "calls": calls})))
from pepper_pomdp.cli import main
sys.argv = ["pepper-pomdp", *sys.argv[1:]]
main()
"""


def thread_cpu(pid: int) -> dict[int, tuple[str, float]]:
    """Each thread's name and CPU seconds so far."""
    out: dict[int, tuple[str, float]] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for task in glob.glob(f"/proc/{pid}/task/*"):
        try:
            stat = Path(task, "stat").read_text()
            name = Path(task, "comm").read_text().strip()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        out[int(Path(task).name)] = (name, (int(fields[11]) + int(fields[12])) / tick)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=10000.0, help="observations/s (default 10000)")
    parser.add_argument("--duration", type=float, default=8.0, help="seconds of load (default 8)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        robots = [f"b{i}" for i in range(ROBOTS)]
        config = Path(tmp, "service.toml")
        config.write_text(
            f'robots = {json.dumps(robots)}\n[zenoh]\nlisten = ["{endpoint}"]\n[log]\nformat = "json"\nlevel = "warning"\n'
        )
        out = Path(tmp, "breakdown.json")
        service = subprocess.Popen(
            [sys.executable, "-c", CHILD, "serve", "--config", str(config)],
            env={**os.environ, "BREAKDOWN_OUT": str(out)},
        )
        try:
            time.sleep(4.0)  # serving every robot
            before = thread_cpu(service.pid)
            result = load(endpoint, ROBOTS, args.rate, args.duration, service_pids=[service.pid], lead=2.5)
            after = thread_cpu(service.pid)
        finally:
            service.send_signal(signal.SIGTERM)
            service.wait(30)
        accounted = json.loads(out.read_text())
    sent = result["sent"]
    spent = accounted["spent"]
    taken = accounted["calls"].get("samples taken (Inbound)", 0)  # the load's warm-up too: one a robot

    def per(seconds: float, observations: int = sent) -> float:
        return seconds / max(observations, 1) * 1e6

    taker = int(spent["taking thread id"])
    threads = {tid: (name, cpu - before.get(tid, (name, 0.0))[1]) for tid, (name, cpu) in after.items()}
    print(
        f"{sent} observations at {args.rate:.0f}/s over {ROBOTS} robots: {result['received']} commands back,"
        f" p50 {result['p50'] * 1e3:.1f} ms, p99 {result['p99'] * 1e3:.1f} ms;"
        f" the process {per(result['cpu_seconds'][0]):.1f} µs of CPU per observation while the load ran"
    )
    print(f"CPU µs per observation taken ({taken}), by part, on whichever thread ran it:")
    for label in ("samples taken (Inbound)", "decisions (Fleet.handle)", "puts (Bus.put)"):
        print(f"  {label:34s} {per(spent.get(label, 0.0), taken):6.1f}")
    print("CPU µs per observation sent, by thread (the taking thread decides inline when it can, else the loop's):")
    for tid, (name, cpu) in sorted(threads.items(), key=lambda t: -t[1][1]):
        if cpu > 0:
            label = "the taking thread" if tid == taker else "thread " + name
            print(f"  {label:34s} {per(cpu):6.1f}")


if __name__ == "__main__":
    main()
