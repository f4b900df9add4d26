"""The catalogue over a real zenoh bus on loopback: the service answers it, a bridge takes it.

The service and the bridge run in this process, each on its own zenoh
session; the bridge's robot link is a small recording one (no robot here:
what it is given is what the test checks).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import msgspec
import pytest

from pepper_pomdp.app import DialogueService
from pepper_pomdp.brain import load_brain
from pepper_pomdp.bridge_naoqi.bridge import Bridge
from pepper_pomdp.bridge_naoqi.config import BridgeConfig
from pepper_pomdp.bridge_naoqi.robot.link import RobotLink
from pepper_pomdp.config import parse_config
from pepper_pomdp.runtime.zenoh_config import zenoh_config
from pepper_pomdp.schemas import BridgeHealth, Catalogue, decoder_for, keys
from pepper_pomdp.schemas.catalogue import catalogue_version, default_vocabulary
from tests.support.zenoh_probe import Probe, free_port, peer_config

pytestmark = pytest.mark.asyncio

CONFIG = """
robots = {robots}
[zenoh]
{where} = ["{endpoint}"]
[actions.Greet]
say = "Hi there."
[observations.speech]
vocabulary = {{ {vocabulary} }}
"""


class RecordingLink(RobotLink):
    """A robot link that records what the bridge gives it, and reports the recogniser listening."""

    def __init__(self) -> None:
        self.vocabularies: list[list[str]] = []
        self.commands: list[dict[str, Any]] = []
        self.on_asr: Callable[[dict[str, Any]], None] | None = None

    def start(
        self,
        on_observation: Any,
        on_result: Any = None,
        on_state: Any = None,
        on_asr: Callable[[dict[str, Any]], None] | None = None,
    ) -> RobotLink:
        self.on_asr = on_asr
        self._report()
        return self

    def set_vocabulary(self, words: list[str]) -> None:
        self.vocabularies.append(list(words))
        self._report()

    def _report(self) -> None:
        if self.on_asr is not None and self.vocabularies:
            words = self.vocabularies[-1]
            self.on_asr(
                {
                    "state": "listening" if words else "deaf",
                    "reason": "" if words else "empty vocabulary",
                    "words": len(words),
                }
            )

    def execute(self, command: dict[str, Any]) -> None:
        self.commands.append(command)

    def stop_current(self) -> None:
        pass

    def go_idle(self, posture: str = "Stand") -> None:
        pass

    def close(self) -> None:
        pass

    @property
    def connected(self) -> bool:
        return True


@contextlib.asynccontextmanager
async def serving(
    robots: str, endpoint: str, where: str = "listen", extra: str = "", vocabulary: str = '"howdy" = "greet"'
) -> AsyncIterator[DialogueService]:
    text = CONFIG.format(robots=robots, where=where, endpoint=endpoint, vocabulary=vocabulary) + extra
    config = parse_config(text, "service.toml")
    zenoh = zenoh_config("listen", config.zenoh) if where == "listen" else zenoh_config("connect", config.zenoh)
    service = DialogueService(config, zenoh, *load_brain(config))
    task = asyncio.create_task(service.run())
    try:
        yield service
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


@contextlib.asynccontextmanager
async def bridging(
    robot: str, endpoint: str, *, connect: bool = False, **settings: Any
) -> AsyncIterator[tuple[Bridge, RecordingLink]]:
    """A bridge on ``endpoint``: listening there, or (``connect``) joining a bus already up."""
    link = RecordingLink()
    zenoh_config = peer_config(connect=endpoint) if connect else peer_config(listen=endpoint)
    bridge = Bridge(BridgeConfig(robot=robot, **settings), zenoh_config, link)
    task = asyncio.create_task(bridge.run())
    try:
        yield bridge, link
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def until(check: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout} s")
        await asyncio.sleep(0.02)


def ask(probe: Probe, key: str) -> list[tuple[str, bytes]]:
    return [
        (str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in probe.session.get(key, timeout=2.0) if r.ok is not None
    ]


@pytest.mark.parametrize("robots", ['["r1", "r2"]', '["*"]'])
async def test_the_service_answers_the_catalogue_of_the_robots_it_serves(robots: str) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with serving(robots, endpoint) as service:
        probe = Probe(endpoint)
        try:
            await until(lambda: bool(ask(probe, keys.catalogue("r1"))), 10, "catalogue reply")
            ((key, payload),) = await asyncio.to_thread(ask, probe, keys.catalogue("r1"))
            assert key == keys.catalogue("r1")
            catalogue = decoder_for(Catalogue).decode(payload)
            assert catalogue == service.catalogue
            assert catalogue.version == catalogue_version(catalogue.vocabulary, catalogue.intents, catalogue.actions)
            greet = catalogue.actions["Greet"]
            assert greet.say == "Hi there." and greet.animation == "animations/Stand/Gestures/Hey_1"
            assert catalogue.vocabulary["howdy"] == "greet" and catalogue.vocabulary["hello"] == "greet"
            assert catalogue.intents == ["greet", "sad", "fun", "happy", "unhappy"]
            assert [k for k, _ in await asyncio.to_thread(ask, probe, "pepper/r1/cfg/*")] == [keys.catalogue("r1")]
            assert await asyncio.to_thread(ask, probe, "pepper/r1/state/catalogue") == []
            others = await asyncio.to_thread(ask, probe, keys.catalogue("r9"))
            assert len(others) == (1 if robots == '["*"]' else 0)
            every = await asyncio.to_thread(ask, probe, keys.catalogue("*"))
            assert sorted(k for k, _ in every) == (
                [] if robots == '["*"]' else [keys.catalogue("r1"), keys.catalogue("r2")]
            )
        finally:
            probe.close()


@pytest.mark.parametrize("robots", ['["r1"]', '["*"]'])
async def test_a_bridge_up_before_the_service_takes_its_catalogue_when_it_comes(robots: str) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with bridging("r1", endpoint) as (bridge, link):
        await until(lambda: bool(link.vocabularies), 10, "the shipped vocabulary given to the link")
        assert link.vocabularies[0] == list(default_vocabulary())
        assert bridge.in_use.version == "" and "Greet" in bridge.known
        await asyncio.sleep(0.5)  # its first query found no service
        async with serving(robots, endpoint, where="connect") as service:
            await until(
                lambda: bridge.in_use.version == service.catalogue.version, 15, "the service's catalogue in use"
            )
            await until(lambda: "howdy" in link.vocabularies[-1], 5, "the new phrase given to the robot")
            assert bridge.in_use.actions["Greet"].say == "Hi there."
            assert bridge.health().asr == "listening" and bridge.health().catalogue == service.catalogue.version


async def test_a_service_restarted_with_another_catalogue_gives_it_to_the_bridge_already_up() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with bridging("r1", endpoint) as (bridge, link):
        async with serving('["r1"]', endpoint, where="connect") as first:
            await until(lambda: bridge.in_use.version == first.catalogue.version, 15, "the first catalogue in use")
        changed = '[actions.Cheer]\nsay = "Cheer up!"\n'
        async with serving('["r1"]', endpoint, where="connect", extra=changed, vocabulary='"yo" = "greet"') as second:
            assert second.catalogue.version != first.catalogue.version
            await until(lambda: bridge.in_use.version == second.catalogue.version, 15, "the second catalogue in use")
            assert bridge.in_use.actions["Cheer"].say == "Cheer up!"
            assert bridge.in_use.actions["Cheer"].animation == "animations/Stand/Waiting/FunnyDancer_1"
            await until(
                lambda: "yo" in link.vocabularies[-1] and "howdy" not in link.vocabularies[-1],
                5,
                "the second vocabulary given to the robot",
            )


async def test_the_bridge_reports_its_hearing_and_the_refused_actions_on_its_health_key() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with bridging("r1", endpoint, animations=["animations/Stand/Gestures/*"]) as (bridge, _link):
        probe = Probe(endpoint)
        await asyncio.sleep(0.5)  # its subscription known to the bridge
        try:
            async with serving('["r1"]', endpoint, where="connect") as service:
                await until(lambda: bridge.in_use.version == service.catalogue.version, 15, "the catalogue in use")
                key = keys.bridge_state("r1")

                def latest() -> BridgeHealth | None:
                    got = probe.messages.get(key)
                    return msgspec.convert(got[-1], BridgeHealth) if got else None

                await until(
                    lambda: (h := latest()) is not None and h.catalogue == service.catalogue.version,
                    10,
                    "a health message with the catalogue",
                )
                health = latest()
                assert health is not None
                # Cheer dances (animations/Stand/Waiting/...), which this robot does not allow.
                assert set(health.refused) == {"Cheer", "Enjoy", "Shy", "Get down"}
                assert "animations/Stand/Waiting/FunnyDancer_1" in health.refused["Cheer"]
                assert health.asr == "listening" and health.words == len(bridge.in_use.vocabulary)
                assert health.missing_intents == []
                probe.service_token("r1")
                probe.session.put(
                    keys.command("r1"),
                    json.dumps({"id": "c1", "robot": "r1", "turn": 1, "stratum": "dialogue", "action": "Cheer"}),
                )
                await until(lambda: any(r["id"] == "c1" for r in probe.of("r1", "result")), 10, "the result")
                (result,) = [r for r in probe.of("r1", "result") if r["id"] == "c1"]
                assert result["status"] == "rejected" and "refused by this robot's allow-lists" in result["reason"]
        finally:
            probe.close()
