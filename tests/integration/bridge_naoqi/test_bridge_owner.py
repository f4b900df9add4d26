"""A bridge obeys only the sharing service that serves its robot, over a real zenoh bus on loopback.

The bridge runs as in production (``Bridge``, its own zenoh session); the sharing
services are a probe session holding their tokens and publishing their commands
and hand-overs as a ``serve`` would (``ActionCommand.service``, ``Handover``),
up before the bridge starts, as in a fleet that runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest
import zenoh

from pepper_pomdp.schemas import ActionCommand, Handover, encode, keys
from pepper_pomdp.schemas.ownership import owner
from tests.integration.bridge_naoqi.test_catalogue_bus import bridging, until
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.asyncio

A, B = "a0" * 16, "b1" * 16
ROBOT = "r1"


def command(probe: Probe, cid: str, service: str, action: str = "Call") -> None:
    body = ActionCommand(id=cid, robot=ROBOT, turn=1, stratum="distance", action=action, say="", service=service)
    probe.session.put(keys.command(ROBOT), encode(body), encoding=zenoh.Encoding.APPLICATION_JSON)


@contextlib.asynccontextmanager
async def two_services() -> AsyncIterator[tuple[Any, Any, Probe, list[Any], str, str]]:
    """A bridge on a real bus beside two sharing services (a probe holding their tokens), one of them
    serving its robot (it holds the robot's token and hears it): (bridge, link, probe, tokens, serving, other)."""
    async with services_up((A, B)) as (endpoint, probe, tokens):
        async with bridging(ROBOT, endpoint, connect=True, rate_limit=100.0, burst=100) as (bridge, link):
            serving = A if owner(ROBOT, (A, B)) == A else B
            other = B if serving == A else A
            await until(lambda: bridge.owners.members == {A, B} and bridge.service_token, 10, "the services seen")
            await until(lambda: bridge.observed, 10, "the service's subscription seen")
            await asyncio.sleep(0.2)
            yield bridge, link, probe, tokens, serving, other


@contextlib.asynccontextmanager
async def services_up(services: tuple[str, ...]) -> AsyncIterator[tuple[str, Probe, list[Any]]]:
    """A bus (a probe listening) on which ``services`` share the robots and one of them serves
    ``ROBOT`` (its token, and a subscription to its observations): (endpoint, probe, tokens)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    probe = Probe.listening(endpoint)
    try:
        tokens = [probe.session.liveliness().declare_token(keys.service_member(s)) for s in services]
        tokens.append(probe.session.liveliness().declare_token(keys.alive(ROBOT, "service")))
        hearing = probe.session.declare_subscriber(keys.observation(ROBOT, "*"), lambda _sample: None)
        yield endpoint, probe, tokens
        hearing.undeclare()
        for token in tokens:
            token.undeclare()
    finally:
        probe.close()


async def test_commands_of_a_service_that_does_not_serve_the_robot_are_dropped_until_it_is_handed_the_robot() -> None:
    async with two_services() as (bridge, link, probe, tokens, serving, other):
        command(probe, "c-other", other)
        command(probe, "c-serving", serving)
        await until(lambda: [c["id"] for c in link.commands] == ["c-serving"], 5, "the owner's command")
        assert bridge.counts["not_owner"] == 1
        command(probe, "c-serving", serving)  # the same command again: carried out once
        await until(lambda: bridge.counts["duplicate"] == 1, 5, "the repeat dropped")

        # A third service starts and gets the robot: the one serving it finishes its turn
        # first, and is obeyed until its Handover; then only the new one is.
        joining = next(f"c{n:02d}" * 8 for n in range(100) if owner(ROBOT, (A, B, f"c{n:02d}" * 8)) == f"c{n:02d}" * 8)
        tokens.append(probe.session.liveliness().declare_token(keys.service_member(joining)))
        await until(lambda: joining in bridge.owners.members, 10, "the third service seen")
        command(probe, "c-too-early", joining, "Speak to")
        command(probe, "c-finishing", serving, "Speak to")
        await until(lambda: [c["id"] for c in link.commands][-1:] == ["c-finishing"], 5, "the turn finished")
        handover = Handover(robot=ROBOT, service=joining, previous=serving, turn=2)
        probe.session.put(keys.handover(ROBOT), encode(handover), encoding=zenoh.Encoding.APPLICATION_JSON)
        await until(lambda: bridge.owners.owner(ROBOT, time.monotonic()) == joining, 5, "the hand-over taken")
        command(probe, "c-after-serving", serving, "Greet")
        command(probe, "c-after-joining", joining, "Greet")
        await until(lambda: [c["id"] for c in link.commands][-1:] == ["c-after-joining"], 5, "the new one obeyed")
        assert [c["id"] for c in link.commands] == ["c-serving", "c-finishing", "c-after-joining"]
        assert bridge.counts["not_owner"] == 3  # the other's, the newcomer's too early, the old one's after


async def test_a_command_that_comes_before_its_services_handover_is_carried_out_when_the_handover_comes() -> None:
    """The next service takes the robot when the Handover reaches it, and its first command can reach
    the bridge before the same Handover does (they come by different ways): it waits for it."""
    serving = A if owner(ROBOT, (A, B)) == A else B  # once both share
    other = B if serving == A else A
    async with services_up((other,)) as (endpoint, probe, tokens):
        async with bridging(ROBOT, endpoint, connect=True, rate_limit=100.0, burst=100) as (bridge, link):
            await until(lambda: bridge.owners.members == {other} and bridge.observed, 10, "the service seen")
            await asyncio.sleep(0.2)
            tokens.append(probe.session.liveliness().declare_token(keys.service_member(serving)))
            await until(lambda: bridge.owners.members == {A, B}, 10, "the second service seen")
            command(probe, "c-finishing", other)  # the turn it had open: obeyed until its Handover
            await until(lambda: [c["id"] for c in link.commands] == ["c-finishing"], 5, "the turn finished")
            command(probe, "c-next", serving, "Speak to")  # before the Handover
            await until(lambda: bridge.counts["not_owner"] == 1, 5, "the early command seen")
            assert [c["id"] for c in link.commands] == ["c-finishing"]
            handover = Handover(robot=ROBOT, service=serving, previous=other, turn=1)
            probe.session.put(keys.handover(ROBOT), encode(handover), encoding=zenoh.Encoding.APPLICATION_JSON)
            await until(lambda: [c["id"] for c in link.commands] == ["c-finishing", "c-next"], 5, "the early one")
            # one that comes too late for a Handover is not kept for ever
            command(probe, "c-stale", other, "Greet")
            await until(lambda: bridge.counts["not_owner"] == 2, 5, "the old service's command seen")
            await asyncio.sleep(0.6)  # past the hold
            probe.session.put(
                keys.handover(ROBOT),
                encode(Handover(robot=ROBOT, service=other, previous=serving, turn=2)),
                encoding=zenoh.Encoding.APPLICATION_JSON,
            )
            await until(lambda: bridge.owners.owner(ROBOT, time.monotonic()) == other, 5, "handed back")
            await asyncio.sleep(0.2)
            assert [c["id"] for c in link.commands] == ["c-finishing", "c-next"]


async def test_a_robot_the_bridge_has_had_no_command_for_stays_with_its_service_when_another_joins() -> None:
    """The bridge starts beside A alone, and B joins before A has sent anything: A finishes the
    turn it has open (the robot's first) and is obeyed until its Handover, as the services have
    it. Before, a bridge that had obeyed nobody yet took B for the owner at once and dropped A's
    first commands."""
    robot = next(f"r{n}" for n in range(100) if owner(f"r{n}", (A, B)) == B)
    async with services_up((A,)) as (endpoint, probe, tokens):
        async with bridging(robot, endpoint, connect=True, rate_limit=100.0, burst=100) as (bridge, link):
            await until(lambda: bridge.owners.members == {A}, 10, "the service seen")
            await asyncio.sleep(0.2)
            tokens.append(probe.session.liveliness().declare_token(keys.service_member(B)))
            await until(lambda: bridge.owners.members == {A, B}, 10, "the second service seen")
            body = ActionCommand(
                id="c-first", robot=robot, turn=1, stratum="distance", action="Call", say="", service=A
            )
            probe.session.put(keys.command(robot), encode(body), encoding=zenoh.Encoding.APPLICATION_JSON)
            await until(lambda: [c["id"] for c in link.commands] == ["c-first"], 5, "the first command carried out")
            assert bridge.counts["not_owner"] == 0
