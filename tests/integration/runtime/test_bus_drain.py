"""Observations drained from a real zenoh session (runtime/bus.py: Bus.subscribe, droppable)."""

from __future__ import annotations

import asyncio
import threading

import pytest
import zenoh
from structlog.testing import capture_logs

from pepper_pomdp.runtime.bus import Bus, Inbound

pytestmark = pytest.mark.asyncio


def loopback() -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    return config


async def test_a_bug_in_one_drained_batch_is_logged_and_the_next_samples_are_taken() -> None:
    taken: list[bytes] = []
    state = threading.Lock()

    def take(items: list[Inbound]) -> None:
        if any(i.payload == b"bad" for i in items):
            raise RuntimeError("a bug met while deciding")
        taken.extend(i.payload for i in items)

    with capture_logs() as logs:
        async with Bus[Inbound](loopback()) as bus:
            bus.subscribe("pepper/*/obs/distance", "obs", droppable=True)
            bus.handoff.deliver_to(take, inline=state)
            assert bus.session is not None
            bus.session.put("pepper/r1/obs/distance", b"bad")
            for _ in range(100):
                if any(e["event"].startswith("internal error while taking samples") for e in logs):
                    break
                await asyncio.sleep(0.02)
            bus.session.put("pepper/r1/obs/distance", b"good")
            for _ in range(100):
                if taken:
                    break
                await asyncio.sleep(0.02)
    assert taken == [b"good"]
    assert [e["log_level"] for e in logs if e["event"].startswith("internal error while taking samples")] == ["error"]


async def test_closing_the_bus_ends_its_drainers() -> None:
    before = set(threading.enumerate())
    async with Bus[Inbound](loopback()) as bus:
        bus.subscribe("pepper/*/obs/distance", "obs", droppable=True)
        bus.subscribe("pepper/*/obs/speech", "obs", droppable=True)
        drainers = [t for t in set(threading.enumerate()) - before if t.name.startswith("drain ")]
        assert len(drainers) == 2
    assert [t.name for t in drainers if t.is_alive()] == []
