"""Two services sharing the robots over a real zenoh bus on loopback: split, failover, beliefs kept."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator

import pytest

from pepper_pomdp.app import DialogueService
from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.runtime.zenoh_config import zenoh_config
from pepper_pomdp.schemas.ownership import owner
from tests.integration.service.test_service_bus import PAPER_TURNS
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.asyncio

ROBOTS = [f"r{i}" for i in range(1, 7)]
#: Fixed zenoh ids, so that the split is known: each service gets three of the six robots.
IDS = ("a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0", "b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1")
CONFIG = """
robots = {robots}
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
connect = {connect}
[turns]
window = 0.3
command_timeout = 5.0
[fleet]
share = true
"""


@contextlib.asynccontextmanager
async def sharing_service(zid: str, port: int, connect: list[str]) -> AsyncIterator[DialogueService]:
    text = CONFIG.format(robots=str(ROBOTS).replace("'", '"'), port=port, connect=str(connect).replace("'", '"'))
    config = parse_config(text, "test.toml")
    zenoh = zenoh_config("listen", config.zenoh)
    zenoh.insert_json5("id", f'"{zid}"')
    service = DialogueService(config, zenoh, *load_brain(config))
    task = asyncio.create_task(service.run())
    try:
        yield service
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def until(check: object, timeout: float) -> float:
    """Seconds until ``check()`` holds; AssertionError after ``timeout``."""
    start = time.monotonic()
    while not check():  # type: ignore[operator]
        if time.monotonic() - start > timeout:
            raise AssertionError(f"not within {timeout} s")
        await asyncio.sleep(0.01)
    return time.monotonic() - start


async def test_a_service_that_stops_has_its_robots_taken_over_with_their_beliefs() -> None:
    expected = {r: owner(r, IDS) for r in ROBOTS}
    mine = {zid: sorted(r for r, o in expected.items() if o == zid) for zid in IDS}
    assert all(mine.values())
    probe_at, port_a, port_b = free_port(), free_port(), free_port()
    probe = Probe.listening(f"tcp/127.0.0.1:{probe_at}")
    try:
        for robot in ROBOTS:
            probe.bridge(robot, answer="done")
        async with sharing_service(IDS[1], port_b, [f"tcp/127.0.0.1:{probe_at}"]) as b:
            async with sharing_service(IDS[0], port_a, [f"tcp/127.0.0.1:{probe_at}", f"tcp/127.0.0.1:{port_b}"]) as a:
                await until(lambda: sorted(a.robots) == mine[IDS[0]] and sorted(b.robots) == mine[IDS[1]], 10.0)
                for robot in ROBOTS:
                    await probe.wait_connected(robot)
                await asyncio.sleep(0.3)
                for modality, body in PAPER_TURNS[:3]:  # far, then near, then "Hello.": Call, Speak to, Greet
                    for robot in ROBOTS:
                        probe.put(robot, modality, body)
                    await asyncio.sleep(0.45)
                for robot in ROBOTS:
                    commands = await probe.wait_for(robot, "cmd", 3)
                    assert [c["action"] for c in commands] == ["Call", "Speak to", "Greet"]
                    assert {c["service"] for c in commands} == {expected[robot]}
                    await probe.wait_for(robot, "belief", 3)
                last = {r: probe.of(r, "belief")[-1] for r in ROBOTS}
            # a has stopped: b takes its robots, each from the belief a last published.
            taken_in = await until(lambda: sorted(b.robots) == ROBOTS, 2.0)
            assert taken_in < 1.0
            assert b.fleet.restored == len(mine[IDS[0]])
            for robot in ROBOTS:
                await probe.wait_connected(robot)
            await asyncio.sleep(0.2)
            for robot in ROBOTS:
                probe.put(robot, *PAPER_TURNS[3])  # sad: only a dialogue that went on hears it
            for robot in ROBOTS:
                commands = await probe.wait_for(robot, "cmd", 4)
                assert commands[-1]["action"] == "Cheer", robot
                assert commands[-1]["service"] == IDS[1]
                assert commands[-1]["turn"] == last[robot]["turn"] + 1

                # a sharing service publishes a turn's snapshot at its decision and at its commit
                def next_turn(robot: str = robot) -> list[dict]:
                    return [b for b in probe.of(robot, "belief") if b["turn"] == last[robot]["turn"] + 1]

                await until(next_turn, 4.0)
                belief = next_turn()[-1]
                assert belief["turn"] == last[robot]["turn"] + 1
                assert [s["name"] for s in belief["strata"]] == ["distance", "dialogue"]
                assert len({c["id"] for c in commands}) == 4
    finally:
        probe.close()
