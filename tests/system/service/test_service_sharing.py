"""Two `serve` processes sharing the robots: one is killed (SIGKILL) mid-dialogue, the other goes on."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from pepper_pomdp.schemas.ownership import owner
from tests.integration.service.test_service_bus import PAPER_TURNS
from tests.support.processes import Process
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.timeout(120)

ROBOTS = [f"r{i}" for i in range(1, 7)]
IDS = ("a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0", "b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1")


def serve(tmp_path: Path, zid: str, probe_at: int, port: int, also: int | None = None) -> Process:
    config = tmp_path / f"{zid[:2]}.toml"
    connect = [f"tcp/127.0.0.1:{probe_at}"] + ([f"tcp/127.0.0.1:{also}"] if also else [])
    config.write_text(
        "robots = [" + ", ".join(f'"{r}"' for r in ROBOTS) + "]\n"
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\nconnect = [' + ", ".join(f'"{c}"' for c in connect) + "]\n"
        '[turns]\nwindow = 0.3\ncommand_timeout = 5.0\n[fleet]\nshare = true\n[log]\nformat = "json"\n'
    )
    return Process(
        [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(config), "--cfg", f'id:"{zid}"'],
        ready="service ready",
    )


def wait(check: object, timeout: float, what: str) -> float:
    start = time.monotonic()
    while not check():  # type: ignore[operator]
        if time.monotonic() - start > timeout:
            raise AssertionError(f"{what}: not within {timeout} s")
        time.sleep(0.01)
    return time.monotonic() - start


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
        time.sleep(0.3)
        for robot in ROBOTS:
            bus.put(robot, *PAPER_TURNS[3])  # sad: heard only by a dialogue that went on
        wait(lambda: all(len(bus.of(r, "cmd")) >= 4 for r in ROBOTS), 10, "a fourth command for every robot")
        assert time.monotonic() - killed < 1.5 + 0.3 + 0.3  # the pause above, and the turn's window
        for robot in ROBOTS:
            commands = bus.of(robot, "cmd")
            assert [c["action"] for c in commands] == ["Call", "Speak to", "Greet", "Cheer"], robot
            assert commands[-1]["service"] == IDS[1]
            assert commands[-1]["turn"] == last[robot]["turn"] + 1
            assert len({c["id"] for c in commands}) == 4
    finally:
        a.stop()
        b.stop()
