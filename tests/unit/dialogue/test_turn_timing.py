"""Turns with human timing: a face that does not change, a pat that follows the words, word spotting.

The aligner's ``change`` kind, its decision and its pair windows (``dialogue/turns.py``),
then one robot's dialogue with the default settings playing the paper's turns 3 to 5 as
people do: "Hello." at word spotting's 0.45-0.7, a sad face that stays sad, "Thank you."
and a pat on the head 0.1-1.5 s later, acts 0.8 s apart whether or not the person waits
for Pepper's reply.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import pytest

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.robot import Publish, RobotDialogue
from pepper_pomdp.dialogue.turns import Kind, Reading, Turn, TurnAligner
from pepper_pomdp.schemas import keys

KINDS: dict[str, Kind] = {"distance": "state", "emotion": "change", "speech": "event", "touch": "event"}
DIALOGUE = ("speech", "emotion", "touch")


def aligner(window: float | dict[str, float] = 0.5) -> TurnAligner:
    return TurnAligner(KINDS, window=window, max_age={"emotion": 5.0}, holdable=set(DIALOGUE))


def reading(modality: str, label: str, stamp: float) -> Reading:
    return Reading(modality, label, label, stamp, ("content", stamp, label))


def turns(a: TurnAligner, now: float) -> list[Turn]:
    out = []
    while (turn := a.next_turn(now, DIALOGUE)) is not None:
        out.append(turn)
    return out


# -- the aligner -------------------------------------------------------------------------


def test_an_unchanged_face_is_not_evidence_again_and_is_never_held_over() -> None:
    a = aligner()
    assert a.offer(reading("emotion", "sad", 10.0), now=10.0) == "opened"
    (first,) = turns(a, now=11.0)
    assert a.evidence(first) == {"emotion": "sad"}
    assert a.offer(reading("emotion", "sad", 12.0), now=12.0) == "stored"  # read again: same face
    assert a.offer(reading("speech", "happy", 12.1), now=12.1) == "opened"
    assert a.offer(reading("emotion", "sad", 12.2), now=12.2) == "stored"  # not joined to the words
    (words,) = turns(a, now=13.0)
    assert a.evidence(words) == {"speech": "happy"}
    assert a.offer(reading("emotion", "happy", 13.5), now=13.5) == "opened"  # a new face is news


def test_an_unchanged_face_seen_while_the_robot_acted_is_left_out_of_the_held_turn() -> None:
    a = aligner({"default": 0.5, "speech": 1.5})
    a.offer(reading("emotion", "sad", 10.0), now=10.0)
    turns(a, now=11.0)
    assert a.offer(reading("emotion", "sad", 11.5), now=11.5, hold=True) == "held"
    assert a.offer(reading("speech", "happy", 11.6), now=11.6, hold=True) == "held"
    assert a.offer(reading("touch", "head", 12.6), now=12.6, hold=True) == "held"
    assert a.release_held(now=13.0) == 3
    (turn,) = turns(a, now=13.0)  # complete at once: the face is known and unchanged
    assert a.evidence(turn) == {"speech": "happy", "touch": "head"}


def test_a_turn_with_words_waits_for_the_pat_that_follows_them() -> None:
    a = aligner({"default": 0.5, "speech": 1.5})
    a.offer(reading("emotion", "sad", 5.0), now=5.0)
    assert a.deadline() == pytest.approx(5.5)  # a face alone: the default window
    turns(a, now=6.0)
    assert a.offer(reading("speech", "happy", 10.0), now=10.0) == "opened"
    assert a.deadline() == pytest.approx(11.5)
    assert turns(a, now=11.0) == []  # a second later, still waiting for a gesture
    assert a.offer(reading("touch", "head", 11.1), now=11.1) == "joined"
    (turn,) = turns(a, now=11.1)  # complete: words, pat, and the face is known
    assert a.evidence(turn) == {"speech": "happy", "touch": "head"}


def test_a_pat_later_than_the_words_window_is_a_turn_of_its_own() -> None:
    a = aligner({"default": 0.5, "speech": 1.5})
    a.offer(reading("speech", "happy", 10.0), now=10.0)
    assert len(turns(a, now=11.5)) == 1
    assert a.offer(reading("touch", "head", 11.6), now=11.6) == "opened"


def test_one_window_for_every_turn_still_works() -> None:
    a = aligner(0.5)
    a.offer(reading("speech", "greet", 10.0), now=10.0)
    assert a.deadline() == pytest.approx(10.5)


# -- one robot's dialogue, default settings -----------------------------------------------


@dataclass(frozen=True)
class Sample:
    payload: bytes
    bus_stamp: float | None
    arrival: float


class Robot:
    """Drives a RobotDialogue on a fake clock; answers every command with done when asked."""

    def __init__(self, brain: tuple[object, ...]) -> None:
        self.dialogue = RobotDialogue(
            "r1",
            *brain,  # type: ignore[arg-type]
            clock=lambda: 1_700_000_000.0 + self.now,
            new_id=CommandIds("test"),
        )
        self.dialogue.on_bridge(True, 0.0)
        self.now = 100.0
        self.actions: list[str] = []
        self.sent: list[float] = []  # when each command went out
        self.snapshots: list[dict[str, Any]] = []
        self.pending: str | None = None

    def _out(self, out: list[Publish]) -> None:
        for p in out:
            if p.key == keys.command("r1"):
                command = json.loads(p.payload)
                self.actions.append(command["action"])
                self.sent.append(self.now)
                self.pending = command["id"]
            elif p.key == keys.belief("r1"):
                self.snapshots.append(json.loads(p.payload))

    def at(self, now: float) -> None:
        while self.now < now:
            self.now = round(self.now + 0.05, 3)
            self._out(self.dialogue.poll(self.now))

    def put(self, modality: str, body: dict[str, object]) -> None:
        sample = Sample(json.dumps(body).encode(), None, 1_700_000_000 + self.now)
        self._out(self.dialogue.observe_batch([(modality, sample)], self.now))

    def done(self) -> None:
        assert self.pending is not None
        body = json.dumps({"id": self.pending, "status": "done"}).encode()
        self.pending = None
        self._out(self.dialogue.on_result(body, self.now))


@pytest.fixture(scope="module")
def brain() -> tuple[object, ...]:
    config = parse_config(b"", "robot.toml")  # the defaults: windows, calibration, kinds
    return (config, *load_brain(config))


SAD = {"scores": {"neutral": 0.05, "happy": 0.02, "surprised": 0.03, "angry": 0.05, "sad": 0.85}, "person": 1}


def near(robot: Robot) -> None:
    robot.put("distance", {"metres": 0.8, "sensor": "people"})
    assert robot.actions == ["Speak to"]
    robot.done()


@pytest.mark.parametrize(("confidence", "greets"), [(0.45, True), (0.5, True), (0.65, True), (0.2, False)])
def test_word_spotting_hello_greets_and_a_mumble_does_not(
    brain: tuple[object, ...], confidence: float, greets: bool
) -> None:
    robot = Robot(brain)
    near(robot)
    robot.put("speech", {"text": "<...> hello <...>", "confidence": confidence})
    robot.at(robot.now + 2.0)
    assert ("Greet" in robot.actions) is greets


def test_thank_you_with_a_face_still_sad_and_a_pat_a_second_later_is_shy(brain: tuple[object, ...]) -> None:
    robot = Robot(brain)
    near(robot)
    robot.put("speech", {"text": "hello", "confidence": 0.5})
    robot.at(robot.now + 1.6)
    assert robot.actions[-1] == "Greet"
    robot.done()
    start = robot.now
    robot.put("emotion", SAD)
    robot.at(start + 0.6)
    assert robot.actions[-1] == "Cheer"
    robot.done()
    for t in (0.8, 1.0, 1.2):  # the bridge reads the same sad face again and again
        robot.at(start + t)
        robot.put("emotion", SAD)
    robot.at(start + 1.3)
    robot.put("speech", {"text": "thank you", "confidence": 0.55})
    for t in (1.5, 1.7, 1.9, 2.1, 2.3):
        robot.at(start + t)
        robot.put("emotion", SAD)
    robot.at(start + 2.4)  # 1.1 s after the words
    robot.put("touch", {"part": "head", "sensor": "FrontTactilTouched"})
    robot.at(start + 3.0)
    assert robot.actions == ["Speak to", "Greet", "Cheer", "Shy"]


# -- human pace: the decision, and acts that follow it ---------------------------------------


def paced(respond: float = 0.5, join: dict[str, dict[str, float]] | None = None) -> TurnAligner:
    return TurnAligner(
        KINDS,
        respond=respond,
        max_age={"emotion": 5.0},
        holdable=set(DIALOGUE),
        join={"default": {"default": 0.5}, "speech": {"touch": 1.5}} if join is None else join,
    )


def events(a: TurnAligner, now: float) -> list[tuple[str, Turn]]:
    out: list[tuple[str, Turn]] = []
    while (event := a.next_event(now, DIALOGUE)) is not None:
        out.append(event)
    return out


def test_a_turn_is_decided_after_respond_and_listens_on_for_the_pat() -> None:
    a = paced()
    a.offer(reading("emotion", "sad", 5.0), now=5.0)
    events(a, now=6.0)
    a.offer(reading("speech", "happy", 10.0), now=10.0)
    assert a.deadline() == pytest.approx(10.5)
    assert events(a, now=10.4) == []
    ((kind, turn),) = events(a, now=10.5)
    assert kind == "decide" and a.evidence(turn) == {"speech": "happy"}
    assert a.deadline() == pytest.approx(11.5)  # still open to a pat
    assert a.offer(reading("touch", "head", 10.9), now=10.9, hold=True) == "joined"  # not held: the same act
    ((kind, committed),) = events(a, now=10.9)  # nothing else can join: committed at once
    assert kind == "commit" and committed is turn
    assert a.late_evidence(turn) == {"touch": "head"}
    assert a.evidence(turn) == {"speech": "happy"}  # what the decision weighed stays as it was


def test_a_face_after_the_words_window_is_the_next_act_even_while_the_robot_answers() -> None:
    a = paced()
    a.offer(reading("speech", "greet", 10.0), now=10.0)
    assert [k for k, _ in events(a, now=10.5)] == ["decide"]
    # The robot is greeting (hold=True): a face 0.8 s after the words waits for it, apart.
    assert a.offer(reading("emotion", "sad", 10.8), now=10.8, hold=True) == "held"
    assert [k for k, _ in events(a, now=11.5)] == ["commit"]
    a.release_held(now=12.5)
    ((kind, turn),) = events(a, now=12.5)  # decided at once: the person has waited already
    assert kind == "decide" and a.evidence(turn) == {"emotion": "sad"}


def test_a_turn_in_which_everything_has_reported_is_decided_at_once() -> None:
    a = paced()
    a.offer(reading("emotion", "neutral", 5.0), now=5.0)
    events(a, now=6.0)
    a.offer(reading("speech", "happy", 10.0), now=10.0)
    a.offer(reading("touch", "head", 10.2), now=10.2)
    assert [k for k, _ in events(a, now=10.2)] == ["decide"]
    assert [k for k, _ in events(a, now=10.5)] == ["commit"]  # the face may still change until then


def test_after_the_decision_only_the_strata_that_weighed_it_may_join() -> None:
    a = paced()
    a.offer(reading("distance", "near", 1.0), now=1.0)
    kind, turn = a.next_event(1.0, {"distance"}) or ("", None)
    assert kind == "decide" and turn is not None
    a.listen_on(turn, {"distance"})  # the top stratum decided: the dialogue had not begun
    assert a.offer(reading("speech", "greet", 1.2), now=1.2) == "opened"


def test_pair_windows_fall_back_on_the_row_then_the_default_row() -> None:
    a = paced(join={"default": {"default": 0.4, "touch": 0.2}, "speech": {"touch": 1.5, "default": 0.6}})
    assert a.join_of("speech", "touch") == 1.5
    assert a.join_of("speech", "emotion") == 0.6
    assert a.join_of("emotion", "touch") == 0.2
    assert a.join_of("emotion", "speech") == 0.4
    assert paced(join={}).join_of("speech", "touch") == 0.0


HUMAN = [  # (confidence of "Hello.", gap to the face, confidence of "Thank you.", pat after it)
    (0.45, 0.8, 0.45, 0.1),
    (0.7, 0.8, 0.7, 1.0),
    (0.5, 1.2, 0.55, 0.5),
    (0.6, 3.0, 0.65, 0.9),
    (0.45, 2.0, 0.5, 1.4),
]


def watching(robot: Robot, until: float) -> None:
    """Time passes while the bridge reads the user's (sad) face every 0.2 s, as it does."""
    while robot.now < until - 1e-9:
        robot.at(min(until, robot.now + 0.2))
        robot.put("emotion", SAD)


