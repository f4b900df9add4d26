"""The live view's latency and its keeping up with a fleet, in a real browser, and what it costs the
service it runs beside, printed, not asserted.

Run: .venv/bin/python benchmarks/view_latency.py [--samples N] [--robots R] [--rate T] [--seconds S]
     [--pages P] [--beside-only]

The view runs as its own process (`pepper-pomdp view`); this script stands
where the service stands on the bus (a zenoh peer listening on loopback) and
publishes belief snapshots, commands and results; headless Chromium (Debian's
`chromium`, driven by Playwright) shows the page. The page notes the time at
which each turn reached its DOM; a snapshot carries the time it was published.

1. Latency: one robot, one snapshot at a time (every 50 ms): from publishing
   on the bus to the page's DOM showing the turn (same clock, one machine).
2. Fleet: R robots at T turns per second each for S seconds (each turn a
   command, a snapshot and two results: 4·R·T messages per second). The
   page shows one robot's detail and the whole fleet list. Measured: the
   shown robot's latency under that load; how far behind the fleet list
   is while it runs (sampled); how long after the last turn every robot's
   last turn is on the page; whether the view received every message.
3. Beside the service (`serve --view-listen`, the view on a thread and an
   event loop of its own): observation -> command round trips, quiet, then
   while P pages (WebSocket clients) are open and one more loads a robot
   whose log is full of snapshots just under the payload cap (4 MiB), again
   and again, while that robot's snapshots keep coming; the largest message
   a page got; then 400 forged 1 MB snapshots from a peer on the bus: how
   many the view refused, and the service's RSS before and after.
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
import uuid
from pathlib import Path
from typing import Any

import zenoh

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from pepper_pomdp.schemas import (  # noqa: E402
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    StratumBelief,
    encode,
    keys,
)
from tests.support.browser import CHROMIUM_FLAGS  # noqa: E402
from tests.support.zenoh_probe import peer_config  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def snapshot(robot: str, turn: int, command: str) -> bytes:
    far = (turn % 10) / 10
    return encode(
        BeliefSnapshot(
            robot=robot,
            turn=turn,
            action="Call",
            acting_stratum="distance",
            value=44.9,
            command_id=command,
            strata=[
                StratumBelief(
                    name="distance",
                    belief={"None": 0.1, "Far": far * 0.9, "Near": 0.9 - far * 0.9},
                    updated=True,
                    action="Call",
                    value=44.9,
                    runner_up="None",
                    runner_up_value=44.0,
                ),
                StratumBelief(
                    name="dialogue", belief={"Greet": 0.2, "Sad": 0.2, "Fun": 0.2, "Happy": 0.2, "Unhappy": 0.2}
                ),
            ],
            evidence={"distance": "far"},
            stamp=time.time(),
        )
    )


def percentiles(values: list[float]) -> str:
    if not values:
        return "no samples"
    values = sorted(values)
    q = statistics.quantiles(values, n=100) if len(values) > 1 else values * 99
    return (
        f"median {statistics.median(values):.1f} ms, p90 {q[89]:.1f} ms, p99 {q[98]:.1f} ms, "
        f"max {values[-1]:.1f} ms ({len(values)} turns)"
    )


class Bus:
    """Where the service would be: a zenoh peer that publishes what a service publishes."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(peer_config(listen=endpoint))
        self.publishers: dict[str, zenoh.Publisher] = {}
        self.sent = 0

    def put(self, key: str, payload: bytes) -> None:
        publisher = self.publishers.get(key)
        if publisher is None:
            publisher = self.publishers[key] = self.session.declare_publisher(
                key, encoding=zenoh.Encoding.APPLICATION_JSON, congestion_control=zenoh.CongestionControl.BLOCK
            )
        publisher.put(payload)
        self.sent += 1

    def turn(self, robot: str, turn: int, previous: str | None) -> str:
        command = uuid.uuid4().hex
        self.put(
            keys.command(robot),
            encode(ActionCommand(id=command, robot=robot, turn=turn, stratum="distance", action="Call")),
        )
        self.put(keys.belief(robot), snapshot(robot, turn, command))
        self.put(keys.result(robot), encode(ActionResult(id=command, status="started")))
        if previous is not None:
            self.put(keys.result(robot), encode(ActionResult(id=previous, status="done")))
        return command


