"""The live view over a real zenoh bus: what a page is sent over its WebSocket, and who may see it."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import shutil
import ssl
import subprocess
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from pepper_pomdp.schemas import (
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    StratumBelief,
    encode,
    keys,
)
from pepper_pomdp.view import View, tls_context
from tests.support.zenoh_probe import Probe, free_port, peer_config

aiohttp = pytest.importorskip("aiohttp", reason="the view needs aiohttp (the view extra)")

pytestmark = pytest.mark.asyncio


@contextlib.asynccontextmanager
async def viewing(**options: Any) -> AsyncIterator[tuple[View, Probe]]:
    """A probe listening where a service would, and a view connected to it on a free HTTP port."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    probe = Probe.listening(endpoint)
    view = View(peer_config(connect=endpoint), "127.0.0.1", 0, **options)
    task = asyncio.create_task(view.run())
    try:
        deadline = time.monotonic() + 10
        while not view.url:
            assert time.monotonic() < deadline, "the view did not start"
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.3)  # its subscriptions reach the probe
        yield view, probe
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        probe.close()


def put(probe: Probe, key: str, payload: bytes) -> None:
    probe.session.put(key, payload)


def snapshot(robot: str, turn: int, command: str | None = None) -> bytes:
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
                    belief={"None": 0.2, "Far": 0.7, "Near": 0.1},
                    updated=True,
                    action="Call",
                    value=44.9,
                    runner_up="None",
                    runner_up_value=44.0,
                )
            ],
            evidence={"distance": "far"},
            stamp=time.time(),
        )
    )


async def messages(ws: Any, want: Any, timeout: float = 5.0) -> list[dict[str, Any]]:
    """Messages from the page's socket until ``want(all so far)`` holds."""
    got: list[dict[str, Any]] = []
    deadline = time.monotonic() + timeout
    while not want(got):
        remaining = deadline - time.monotonic()
        assert remaining > 0, f"not there within {timeout} s; got {got}"
        message = await ws.receive(timeout=remaining)
        got.append(json.loads(message.data))
    return got