def play(robot: Robot, hello: float, gap: float, thanks: float, pat: float, *, patient: bool) -> None:
    """Turns 3 to 5; a patient person waits for Pepper's reply (done) before the next act."""
    robot.put("speech", {"text": "<...> hello <...>", "confidence": hello})
    if patient:
        robot.at(robot.now + 0.6)
        robot.done()
    robot.at(robot.now + gap)
    robot.put("emotion", SAD)
    if not patient:
        watching(robot, robot.now + 1.5)  # the greeting ends
        robot.done()
    watching(robot, robot.now + 0.6)
    robot.done()
    watching(robot, robot.now + gap)
    robot.put("speech", {"text": "thank you", "confidence": thanks})
    watching(robot, robot.now + pat)
    robot.put("touch", {"part": "head", "sensor": "FrontTactilTouched"})
    watching(robot, robot.now + 2.0)


@pytest.mark.parametrize("patient", [True, False], ids=["patient", "does-not-wait"])
@pytest.mark.parametrize(("hello", "gap", "thanks", "pat"), HUMAN)
def test_people_acting_a_second_apart_get_greet_cheer_shy(
    brain: tuple[object, ...], hello: float, gap: float, thanks: float, pat: float, patient: bool
) -> None:
    robot = Robot(brain)
    near(robot)
    start = robot.now
    play(robot, hello, gap, thanks, pat, patient=patient)
    assert robot.actions == ["Speak to", "Greet", "Cheer", "Shy"]
    assert robot.sent[1] - start == pytest.approx(0.5, abs=0.06)  # "Hello." answered after respond
    shy = robot.snapshots[-1]
    assert shy["action"] == "Shy" and set(shy["evidence"]) == {"distance", "speech", "touch"}  # one turn


