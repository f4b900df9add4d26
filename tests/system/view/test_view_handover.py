"""`pepper-pomdp view` beside real sharing services while robots change hands at a turn boundary."""

from __future__ import annotations

import asyncio
import json
import sys
import threading
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from pepper_pomdp.schemas.ownership import owner
from tests.integration.service.test_service_bus import PAPER_TURNS
from tests.support.processes import Process
from tests.support.zenoh_probe import Probe, free_port
from tests.system.service.test_service_sharing import IDS, ROBOTS, serve, wait

aiohttp = pytest.importorskip("aiohttp", reason="the view needs aiohttp (the view extra)")

pytestmark = pytest.mark.timeout(120)

A, B = IDS  # B serves alone first; A joins and gets some of the robots by the rule


@pytest.fixture
def probe() -> Iterator[tuple[Probe, int]]:
    port = free_port()
    probe = Probe.listening(f"tcp/127.0.0.1:{port}")
    try:
        yield probe, port
    finally:
        probe.close()


class Page:
    """A page of the view that selected ``robot``: every message its socket is sent, kept (on a thread)."""

    def __init__(self, url: str, robot: str) -> None:
        self.url, self.robot = url, robot
        self.messages: list[dict[str, Any]] = []
        self.ready = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._thread.start()
        assert self.ready.wait(10), "the page did not connect"

    async def _run(self) -> None:
        async with aiohttp.ClientSession() as http, http.ws_connect(self.url + "ws") as ws:
            await ws.send_str(json.dumps({"select": self.robot}))
            self.ready.set()
            while not self._stop.is_set():
                try:
                    message = await ws.receive(timeout=0.1)
                except asyncio.TimeoutError:
                    continue
                if message.type != aiohttp.WSMsgType.TEXT:
                    return
                self.messages.append(json.loads(message.data))

    def close(self) -> list[dict[str, Any]]:
        self._stop.set()
        self._thread.join(5)
        return list(self.messages)


def owners_shown(page: int) -> dict[str, str | None]:
    with urllib.request.urlopen(f"http://127.0.0.1:{page}/api/fleet", timeout=5) as response:
        return {r["robot"]: r["owner"] for r in json.loads(response.read())["robots"]}


def test_a_robot_handed_over_is_shown_with_its_old_service_until_the_handover_then_the_new_one(
    tmp_path: Path, probe: tuple[Probe, int]
) -> None:
    """B serves every robot and has commanded each; A starts sharing. A robot the rule gives A stays
    B's in the view until B's Handover on pepper/{robot}/state/owner comes, and is A's from then on."""
    bus, probe_at = probe
    moving = next(r for r in ROBOTS if owner(r, IDS) == A)
    for robot in ROBOTS:
        bus.bridge(robot, answer="done")
    port_a, port_b, page_port = free_port(), free_port(), free_port()
    b = serve(tmp_path, B, probe_at, port_b)
    a = None
    view = Process(
        [
            sys.executable,
            "-m",
            "pepper_pomdp",
            "view",
            "--view-listen",
            f"127.0.0.1:{page_port}",
            "--connect",
            f"tcp/127.0.0.1:{probe_at}",
        ],
        ready="view on",
        stream="stdout",
    )
    page = None
    try:
        wait(lambda: set(owners_shown(page_port)) >= set(ROBOTS), 10, "every robot in the view")
        for robot in ROBOTS:
            bus.put(robot, *PAPER_TURNS[0])
        wait(lambda: all(bus.of(r, "cmd") for r in ROBOTS), 10, "a command from B for every robot")
        wait(lambda: owners_shown(page_port) == dict.fromkeys(ROBOTS, B), 10, "B serving every robot")
        page = Page(f"http://127.0.0.1:{page_port}/", moving)
        wait(lambda: any(m["type"] == "detail" for m in page.messages), 10, "the robot's detail")

        a = serve(tmp_path, A, probe_at, port_a, also=port_b)
        expected = {r: owner(r, IDS) for r in ROBOTS}
        wait(lambda: owners_shown(page_port) == expected, 15, "each robot with the service the rule gives it")
        got = page.close()
    finally:
        if page is not None:
            page.close()
        view.stop()
        if a is not None:
            a.stop()
        b.stop()

    details = [m for m in got if m["type"] == "detail" and m.get("state")]
    # (B withdraws the robot's service token as it hands it over, and A holds it once it has it: in between
    # the robot is shown with nobody serving it, for as long as that takes.)
    shown = [m["state"]["owner"] for m in details if m["state"]["service"] is not False]
    first_a = shown.index(A)
    assert set(shown[:first_a]) == {B}, shown
    assert set(shown[first_a:]) == {A}, shown  # never back
    upto = next(i for i, m in enumerate(details) if m["state"]["owner"] == A)
    handovers = [e for m in details[: upto + 1] for e in m["events"] if e["kind"] == "handover"]
    assert [(e["previous"], e["service"]) for e in handovers] == [(B, A)], details[upto]
