"""Recordings played back over a real zenoh bus: into a running service, and onto the bus."""

from __future__ import annotations

import asyncio
import json
import time
from collections import Counter
from dataclasses import dataclass

import pytest
import zenoh

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.robot import RobotDialogue
from pepper_pomdp.dialogue.users import simulate
from pepper_pomdp.runtime.recording import Entry
from pepper_pomdp.runtime.replayer import play_into_service, play_to_bus
from pepper_pomdp.runtime.zenoh_config import zenoh_config
from pepper_pomdp.schemas import keys
from tests.integration.runtime.test_recorder import linked, service, settings
from tests.support.zenoh_probe import Probe, free_port, peer_config

pytestmark = pytest.mark.asyncio


def recorded(sessions: int, seed: int) -> list[Entry]:
    config = parse_config(b"", "t.toml")
    return [
        Entry(t, t, k, p)
        for s in simulate(config, *load_brain(config), sessions=sessions, seed=seed)
        for t, k, p in s.messages
    ]


@dataclass(frozen=True, slots=True)
class _Sample:
    payload: bytes
    bus_stamp: float | None
    arrival: float


# Acts never interrupt the robot here (barge_in = {}): the point is what is held, and when an
# interruption falls depends on the service's own clock, which a replay as fast as the service
# answers does not keep.
HELD = 'robots = ["*"]\n[zenoh]\nlisten = ["{endpoint}"]\n[turns]\nwindow = 0.3\nbarge_in = {{}}\n'


def answered_while_acting() -> list[Entry]:
    """A recorded dialogue in which the user answers while the robot still speaks: the recorded
    service held it all until the robot was done, then answered it act by act (``HELD``)."""
    config = parse_config(HELD.format(endpoint="tcp/127.0.0.1:0").encode(), "t.toml")
    now = [1_800_000_000.0]
    dialogue = RobotDialogue("r1", config, *load_brain(config), clock=lambda: now[0], new_id=CommandIds("rec"))
    entries: list[Entry] = []

    def record(key: str, payload: bytes) -> None:
        entries.append(Entry(now[0], now[0], key, payload))

    def advance(until: float) -> None:
        while (deadline := dialogue.deadline()) is not None and deadline <= until:
            now[0] = deadline
            for p in dialogue.poll(deadline):
                record(p.key, p.payload)
        now[0] = until

    def at(when: float, key: str, payload: bytes) -> None:
        advance(when)
        record(key, payload)
        if "/alive/" in key:
            out = dialogue.on_bridge(json.loads(payload)["alive"], when)
        elif "/evt/" in key:
            out = dialogue.on_result(payload, when)
        else:
            out = dialogue.observe_batch([(key.rsplit("/", 1)[1], _Sample(payload, when, when))], when)
        for p in out:
            record(p.key, p.payload)

    t = now[0]
    at(t, keys.alive("r1", "bridge"), b'{"alive": true}')
    at(t + 0.1, keys.observation("r1", "distance"), b'{"band": "near"}')
    advance(t + 1.0)
    [spoken] = [json.loads(e.payload)["id"] for e in entries if e.key.endswith("/cmd/action")]
    at(t + 1.05, keys.result("r1"), json.dumps({"id": spoken, "status": "started"}).encode())
    at(t + 1.5, keys.observation("r1", "emotion"), b'{"label": "happy"}')
    at(t + 1.6, keys.observation("r1", "touch"), b'{"part": "head"}')
    at(t + 1.7, keys.observation("r1", "emotion"), b'{"label": "sad"}')
    at(t + 1.8, keys.observation("r1", "speech"), b'{"text": "i am sad"}')
    at(t + 3.0, keys.result("r1"), json.dumps({"id": spoken, "status": "done", "action": "Speak to"}).encode())
    advance(t + 5.0)
    at(t + 6.0, keys.alive("r1", "bridge"), b'{"alive": false}')
    return entries


def beliefs(entries: list[Entry], robot: str) -> list[dict[str, object]]:
    return [json.loads(e.payload) for e in entries if e.key == f"pepper/{robot}/state/belief"]


def actions(entries: list[Entry], robot: str) -> list[str]:
    return [json.loads(e.payload)["action"] for e in entries if e.key == f"pepper/{robot}/cmd/action"]


async def test_as_fast_as_the_service_answers_it_decides_as_recorded() -> None:
    entries = recorded(2, seed=4)
    robots = sorted({e.key.split("/")[1] for e in entries})
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = settings(endpoint, '["*"]')
    async with service(config, zenoh_config("listen", config.zenoh)):
        probe = Probe(endpoint)
        player = zenoh.open(peer_config(listen="tcp/127.0.0.1:0", connect=endpoint))
        try:
            await linked(player, probe.session)
            span = entries[-1].log_time - entries[0].log_time
            start = time.monotonic()
            report = await asyncio.to_thread(play_into_service, player, entries, speed=None, settle=0.8)
            elapsed = time.monotonic() - start
        finally:
            player.close()
            probe.close()
    assert report.published == sum(1 for e in entries if "/obs/" in e.key) and report.timeouts == 0
    # The bridge's results went to the service's own commands, every one of them.
    assert report.results == sum(1 for e in entries if e.key.endswith("/evt/action")) and report.unmatched == 0
    assert elapsed < span / 2  # no thinking users, no robot taking its time
    for robot in robots:
        assert probe.actions(robot) == actions(entries, robot)


