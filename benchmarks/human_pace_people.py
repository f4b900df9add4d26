"""The people of ``human_pace.py``: their timing drawn at random, their scenario, and when the robot perceived their acts.

A helper module of ``benchmarks/human_pace.py`` (which see), beside it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pepper_pomdp.bridge_naoqi.virtual.scenario import Scenario, parse_scenario

__all__ = ["ROWS", "Draw", "MemoryTap", "act_events", "draw_sessions", "scenario_for"]

SAD = [0.05, 0.02, 0.03, 0.05, 0.85]  # neutral, happy, surprised, angry, sad: the paper's sad face
FAR_M, NEAR_M = 3.0, 0.8
PRESS_S = 0.3  # how long the hand stays on the head
FIRST_ACT_S = 1.0  # the user appears this long after the bridge subscribed, as in paper.toml
# Latency rows, in print order: (the recogniser's event, its modality as shown).
ROWS = [
    ("hello", "speech"),
    ("thanks", "speech, a pat to follow"),
    ("pat", "touch"),
    ("face", "face"),
    ("far", "distance"),
    ("near", "distance"),
    ("leave", "leaving"),
]


# --- the draw ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Draw:
    """One session's timing: who the person is and how they pace their acts."""

    index: int
    patient: bool
    gaps: tuple[float, ...]  # before: moving near, "Hello.", the face, "Thank you.", leaving
    pat: float  # seconds from "Thank you." to the pat
    hello_confidence: float
    thanks_confidence: float

    def describe(self) -> str:
        who = "patient" if self.patient else "does not wait"
        gaps = " ".join(f"{g:.2f}" for g in self.gaps)
        return (
            f"{who}; gaps {gaps} s; pat {self.pat:.2f} s after the words; "
            f"confidences {self.hello_confidence:.2f}/{self.thanks_confidence:.2f}"
        )


def draw_sessions(
    rng: np.random.Generator,
    count: int,
    *,
    people: str = "mixed",
    gap: tuple[float, float] = (0.8, 3.0),
    pat: tuple[float, float] = (0.1, 1.0),
    confidence: tuple[float, float] = (0.45, 0.70),
) -> list[Draw]:
    """``count`` sessions' timing; ``people``: "mixed" (patient and not, alternately), "patient" or "impatient"."""
    draws = []
    for index in range(count):
        patient = people == "patient" or (people == "mixed" and index % 2 == 0)
        draws.append(
            Draw(
                index=index,
                patient=patient,
                gaps=tuple(float(g) for g in rng.uniform(gap[0], gap[1], size=5)),
                pat=float(rng.uniform(pat[0], pat[1])),
                hello_confidence=float(rng.uniform(confidence[0], confidence[1])),
                thanks_confidence=float(rng.uniform(confidence[0], confidence[1])),
            )
        )
    return draws


def scenario_for(draw: Draw, patience_timeout: float = 6.0) -> Scenario:
    """The paper's scenario with ``draw``'s timing, as the TOML ``scenario.py`` reads (parsed, so checked)."""

    def anchor(gap: float) -> str:
        if draw.patient:
            return f'after = "say"\nat = {gap:.3f}\ntimeout = {patience_timeout:g}'
        return f'after = "previous"\nat = {gap:.3f}'

    moves, hello, face, thanks, leaves = draw.gaps
    steps = [
        f'at = {FIRST_ACT_S:g}\nevent = "User/Appears"\nvalue = {FAR_M}\nnote = "turn 1: a user stands far away"',
        f'{anchor(moves)}\nevent = "User/Moves"\nvalue = {NEAR_M}\nnote = "turn 2: the user comes near"',
        f'{anchor(hello)}\nevent = "User/Says"\nvalue = ["Hello.", {draw.hello_confidence:.3f}]\n'
        'note = "turn 3: Hello."',
        f'{anchor(face)}\nevent = "User/Face"\nvalue = {SAD}\nnote = "turn 4: the user looks sad (and stays so)"',
        f'{anchor(thanks)}\nevent = "User/Says"\nvalue = ["Thank you.", {draw.thanks_confidence:.3f}]\n'
        'note = "turn 5: Thank you."',
        f'after = "previous"\nat = {draw.pat:.3f}\nevent = "FrontTactilTouched"\nvalue = 1.0\n'
        'note = "turn 5: ... and a pat on the head"',
        'after = "previous"\nat = 0\nevent = "TouchChanged"\nvalue = [["Head/Touch/Front", true]]',
        f'after = "previous"\nat = {PRESS_S}\nevent = "FrontTactilTouched"\nvalue = 0.0',
        'after = "previous"\nat = 0\nevent = "TouchChanged"\nvalue = [["Head/Touch/Front", false]]',
        # The press ends PRESS_S after the pat: one who does not wait leaves `leaves` after the pat.
        f'{anchor(leaves if draw.patient else max(0.0, leaves - PRESS_S))}\nevent = "User/Leaves"\nvalue = true\n'
        'note = "turn 6: the user walks away"',
    ]
    text = f'name = "human-pace-{draw.index}"\ndescription = "{draw.describe()}"\n\n'
    text += "\n\n".join(f"[[step]]\n{step}" for step in steps) + "\n"
    return parse_scenario(text, f"<human pace {draw.index}>")