def events(got: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [e for m in got if m["type"] == "detail" for e in m["events"] if e["kind"] == kind]


async def test_a_page_is_sent_turns_commands_results_liveliness_and_health_in_order() -> None:
    async with viewing() as (view, probe), aiohttp.ClientSession() as http:
        async with http.ws_connect(view.url + "ws") as ws:
            hello = json.loads((await ws.receive(timeout=5)).data)
            assert hello == {"type": "hello", "history": 50}
            await ws.send_str(json.dumps({"select": "r1"}))
            token = probe.session.liveliness().declare_token(keys.alive("r1", "service"))
            put(
                probe,
                keys.command("r1"),
                encode(ActionCommand(id="c1", robot="r1", turn=1, stratum="distance", action="Call")),
            )
            put(probe, keys.belief("r1"), snapshot("r1", 1, "c1"))
            put(probe, keys.result("r1"), encode(ActionResult(id="c1", status="started")))
            put(probe, keys.result("r1"), encode(ActionResult(id="c1", status="done")))
            put(probe, "pepper/r1/state/health", json.dumps({"observations_dropped": 4, "lost": 1}).encode())

            # Each key expression reaches the view on a thread of its own: they come in any order, all of them.
            def kinds(g: list[dict[str, Any]]) -> list[str]:
                return sorted(
                    e["kind"] for kind in ("alive", "command", "turn", "status", "health") for e in events(g, kind)
                )

            got = await messages(ws, lambda g: len(kinds(g)) >= 6)
            assert kinds(got) == sorted(["alive", "command", "turn", "status", "status", "health"])
            seqs = [e["seq"] for m in got if m["type"] == "detail" for e in m["events"]]
            assert seqs == sorted(seqs) and len(seqs) == len(set(seqs))  # each event once, in order
            assert [e["status"] for e in events(got, "status")] == ["started", "done"]
            turn = events(got, "turn")[0]
            assert turn["strata"][0]["runner_up"] == "None" and turn["evidence"] == {"distance": "far"}
            state = [m for m in got if m["type"] == "detail"][-1]["state"]
            assert state["service"] is True and state["health"] == {"observations_dropped": 4, "lost": 1}

            # The fleet list follows, at most FLEET_INTERVAL later: the health's drops added up.
            def summaries(g: list[dict[str, Any]]) -> list[dict[str, Any]]:
                return [r for m in g if m["type"] == "fleet" for r in m["robots"] if r["robot"] == "r1"]

            def settled(g: list[dict[str, Any]]) -> bool:
                return any(s["drops"] == 5 and s["last_status"] == "done" for s in summaries(g))

            if not settled(got):
                got += await messages(ws, settled)
            assert [s["status"] for s in summaries(got) if s["drops"] == 5 and s["last_status"] == "done"][-1] == "ok"
            token.undeclare()
            gone = await messages(ws, lambda g: any(s["status"] == "down" for s in summaries(g)))
            assert [(e["who"], e["up"]) for e in events(gone, "alive")] == [("service", False)]


async def test_a_page_is_told_who_serves_each_robot_and_how_many_robots_each_service_serves() -> None:
    """Sharing tokens on the bus: every robot's owner is the one rendezvous hashing gives it, as the
    bridges compute it; when a service's token goes, its robots show the other one."""
    from pepper_pomdp.schemas.ownership import owner

    a, b = "a1b2c3d4e5f60718293a4b5c6d7e8f90", "0f1e2d3c4b5a69788796a5b4c3d2e1f0"
    robots = [f"r{i}" for i in range(8)]
    async with viewing() as (view, probe), aiohttp.ClientSession() as http:
        liveliness = probe.session.liveliness()
        tokens = [liveliness.declare_token(keys.alive(r, "service")) for r in robots]
        shared = {x: liveliness.declare_token(keys.service_member(x)) for x in (a, b)}
        expected = {r: owner(r, [a, b]) for r in robots}
        counts = {x: sum(o == x for o in expected.values()) for x in (a, b)}
        async with http.ws_connect(view.url + "ws") as ws:
            await ws.send_str(json.dumps({"select": "r0"}))

            def owners(g: list[dict[str, Any]]) -> dict[str, str | None]:
                return {s["robot"]: s["owner"] for m in g if m["type"] == "fleet" for s in m["robots"]}

            def listed(g: list[dict[str, Any]]) -> dict[str, int]:
                fleet = [m for m in g if m["type"] == "fleet"]
                return {s["service"]: s["robots"] for s in fleet[-1]["services"]} if fleet else {}

            def detail(g: list[dict[str, Any]]) -> dict[str, Any] | None:
                states = [m["state"] for m in g if m["type"] == "detail" and m["state"]]
                return states[-1] if states else None

            # The fleet list and the selected robot's detail are sent apart: either may come first.
            got = await messages(
                ws,
                lambda g: (
                    owners(g) == expected and listed(g) == counts and (detail(g) or {}).get("owner") == expected["r0"]
                ),
            )
            state = detail(got)
            assert state is not None and state["owner"] == expected["r0"] and state["owner_from"] == "shared"
            async with http.get(view.url + "api/fleet") as response:
                body = await response.json()
            assert {s["robot"]: s["owner"] for s in body["robots"]} == expected
            assert {s["short"] for s in body["services"]} == {a[:8], b[:8]}

            shared[b].undeclare()
            left = dict.fromkeys(robots, a)
            await messages(ws, lambda g: owners(g) == left and listed(g) == {a: len(robots)})
        for token in [*tokens, shared[a]]:
            token.undeclare()


async def test_a_page_that_selects_a_robot_later_gets_its_whole_log_then_only_what_is_new() -> None:
    async with viewing() as (view, probe):
        for turn in range(1, 4):
            put(probe, keys.belief("r2"), snapshot("r2", turn))
        deadline = time.monotonic() + 5
        while "r2" not in view.fleet.robots or view.fleet.robots["r2"].turn != 3:
            assert time.monotonic() < deadline
            await asyncio.sleep(0.02)
        async with aiohttp.ClientSession() as http, http.ws_connect(view.url + "ws") as ws:
            await ws.send_str(json.dumps({"select": "r2"}))
            got = await messages(ws, lambda g: len(events(g, "turn")) == 3)
            assert [m["reset"] for m in got if m["type"] == "detail"][0] is True
            put(probe, keys.belief("r2"), snapshot("r2", 4))
            more = await messages(ws, lambda g: len(events(g, "turn")) == 1)
            assert [e["turn"] for e in events(more, "turn")] == [4]
            assert not any(m.get("reset") for m in more if m["type"] == "detail")
            await ws.send_str("not json")  # ignored, the page stays served
            put(probe, keys.belief("r2"), b'{"robot": "r2"}')  # undecodable: counted
            put(probe, keys.belief("r2"), snapshot("r2", 5))
            last = await messages(ws, lambda g: len(events(g, "turn")) == 1)
            assert [e["turn"] for e in events(last, "turn")] == [5]
        assert view.fleet.counters["undecodable"] == 1


async def test_with_credentials_the_page_and_its_socket_ask_for_them(tmp_path: Any) -> None:
    async with viewing(credentials={"operator": "s3cret"}) as (view, _), aiohttp.ClientSession() as http:
        async with http.get(view.url) as response:
            assert response.status == 401 and "Basic" in response.headers["WWW-Authenticate"]
        async with http.get(
            view.url + "static/view.js",
            headers={"Authorization": "Basic " + base64.b64encode(b"operator:wrong").decode()},
        ) as response:
            assert response.status == 401
        with pytest.raises(aiohttp.WSServerHandshakeError):
            await http.ws_connect(view.url + "ws")
        good = {"Authorization": "Basic " + base64.b64encode(b"operator:s3cret").decode()}
        async with http.get(view.url, headers=good) as response:
            assert response.status == 200 and "Pepper" in await response.text()
        async with http.ws_connect(view.url + "ws", headers=good) as ws:
            assert json.loads((await ws.receive(timeout=5)).data)["type"] == "hello"


async def test_everything_the_page_loads_is_served_by_the_view_itself() -> None:
    async with viewing() as (view, _), aiohttp.ClientSession() as http:
        async with http.get(view.url) as response:
            page = await response.text()
        assert "http://" not in page and "https://" not in page  # no CDN
        for asset in (
            "/static/uPlot.iife.min.js",
            "/static/uPlot.min.css",
            "/static/view.js",
            "/static/view.css",
            "/static/uPlot.LICENSE",
        ):
            assert asset[len("/static/") :] in page or asset.endswith("LICENSE")
            async with http.get(view.url.rstrip("/") + asset) as response:
                assert response.status == 200, asset


@pytest.fixture
def certificates(tmp_path: Path) -> Path:
    """A test CA and a server certificate for 127.0.0.1, made by deploy/make-test-ca.sh."""
    if shutil.which("openssl") is None or shutil.which("bash") is None:
        pytest.skip("openssl and bash make the test certificates (deploy/make-test-ca.sh)")
    script = Path(__file__).resolve().parents[3] / "deploy" / "make-test-ca.sh"
    made = subprocess.run(["bash", str(script), str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    return tmp_path


async def test_over_tls_the_page_and_its_socket_are_https_and_wss(certificates: Path) -> None:
    server = tls_context(str(certificates / "router.pem"), str(certificates / "router.key"))
    client = ssl.create_default_context(cafile=str(certificates / "ca.pem"))
    async with viewing(tls=server) as (view, _), aiohttp.ClientSession() as http:
        assert view.url.startswith("https://127.0.0.1:")
        async with http.get(view.url, ssl=client) as response:
            assert response.status == 200
        async with http.ws_connect(view.url + "ws", ssl=client) as ws:
            assert json.loads((await ws.receive(timeout=5)).data)["type"] == "hello"
        with pytest.raises(aiohttp.ClientConnectorError):  # a client that does not trust the certificate
            await http.get(view.url)


# -- hostile input: payloads, paths, frames, passwords ---------------------------------------

MB = 1 << 20


def big_snapshot(robot: str, turn: int, size: int) -> bytes:
    """A valid snapshot of about ``size`` bytes (one stratum with that many states' worth of belief)."""
    states = max(1, size // 24)
    return encode(
        BeliefSnapshot(
            robot=robot,
            turn=turn,
            action="Call",
            strata=[StratumBelief(name="distance", belief={f"state{i:07d}": 1.0 / states for i in range(states)})],
        )
    )


def no_traceback(caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]) -> None:
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    assert [r.getMessage() for r in caplog.records if r.exc_info] == []


async def test_forged_megabyte_snapshots_are_refused_unread_and_a_page_is_sent_bounded_messages(
    caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    import zenoh

    async with viewing() as (view, probe), aiohttp.ClientSession() as http:
        publisher = probe.session.declare_publisher(
            keys.belief("big"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        forged = big_snapshot("big", 1, MB)
        for _ in range(100):
            publisher.put(forged)
        under = [big_snapshot("near", turn, 60_000) for turn in range(1, 121)]  # just under the 64 KiB cap
        for payload in under:
            probe.session.put(keys.belief("near"), payload, congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 20
        while view.fleet.counters["oversized"] < 100 or getattr(view.fleet.robots.get("near"), "turn", 0) != 120:
            assert time.monotonic() < deadline, view.fleet.counters
            await asyncio.sleep(0.05)
        assert "big" not in view.fleet.robots and view.fleet.counters["undecodable"] == 0
        near = view.fleet.robots["near"]
        assert near.log_bytes <= 4 * MB and near.log[-1][0] == near.next_seq - 1
        async with http.ws_connect(view.url + "ws", max_msg_size=0) as ws:
            await ws.send_str(json.dumps({"select": "near"}))
            sizes: list[int] = []
            got: list[dict[str, Any]] = []
            while not any(m["type"] == "detail" and m["state"] for m in got):
                message = await ws.receive(timeout=10)
                sizes.append(len(message.data))
                got.append(json.loads(message.data))
            details = [m for m in got if m["type"] == "detail"]
            assert details[0]["reset"] is True and not any(m["reset"] for m in details[1:])
            assert max(sizes) < 600_000 and sum(sizes) < 4.2 * MB  # chunks of at most 512 KiB, the log at most 4 MiB
            turns = [e["turn"] for m in details for e in m["events"]]
            assert turns == sorted(turns) and turns[-1] == 120
            async with http.get(view.url + "api/fleet") as response:
                counters = (await response.json())["counters"]
            assert counters["oversized"] >= 100
    no_traceback(caplog, capsys)
    refused = [r for r in caplog.records if "payload cap" in r.getMessage()]
    assert len(refused) <= 2  # a line at most every 10 s, however many


async def test_long_and_odd_static_paths_answer_404_or_400_without_a_traceback(
    caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    async with viewing() as (view, _), aiohttp.ClientSession() as http:
        base = view.url.rstrip("/")
        paths = [f"/static/{'a' * n}" for n in (300, 1000, 6000)] + [
            "/static/../server.py",
            "/static/%2e%2e/server.py",
            "/static/%00",
            "/static/a/b/c",
            "/static/",
            "/static/" + "é" * 500,
            "/static/" + "a/" * 2000,
            "/static/view.js/..",
            "/nothing-here",
        ]
        for path in paths:
            async with http.get(base + path) as response:
                assert response.status == 404, path
        async with http.get(base + "/static/" + "a" * 9000) as response:  # beyond the request line aiohttp reads
            assert response.status == 400
        async with http.get(base + "/static/view.js") as response:
            assert response.status == 200
    no_traceback(caplog, capsys)


async def test_deep_or_wrong_page_messages_get_an_error_reply_and_no_traceback(
    caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    async with viewing() as (view, _), aiohttp.ClientSession() as http:
        async with http.ws_connect(view.url + "ws") as ws:
            assert json.loads((await ws.receive(timeout=5)).data)["type"] == "hello"
            for frame in [
                "[" * 4000,
                '{"select":' + "[" * 4000,
                '{"other":' + "[" * 4000,
                "not json",
                '{"select": "bad id!"}',
                '{"select": 5}',
            ]:
                await ws.send_str(frame)
                reply = await messages(ws, lambda g: any(m["type"] == "error" for m in g))
                assert [m for m in reply if m["type"] == "error"][0]["error"], frame
            await ws.send_bytes(b"\x00\x01")
            assert (await messages(ws, lambda g: any(m["type"] == "error" for m in g)))[-1]["type"] == "error"
            await ws.send_str(json.dumps({"select": "r1"}))  # still served
            assert any(
                m["type"] == "detail" for m in await messages(ws, lambda g: any(m["type"] == "detail" for m in g))
            )
        async with http.ws_connect(view.url + "ws") as ws:  # a frame over the page message cap: closed
            await ws.send_str("[" * 60_000)
            while (message := await ws.receive(timeout=5)).type == aiohttp.WSMsgType.TEXT:
                pass
            assert message.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)
        async with http.ws_connect(view.url + "ws") as ws:  # a page that keeps at it: closed
            for _ in range(20):
                await ws.send_str("[" * 3000)
            while (message := await ws.receive(timeout=5)).type == aiohttp.WSMsgType.TEXT:
                pass
            assert ws.close_code == 1008
        assert view.refused["page_errors"] >= 28
    no_traceback(caplog, capsys)


async def test_wrong_passwords_in_a_burst_are_answered_429_after_a_few() -> None:
    async with viewing(credentials={"operator": "s3cret"}) as (view, _), aiohttp.ClientSession() as http:
        wrong = {"Authorization": "Basic " + base64.b64encode(b"operator:guess").decode()}
        statuses = []
        started = time.monotonic()
        for _ in range(300):
            async with http.get(view.url, headers=wrong) as response:
                statuses.append(response.status)
                retry = response.headers.get("Retry-After")
        assert statuses[:5] == [401] * 5 and set(statuses[5:]) == {429} and retry is not None and int(retry) >= 1
        assert time.monotonic() - started < 30  # answered at once, not slept on
        good = {"Authorization": "Basic " + base64.b64encode(b"operator:s3cret").decode()}
        async with http.get(view.url, headers=good) as response:
            assert response.status == 429  # the address waits, whatever it sends
        async with http.get(view.url + "api/fleet", headers=good) as response:
            assert response.status == 429
        assert view.gate is not None and view.gate.refused["too_many"] >= 295


async def test_a_page_that_stops_reading_is_cut_off_and_the_others_are_still_served(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    import os
    import socket

    from pepper_pomdp.view import pages

    monkeypatch.setattr(pages, "SEND_TIMEOUT", 0.5)
    monkeypatch.setattr(pages, "SLOWEST_PAGE", 1 << 40)
    async with viewing() as (view, probe), aiohttp.ClientSession() as http:
        for turn in range(1, 61):
            put(probe, keys.belief("big"), big_snapshot("big", turn, 60_000))
        # A page that asks for the robot's whole log and never reads: a raw socket with a tiny buffer.
        host, port = view.url.split("//")[1].rstrip("/").split(":")
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stuck.connect((host, int(port)))
        key = base64.b64encode(os.urandom(16)).decode()
        stuck.sendall(
            f"GET /ws HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        select = b'{"select":"big"}'
        mask = os.urandom(4)
        stuck.sendall(bytes([0x81, 0x80 | len(select)]) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(select)))
        try:
            deadline = time.monotonic() + 20
            turn = 61
            while view.refused["pages_cut_off"] == 0:
                assert time.monotonic() < deadline, view.refused
                put(probe, keys.belief("big"), big_snapshot("big", turn, 60_000))
                turn += 1
                await asyncio.sleep(0.05)
            async with http.ws_connect(view.url + "ws", max_msg_size=0) as ws:  # another page: served
                await ws.send_str(json.dumps({"select": "big"}))
                got = await messages(ws, lambda g: any(m["type"] == "detail" and m["state"] for m in g), timeout=10)
                assert any(m["type"] == "detail" for m in got)
        finally:
            stuck.close()
    no_traceback(caplog, capsys)