def test_a_pat_after_the_decision_is_weighed_into_the_belief(brain: tuple[object, ...]) -> None:
    beliefs = {}
    for pat in (None, 1.0):
        robot = Robot(brain)
        near(robot)
        robot.put("speech", {"text": "thank you", "confidence": 0.5})
        if pat is not None:
            robot.at(robot.now + pat)
            robot.put("touch", {"part": "head", "sensor": "FrontTactilTouched"})
        robot.at(robot.now + 2.0)
        assert robot.actions == ["Speak to", "Shy"]
        (snapshot,) = [s for s in robot.snapshots if s["action"] == "Shy"]
        beliefs[pat] = next(x["belief"] for x in snapshot["strata"] if x["name"] == "dialogue")
    assert beliefs[1.0]["Happy"] > beliefs[None]["Happy"] + 0.05


def test_the_demo_scales_the_services_own_default_timing() -> None:
    from pepper_pomdp.bridge_naoqi.demo import service_config

    defaults = parse_config(b"", "default.toml").turns
    assert parse_config(service_config(1.0).encode(), "demo.toml").turns == defaults
    halved = parse_config(service_config(0.5).encode(), "demo.toml").turns
    assert halved.longest_wait == pytest.approx(defaults.longest_wait / 2)


@pytest.fixture(scope="module")
def waiting_brain() -> tuple[object, ...]:
    config = parse_config(b"[turns]\nbarge_in = {}\n", "robot.toml")  # acts never interrupt Pepper
    return (config, *load_brain(config))


