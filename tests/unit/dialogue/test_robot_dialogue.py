"""One robot's dialogue without a bus: payloads and a clock in, publications out."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.robot import Publish, RobotDialogue
from pepper_pomdp.schemas import keys


@dataclass(frozen=True)
class Sample:
    payload: bytes
    bus_stamp: float | None
    arrival: float


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def tick(self, seconds: float) -> float:
        self.now += seconds
        return self.now


@pytest.fixture(scope="module")
def brain():
    config = parse_config(b"[turns]\nwindow = 0.5\ncommand_timeout = 2.0\nbarge_in = {}\n", "test.toml")
    return config, *load_brain(config)


@pytest.fixture
def dialogue(brain) -> RobotDialogue:
    return RobotDialogue("r1", *brain, clock=lambda: 1_700_000_000.0, new_id=CommandIds("test"))


def put(dialogue: RobotDialogue, clock: Clock, modality: str, body: dict[str, object]) -> list[Publish]:
    sample = Sample(json.dumps(body).encode(), None, 1_700_000_000 + clock.now)
    return dialogue.observe_batch([(modality, sample)], clock.now)


def commands(out: list[Publish]) -> list[dict[str, object]]:
    return [json.loads(p.payload) for p in out if p.key == keys.command("r1")]


def test_a_band_change_is_decided_at_once_and_published_with_its_belief(dialogue: RobotDialogue) -> None:
    clock = Clock()
    out = put(dialogue, clock, "distance", {"metres": 3.0})
    (command,) = commands(out)
    assert command["action"] == "Call" and command["say"] == "Come on, here!" and command["turn"] == 1
    (belief,) = [json.loads(p.payload) for p in out if p.key == keys.belief("r1")]
    assert belief["command_id"] == command["id"] and belief["evidence"] == {"distance": "far"}
    assert put(dialogue, clock, "distance", {"metres": 3.2}) == []  # same band: no turn


def test_the_window_closes_a_turn_that_waits_for_more(dialogue: RobotDialogue) -> None:
    clock = Clock()
    put(dialogue, clock, "distance", {"band": "near"})
    assert put(dialogue, clock, "speech", {"text": "hello"}) == []  # waits for touch and face
    assert dialogue.poll(clock.tick(0.4)) == []
    (command,) = commands(dialogue.poll(clock.tick(0.2)))
    assert command["action"] == "Greet"


def test_a_held_observation_waits_for_the_result_or_the_timeout(dialogue: RobotDialogue) -> None:
    clock = Clock()
    dialogue.on_bridge(True, clock.now)
    (speak,) = commands(put(dialogue, clock, "distance", {"band": "near"}))
    assert put(dialogue, clock, "speech", {"text": "hello"}) == []
    assert dialogue.poll(clock.tick(1.0)) == []  # held: the robot is still speaking
    assert dialogue.on_result(json.dumps({"id": speak["id"], "status": "started"}).encode(), clock.now) == []
    out = dialogue.on_result(json.dumps({"id": speak["id"], "status": "done"}).encode(), clock.tick(0.1))
    (greet,) = commands(out)  # the user has waited already: answered as soon as the robot is free
    assert greet["action"] == "Greet"
    # No result at all this time: lost after command_timeout, then the dialogue goes on.
    put(dialogue, clock, "emotion", {"label": "sad"})
    assert dialogue.poll(clock.tick(1.9)) == []
    (cheer,) = commands(dialogue.poll(clock.tick(0.2)))  # lost: the face is answered now
    assert dialogue.counts["lost"] == 1
    assert cheer["action"] == "Cheer"


def test_without_a_bridge_nobody_is_waited_for(dialogue: RobotDialogue) -> None:
    clock = Clock()
    put(dialogue, clock, "distance", {"band": "near"})
    assert dialogue.pending is None
    put(dialogue, clock, "speech", {"text": "hello"})
    assert [c["action"] for c in commands(dialogue.poll(clock.tick(0.6)))] == ["Greet"]


def test_bad_payloads_are_counted_and_change_nothing(dialogue: RobotDialogue) -> None:
    clock = Clock()
    for modality, payload in (("distance", b"{"), ("touch", b'{"part": 1}'), ("smell", b"{}")):
        assert dialogue.observe_batch([(modality, Sample(payload, None, clock.now))], clock.now) == []
    assert dialogue.on_result(b"[]", clock.now) == []
    assert dialogue.counts["invalid"] == 4 and dialogue.controller.turn == 0


def test_a_stamp_in_the_future_does_not_blind_the_dialogue(dialogue: RobotDialogue) -> None:
    clock = Clock()
    now_unix = 1_700_000_000 + clock.now
    milliseconds = Sample(json.dumps({"band": "far", "stamp": now_unix * 1000}).encode(), None, now_unix)
    assert [c["action"] for c in commands(dialogue.observe_batch([("distance", milliseconds)], clock.now))] == ["Call"]
    assert dialogue.counts["future"] == 1
    # Later readings on the right clock are not "late" because of it.
    assert [c["action"] for c in commands(put(dialogue, clock, "distance", {"band": "none"}))] == ["End"]


def test_a_restarted_bridge_numbering_from_1_again_is_heard(dialogue: RobotDialogue) -> None:
    clock = Clock()
    dialogue.on_bridge(True, clock.now)
    first = commands(put(dialogue, clock, "distance", {"band": "far", "seq": 1}))
    dialogue.on_result(json.dumps({"id": first[0]["id"], "status": "done"}).encode(), clock.now)
    dialogue.on_bridge(False, clock.tick(1))
    dialogue.on_bridge(True, clock.tick(1))
    assert [c["action"] for c in commands(put(dialogue, clock, "distance", {"band": "near", "seq": 1}))] == ["Speak to"]


def test_a_turn_nothing_can_join_is_committed_with_its_decision_and_one_that_listens_on_is_not(brain) -> None:
    """With human-pace turns: a band change (the distance stratum listens to distance alone)
    gives its command and its belief in the same step; "hello" is answered after ``respond``,
    and its snapshot waits until a pat can no longer join it."""
    config = parse_config(b"", "test.toml")
    dialogue = RobotDialogue("r1", config, *brain[1:], clock=lambda: 1_700_000_000.0, new_id=CommandIds("t"))
    clock = Clock()
    out = put(dialogue, clock, "distance", {"band": "near"})
    assert [p.key for p in out] == [keys.command("r1"), keys.belief("r1")]
    assert put(dialogue, clock, "speech", {"text": "hello"}) == []
    out = dialogue.poll(clock.tick(0.5))  # the default respond
    assert [p.key for p in out] == [keys.command("r1")]  # answered; a pat may still join the act
    (later,) = dialogue.poll(clock.tick(5.0))
    assert later.key == keys.belief("r1") and json.loads(later.payload)["action"] == "Greet"