# --- what the robot perceived, and when ----------------------------------------------------


class MemoryTap:
    """The moments the virtual Pepper raises or stores the keys a recogniser feeds.

    Wraps the robot's ``MemoryStore.put`` (which every sensor of the virtual
    Pepper goes through) and notes, before the value is stored or raised,
    what the bridge will read from it.
    """

    TOUCH = ("FrontTactilTouched", "MiddleTactilTouched", "RearTactilTouched", "TouchChanged")

    def __init__(self, memory: Any) -> None:
        self.lock = threading.Lock()
        self.events: list[tuple[float, str, Any]] = []
        self._put = memory.put
        memory.put = self.put

    def put(self, key: str, value: Any, event: bool) -> int:
        note = self._note(key, value)
        if note is not None:
            with self.lock:
                self.events.append((time.monotonic(), note[0], note[1]))
        return int(self._put(key, value, event))

    @classmethod
    def _note(cls, key: str, value: Any) -> tuple[str, Any] | None:
        if key == "WordRecognized" and isinstance(value, list) and value:
            return "words", str(value[0])
        if key in cls.TOUCH:
            pressed = value == 1.0 if key != "TouchChanged" else any(bool(e[1]) for e in value)
            return ("press", key) if pressed else None
        if key == "PeoplePerception/PeopleDetected" and isinstance(value, list) and len(value) > 1:
            people = value[1]
            return "detected", (min(p[1] for p in people) if people else None)
        if key.endswith("/ExpressionProperties") and isinstance(value, list) and len(value) == 5:
            return "face", int(max(range(5), key=lambda i: value[i]))
        if key == "PeoplePerception/JustLeft":
            return "left", value
        if key == "PeoplePerception/PeopleList":
            return "people", list(value)
        return None

    def first(self, kind: str, after: float, test: Any = None) -> float | None:
        with self.lock:
            for t, k, v in self.events:
                if k == kind and t >= after and (test is None or test(v)):
                    return t
        return None


def act_events(tap: MemoryTap, user_log: Sequence[Any]) -> dict[str, float | None]:
    """Each act's recogniser event (monotonic seconds), ``None`` when the robot never perceived it."""

    def when(what: str, number: int = 1) -> float | None:
        times = [a.t for a in user_log if a.key == what and a.delivered]
        return times[number - 1] if len(times) >= number else None

    appeared, moved, left = when("User/Appears"), when("User/Moves"), when("User/Leaves")
    events: dict[str, float | None] = {name: None for name, _m in ROWS}
    start = appeared if appeared is not None else 0.0
    if appeared is not None:
        events["far"] = tap.first("detected", appeared - 0.01, lambda d: d is not None and abs(d - FAR_M) < 0.05)
    if moved is not None:
        events["near"] = tap.first("detected", moved - 0.01, lambda d: d is not None and abs(d - NEAR_M) < 0.05)
    events["hello"] = tap.first("words", start, lambda w: "hello" in w.lower())
    events["face"] = tap.first("face", start, lambda top: top == 4)
    events["thanks"] = tap.first("words", start, lambda w: "thank you" in w.lower())
    events["pat"] = tap.first("press", events["thanks"] or start)
    if left is not None:
        gone = [t for t in (tap.first("left", left), tap.first("people", left, lambda ids: not ids)) if t is not None]
        events["leave"] = min(gone) if gone else None
    return events
