"""The live view over a real zenoh bus while a robot changes hands between two sharing services."""

from __future__ import annotations

from typing import Any

import pytest

from pepper_pomdp.schemas import ActionCommand, Handover, encode, keys
from pepper_pomdp.schemas.ownership import HANDOVER_WAIT, owner
from tests.integration.view.test_view_bus import events, messages, put, viewing

aiohttp = pytest.importorskip("aiohttp", reason="the view needs aiohttp (the view extra)")

pytestmark = pytest.mark.asyncio

A, B = "a1b2c3d4e5f60718293a4b5c6d7e8f90", "0f1e2d3c4b5a69788796a5b4c3d2e1f0"


def details(got: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [m["state"] for m in got if m["type"] == "detail" and m["state"]]


async def test_a_robot_changing_hands_is_shown_with_its_old_owner_until_the_handover_then_the_new_one() -> None:
    """B serves the robot alone; A starts sharing and gets it by the rule, but B finishes its turn: the
    page names B (handing over to A) until B's Handover on pepper/{robot}/state/owner, then A."""
    import json

    robot = next(r for r in (f"r{i}" for i in range(100)) if owner(r, [A, B]) == A)
    async with viewing() as (view, probe), aiohttp.ClientSession() as http:
        liveliness = probe.session.liveliness()
        alive = liveliness.declare_token(keys.alive(robot, "service"))
        by_b = liveliness.declare_token(keys.service_member(B))
        async with http.ws_connect(view.url + "ws") as ws:
            await ws.send_str(json.dumps({"select": robot}))
            cmd = ActionCommand(id="c1", robot=robot, turn=1, stratum="distance", action="Call", service=B)
            put(probe, keys.command(robot), encode(cmd))
            # Its bridge obeys B: the view has seen B's command (and B's token).
            await messages(ws, lambda g: any(s["owner"] == B and s["commanded_by"] == B for s in details(g)))

            by_a = liveliness.declare_token(keys.service_member(A))
            got = await messages(ws, lambda g: any(s["handing_over"] == A for s in details(g)), HANDOVER_WAIT)
            assert details(got)[-1]["owner"] == B and details(got)[-1]["owner_from"] == "shared"
            put(probe, keys.handover(robot), b"not a hand-over")  # refused, counted: the view goes on
            put(probe, keys.handover(robot), encode(Handover(robot=robot, service=A, previous=B, turn=1)))
            got = await messages(ws, lambda g: any(s["owner"] == A for s in details(g)))
            assert details(got)[-1]["handing_over"] is None
            assert [(e["previous"], e["service"]) for e in events(got, "handover")] == [(B, A)]
            async with http.get(view.url + "api/fleet") as response:
                body = await response.json()
            assert [s["owner"] for s in body["robots"] if s["robot"] == robot] == [A]
            assert view.fleet.counters["undecodable"] == 1 and view.fleet.counters["unexpected_keys"] == 0

            # B stops: its leaving token, then its sharing token, go by; A keeps the robot.
            leaving = liveliness.declare_token(keys.service_leaving(B))
            got = await messages(ws, lambda g: any(m["type"] == "fleet" for m in g) and B in view.fleet.owners.leaving)
            leaving.undeclare()
            by_b.undeclare()
            got = await messages(
                ws, lambda g: [s["service"] for m in g if m["type"] == "fleet" for s in m["services"]][-1:] == [A]
            )
            assert view.fleet.owner(view.fleet.robots[robot])[0] == A
        for token in (by_a, alive):
            token.undeclare()
