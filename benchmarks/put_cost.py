"""What one zenoh put costs the publishing process, paced as a service's commands are or back to back.

A service answers each turn with a command to a bridge in another process. At
10,000 turns/s the commands leave one every 100 µs, and zenoh sends each as it
comes (it batches only under back-pressure: ``transport.link.tx.queue.batching``
in zenoh's DEFAULT_CONFIG.json5), so each one wakes the transmitting thread and
makes a write on the socket. This measures the publishing process's CPU per put
(the calling thread, zenoh's threads and the kernel's loopback TCP):

- a command (interactive-high priority, DROP) to a subscriber in another process;
- the same at data priority;
- a put on a key nobody subscribes to (a belief snapshot with nobody watching).

Counted: the time spent in the put calls on the calling thread, and the CPU of
the process's other threads meanwhile (the pacing spin is left out).

    .venv/bin/python benchmarks/put_cost.py
    .venv/bin/python benchmarks/put_cost.py --puts 20000 --gaps 100 0
"""

from __future__ import annotations

import argparse
import socket
import statistics
import subprocess
import sys
import time

import zenoh

SUBSCRIBER = """
import sys, zenoh
c = zenoh.Config()
c.insert_json5("connect/endpoints", '["%s"]' % sys.argv[1])
c.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(c) as s:
    sub = s.declare_subscriber("pepper/*/cmd/action", zenoh.handlers.FifoChannel(1 << 20))
    print("ready", flush=True)
    sys.stdin.read()
"""

ROBOTS = 1000
PAYLOAD = b"x" * 250  # about a command's size


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def one_run(publishers: list[zenoh.Publisher], puts: int, gap: float) -> float:
    """CPU µs per put, for ``puts`` puts ``gap`` s apart (0: back to back): the time in the put calls
    on this thread, and all the process's other threads' CPU meanwhile (zenoh's, the kernel's)."""
    process, thread, calls = time.process_time(), time.thread_time(), 0.0
    due = time.perf_counter()
    for i in range(puts):
        if gap:
            while time.perf_counter() < due:
                pass
            due += gap
        a = time.perf_counter()
        publishers[i % ROBOTS].put(PAYLOAD)
        calls += time.perf_counter() - a
    time.sleep(0.3)  # the last batches sent
    others = (time.process_time() - process) - (time.thread_time() - thread)
    return (calls + others) / puts * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--puts", type=int, default=20000)
    parser.add_argument("--gaps", type=float, nargs="+", default=[100.0, 0.0], help="µs between puts")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = zenoh.Config()
    config.insert_json5("listen/endpoints", f'["{endpoint}"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(config) as session:
        peer = subprocess.Popen(
            [sys.executable, "-c", SUBSCRIBER, endpoint], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        try:
            assert peer.stdout is not None and peer.stdout.readline().strip() == "ready"
            time.sleep(1.0)
            drop = zenoh.CongestionControl.DROP
            cases = [
                ("command, interactive-high", "cmd/action", zenoh.Priority.INTERACTIVE_HIGH),
                ("command, data priority", "cmd/action", zenoh.Priority.DATA),
                ("no subscriber", "state/belief", zenoh.Priority.DATA),
            ]
            print(f"CPU µs per put, median of {args.rounds} runs of {args.puts} puts over {ROBOTS} keys")
            for label, suffix, priority in cases:
                publishers = [
                    session.declare_publisher(f"pepper/r{i}/{suffix}", congestion_control=drop, priority=priority)
                    for i in range(ROBOTS)
                ]
                time.sleep(0.5)
                for gap in args.gaps:
                    runs = [one_run(publishers, args.puts, gap * 1e-6) for _ in range(args.rounds)]
                    pace = f"one every {gap:.0f} µs" if gap else "back to back"
                    print(f"  {label:27s} {pace:18s} {statistics.median(runs):6.2f} µs")
                for publisher in publishers:
                    publisher.undeclare()
        finally:
            if peer.stdin is not None:
                peer.stdin.close()
            peer.wait(10)


if __name__ == "__main__":
    main()
