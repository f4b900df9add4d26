"""Queries between two real zenoh sessions on loopback (runtime/bus.py: Bus.answer, Bus.fetch, Bus.tokens_now)."""

from __future__ import annotations

import json

import anyio
import pytest
import zenoh

from pepper_pomdp.runtime.bus import Bus, Inbound
from tests.support.zenoh_probe import free_port

pytestmark = pytest.mark.asyncio


def peer(*, listen: str | None = None, connect: str | None = None) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    config.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return config


async def test_a_fetch_gets_every_reply_with_who_answered_it_and_what_it_is_marked() -> None:
    """What a joining service relies on: each reply says which session answered it (the id its
    tokens carry), and a reply marked as heard keeps its mark; two replies on one key both come."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with Bus[Inbound](peer(listen=endpoint)) as answering, Bus[Inbound](peer(connect=endpoint)) as asking:
        answering.answer(
            "pepper/*/state/belief",
            lambda key: [
                ("pepper/r1/state/belief", b'{"turn": 3}'),
                ("pepper/r1/state/belief", b'{"turn": 2}', b"heard"),
            ],
        )
        assert answering.session is not None and asking.session is not None
        replies: list = []
        for _ in range(50):  # until the queryable's declaration has reached the other session
            replies = await anyio.to_thread.run_sync(asking.fetch, "pepper/*/state/belief", 2.0)
            if replies:
                break
            await anyio.sleep(0.1)
        zid = str(answering.session.zid())
        assert sorted(replies) == [
            ("pepper/r1/state/belief", b'{"turn": 2}', zid, b"heard"),
            ("pepper/r1/state/belief", b'{"turn": 3}', zid, None),
        ]
        token = answering.session.liveliness().declare_token("pepper/@service/x/shared")
        found: list[str] | None = []
        for _ in range(50):
            found = await asking.tokens_now("pepper/@service/*/shared")
            if found:
                break
            await anyio.sleep(0.1)
        assert found == ["pepper/@service/x/shared"]
        token.undeclare()
