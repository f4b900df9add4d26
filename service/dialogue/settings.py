"""Settings of one robot's dialogue: turn alignment, evidence mapping, actions.

``pepper_pomdp.config.ServiceConfig`` extends ``DialogueSettings`` with what
only the running service needs (robots, model and policy files, zenoh, logs),
so the dialogue layer never depends on the service above it.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from pepper_pomdp.files import Table as _Spec
from pepper_pomdp.schemas.catalogue import ActionSpec, default_actions, default_vocabulary

__all__ = [
    "Band",
    "DialogueSettings",
    "DistanceSpec",
    "EmotionSpec",
    "LimitSpec",
    "ObservationSpec",
    "SpeechSpec",
    "TouchSpec",
    "TurnSpec",
]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
Probability = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


def _default_respond() -> dict[str, Positive]:
    # Shiwa et al. ("How quickly should communication robots respond?", HRI 2008) found a
    # reply 1 s after the end of the user's utterance preferred over quicker and slower
    # ones; between people the usual gap is about 0.2 s (Stivers et al., PNAS 2009). The
    # recogniser's event comes after the words, and NAOqi's speech takes a few hundred
    # milliseconds to be heard, so the decision waits 0.5 s for what goes with the act.
    return {"default": 0.5}


def _default_join() -> dict[str, dict[str, NonNegative]]:
    # Row: the modality that opened the turn; column: one that may still join it, and for
    # how many seconds after the opening reading. Readings of one act by different
    # sensors come a little apart (the bridge reads faces and people every 0.2 s, and a
    # face that goes with words shows while they are said): 0.5 s for any pair, so a
    # face that changes 0.8 s or more after the words is the next act. A pat goes with
    # the words before it (the paper's turn 5: "Thank you." and a pat on the head), up
    # to 1.5 s after them, and words with the pat before them up to 1 s after it.
    return {
        "default": {"default": 0.5},
        "speech": {"touch": 1.5},
        "touch": {"speech": 1.0},
    }


class TurnSpec(_Spec):
    #: Seconds from the reading that opens a turn to Pepper's decision: one number, or a
    #: table by the opening modality ("default" for the others). A turn in which every
    #: modality the acting stratum listens to has reported is decided at once.
    respond: Positive | dict[str, Positive] = msgspec.field(default_factory=_default_respond)
    #: Seconds after a turn's first reading (the row's modality) within which a reading of
    #: another modality (the column) is part of the same act, before or after the
    #: decision: {"speech": {"touch": 1.5}}. "default" as a row or column covers the
    #: others (the row's own first, then the "default" row); a pair found nowhere does
    #: not join. After the decision a reading that joins updates the belief only.
    join: dict[str, dict[str, NonNegative]] = msgspec.field(default_factory=_default_join)
    #: The single-window rule instead of ``respond`` and ``join``: a turn waits this long
    #: (one number, or by its first modality) and takes every reading within it.
    window: Positive | dict[str, Positive] | None = None
    command_timeout: Positive = 15.0
    #: Hold dialogue observations while the robot is still carrying out a command.
    hold_while_busy: bool = True
    #: Seconds into Pepper's answer after which an act of this modality interrupts it
    #: instead of waiting for it to end (acts already waiting are answered first, in
    #: order); a modality not listed always waits. Words and a touch address Pepper and
    #: take the floor; a face does not. Between people, overlapping talk is resolved
    #: within a syllable or two (Schegloff, "Overlapping talk and the organization of
    #: turn-taking for conversation", Language in Society 29, 2000); Pepper gets one
    #: second of its answer out first, so that a person who answers its first words
    #: does not cut it off at once. {}: never interrupt.
    barge_in: dict[str, NonNegative] = msgspec.field(default_factory=lambda: {"speech": 1.0, "touch": 1.0})
    #: Observations waiting to enter the event loop; beyond it the oldest are dropped.
    queue_size: Annotated[int, msgspec.Meta(ge=1)] = 4096
    #: How many recent observation keys per modality are remembered to drop duplicates, and
    #: as many of late ones (each a fixed-size hash: about 100 bytes, ~50 KiB per robot at most).
    duplicate_memory: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 64

    @property
    def longest_wait(self) -> float:
        """The longest a turn can stay open, decided or not, whatever is in it."""
        if self.window is not None:
            return max(self.window.values()) if isinstance(self.window, dict) else self.window
        respond = max(self.respond.values()) if isinstance(self.respond, dict) else self.respond
        joins = [w for row in self.join.values() for w in row.values()]
        return max([respond, *joins])


def _default_payload_caps() -> dict[str, int]:
    return {"distance": 1024, "emotion": 2048, "touch": 1024, "speech": 4096, "result": 4096}


class LimitSpec(_Spec):
    """Caps on what any sender can make the service hold or do. Over a cap the input
    is refused and counted, never a lock-out: listed robots are always served."""

    #: Robots created on the fly (not listed in ``robots``) served at once; more are refused.
    robots: Annotated[int, msgspec.Meta(ge=0)] = 1000
    #: Seconds without input after which a robot created on the fly is forgotten (0: never).
    idle_expiry: NonNegative = 600.0
    #: Largest payload in bytes per modality (and ``result`` for action results).
    payload_bytes: dict[str, Annotated[int, msgspec.Meta(ge=1)]] = msgspec.field(default_factory=_default_payload_caps)
    #: Largest recognised text, in characters, a speech observation may carry.
    text_chars: Annotated[int, msgspec.Meta(ge=1)] = 500
    #: Seconds between two log lines about the same cause of drops for the same robot.
    log_interval: Positive = 60.0
    #: Seconds between two health publications of a robot whose counters changed.
    health_interval: Positive = 1.0

    def payload_cap(self, modality: str) -> int:
        return self.payload_bytes.get(modality, max(self.payload_bytes.values(), default=4096))


class Band(_Spec):
    value: str
    below: Positive | None = None


def _default_bands() -> list[Band]:
    return [Band(value="near", below=1.5), Band(value="far", below=4.0), Band(value="none")]


class DistanceSpec(_Spec):
    modality: str = "distance"
    kind: Literal["state", "event"] = "state"
    max_age: NonNegative = 0.0
    bands: list[Band] = msgspec.field(default_factory=_default_bands)
    hysteresis: NonNegative = 0.2


def _word_spotting_calibration() -> list[tuple[float, float]]:
    # NAOqi's word spotting rarely reports more than 0.65 for a word it heard
    # right (commonly 0.4-0.65; robot teams set thresholds of 0.3-0.5), and
    # 0.2-0.3 for a mumble that happens to contain a vocabulary word. With five
    # intents, 0.2 on the intent is no information at all.
    return [(0.0, 0.2), (0.3, 0.45), (0.45, 0.8), (0.65, 0.9), (1.0, 0.95)]


class SpeechSpec(_Spec):
    modality: str = "speech"
    kind: Literal["state", "event"] = "event"
    max_age: NonNegative = 0.0
    min_confidence: Probability = 0.2
    #: From the recogniser's confidence to the probability that the intent is right:
    #: [confidence, probability] points, confidences increasing, joined by straight
    #: lines (flat beyond the ends). An empty list takes the confidence as the probability.
    calibration: list[tuple[Probability, Probability]] = msgspec.field(default_factory=_word_spotting_calibration)
    #: Phrase → the model's intent. A configuration's table adds to the default
    #: phrases (a phrase mapped to "" takes a default out) unless ``replace_vocabulary``.
    vocabulary: dict[str, str] = msgspec.field(default_factory=default_vocabulary)
    #: True: the configuration's ``vocabulary`` is the whole vocabulary, no default kept.
    replace_vocabulary: bool = False


class EmotionSpec(_Spec):
    modality: str = "emotion"
    #: "change": a new dominant expression is evidence once; the same face seen
    #: again is not evidence again (a user who still looks sad in the next turn).
    kind: Literal["state", "event", "change"] = "change"
    #: With kind = "state": seconds an expression reading stays current for later turns. Pepper refreshes
    #: the expression of a tracked face several times a second, so an older reading
    #: is a face that is no longer there (and would count the same evidence twice).
    max_age: NonNegative = 1.0
    #: Observed label or score name → the model's value (default: the same name).
    labels: dict[str, str] = msgspec.field(default_factory=dict)


def _default_parts() -> dict[str, str]:
    return {"head": "head", "hand": "hand", "left_hand": "hand", "right_hand": "hand"}


class TouchSpec(_Spec):
    modality: str = "touch"
    kind: Literal["state", "event"] = "event"
    max_age: NonNegative = 0.0
    parts: dict[str, str] = msgspec.field(default_factory=_default_parts)


class ObservationSpec(_Spec):
    distance: DistanceSpec = msgspec.field(default_factory=DistanceSpec)
    speech: SpeechSpec = msgspec.field(default_factory=SpeechSpec)
    emotion: EmotionSpec = msgspec.field(default_factory=EmotionSpec)
    touch: TouchSpec = msgspec.field(default_factory=TouchSpec)

    def specs(self) -> tuple[DistanceSpec | SpeechSpec | EmotionSpec | TouchSpec, ...]:
        return (self.distance, self.speech, self.emotion, self.touch)

    def kinds(self) -> dict[str, Literal["state", "event", "change"]]:
        """Each model modality's kind, as the turn aligner takes them."""
        return {s.modality: s.kind for s in self.specs()}


class DialogueSettings(_Spec):
    turns: TurnSpec = msgspec.field(default_factory=TurnSpec)
    observations: ObservationSpec = msgspec.field(default_factory=ObservationSpec)
    actions: dict[str, ActionSpec] = msgspec.field(default_factory=default_actions)
    source: str = "<defaults>"

    def action(self, name: str) -> ActionSpec:
        """What to do for an action; an action not configured is sent with no line."""
        spec = self.actions.get(name)
        return spec if spec is not None else ActionSpec()