async def test_what_the_user_did_while_the_robot_acted_is_held_as_the_recorded_service_held_it() -> None:
    entries = answered_while_acting()
    recorded = beliefs(entries, "r1")
    # Held while the robot spoke: a happy face with a pat, then a sad face with "I am sad": two acts.
    assert [b["turn"] for b in recorded] == [1, 2, 3]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = parse_config(HELD.format(endpoint=endpoint).encode(), "test.toml")
    async with service(config, zenoh_config("listen", config.zenoh)):
        probe = Probe(endpoint)
        player = zenoh.open(peer_config(listen="tcp/127.0.0.1:0", connect=endpoint))
        try:
            await linked(player, probe.session)
            report = await asyncio.to_thread(play_into_service, player, entries, speed=None, robot="held", settle=0.8)
        finally:
            player.close()
            probe.close()
    assert report.results == 2 and report.unmatched == 0 and report.timeouts == 0
    replayed = probe.of("held", "belief")
    assert [(b["turn"], b["action"], b["evidence"]) for b in replayed] == [
        (b["turn"], b["action"], b["evidence"]) for b in recorded
    ]
    assert probe.actions("held") == actions(entries, "r1")


async def test_the_recorded_pace_can_be_sped_up() -> None:
    entries = recorded(1, seed=2)
    observations = [e for e in entries if "/obs/" in e.key]
    span = observations[-1].log_time - observations[0].log_time
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    listener = Probe.listening(endpoint)
    player = zenoh.open(peer_config(connect=endpoint))
    try:
        await asyncio.sleep(0.5)
        start = time.monotonic()
        report = await asyncio.to_thread(play_into_service, player, entries, speed=10.0, robot="other", settle=0.2)
        elapsed = time.monotonic() - start - 0.2
        await asyncio.sleep(0.3)
    finally:
        player.close()
        listener.close()
    assert report.robots == {"other"} and report.published == len(observations)
    assert span / 10 * 0.9 <= elapsed <= span / 10 + 2.0
    heard = [k for k in listener.messages if k.startswith("pepper/other/obs/")]
    assert sum(len(listener.messages[k]) for k in heard) == len(observations)
    stamps = [m["stamp"] for k in heard for m in listener.messages[k] if "stamp" in m]
    assert all(abs(s - time.time()) < 60 for s in stamps)  # moved to the replay's clock


async def test_to_the_bus_every_message_as_it_was_and_the_liveliness_too() -> None:
    entries = recorded(1, seed=3)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    listener = Probe.listening(endpoint)
    alive_seen: list[str] = []
    watcher = listener.session.liveliness().declare_subscriber(
        "pepper/*/alive/*", lambda s: alive_seen.append(f"{s.key_expr} {s.kind}")
    )
    player = zenoh.open(peer_config(connect=endpoint))
    try:
        await asyncio.sleep(0.5)
        report = await asyncio.to_thread(play_to_bus, player, entries, speed=50.0)
        await asyncio.sleep(0.5)
    finally:
        watcher.undeclare()
        player.close()
        listener.close()
    assert report.published == len(entries)
    sent = Counter(e.key for e in entries if "/alive/" not in e.key)
    assert {k: len(v) for k, v in listener.messages.items()} == dict(sent)
    assert [k for k in listener.messages if k.endswith("/cmd/action")]
    assert any("PUT" in a for a in alive_seen) and any("DELETE" in a for a in alive_seen)


def with_bad_payloads(entries: list[Entry]) -> list[Entry]:
    """The recording with a command, a result and a liveliness change that are not valid messages."""
    middle = entries[len(entries) // 2]
    t, robot = middle.log_time, keys.parse(middle.key).robot
    bad = [
        Entry(t, t, keys.command(robot), b'{"id": "c-x"}'),  # no robot, turn, stratum nor action
        Entry(t, t, keys.result(robot), b"done"),
        Entry(t, t, keys.alive(robot, "bridge"), b'{"alive": "yes"}'),
    ]
    return sorted(entries + bad, key=lambda e: e.log_time)


async def test_recorded_messages_that_are_not_valid_are_counted_and_told_not_passed_on() -> None:
    entries = recorded(1, seed=2)
    observations = [e for e in entries if "/obs/" in e.key]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    listener = Probe.listening(endpoint)
    player = zenoh.open(peer_config(connect=endpoint))
    told: list[str] = []
    try:
        await asyncio.sleep(0.5)
        report = await asyncio.to_thread(
            play_into_service, player, with_bad_payloads(entries), speed=20.0, settle=0.2, notice=told.append
        )
    finally:
        player.close()
        listener.close()
    assert report.skipped == 3 and report.published == len(observations)
    assert any("3 recorded commands, results or liveliness changes are not valid" in text for text in told)


async def test_to_the_bus_a_liveliness_change_that_is_not_valid_is_skipped() -> None:
    entries = recorded(1, seed=3)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    listener = Probe.listening(endpoint)
    player = zenoh.open(peer_config(connect=endpoint))
    told: list[str] = []
    try:
        await asyncio.sleep(0.5)
        report = await asyncio.to_thread(
            play_to_bus, player, with_bad_payloads(entries), speed=50.0, notice=told.append
        )
        await asyncio.sleep(0.5)
    finally:
        player.close()
        listener.close()
    # The bad command and result go out as they were recorded; the bad liveliness change cannot.
    assert report.skipped == 1 and report.published == len(entries) + 2
    assert told == ["1 recorded liveliness changes are not valid: not passed on"]
    assert any(body == {"id": "c-x"} for key, got in listener.messages.items() if "/cmd/" in key for body in got)
