"""No input locks a robot out, exhausts the service or passes unseen: over a real zenoh bus."""

from __future__ import annotations

import asyncio
import contextlib
import json
import random
import threading
import time
import urllib.request
from collections.abc import AsyncIterator

import pytest
import zenoh
from structlog.testing import capture_logs

from pepper_pomdp.app import SERVICE_TOKEN_PREFIX, DialogueService
from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.runtime.zenoh_config import zenoh_config
from pepper_pomdp.schemas import keys
from tests.integration.service.test_service_bus import PAPER_ACTIONS, play_paper
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.asyncio

CONFIG = """
robots = {robots}
[zenoh]
listen = ["{endpoint}"]
[turns]
window = 0.3
queue_size = {queue_size}
{extra}
"""


@contextlib.asynccontextmanager
async def running(
    robots: str, extra: str = "", *, metrics: bool = False, queue_size: int = 4096
) -> AsyncIterator[tuple[DialogueService, Probe]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = parse_config(
        CONFIG.format(robots=robots, endpoint=endpoint, extra=extra, queue_size=queue_size), "test.toml"
    )
    listen = f"127.0.0.1:{free_port()}" if metrics else None
    service = DialogueService(config, zenoh_config("listen", config.zenoh), *load_brain(config), metrics_listen=listen)
    task = asyncio.create_task(service.run())
    probe = Probe(endpoint)
    try:
        await wait_until(lambda: service.token_key is not None and service_token_seen(probe), "the service's token")
        for robot in sorted(service.listed):
            await probe.wait_connected(robot)
        yield service, probe
    finally:
        probe.close()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def service_token_seen(probe: Probe) -> bool:
    return any(r.ok is not None for r in probe.session.liveliness().get(f"{SERVICE_TOKEN_PREFIX}/*", timeout=1.0))


async def wait_until(condition, what: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not await asyncio.to_thread(condition):
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout} s")
        await asyncio.sleep(0.05)


def tokens(probe: Probe) -> list[str]:
    return sorted(
        str(r.ok.key_expr) for r in probe.session.liveliness().get("pepper/**", timeout=1.0) if r.ok is not None
    )


WILD = ["*", "**", "$*", "a/b", "r1*", "r$*1"]


async def test_the_services_own_token_is_there_at_once_and_answers_no_robot_wildcard() -> None:
    async with running('["*"]') as (service, probe):
        assert service.token_key is not None and service.token_key.startswith("pepper/@service/")
        assert service.robots == {}  # no robot has spoken yet, and the token is up
        assert tokens(probe) == []  # '@service' is verbatim: pepper/** does not match it
        replies = list(probe.session.liveliness().get("pepper/*/alive/*", timeout=1.0))
        assert [r for r in replies if r.ok is not None] == []


@pytest.mark.parametrize("robots", ['["r1"]', '["*", "r1"]'])
async def test_wildcard_and_made_up_ids_never_create_a_robot_nor_lock_out_a_listed_one(robots: str) -> None:
    async with running(robots, "[limits]\nrobots = 50\nlog_interval = 60.0") as (service, probe):
        with capture_logs() as logs:
            refused_by_zenoh = 0
            for robot in WILD:
                try:  # zenoh itself refuses some ('$*' alone): those never reach anybody
                    probe.session.put(f"pepper/{robot}/obs/distance", json.dumps({"band": "near"}))
                    probe.session.put(f"pepper/{robot}/evt/action", json.dumps({"id": "x", "status": "done"}))
                    probe.session.liveliness().declare_token(f"pepper/{robot}/alive/bridge")
                except zenoh.ZError:
                    refused_by_zenoh += 1
            assert refused_by_zenoh < len(WILD)
            for n in range(2000):
                probe.put(f"made-up-{n}", "distance", {"band": "far"})
            await asyncio.sleep(1.0)
            probe.put("r1", "distance", {"band": "far"})
            (command,) = await probe.wait_for("r1", "cmd", 1)
        assert command["action"] == "Call"
        assert "r1" in service.robots
        assert not any(c in r for r in service.robots for c in "*$/")
        made_up = [r for r in service.robots if r.startswith("made-up-")]
        if robots == '["r1"]':
            assert made_up == []  # not subscribed to at all: they never reach the service
        else:
            assert len(made_up) == 50  # the cap, for robots that come and go
            assert service.refused["robot_cap"] >= 1950
            refusals = [e for e in logs if e["event"] == "input refused: robot cap"]
            assert len(refusals) == 1  # counted, and said once a minute, not per sample
        assert service.refused["invalid_key"] >= 2
        # Nothing was published or held on a key with a wildcard in it.
        ours = [k for k in probe.messages if k.endswith(("/cmd/action", "/state/belief", "/state/health"))]
        published = [k for k in ours if any(c in k for c in "*$")]
        assert published == []
        assert [t for t in tokens(probe) if any(c in t for c in "*$")] == []


async def test_robots_made_on_the_fly_expire_when_idle_and_make_room() -> None:
    async with running('["*", "r1"]', "[limits]\nrobots = 3\nidle_expiry = 1.0") as (service, probe):
        probe.bridge("k", answer="done")  # a quiet robot whose bridge is up
        probe.put("a", "distance", {"band": "far"})
        probe.put("b", "distance", {"band": "far"})
        await probe.wait_for("b", "cmd", 1)
        await wait_until(lambda: "k" in service.robots, "robot k")
        probe.put("c", "distance", {"band": "far"})
        await asyncio.sleep(0.3)
        assert sorted(service.robots) == ["a", "b", "k", "r1"] and service.refused["robot_cap"] == 1
        await wait_until(lambda: "a" not in service.robots and "b" not in service.robots, "expiry", timeout=5)
        assert not probe.service_alive("a")
        # Nothing of theirs is left declared: a fleet that comes and goes does not grow the session.
        assert service._bus is not None
        assert [k for k in service._bus.held() if k.split("/")[1] in ("a", "b")] == []
        assert {keys.observation("r1", "speech"), keys.result("r1")} <= service._bus.held()
        probe.put("c", "distance", {"band": "far"})
        await probe.wait_for("c", "cmd", 1)
        assert "r1" in service.robots  # listed: never expires
        assert "k" in service.robots and probe.service_alive("k")  # its bridge is up: never forgotten
        assert service.expired == 2


FUZZ_BASES = [
    b'{"band": "far"}',
    b'{"metres": 1.2, "seq": 3}',
    b'{"text": "hello", "confidence": 0.5}',
    b'{"label": "sad"}',
    b'{"scores": {"happy": 0.7, "sad": 0.1}}',
    b'{"part": "head"}',
    b'{"id": "abc", "status": "done"}',
    b'{"band": "near", "stamp": 1e18}',
    b'{"text": "hi", "stamp": 0}',
]


def fuzzed(rng: random.Random) -> bytes:
    base = bytearray(rng.choice(FUZZ_BASES))
    for _ in range(rng.randint(0, 4)):
        op = rng.randint(0, 4)
        pos = rng.randint(0, len(base))
        if op == 0:
            base[pos:pos] = bytes([rng.randint(0, 255)])
        elif op == 1 and base:
            del base[min(pos, len(base) - 1)]
        elif op == 2:
            base[pos:pos] = rng.choice([b"null", b"[]", b"{}", b"1e999", b"-1", b'"\\u0000"', b" " * 5000, b"9" * 400])
        elif op == 3:
            base[pos:pos] = rng.choice([b',"seq":', b',"stamp":', b',"confidence":2', b',"x":1'])
        else:
            base = bytearray(rng.randbytes(rng.randint(0, 64)))
    return bytes(base)


async def test_10000_fuzzed_payloads_on_every_key_then_the_papers_scenario() -> None:
    async with running('["r1", "r2"]') as (service, probe):
        rng = random.Random(10)
        keys = [
            f"pepper/{r}/obs/{m}"
            for r in ("r1", "r2", "*")
            for m in ("distance", "speech", "emotion", "touch", "smell")
        ]
        keys += [
            f"pepper/{r}/{k}"
            for r in ("r1", "r2", "*")
            for k in ("evt/action", "alive/bridge", "cmd/action", "state/belief")
        ]

        def flood() -> None:
            for i in range(10_000):
                probe.session.put(rng.choice(keys), fuzzed(rng))
                if i % 500 == 0:
                    time.sleep(0.01)

        await asyncio.to_thread(flood)
        await asyncio.sleep(1.0)
        assert service.internal_errors == 0
        drops = {r: service.robots[r].drops.counts for r in ("r1", "r2")}
        assert all(d["invalid"] > 500 for d in drops.values()), drops
        # The user leaves whatever the fuzz made of r1's dialogue; then the paper's scenario
        # goes as in the paper on both robots, with a restarted bridge.
        for robot in ("r1", "r2"):
            probe.put(robot, "distance", {"band": "none"})
        await asyncio.sleep(0.5)
        probe.messages.clear()
        for robot in ("r1", "r2"):
            probe.bridge(robot, answer="done")
        await asyncio.sleep(0.5)
        await asyncio.gather(play_paper(probe, "r1"), play_paper(probe, "r2"))
        for robot in ("r1", "r2"):
            commands = await probe.wait_for(robot, "cmd", 6)
            assert [c["action"] for c in commands] == PAPER_ACTIONS, robot
        assert service.internal_errors == 0


async def test_a_sender_that_numbers_from_1_again_is_heard_and_stale_stamps_do_not_stop_it() -> None:
    async with running('["r1"]') as (service, probe):
        drops = service.robots["r1"].drops.counts
        aligner = service.robots["r1"].aligner

        async def send(seqs: range, stamp: float | None) -> None:
            for seq in seqs:
                band = "far" if seq % 2 else "near"
                probe.put("r1", "distance", {"band": band, "seq": seq, "stamp": stamp or time.time()})
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.4)

        await send(range(1, 21), None)
        turns = aligner.counts["turns"]
        assert turns >= 15 and drops["late"] == drops["duplicate"] == 0
        await send(range(1, 21), 1.0)  # a sender with its clock in 1970, numbering from 1
        assert drops["late"] == 20 and drops["duplicate"] == 0 and aligner.counts["turns"] == turns
        await send(range(1, 21), None)  # the real sender again, restarted: its token never went
        assert drops["late"] == 20 and drops["duplicate"] == 0
        assert aligner.counts["turns"] >= turns + 15, "readings of a restarted sender were dropped"


