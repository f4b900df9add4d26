"""The dialogue service over a real zenoh bus on loopback."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest
from structlog.testing import capture_logs

from pepper_pomdp.app import DialogueService
from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.robot import Publish
from pepper_pomdp.runtime.zenoh_config import zenoh_config
from tests.support.paper import PAPER_ACTIONS, PAPER_TURNS
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.asyncio

CONFIG = """
robots = {robots}
[zenoh]
listen = ["{endpoint}"]
[turns]
window = {window}
command_timeout = {timeout}
"""


@contextlib.asynccontextmanager
async def running(
    robots: str = '["r1"]', *, window: float = 0.3, timeout: float = 5.0
) -> AsyncIterator[tuple[DialogueService, Probe]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = parse_config(CONFIG.format(robots=robots, endpoint=endpoint, window=window, timeout=timeout), "test.toml")
    service = DialogueService(config, zenoh_config("listen", config.zenoh), *load_brain(config))
    task = asyncio.create_task(service.run())
    probe = Probe(endpoint)
    try:
        for robot in (r for r in config.robots if r != "*"):
            await probe.wait_connected(robot)
        yield service, probe
    finally:
        probe.close()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def play_paper(probe: Probe, robot: str, *, pause: float = 0.45) -> None:
    for modality, body in PAPER_TURNS:
        probe.put(robot, modality, body)
        if modality == "speech" and body["text"] == "thank you":
            await asyncio.sleep(0.1)
            probe.put(robot, "touch", {"part": "head"})
        await asyncio.sleep(pause)


async def test_the_papers_scenario_yields_table_1s_commands() -> None:
    async with running() as (_, probe):
        probe.bridge("r1", answer="done")
        await asyncio.sleep(0.2)
        await play_paper(probe, "r1")
        commands = await probe.wait_for("r1", "cmd", 6)
        assert [c["action"] for c in commands] == PAPER_ACTIONS
        assert commands[0]["say"] == "Come on, here!" and commands[2]["say"] == "Hello."
        assert commands[3]["animation"]  # Cheer dances
        assert len({c["id"] for c in commands}) == 6
        beliefs = probe.of("r1", "belief")
        shy = next(b for b in beliefs if b["action"] == "Shy")
        assert set(shy["evidence"]) >= {"speech", "touch"}  # one turn carried both


async def test_two_robots_interleaved_keep_independent_dialogues() -> None:
    async with running('["r1", "r2"]') as (service, probe):
        r2_turns: list[tuple[str, dict[str, Any]]] = [
            ("distance", {"band": "near"}),
            ("distance", {"band": "near", "seq": 2}),
            ("speech", {"text": "i am sad"}),
        ]
        for i, (modality, body) in enumerate(PAPER_TURNS[:4]):
            probe.put("r1", modality, body)
            if i < len(r2_turns):
                probe.put("r2", *r2_turns[i])
            await asyncio.sleep(0.45)
        await probe.wait_for("r1", "cmd", 4)
        await probe.wait_for("r2", "cmd", 2)
        assert probe.actions("r1") == ["Call", "Speak to", "Greet", "Cheer"]
        # r2 came straight in and was sad: no Call, no Greet of r1's leaking over.
        assert probe.actions("r2") == ["Speak to", "Cheer"]
        assert all(b["robot"] == "r2" for b in probe.of("r2", "belief"))
        assert service.robots["r1"].controller is not service.robots["r2"].controller


async def test_speech_and_touch_100_ms_apart_are_one_turn() -> None:
    async with running(window=0.5) as (service, probe):
        probe.put("r1", "distance", {"band": "near"})
        await probe.wait_for("r1", "cmd", 1)
        probe.put("r1", "speech", {"text": "thank you"})
        await asyncio.sleep(0.1)
        probe.put("r1", "touch", {"part": "head"})
        await probe.wait_for("r1", "cmd", 2)
        await asyncio.sleep(0.6)
        beliefs = probe.of("r1", "belief")
        assert len(beliefs) == 2  # one turn for the distance, one for speech + touch
        assert set(beliefs[1]["evidence"]) == {"distance", "speech", "touch"}
        assert probe.actions("r1") == ["Speak to", "Shy"]


async def test_late_and_duplicate_observations_are_dropped_and_counted() -> None:
    async with running() as (service, probe):
        probe.put("r1", "distance", {"band": "near", "stamp": time.time()})
        await probe.wait_for("r1", "cmd", 1)
        speech = {"text": "hello", "seq": 7, "stamp": time.time()}
        probe.put("r1", "speech", speech)
        probe.put("r1", "speech", speech)  # the same message again
        await probe.wait_for("r1", "cmd", 2)
        probe.put("r1", "speech", {"text": "i am sad", "stamp": time.time() - 60})  # a minute late
        await asyncio.sleep(0.6)
        counts = service.robots["r1"].aligner.counts
        assert counts["duplicate"] == 1 and counts["late"] == 1
        assert probe.actions("r1") == ["Speak to", "Greet"]
        assert len(probe.of("r1", "belief")) == 2


GARBAGE = [
    b"\xff\xfe",
    b"{",
    b"[]",
    b"null",
    b'{"band": 3}',
    b'{"metres": -1}',
    b'{"part": ""}',
    b'{"text": 5}',
    b'{"label": "sad", "colour": "blue"}',
    b"x" * 10_000,
]


async def test_garbage_on_every_key_leaves_the_service_running_and_answering() -> None:
    async with running() as (service, probe):
        with capture_logs() as logs:
            for modality in ("distance", "emotion", "touch", "speech", "smell"):
                for payload in GARBAGE:
                    probe.put("r1", modality, payload)
            probe.session.put("pepper/r1/evt/action", b"not json")
            await asyncio.sleep(0.5)
            probe.put("r1", "distance", {"band": "far"})
            await probe.wait_for("r1", "cmd", 1)
        assert probe.actions("r1") == ["Call"]
        drops = service.robots["r1"].drops.counts
        # 9 malformed payloads per key, and the action result; 10 kB is over every payload cap.
        # The result comes on a subscription of its own, which may be handled a moment later.
        for _ in range(40):
            if drops["invalid"] == 5 * 9 + 1:
                break
            await asyncio.sleep(0.05)
        assert drops["invalid"] == 5 * 9 + 1 and drops["over_cap"] == 5
        assert service.robots["r1"].counts["invalid"] == 5 * 9 + 1
        # A flood is counted, not logged line by line: the first of each cause, then one a minute.
        lines = [e for e in logs if e["event"].startswith("input dropped")]
        assert [e["cause"] for e in lines] == ["invalid", "over_cap"]
        # The line names the key (each key's samples keep their order, not the keys between them,
        # and the result comes on a subscription of its own).
        assert lines[0]["key"].startswith(("pepper/r1/obs/", "pepper/r1/evt/action")) and lines[0]["error"]
        assert "10000 bytes" in lines[1]["error"]


async def test_a_command_without_a_result_is_reported_after_its_timeout() -> None:
    async with running(timeout=0.5) as (service, probe):
        probe.bridge("r1", answer=None)  # a bridge that never answers
        await asyncio.sleep(0.2)
        with capture_logs() as logs:
            probe.put("r1", "distance", {"band": "near"})
            command = (await probe.wait_for("r1", "cmd", 1))[0]
            probe.put("r1", "speech", {"text": "hello"})  # held: the robot is busy
            await asyncio.sleep(0.2)
            assert probe.actions("r1") == ["Speak to"]
            await probe.wait_for("r1", "cmd", 2, timeout=3)  # released by the timeout
        lost = [e for e in logs if e["event"] == "command lost: no result in time"]
        assert [e["id"] for e in lost] == [command["id"]]
        assert probe.actions("r1") == ["Speak to", "Greet"]
        assert service.robots["r1"].counts["lost"] == 1


async def test_dialogue_waits_for_the_robot_but_the_user_leaving_does_not() -> None:
    async with running() as (service, probe):
        probe.bridge("r1", answer=None)
        await asyncio.sleep(0.2)
        probe.put("r1", "distance", {"band": "near"})
        first = (await probe.wait_for("r1", "cmd", 1))[0]
        probe.result("r1", first["id"], "done")
        await asyncio.sleep(0.2)
        probe.put("r1", "speech", {"text": "hello"})
        greet = (await probe.wait_for("r1", "cmd", 2))[1]
        probe.result("r1", greet["id"], "started")
        probe.put("r1", "emotion", {"label": "sad"})  # the robot is still greeting
        await asyncio.sleep(0.6)
        assert probe.actions("r1") == ["Speak to", "Greet"]
        probe.result("r1", greet["id"], "done")
        await probe.wait_for("r1", "cmd", 3)
        assert probe.actions("r1")[-1] == "Cheer"
        # While cheering (no result yet) the user walks away: End is not held back.
        probe.put("r1", "speech", {"text": "thank you"})
        probe.put("r1", "distance", {"band": "none"})
        await probe.wait_for("r1", "cmd", 4)
        await asyncio.sleep(0.5)
        assert probe.actions("r1") == ["Speak to", "Greet", "Cheer", "End"]


async def test_a_bug_met_on_one_robots_input_is_logged_and_the_service_goes_on() -> None:
    async with running('["r1", "r2"]') as (service, probe):

        def broken(payload: bytes, now: float) -> list[Publish]:
            raise RuntimeError("a bug")

        service.robots["r1"].on_result = broken  # type: ignore[method-assign]
        with capture_logs() as logs:
            probe.result("r1", "some-id")
            await asyncio.sleep(0.3)
            probe.put("r2", "distance", {"band": "far"})
            probe.put("r1", "distance", {"band": "far"})
            await probe.wait_for("r1", "cmd", 1)
            await probe.wait_for("r2", "cmd", 1)
        assert service.internal_errors == 1
        assert any(e["event"] == "internal error; the service goes on" and e["robot"] == "r1" for e in logs)
