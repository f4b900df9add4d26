"""The bus messages.

Conventions, set once on the ``Message`` base:

- unknown fields are refused (``forbid_unknown_fields``), so a typo in a
  hand-typed payload is an error that names the field, not a silent no-op;
- fields with defaults are left out when encoding (``omit_defaults``), so
  the smallest payload a person would type (``{"band": "far"}``) is both
  valid input and what the encoder produces for the same content;
- ``stamp`` is the sender's timestamp in Unix seconds, optional everywhere.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, TypeVar

import msgspec

__all__ = [
    "MODALITIES",
    "OBSERVATION_TYPES",
    "ActionCommand",
    "ActionResult",
    "BeliefSnapshot",
    "BridgeHealth",
    "DistanceObservation",
    "EmotionObservation",
    "ExpressionScores",
    "Handover",
    "Liveliness",
    "Message",
    "Observation",
    "RobotHealth",
    "ServiceHealth",
    "SpeechObservation",
    "StratumBelief",
    "TouchObservation",
    "decode_observation",
    "decoder_for",
    "encode",
]

Probability = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Stamp = Annotated[float, msgspec.Meta(ge=0.0, description="Sender's timestamp, Unix seconds")]
NonEmpty = Annotated[str, msgspec.Meta(min_length=1)]


class Message(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True, kw_only=True):
    """Base of every bus message: strict on input, minimal on output."""

    stamp: Stamp | None = None


# --- observations, one type per modality -----------------------------------


class DistanceObservation(Message):
    """How far the user is: in metres (laser, sonar, people perception) or as a band.

    Exactly one of ``metres`` and ``band`` is given.
    """

    metres: Annotated[float, msgspec.Meta(ge=0.0)] | None = None
    band: NonEmpty | None = None
    sensor: str | None = None
    seq: int | None = None

    def __post_init__(self) -> None:
        if (self.metres is None) == (self.band is None):
            raise ValueError("give exactly one of `metres` and `band`")
        if self.metres is not None and not math.isfinite(self.metres):
            raise ValueError("`metres` must be a finite number")


class ExpressionScores(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True, kw_only=True):
    """Pepper's five facial expression scores (ALFaceCharacteristics), in its order."""

    neutral: Probability = 0.0
    happy: Probability = 0.0
    surprised: Probability = 0.0
    angry: Probability = 0.0
    sad: Probability = 0.0

    def as_dict(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in self.__struct_fields__}


class EmotionObservation(Message):
    """The user's facial emotion: a label with a confidence, or the five expression scores.

    Exactly one of ``label`` and ``scores`` is given.
    """

    label: NonEmpty | None = None
    confidence: Probability = 1.0
    scores: ExpressionScores | None = None
    person: int | None = None
    seq: int | None = None

    def __post_init__(self) -> None:
        if (self.label is None) == (self.scores is None):
            raise ValueError("give exactly one of `label` and `scores`")
        if self.scores is not None and sum(self.scores.as_dict().values()) <= 0.0:
            raise ValueError("`scores` are all zero")


class TouchObservation(Message):
    """A touch on the robot: which part (``head``, ``hand``, ``left_hand``, …)."""

    part: NonEmpty
    pressed: bool = True
    sensor: str | None = None
    seq: int | None = None


class SpeechObservation(Message):
    """What the speech recogniser heard: a phrase or word, and its confidence."""

    text: NonEmpty
    confidence: Probability = 1.0
    seq: int | None = None


Observation = DistanceObservation | EmotionObservation | TouchObservation | SpeechObservation

OBSERVATION_TYPES: dict[str, type[Observation]] = {
    "distance": DistanceObservation,
    "emotion": EmotionObservation,
    "touch": TouchObservation,
    "speech": SpeechObservation,
}
MODALITIES: tuple[str, ...] = tuple(OBSERVATION_TYPES)


# --- commands and their results ---------------------------------------------


class ActionCommand(Message):
    """One action for the robot to carry out, chosen by the service for one turn."""

    id: NonEmpty
    robot: NonEmpty
    turn: Annotated[int, msgspec.Meta(ge=0)]
    stratum: NonEmpty
    action: NonEmpty
    say: str = ""
    animation: str | None = None
    posture: str | None = None
    timeout: Annotated[float, msgspec.Meta(gt=0.0)] | None = None
    #: The zenoh id of the service that sent it, when services share the robots: a bridge
    #: carries it out only if that service serves its robot now (``schemas.ownership``).
    service: NonEmpty | None = None


class ActionResult(Message):
    """What became of a command: the bridge's report for the command's ``id``."""

    id: NonEmpty
    status: Literal["started", "done", "failed", "rejected"]
    reason: str = ""
    action: str | None = None


# --- beliefs ----------------------------------------------------------------


class StratumBelief(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True, kw_only=True):
    """One stratum's state after a turn."""

    name: str
    belief: dict[str, float]
    active: bool = True
    updated: bool = False
    action: str | None = None
    value: float | None = None
    impossible: bool = False
    #: The stratum's next best action under this belief, and its value.
    runner_up: str | None = None
    runner_up_value: float | None = None
    #: The last action this stratum took, when it is not ``action`` (it did not act on this
    #: turn): what its next prediction starts from, and what a service taking the robot over needs.
    last_action: str | None = None


