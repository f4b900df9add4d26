"""What a wildcard subscription costs a session that has declared many keys, printed.

Run: .venv/bin/python benchmarks/wildcard_routes.py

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
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

ROBOTS = 1000
RATES = (5000, 20000, 50000)
SECONDS = 3.0

RECEIVER = """
import json, sys, time, zenoh
endpoint, robots, declare = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1"
c = zenoh.Config()
for k, v in {"mode": '"peer"', "scouting/multicast/enabled": "false", "listen/endpoints": json.dumps([endpoint])}.items():
    c.insert_json5(k, v)
with zenoh.open(c) as s:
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

SENDER = """
import json, sys, time, zenoh
endpoint, robots, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
c = zenoh.Config()
for k, v in {"mode": '"peer"', "scouting/multicast/enabled": "false", "connect/endpoints": json.dumps([endpoint])}.items():
    c.insert_json5(k, v)
with zenoh.open(c) as s:
    pubs = [s.declare_publisher("pepper/b%d/obs/distance" % i) for i in range(robots)]
    time.sleep(1.0)
    total, i, start = int(rate * seconds), 0, time.perf_counter()
    while i < total:
        due = min(total, int((time.perf_counter() - start) * rate) + 1)
        while i < due:
            pubs[i % robots].put(b'{"band": "far"}')
            i += 1
        time.sleep(0.0005)
    time.sleep(1.0)
"""


def measure(declare: bool, port: int) -> list[tuple[int, float, float]]:
    endpoint = f"tcp/127.0.0.1:{port}"
    receiver = subprocess.Popen([sys.executable, "-c", RECEIVER, endpoint, str(ROBOTS), "1" if declare else "0"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert receiver.stdin is not None and receiver.stdout is not None
    try:
        if receiver.stdout.readline().strip() != "ready":
            raise RuntimeError("the receiver did not start")
        rows = []
        for rate in RATES:
            receiver.stdin.write("\n")
            receiver.stdin.flush()
            before = json.loads(receiver.stdout.readline())
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", SENDER, endpoint, str(ROBOTS), str(rate), str(SECONDS)], check=True)
            wall = time.perf_counter() - t0 - 1.0  # the sender's own start-up second
            receiver.stdin.write("\n")
            receiver.stdin.flush()
            after = json.loads(receiver.stdout.readline())
            rows.append((rate, (after["got"] - before["got"]) / SECONDS, (after["cpu"] - before["cpu"]) / wall))
        return rows
    finally:
        receiver.stdin.close()
        receiver.terminate()
        receiver.wait(timeout=10)


def main() -> None:
    print(f"wildcard subscription over {ROBOTS} robots' keys, each sample answered ({SECONDS:g} s per rate)")
    print(f"  {'keys':<22} {'offered/s':>9} {'received/s':>10} {'CPU':>5}")
    for declare, port in ((False, 17601), (True, 17602)):
        for rate, received, cpu in measure(declare, port):
            label = "declared (expect)" if declare else "wildcard only"
            print(f"  {label:<22} {rate:>9} {received:>10.0f} {cpu:>5.2f}")


if __name__ == "__main__":
    main()
