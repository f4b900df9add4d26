"""Load on a live view, for its system tests and benchmarks/view_latency.py: big snapshots on the bus,
many open pages, and the service's observation → command round trips timed meanwhile."""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from pepper_pomdp.schemas import BeliefSnapshot, StratumBelief, encode, keys

MB = 1 << 20


def rss(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


def big_snapshot(robot: str, turn: int, size: int) -> bytes:
    """A valid snapshot of about ``size`` bytes: one stratum with that many states' worth of belief."""
    states = max(1, size // 24)
    return encode(
        BeliefSnapshot(
            robot=robot,
            turn=turn,
            action="Call",
            stamp=time.time(),
            strata=[StratumBelief(name="distance", belief={f"state{i:07d}": 1.0 / states for i in range(states)})],
        )
    )


def publish_snapshots(session: zenoh.Session, robot: str, count: int, size: int, *, pause: float = 0.0) -> None:
    publisher = session.declare_publisher(keys.belief(robot), congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        payload = big_snapshot(robot, 1, size)
        for turn in range(1, count + 1):
            publisher.put(payload.replace(b'"turn":1,', f'"turn":{turn},'.encode(), 1))
            if pause:
                time.sleep(pause)
    finally:
        publisher.undeclare()


@dataclass
class Pages:
    """Open pages (WebSocket clients) that read whatever they are sent, counting it."""

    received: int = 0
    largest: int = 0
    loads: int = 0  # whole logs a loader page received
    tasks: list[asyncio.Task[None]] = field(default_factory=list)


@contextlib.asynccontextmanager
async def open_pages(
    url: str,
    count: int,
    *,
    loader: str | None = None,
    headers: dict[str, str] | None = None,
) -> AsyncIterator[Pages]:
    """``count`` pages on the fleet list; with ``loader``, one more that selects that robot again
    and again (each time it is sent the robot's whole log)."""
    import aiohttp

    pages = Pages()
    # No limit on connections: a session holds at most 100 at once by default.
    async with aiohttp.ClientSession(headers=headers, connector=aiohttp.TCPConnector(limit=0)) as http:
        sockets = []
        for _ in range(count):
            ws = await http.ws_connect(url + "ws", max_msg_size=0)
            sockets.append(ws)
            pages.tasks.append(asyncio.create_task(_read(ws, pages)))
        if loader is not None:
            ws = await http.ws_connect(url + "ws", max_msg_size=0)
            sockets.append(ws)
            pages.tasks.append(asyncio.create_task(_load(ws, loader, pages)))
        try:
            yield pages
        finally:
            for task in pages.tasks:
                task.cancel()
            for task in pages.tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
            for ws in sockets:
                with contextlib.suppress(Exception):
                    await ws.close()


async def _read(ws: Any, pages: Pages) -> None:
    async for message in ws:
        pages.received += 1
        pages.largest = max(pages.largest, len(message.data))


async def _load(ws: Any, robot: str, pages: Pages) -> None:
    """Select ``robot``, read until its whole log is in (the message with its state), select
    another robot, and again."""
    while True:
        for selected in (robot, "nobody"):
            await ws.send_str(json.dumps({"select": selected}))
            while True:
                message = await ws.receive()
                if message.type != 1:  # WSMsgType.TEXT
                    return
                pages.received += 1
                pages.largest = max(pages.largest, len(message.data))
                data = json.loads(message.data)
                if data["type"] == "detail" and data["robot"] == selected and data["state"] is not None:
                    pages.loads += selected == robot
                    break
                if data["type"] == "detail" and data["robot"] == "nobody":
                    break


def round_trips(
    session: zenoh.Session,
    robot: str,
    samples: int,
    pace: float,
    stop: threading.Event | None = None,
) -> list[float]:
    """Observation → command round trips through the service (distance far/none, alternating:
    each one a turn and a command), ``pace`` apart; seconds each."""
    arrived = threading.Event()
    sub = session.declare_subscriber(keys.command(robot), lambda _s: arrived.set())
    pub = session.declare_publisher(keys.observation(robot, "distance"), encoding=zenoh.Encoding.APPLICATION_JSON)
    bands = [b'{"band": "far"}', b'{"band": "none"}']
    times: list[float] = []
    try:
        pub.put(bands[1])
        time.sleep(1.0)
        for i in range(samples):
            if stop is not None and stop.is_set():
                break
            arrived.clear()
            started = time.perf_counter()
            pub.put(bands[i % 2])
            if not arrived.wait(10.0):
                raise AssertionError(f"no command within 10 s (round trip {i})")
            times.append(time.perf_counter() - started)
            time.sleep(pace)
    finally:
        sub.undeclare()
        pub.undeclare()
    return times
