"""Two `serve` processes sharing the robots: one is killed (SIGKILL) mid-dialogue, the other goes on;
and each one's metrics say how many robots it serves and how many services share them."""

from __future__ import annotations

import json
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from pepper_pomdp.schemas.ownership import owner
from tests.integration.service.test_service_bus import PAPER_TURNS
from tests.support.processes import Process
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.timeout(120)

ROBOTS = [f"r{i}" for i in range(1, 7)]
IDS = ("a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0", "b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1")


def serve(
    tmp_path: Path, zid: str, probe_at: int, port: int, also: int | None = None, metrics: int | None = None
) -> Process:
    config = tmp_path / f"{zid[:2]}.toml"
    connect = [f"tcp/127.0.0.1:{probe_at}"] + ([f"tcp/127.0.0.1:{also}"] if also else [])
    config.write_text(
        "robots = [" + ", ".join(f'"{r}"' for r in ROBOTS) + "]\n"
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\nconnect = [' + ", ".join(f'"{c}"' for c in connect) + "]\n"
        '[turns]\nwindow = 0.3\ncommand_timeout = 5.0\n[fleet]\nshare = true\n[log]\nformat = "json"\n'
    )
    listen = ["--metrics-listen", f"127.0.0.1:{metrics}"] if metrics else []
    return Process(
        [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(config), "--cfg", f'id:"{zid}"', *listen],
        ready="service ready",
    )


def scrape(port: int) -> dict[str, float]:
    """The endpoint's samples, by name (with their labels), and its HELP lines as ``HELP name`` keys."""
    out: dict[str, float] = {}
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as response:
        for line in response.read().decode().splitlines():
            if line.startswith("# HELP "):
                out["HELP " + line.split()[2]] = 1.0
            elif line and not line.startswith("#"):
                name, value = line.rsplit(" ", 1)
                out[name] = float(value)
    return out


def wait(check: object, timeout: float, what: str) -> float:
    start = time.monotonic()
    while not check():  # type: ignore[operator]
        if time.monotonic() - start > timeout:
            raise AssertionError(f"{what}: not within {timeout} s")
        time.sleep(0.01)
    return time.monotonic() - start


def goes_on_after(bus: Probe, killed: float, next_turn: dict[str, int]) -> None:
    """The person is sad, after the first service was killed: every robot's dialogue went on, on the
    other service, with that turn number, within 1.5 s of the kill, and no command came twice."""
    time.sleep(0.3)
    for robot in ROBOTS:
        bus.put(robot, *PAPER_TURNS[3])  # sad: heard only by a dialogue that went on
    wait(lambda: all(len(bus.of(r, "cmd")) >= 4 for r in ROBOTS), 10, "a fourth command for every robot")
    assert time.monotonic() - killed < 1.5 + 0.3 + 0.3  # the pause above, and the turn's window
    for robot in ROBOTS:
        commands = bus.of(robot, "cmd")
        assert [c["action"] for c in commands] == ["Call", "Speak to", "Greet", "Cheer"], robot
        assert commands[-1]["service"] == IDS[1]
        assert commands[-1]["turn"] == next_turn[robot]
        assert len({c["id"] for c in commands}) == 4


@pytest.fixture
def probe() -> Iterator[tuple[Probe, int]]:
    port = free_port()
    probe = Probe.listening(f"tcp/127.0.0.1:{port}")
    try:
        yield probe, port
    finally:
        probe.close()


def test_a_killed_service_has_its_robots_continued_by_the_other(tmp_path: Path, probe: tuple[Probe, int]) -> None:
    bus, probe_at = probe
    serving = {r: owner(r, IDS) for r in ROBOTS}
    theirs = [r for r in ROBOTS if serving[r] == IDS[0]]
    for robot in ROBOTS:
        bus.bridge(robot, answer="done")
    port_a, port_b = free_port(), free_port()
    b = serve(tmp_path, IDS[1], probe_at, port_b)
    a = serve(tmp_path, IDS[0], probe_at, port_a, also=port_b)
    try:
        b.wait_line(lambda line: "services sharing the robots changed" in line, 10, what="a seen by b")
        time.sleep(0.5)
        for modality, body in PAPER_TURNS[:3]:  # Call, Speak to, Greet
            for robot in ROBOTS:
                bus.put(robot, modality, body)
            time.sleep(0.45)
        wait(lambda: all(len(bus.of(r, "belief")) >= 3 for r in ROBOTS), 10, "three turns for every robot")
        for robot in ROBOTS:
            assert bus.actions(robot) == ["Call", "Speak to", "Greet"]
            assert {c["service"] for c in bus.of(robot, "cmd")} == {serving[robot]}
        last = {r: bus.of(r, "belief")[-1] for r in ROBOTS}
        a.proc.kill()
        killed = time.monotonic()
        start = len(b.lines)
        b.wait_line(lambda line: "services sharing the robots changed" in line, 5, what="a gone", start=start)
        assert time.monotonic() - killed < 1.0
        taken = [line for line in b.lines[start:] if "continued from its last belief snapshot" in line]
        assert len(taken) == len(theirs)
        goes_on_after(bus, killed, {r: last[r]["turn"] + 1 for r in ROBOTS})
    finally:
        a.stop()
        b.stop()


def test_each_sharing_services_metrics_show_the_robots_it_serves(tmp_path: Path, probe: tuple[Probe, int]) -> None:
    """pepper_pomdp_robots_owned: the robots rendezvous hashing gives each instance, together every robot
    once; and when one stops, the other serves them all."""
    bus, probe_at = probe
    owned = {zid: sum(owner(r, IDS) == zid for r in ROBOTS) for zid in IDS}
    assert all(owned.values())  # each gets some of the six: the test sees a split
    port_a, port_b, metrics_a, metrics_b = free_port(), free_port(), free_port(), free_port()
    b = serve(tmp_path, IDS[1], probe_at, port_b, metrics=metrics_b)
    a = serve(tmp_path, IDS[0], probe_at, port_a, also=port_b, metrics=metrics_a)
    endpoints = {IDS[0]: metrics_a, IDS[1]: metrics_b}
    scraped: dict[str, dict[str, float]] = {}

    def shown(want: dict[str, int]) -> bool:
        scraped.update({zid: scrape(endpoints[zid]) for zid in want})
        return all(scraped[zid].get("pepper_pomdp_robots_owned") == n for zid, n in want.items())

    try:
        b.wait_line(lambda line: "services sharing the robots changed" in line, 10, what="a seen by b")
        try:
            wait(lambda: shown(owned), 10, "each instance's robots in its metrics")
        finally:
            print(scraped)  # noqa: T201 - what the endpoints said, should it fail
        for zid in IDS:
            metrics = scraped[zid]
            assert metrics["HELP pepper_pomdp_robots_owned"] and metrics["pepper_pomdp_robots"] == owned[zid]
            # Given the fleet (``MetricsEndpoint.fleet``), the endpoint also says how many services share.
            assert metrics["pepper_pomdp_services_sharing"] == 2
            assert metrics["HELP pepper_pomdp_services_sharing"]
        assert sum(scraped[zid]["pepper_pomdp_robots_owned"] for zid in IDS) == len(ROBOTS)
        a.stop()
        wait(lambda: shown({IDS[1]: len(ROBOTS)}), 10, "every robot served by the one left")
        wait(
            lambda: shown({IDS[1]: len(ROBOTS)}) and scraped[IDS[1]].get("pepper_pomdp_services_sharing") == 1,
            10,
            "the one left counting itself alone",
        )
    finally:
        a.stop()
        b.stop()


def test_the_metrics_count_the_sharing_services_the_fleet_knows() -> None:
    """The endpoint reads the fleet's ``share`` and ``members`` (from its own thread): the gauge follows them."""
    from dataclasses import dataclass, field

    from pepper_pomdp.runtime.health import RobotSnapshot, Snapshot
    from pepper_pomdp.runtime.metrics import MetricsEndpoint

    @dataclass
    class Fleet:
        share: bool = True
        members: set[str] = field(default_factory=lambda: set(IDS))

    def gauges(endpoint: MetricsEndpoint) -> dict[str, float]:
        return {f.name: f.samples[0].value for f in endpoint.collect() if f.type == "gauge"}

    fleet = Fleet()
    endpoint = MetricsEndpoint("127.0.0.1:9", fleet=fleet)
    endpoint.snapshot = Snapshot(robots=tuple(RobotSnapshot(r, {}, 0, 0, 0) for r in ROBOTS[:2]))
    assert gauges(endpoint)["pepper_pomdp_robots_owned"] == 2
    assert gauges(endpoint)["pepper_pomdp_services_sharing"] == 2
    fleet.members.discard(IDS[1])
    assert gauges(endpoint)["pepper_pomdp_services_sharing"] == 1
    fleet.share = False
    assert gauges(endpoint)["pepper_pomdp_services_sharing"] == 0
    endpoint.fleet = None  # not given one: the gauge is left out rather than guessed
    assert "pepper_pomdp_services_sharing" not in gauges(endpoint)


def test_the_live_view_shows_which_sharing_service_serves_each_robot(tmp_path: Path, probe: tuple[Probe, int]) -> None:
    """Two real sharing services and `pepper-pomdp view` on the same bus: /api/fleet gives each robot the
    owner rendezvous hashing gives it (the one whose commands it gets), and when one service stops, the
    other for every robot."""
    import json

    pytest.importorskip("aiohttp", reason="the view needs aiohttp (the view extra)")
    bus, probe_at = probe
    for robot in ROBOTS:
        bus.bridge(robot, answer="done")
    port_a, port_b, page = free_port(), free_port(), free_port()
    b = serve(tmp_path, IDS[1], probe_at, port_b)
    a = serve(tmp_path, IDS[0], probe_at, port_a, also=port_b)
    view = Process(
        [
            sys.executable,
            "-m",
            "pepper_pomdp",
            "view",
            "--view-listen",
            f"127.0.0.1:{page}",
            "--connect",
            f"tcp/127.0.0.1:{probe_at}",
        ],
        ready="view on",
        stream="stdout",
    )
    fleet: dict[str, Any] = {}

    def shows(owners: dict[str, str], counts: dict[str, int]) -> bool:
        with urllib.request.urlopen(f"http://127.0.0.1:{page}/api/fleet", timeout=5) as response:
            fleet.update(json.loads(response.read()))
        robots = {r["robot"]: r["owner"] for r in fleet["robots"]}
        services = {s["service"]: s["robots"] for s in fleet["services"]}
        return robots == owners and services == counts

    try:
        b.wait_line(lambda line: "services sharing the robots changed" in line, 10, what="a seen by b")
        owners = {r: str(owner(r, IDS)) for r in ROBOTS}
        counts = {zid: sum(o == zid for o in owners.values()) for zid in IDS}
        try:
            wait(lambda: shows(owners, counts), 10, "each robot's owner in the view")
        finally:
            print(fleet)  # noqa: T201 - what the view said, should it fail
        for modality, body in PAPER_TURNS[:1]:
            for robot in ROBOTS:
                bus.put(robot, modality, body)
        wait(lambda: all(bus.of(r, "cmd") for r in ROBOTS), 10, "a command for every robot")
        for robot in ROBOTS:
            assert {c["service"] for c in bus.of(robot, "cmd")} == {owners[robot]}  # the owner shown sends them
        a.stop()
        wait(lambda: shows(dict.fromkeys(ROBOTS, IDS[1]), {IDS[1]: len(ROBOTS)}), 10, "the one left serves all")
    finally:
        view.stop()
        a.stop()
        b.stop()


def test_a_service_killed_just_after_another_joins_has_its_robots_continued(
    tmp_path: Path, probe: tuple[Probe, int]
) -> None:
    """A serves every robot; B joins and A is killed at once, before the robots A keeps have another
    turn: B never heard their snapshots on the bus, but asked A for them on joining."""
    bus, probe_at = probe
    for robot in ROBOTS:
        bus.bridge(robot, answer="done")
    port_a, port_b = free_port(), free_port()
    a = serve(tmp_path, IDS[0], probe_at, port_a)
    b: Process | None = None
    try:
        time.sleep(0.5)
        for modality, body in PAPER_TURNS[:3]:  # Call, Speak to, Greet, all from A
            for robot in ROBOTS:
                bus.put(robot, modality, body)
            time.sleep(0.45)
        wait(lambda: all(len(bus.of(r, "cmd")) >= 3 for r in ROBOTS), 10, "three commands for every robot")
        assert {c["service"] for r in ROBOTS for c in bus.of(r, "cmd")} == {IDS[0]}
        wait(lambda: all(bus.of(r, "belief") and bus.of(r, "belief")[-1]["turn"] == 3 for r in ROBOTS), 5, "turn 3")
        b = serve(tmp_path, IDS[1], probe_at, port_b, also=port_a)
        fetched = [json.loads(line) for line in b.lines if "belief snapshots fetched" in line]
        staying = [r for r in ROBOTS if owner(r, IDS) == IDS[0]]  # A's after B joins: never handed over
        assert fetched and fetched[-1]["snapshots"] >= len(staying)  # and those A had handed over already
        a.proc.kill()
        killed = time.monotonic()
        wait(lambda: sum("continued from its last belief snapshot" in line for line in b.lines) == len(ROBOTS), 3,
             "every robot continued on b")  # fmt: skip
        goes_on_after(bus, killed, dict.fromkeys(ROBOTS, 4))
    finally:
        a.stop()
        if b is not None:
            b.stop()