class BeliefSnapshot(Message):
    """Each active stratum's belief, the action chosen and its value, for one turn."""

    robot: str
    turn: Annotated[int, msgspec.Meta(ge=0)]
    strata: list[StratumBelief]
    action: str | None = None
    acting_stratum: str | None = None
    value: float | None = None
    command_id: str | None = None
    evidence: dict[str, str | dict[str, float]] = msgspec.field(default_factory=dict)
    #: The latest stamp of a reading weighed by this turn or one before: a service that continues
    #: the dialogue from this snapshot skips the readings stamped up to it.
    taken_until: float | None = None


class Handover(Message):
    """A sharing service hands a robot to the one that now gets it, at a turn boundary.

    ``previous`` served ``robot`` up to ``turn`` (its last turn, whose snapshot is
    ``snapshot``); ``service`` serves it from now on, from that snapshot, and skips
    the readings stamped up to ``taken_until`` (the previous service weighed them).
    Bridges obey ``previous`` until this comes (``schemas.ownership.Owners``).
    """

    robot: NonEmpty
    service: NonEmpty
    previous: NonEmpty
    turn: Annotated[int, msgspec.Meta(ge=0)]
    snapshot: BeliefSnapshot | None = None
    taken_until: float | None = None


# --- the bridge's own state ----------------------------------------------------

Short = Annotated[str, msgspec.Meta(max_length=200)]
Name = Annotated[str, msgspec.Meta(max_length=80)]


class BridgeHealth(Message):
    """What a bridge says about its robot: whether the recogniser can hear, and what it refused.

    Sent when any of it changes, and now and then. ``asr`` is the speech
    recogniser's state (``deaf`` with the ``reason``: no vocabulary, another
    module holds ALSpeechRecognition, Autonomous Life's dialogue runs, ...);
    ``words`` the phrases given to it; ``missing_intents`` the intents the
    service's model tells apart that no phrase means; ``catalogue`` the version of
    the service's catalogue in use (empty: the shipped defaults, none came);
    ``refused`` the catalogue's actions this robot's allow-lists refuse, and why.
    """

    robot: NonEmpty
    asr: Literal["listening", "deaf", "unknown"] = "unknown"
    reason: Short = ""
    words: Annotated[int, msgspec.Meta(ge=0)] = 0
    missing_intents: Annotated[list[Name], msgspec.Meta(max_length=64)] = msgspec.field(default_factory=list)
    catalogue: Annotated[str, msgspec.Meta(max_length=64)] = ""
    refused: Annotated[dict[Name, Short], msgspec.Meta(max_length=64)] = msgspec.field(default_factory=dict)


Count = Annotated[int, msgspec.Meta(ge=0)]


class RobotHealth(Message):
    """The service's counters for one robot since it began serving it.

    Sent when they change, at most once per ``limits.health_interval``.
    ``dropped``: inputs the robot's dialogue did not use, by cause (overflow,
    late, duplicate, invalid, over_cap); ``lost``: commands with no result in
    time; ``bridge_alive``: whether the robot's bridge holds its token.
    """

    robot: NonEmpty
    dropped: dict[str, Count]
    observations: Count
    commands: Count
    lost: Count
    bridge_alive: bool


class ServiceHealth(Message):
    """Who a service serves and who waits: the state of its robot cap.

    Sent when it changes, at most once per ``limits.health_interval``.
    ``served``: robots served now (``listed`` of them named in the
    configuration, ``bridged`` with their bridge's token up); ``cap``: the
    most robots served at once beyond those listed (``limits.robots``);
    ``waiting``: robots heard in the last minute and not served for want of
    room; ``refused``: inputs no robot took, by reason (invalid_key,
    robot_cap, not_served, overflow); ``evicted``: robots with no bridge let
    go to make room for one with a bridge; ``expired``: robots forgotten after
    idling.
    """

    service: NonEmpty
    served: Count
    listed: Count
    bridged: Count
    cap: Count
    waiting: Count
    refused: dict[str, Count]
    evicted: Count
    expired: Count


# --- liveliness, as recordings keep it -------------------------------------------


class Liveliness(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """A liveliness token appearing (alive) or vanishing, as a recording keeps it.

    On the bus a token carries no payload: a recorder writes one of these for
    each change of a robot's service or bridge token, and a replay reads it back.
    """

    alive: bool


# --- encoding and decoding ----------------------------------------------------

_encoder = msgspec.json.Encoder()
M = TypeVar("M", bound=msgspec.Struct)
_decoders: dict[type[Any], msgspec.json.Decoder[Any]] = {}


def encode(message: msgspec.Struct) -> bytes:
    """JSON bytes of a message."""
    return _encoder.encode(message)


def decoder_for(kind: type[M]) -> msgspec.json.Decoder[M]:
    """The (cached) typed JSON decoder for one message type."""
    decoder = _decoders.get(kind)
    if decoder is None:
        decoder = _decoders[kind] = msgspec.json.Decoder(kind)
    return decoder


def decode_observation(modality: str, payload: bytes | str) -> Observation:
    """Decode and validate one observation payload for ``modality``.

    Raises ``KeyError`` for an unknown modality and ``msgspec.DecodeError``
    (whose message says what and where, e.g. ``Expected `float`, got `str` -
    at `$.metres```) for a bad payload.
    """
    return decoder_for(OBSERVATION_TYPES[modality]).decode(payload)
