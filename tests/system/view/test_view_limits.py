"""The view and the metrics under hostile input, as an operator runs them: real `serve` and `view`
processes, a real zenoh session publishing forged snapshots, real WebSocket pages, RSS measured."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import statistics
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tests.support.processes import Process
from tests.support.view_load import MB, open_pages, publish_snapshots, round_trips, rss
from tests.support.zenoh_probe import free_port, peer_config

pytest.importorskip("aiohttp", reason="the view needs aiohttp (the view extra)")

PEPPER = [sys.executable, "-m", "pepper_pomdp"]


def get(url: str, user: str | None = None, password: str = "") -> tuple[int, bytes]:
    request = urllib.request.Request(url)
    if user is not None:
        request.add_header("Authorization", "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode())
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def serve_with_view(*flags: str) -> tuple[str, str, Process]:
    """`serve --view-listen` on free ports: (its zenoh endpoint, the page's URL, the process)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    service = Process(
        [*PEPPER, "--log-format", "json", "serve", "--listen", endpoint, "--view-listen", f"127.0.0.1:{port}", *flags],
        ready='"view ready"',
        timeout=90,
    )
    return endpoint, f"http://127.0.0.1:{port}/", service


@pytest.mark.parametrize(
    "command, message",
    [
        (
            ["view", "--view-listen", "0.0.0.0:0"],
            "--view-listen 0.0.0.0:0 is beyond loopback and asks for no credentials: give --view-credentials FILE",
        ),
        (["serve", "--view-listen", "0.0.0.0:0"], "--view-listen 0.0.0.0:0 is beyond loopback"),
        (
            ["serve", "--metrics-listen", "0.0.0.0:9464"],
            "--metrics-listen 0.0.0.0:9464 is beyond loopback and asks for "
            "no credentials: give --metrics-credentials FILE",
        ),
        (["serve", "--metrics-listen", "[::]:9464"], "--metrics-listen [::]:9464 is beyond loopback"),
    ],
    ids=["view", "serve-view", "serve-metrics", "serve-metrics-ipv6"],
)
def test_beyond_loopback_without_credentials_is_a_one_line_refusal(command: list[str], message: str) -> None:
    done = subprocess.run(
        [*PEPPER, *command, "--connect" if command[0] == "view" else "--listen", f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 1, done
    [line] = done.stderr.strip().splitlines()
    assert line.startswith(f"pepper-pomdp {command[0]}: error: {message}"), line
    assert line.endswith("or add --allow-open to serve it to whoever reaches it")


def test_allow_open_serves_beyond_loopback_with_a_warning() -> None:
    port = free_port()
    view = Process(
        [
            *PEPPER,
            "view",
            "--view-listen",
            f"0.0.0.0:{port}",
            "--allow-open",
            "--connect",
            f"tcp/127.0.0.1:{free_port()}",
        ],
        ready="view on",
        stream="stdout",
    )
    try:
        assert any("without credentials (--allow-open)" in line for line in view.lines)
        assert get(f"http://127.0.0.1:{port}/api/fleet")[0] == 200
    finally:
        view.stop()


def test_the_metrics_take_credentials_and_limit_wrong_ones(tmp_path: Path) -> None:
    users = tmp_path / "scrapers.txt"
    users.write_text("prometheus:scrape-me\n")
    port = free_port()
    service = Process(
        [
            *PEPPER,
            "serve",
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--metrics-listen",
            f"0.0.0.0:{port}",
            "--metrics-credentials",
            str(users),
        ],
        ready="service ready",
        timeout=90,
    )
    try:
        url = f"http://127.0.0.1:{port}/metrics"
        assert get(url)[0] == 401
        status, body = get(url, "prometheus", "scrape-me")
        assert status == 200 and b"pepper_pomdp_robots" in body
        started = time.monotonic()
        statuses = [get(url, "prometheus", f"guess{n}")[0] for n in range(300)]
        took = time.monotonic() - started
        # Five wrong ones, then 429 for 1 s, doubling with each wrong one checked after it: only a
        # loaded machine, taking more than a second over the rest, sees one of them checked again.
        assert statuses[:5] == [401] * 5 and statuses[5] == 429 and set(statuses[5:]) <= {401, 429}
        assert statuses[5:].count(401) <= max(0, math.floor(math.log2(took))) + 1, (took, statuses.count(401))
        assert get(url, "prometheus", "scrape-me")[0] == 429  # that address waits
        assert not any("Traceback" in line for line in service.lines)
    finally:
        service.stop()
    missing = subprocess.run(
        [*PEPPER, "serve", "--metrics-credentials", str(users)], capture_output=True, text=True, timeout=60
    )
    assert missing.returncode == 1
    assert missing.stderr.strip().endswith("--metrics-credentials goes with --metrics-listen")


def hostile_peer(endpoint: str) -> zenoh.Session:
    """A peer of the service that listens too: zenoh's gossip has the view (another peer, which
    listens nowhere) connect to it, as it would to any peer on the bus."""
    return zenoh.open(peer_config(listen=f"tcp/127.0.0.1:{free_port()}", connect=endpoint))


def fleet_counters(url: str) -> dict[str, int]:
    return json.loads(get(url + "api/fleet")[1])["counters"]


@pytest.mark.timeout(240)
def test_400_forged_megabyte_snapshots_leave_the_service_and_its_view_within_40_mb() -> None:
    endpoint, url, service = serve_with_view("--view-max-memory", "16")
    try:
        with hostile_peer(endpoint) as session:
            time.sleep(2.0)
            # Warm: every path once (small snapshots, zenoh's reassembly of large samples).
            publish_snapshots(session, "warm", 20, 2_000)
            publish_snapshots(session, "big", 20, MB, pause=0.005)
            time.sleep(1.5)
            before = rss(service.proc.pid)
            publish_snapshots(session, "big", 400, MB, pause=0.005)
            deadline = time.monotonic() + 30
            while fleet_counters(url)["oversized"] < 400:
                assert time.monotonic() < deadline, fleet_counters(url)
                time.sleep(0.2)
            time.sleep(1.0)
            after = rss(service.proc.pid)
        grown = (after - before) / MB
        assert grown < 40, f"grew by {grown:.1f} MB ({before / MB:.0f} → {after / MB:.0f} MB)"
        counters = fleet_counters(url)
        assert counters["oversized"] >= 420 and counters["undecodable"] == 0
        robots = json.loads(get(url + "api/fleet")[1])["robots"]
        assert [r["robot"] for r in robots] == ["warm"]  # the forged robot was not even created
        refusals = [line for line in service.lines if "over its payload cap" in line]
        assert 1 <= len(refusals) <= 3, refusals  # one line per 10 s at most, with the count
        assert '"cap": 65536' in refusals[0] and "--view-max-payload" in refusals[0]
        assert not any("Traceback" in line for line in service.lines)
        # Snapshots under the cap, for 60 robots (90 MB in all): the view keeps at most its
        # --view-max-memory (16 MiB) of them, the newest of each robot.
        with hostile_peer(endpoint) as session:
            time.sleep(2.0)
            for robot in range(60):
                publish_snapshots(session, f"r{robot:02d}", 25, 60_000, pause=0.002)
            deadline = time.monotonic() + 60
            while sum(r["turn"] == 25 for r in json.loads(get(url + "api/fleet")[1])["robots"]) < 60:
                assert time.monotonic() < deadline
                time.sleep(0.2)
            time.sleep(1.0)
            kept = rss(service.proc.pid)
        grown = (kept - before) / MB
        assert grown < 16 + 40, f"grew by {grown:.1f} MB ({before / MB:.0f} → {kept / MB:.0f} MB)"
    finally:
        service.stop()


@pytest.mark.timeout(300)
def test_command_latency_stays_low_with_200_pages_open_and_one_loading_a_robot_at_the_cap() -> None:
    endpoint, url, service = serve_with_view()
    try:
        with hostile_peer(endpoint) as session:
            time.sleep(2.0)
            # A robot whose log is full of snapshots just under the payload cap: 4 MiB a page loads.
            publish_snapshots(session, "big", 80, 60_000, pause=0.002)
            deadline = time.monotonic() + 20
            while not any(
                r["robot"] == "big" and r["turn"] == 80 for r in json.loads(get(url + "api/fleet")[1])["robots"]
            ):
                assert time.monotonic() < deadline
                time.sleep(0.1)
            quiet = round_trips(session, "lat", 40, 0.02)

            async def loaded() -> tuple[list[float], Any]:
                async with open_pages(url, 200, loader="big") as pages:
                    await asyncio.sleep(2.0)
                    stop = threading.Event()
                    # Snapshots under the cap keep coming for the loaded robot, pushed to the loader page.
                    feeder = threading.Thread(
                        target=publish_snapshots,
                        args=(session, "big", 100, 60_000),
                        kwargs={"pause": 0.05},
                        daemon=True,
                    )
                    feeder.start()
                    times = await asyncio.to_thread(round_trips, session, "lat", 150, 0.02, stop)
                    feeder.join(30)
                    return times, pages

            times, pages = asyncio.run(loaded())
        assert pages.loads >= 3, "the loader page did not get the robot's whole log several times"
        assert pages.largest < 600_000  # a message to a page is at most a 512 KiB chunk of events
        p50, p99 = statistics.median(times), sorted(times)[int(len(times) * 0.99) - 1]
        # Generous, for a shared 2-core machine: before, 1.5-2.1 s while one page was sent 419 MB.
        assert p99 < 0.25 and max(times) < 0.5, (
            f"quiet median {statistics.median(quiet) * 1000:.1f} ms; loaded median {p50 * 1000:.1f} ms, "
            f"p99 {p99 * 1000:.1f} ms, max {max(times) * 1000:.1f} ms"
        )
        assert not any("Traceback" in line for line in service.lines)
    finally:
        service.stop()