def scrape(url: str) -> dict[tuple[str, ...], float]:
    """Prometheus text format: {(metric, label values in the order of the label names...): value}."""
    out: dict[tuple[str, ...], float] = {}
    with urllib.request.urlopen(url, timeout=5) as response:
        for line in response.read().decode().splitlines():
            if not line or line.startswith("#"):
                continue
            name_labels, value = line.rsplit(" ", 1)
            name, _, labels = name_labels.partition("{")
            pairs = dict(part.split("=", 1) for part in labels.rstrip("}").split(",") if part)
            out[(name, *(pairs[k].strip('"') for k in sorted(pairs)))] = float(value)  # label values by label name
    return out


async def test_per_robot_drop_counters_are_on_the_metrics_endpoint_while_the_service_is_overloaded() -> None:
    async with running('["r1", "r2"]', metrics=True, queue_size=8) as (service, probe):
        assert service.metrics is not None
        url = f"http://{service.metrics_listen}/metrics"
        stop = threading.Event()

        def overload() -> None:
            n = 0
            while not stop.is_set():
                for _ in range(200):
                    n += 1
                    probe.put("r1", "speech", {"text": "hello", "seq": n, "stamp": time.time()})

        flood = threading.Thread(target=overload, daemon=True)
        flood.start()
        try:
            seen: dict[tuple[str, ...], float] = {}
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                seen = await asyncio.to_thread(scrape, url)
                if seen.get(("pepper_pomdp_dropped_total", "overflow", "r1"), 0) > 0:
                    break
                await asyncio.sleep(0.2)
            assert flood.is_alive(), "scraped while the overload goes on"
        finally:
            stop.set()
            flood.join(5)
        assert seen.get(("pepper_pomdp_dropped_total", "overflow", "r1"), 0) > 0, sorted(seen)
        assert seen[("pepper_pomdp_dropped_total", "overflow", "r2")] == 0
        assert seen[("pepper_pomdp_robots",)] == 2
        # The same counters on the bus, for whoever watches the robot.
        await asyncio.sleep(1.5)
        health = probe.messages["pepper/r1/state/health"]
        assert health and health[-1]["dropped"]["overflow"] > 0 and health[-1]["robot"] == "r1"


async def test_systemds_status_line_counts_the_drops(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    import socket

    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.setblocking(False)
    monkeypatch.setenv("NOTIFY_SOCKET", path)

    def status_lines() -> list[str]:
        out = []
        with contextlib.suppress(BlockingIOError):
            while True:
                out += [line for line in sock.recv(4096).decode().splitlines() if line.startswith("STATUS=")]
        return out

    seen: list[str] = []
    try:
        async with running('["r1"]') as (service, probe):
            seen += status_lines()
            assert seen and seen[0] == "STATUS=serving 1 robot; dropped 0; refused 0"  # with READY=1
            for payload in (b"{", b"[]", b'{"band": 3}'):
                probe.put("r1", "distance", payload)

            def counted() -> bool:
                seen.extend(status_lines())
                return any("invalid 3" in line for line in seen)

            await wait_until(counted, "a status line with the drops", timeout=5)
    finally:
        sock.close()
    assert any(line == "STATUS=serving 1 robot; dropped 3 (invalid 3); refused 0" for line in seen), seen