def applied(page: Any, robot: str) -> list[dict[str, Any]]:
    return [a for a in page.evaluate("window.pepperView.applied") if a["robot"] == robot]


def beside_the_service(pages: int, samples: int) -> None:
    """Part 3: what the view costs the service it runs beside."""
    import asyncio
    import threading

    from tests.support.view_load import MB, open_pages, publish_snapshots, round_trips, rss

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    service = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pepper_pomdp",
            "--log-level",
            "warning",
            "serve",
            "--listen",
            endpoint,
            "--view-listen",
            f"127.0.0.1:{port}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                urllib.request.urlopen(url + "api/fleet", timeout=1).close()
                break
            except OSError:
                if time.monotonic() > deadline or service.poll() is not None:
                    raise RuntimeError("the service did not start") from None
                time.sleep(0.2)
        # A peer that listens too, so that the view (a peer listening nowhere) connects to it.
        with zenoh.open(peer_config(listen=f"tcp/127.0.0.1:{free_port()}", connect=endpoint)) as session:
            time.sleep(2.0)
            publish_snapshots(session, "big", 80, 60_000, pause=0.002)
            quiet = round_trips(session, "lat", samples, 0.02)
            print(f"3. beside the service: observation -> command, quiet: {percentiles([t * 1000 for t in quiet])}")

            async def loaded() -> tuple[list[float], Any]:
                async with open_pages(url, pages, loader="big") as opened:
                    await asyncio.sleep(2.0)
                    feeder = threading.Thread(
                        target=publish_snapshots,
                        args=(session, "big", 100, 60_000),
                        kwargs={"pause": 0.05},
                        daemon=True,
                    )
                    feeder.start()
                    started = opened.loads
                    times = await asyncio.to_thread(round_trips, session, "lat", samples, 0.02)
                    feeder.join(30)
                    return times, (opened, opened.loads - started)

            times, (opened, loads) = asyncio.run(loaded())
            print(
                f"   with {pages} pages open and one loading a robot at the cap ({loads} whole logs of 4 MiB "
                f"while timed): {percentiles([t * 1000 for t in times])}"
            )
            print(
                f"   the largest message a page got: {opened.largest / 1024:.0f} KiB; "
                f"{opened.received} messages to the pages in all"
            )
            before = rss(service.pid)
            publish_snapshots(session, "forged", 400, MB, pause=0.005)
            time.sleep(2.0)
            after = rss(service.pid)
            with urllib.request.urlopen(url + "api/fleet") as response:
                counters = json.loads(response.read())["counters"]
            print(
                f"   400 forged 1 MB snapshots: {counters['oversized']} refused unread; the service's RSS "
                f"{before / MB:.0f} MB -> {after / MB:.0f} MB"
            )
    finally:
        service.terminate()
        service.wait(10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=200, help="turns in the latency run (default 200)")
    parser.add_argument("--robots", type=int, default=100, help="robots in the fleet run (default 100)")
    parser.add_argument("--rate", type=float, default=10.0, help="turns per second per robot (default 10)")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of the fleet run (default 10)")
    parser.add_argument("--chromium", default="/usr/bin/chromium")
    parser.add_argument("--pages", type=int, default=200, help="pages open beside the service in part 3 (default 200)")
    parser.add_argument("--beside-only", action="store_true", help="part 3 only (no browser)")
    args = parser.parse_args()
    if args.beside_only:
        beside_the_service(args.pages, args.samples)
        return 0
    from playwright.sync_api import sync_playwright

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = Bus(endpoint)
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    view = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pepper_pomdp",
            "--log-level",
            "warning",
            "view",
            "--view-listen",
            f"127.0.0.1:{port}",
            "--view-history",
            "50",
            "--connect",
            endpoint,
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert view.stdout is not None
        print(view.stdout.readline().strip())
        with tempfile.TemporaryDirectory(prefix="view-bench-") as profile, sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                profile,
                executable_path=args.chromium,
                headless=True,
                args=CHROMIUM_FLAGS,
                viewport={"width": 1400, "height": 1000},
            )
            page = context.pages[0] if context.pages else context.new_page()
            page.goto(url + "#lat")
            page.wait_for_selector("#connection.conn-up")
            time.sleep(1.0)  # the view's subscriptions reach this peer

            # 1. latency, one robot, nothing else on the bus.
            previous = None
            for turn in range(1, args.samples + 1):
                previous = bus.turn("lat", turn, previous)
                time.sleep(0.05)
            page.wait_for_function(
                f"window.pepperView.applied.filter(a => a.robot === 'lat').length >= {args.samples}", timeout=30_000
            )
            quiet = [a["at"] - a["stamp"] * 1000 for a in applied(page, "lat")]
            print(f"1. bus -> page DOM, one robot, 20 turns/s: {percentiles(quiet)}")

            # 2. the fleet: the page shows robot r000 and the list of all.
            robots = [f"r{i:03d}" for i in range(args.robots)]
            page.evaluate("location.hash = '#r000'; location.reload()")
            page.wait_for_selector("#connection.conn-up")
            before = bus.sent
            period = 1.0 / args.rate
            turns = int(args.seconds * args.rate)
            previous_of: dict[str, str | None] = dict.fromkeys(robots)
            behind: list[int] = []
            start = time.monotonic()
            late = 0.0
            for turn in range(1, turns + 1):
                due = start + (turn - 1) * period
                late = max(late, time.monotonic() - due)
                time.sleep(max(0.0, due - time.monotonic()))
                for robot in robots:
                    previous_of[robot] = bus.turn(robot, turn, previous_of[robot])
                if turn % max(1, int(args.rate / 2)) == 0:  # twice a second: how far behind is the list?
                    shown = page.evaluate(
                        "[...document.querySelectorAll('#robots li:not([data-robot=lat])')]"
                        ".map(li => li.children[2].textContent)"
                    )
                    numbers = [int(t.split()[1]) if t.startswith("turn ") else 0 for t in shown]
                    behind.append(turn - min(numbers) if len(numbers) == len(robots) else turn)
            published = time.monotonic()
            page.wait_for_function(
                f"""() => {{ const lis = [...document.querySelectorAll('#robots li:not([data-robot=lat])')];
                    return lis.length === {len(robots)} && lis.every(li => li.children[2].textContent.startsWith('turn {turns} ')); }}""",
                timeout=60_000,
                polling=20,
            )
            caught_up = time.monotonic() - published
            elapsed = published - start
            sent = bus.sent - before
            shown = [a["at"] - a["stamp"] * 1000 for a in applied(page, "r000")]
            with urllib.request.urlopen(url + "api/fleet") as response:
                counters = json.loads(response.read())["counters"]
            print(
                f"2. fleet: {len(robots)} robots x {args.rate:g} turns/s for {elapsed:.1f} s "
                f"({sent} messages, {sent / elapsed:.0f}/s; publisher at most {late * 1000:.0f} ms late)"
            )
            print(f"   the shown robot, bus -> page DOM: {percentiles(shown)}")
            print(
                f"   fleet list behind the bus while it ran (turns, sampled twice a second): "
                f"median {statistics.median(behind):.0f}, max {max(behind)}"
            )
            print(f"   every robot's last turn on the page {caught_up * 1000:.0f} ms after it was published")
            print(
                f"   the view received {counters['messages']} bus messages in all, {counters['undecodable']} undecodable, {counters['dropped']} dropped "
                f"(published: {bus.sent}; liveliness changes are not counted)"
            )
            shot = Path(tempfile.gettempdir()) / "view-fleet.png"
            page.screenshot(path=str(shot))
            print(f"   screenshot: {shot}")
            context.close()
    finally:
        view.terminate()
        view.wait(10)
        bus.session.close()
    beside_the_service(args.pages, args.samples)
    return 0


if __name__ == "__main__":
    sys.exit(main())
