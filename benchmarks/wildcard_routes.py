"""What a wildcard subscription costs a session that has declared many keys, printed.

Run: .venv/bin/python benchmarks/wildcard_routes.py [--robots N] [--rates R ...] [--seconds S]

Two processes on loopback, as the service and its bridges: a sender
publishes on 1,000 robots' ``obs/distance`` keys in turn; the receiver
subscribes ``pepper/*/obs/distance`` and answers each sample on the
robot's ``cmd/action`` key, through 1,000 declared publishers. The receiver
runs twice at the same rates: as is, and with every observation key also
declared (``session.declare_keyexpr``, what ``Bus.expect`` does). Each line:
the rate offered, the rate received, and the receiver's CPU in cores.

Zenoh keeps a sample's route on the resource of its key. A key matched only
by a wildcard has no resource in the receiver's tables, so each sample is
routed by matching it against every key the session declared: with a
thousand robots' publishers and tokens that is the service's whole budget.

Then the same through a router, as in the fleet and secured deployments:
both processes are its clients, and the sender also holds what 1,000
bridges would (a subscriber on each robot's ``cmd/action`` and a liveliness
token each), so the router's tables are as full as a fleet's. The router's
CPU is printed beside the receiver's.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROBOTS = 1000
RATES = (5000, 20000, 50000)
SECONDS = 3.0

# Each process is a peer listening on or connecting to ENDPOINT, the router there, or its client.
SESSION = """
import json, sys, time, zenoh
def session(endpoint, role):
    c = zenoh.Config()
    mode, side = {"listen": ("peer", "listen"), "connect": ("peer", "connect"), "router": ("router", "listen"),
                  "client": ("client", "connect")}[role]
    for k, v in {"mode": json.dumps(mode), "scouting/multicast/enabled": "false",
                 side + "/endpoints": json.dumps([endpoint])}.items():
        c.insert_json5(k, v)
    return zenoh.open(c)
"""

ROUTER = (
    SESSION
    + """
with session(sys.argv[1], "router") as s:
    print("ready", flush=True)
    sys.stdin.read()
"""
)

RECEIVER = (
    SESSION
    + """
endpoint, robots, declare, role = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1", sys.argv[4]
with session(endpoint, role) as s:
    pubs = {"b%d" % i: s.declare_publisher("pepper/b%d/cmd/action" % i) for i in range(robots)}
    expected = [s.declare_keyexpr("pepper/b%d/obs/distance" % i) for i in range(robots)] if declare else []
    got = [0]
    def on(sample):
        got[0] += 1
        pubs[str(sample.key_expr).split("/")[1]].put(b'{"action": "Greet"}')
    sub = s.declare_subscriber("pepper/*/obs/distance", on)
    print("ready", flush=True)
    for line in sys.stdin:  # one line per measurement: report since the last one
        cpu, n = time.process_time(), got[0]
        print(json.dumps({"cpu": cpu, "got": n}), flush=True)
"""
)

SENDER = (
    SESSION
    + """
endpoint, robots, rate, seconds, role = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), sys.argv[5]
with session(endpoint, role) as s:
    pubs = [s.declare_publisher("pepper/b%d/obs/distance" % i) for i in range(robots)]
    if role == "client":  # what a fleet's bridges hold at the router: a command subscriber and a token each
        bridges = [(s.declare_subscriber("pepper/b%d/cmd/action" % i, lambda sample: None),
                    s.liveliness().declare_token("pepper/b%d/alive/bridge" % i)) for i in range(robots)]
    time.sleep(1.0)
    print("go", flush=True)
    total, i, start = int(rate * seconds), 0, time.perf_counter()
    while i < total:
        due = min(total, int((time.perf_counter() - start) * rate) + 1)
        while i < due:
            pubs[i % robots].put(b'{"band": "far"}')
            i += 1
        time.sleep(0.0005)
    time.sleep(0.5)  # the last answers
    print("done", flush=True)
"""
)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _start(script: str, *args: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", script, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    if proc.stdout.readline().strip() != "ready":
        proc.kill()
        raise RuntimeError("a helper process did not start")
    return proc


def measure(
    declare: bool, port: int, routed: bool, robots: int, rates: list[int], seconds: float
) -> list[tuple[int, float, float, float | None]]:
    """(offered/s, received/s, receiver's cores, router's cores or None) per rate."""
    endpoint = f"tcp/127.0.0.1:{port}"
    router = _start(ROUTER, endpoint) if routed else None
    role = "client" if routed else "listen"
    receiver = _start(RECEIVER, endpoint, str(robots), "1" if declare else "0", role)
    assert receiver.stdin is not None and receiver.stdout is not None

    def counts() -> tuple[dict[str, float], float | None]:
        receiver.stdin.write("\n")
        receiver.stdin.flush()
        return json.loads(receiver.stdout.readline()), (_cpu_seconds(router.pid) if router else None)

    try:
        rows = []
        for rate in rates:
            sender = subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    SENDER,
                    endpoint,
                    str(robots),
                    str(rate),
                    str(seconds),
                    "client" if routed else "connect",
                ],
                stdout=subprocess.PIPE,
                text=True,
            )
            assert sender.stdout is not None
            if sender.stdout.readline().strip() != "go":
                raise RuntimeError("the sender did not start")
            (before, router_before), t0 = counts(), time.perf_counter()
            if sender.stdout.readline().strip() != "done":
                raise RuntimeError("the sender failed")
            (after, router_after), wall = counts(), time.perf_counter() - t0
            sender.wait(timeout=30)
            router_cores = (
                None if router_before is None or router_after is None else (router_after - router_before) / wall
            )
            rows.append(
                (rate, (after["got"] - before["got"]) / seconds, (after["cpu"] - before["cpu"]) / wall, router_cores)
            )
        return rows
    finally:
        for proc in (receiver, router):
            if proc is not None:
                assert proc.stdin is not None
                proc.stdin.close()
                proc.terminate()
                proc.wait(timeout=10)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=ROBOTS, help=f"robots' keys (default {ROBOTS})")
    parser.add_argument("--rates", type=int, nargs="+", default=list(RATES), help="samples/s offered, in turn")
    parser.add_argument("--seconds", type=float, default=SECONDS, help=f"per rate (default {SECONDS:g})")
    args = parser.parse_args()
    print(f"wildcard subscription over {args.robots} robots' keys, each sample answered ({args.seconds:g} s per rate)")
    print(f"  {'path':<8} {'keys':<18} {'offered/s':>9} {'received/s':>10} {'CPU':>5} {'router':>6}")
    for routed in (False, True):
        for declare in (False, True):
            for rate, received, cpu, router in measure(
                declare, free_port(), routed, args.robots, args.rates, args.seconds
            ):
                path = "router" if routed else "direct"
                label = "declared (expect)" if declare else "wildcard only"
                print(
                    f"  {path:<8} {label:<18} {rate:>9} {received:>10.0f} {cpu:>5.2f} "
                    + (f"{router:>6.2f}" if router is not None else f"{'-':>6}")
                )


if __name__ == "__main__":
    main()