def impatient(robot: Robot) -> float:
    """A sad face while Pepper greets, then "Thank you." and a pat; returns when "Hello." was heard."""
    near(robot)
    start = robot.now
    robot.put("speech", {"text": "hello", "confidence": 0.5})
    robot.at(start + 0.9)  # the face turns sad while Pepper still greets...
    robot.put("emotion", SAD)
    watching(robot, start + 2.0)
    robot.put("speech", {"text": "thank you", "confidence": 0.55})  # ...and the person thanks it already
    watching(robot, start + 2.5)
    robot.put("touch", {"part": "head", "sensor": "FrontTactilTouched"})
    return start


def test_acts_made_while_pepper_answers_are_answered_in_turn(waiting_brain: tuple[object, ...]) -> None:
    robot = Robot(waiting_brain)
    start = impatient(robot)
    watching(robot, start + 3.5)
    assert robot.actions == ["Speak to", "Greet"]
    robot.done()  # the greeting is over: the first act made meanwhile is answered at once
    assert robot.actions[-1] == "Cheer"
    watching(robot, robot.now + 2.0)
    robot.done()
    assert robot.actions == ["Speak to", "Greet", "Cheer", "Shy"]


def test_words_a_second_into_peppers_answer_interrupt_it(brain: tuple[object, ...]) -> None:
    robot = Robot(brain)
    start = impatient(robot)
    # Greet went out at 0.5 s; "Thank you." at 2.0 s takes the floor: the face waiting since 0.9 s is
    # answered first (Cheer at 2.0 s), and the words and the pat a second into Cheer (Shy at 3.0 s).
    watching(robot, start + 3.6)
    assert robot.actions == ["Speak to", "Greet", "Cheer", "Shy"]
    assert [round(t - start, 1) for t in robot.sent[1:]] == [0.5, 2.0, 3.0]
    assert robot.dialogue.counts["interrupted"] == 2


def test_a_face_never_interrupts_pepper(brain: tuple[object, ...]) -> None:
    robot = Robot(brain)
    near(robot)
    robot.put("speech", {"text": "hello", "confidence": 0.5})
    robot.at(robot.now + 0.9)
    robot.put("emotion", SAD)
    watching(robot, robot.now + 3.0)
    assert robot.actions == ["Speak to", "Greet"]
    robot.done()
    assert robot.actions[-1] == "Cheer"
