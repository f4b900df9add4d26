"""What Pepper hears and does: the action catalogue and the speech vocabulary.

The dialogue service is their single source. It serves them to the bridges as
one ``Catalogue`` message on ``pepper/{robot}/cfg/catalogue`` (a zenoh
queryable, and one put when it starts); a bridge carries out only the actions
of the catalogue its service gave it (within its own allow-lists), and gives
the robot's recogniser the catalogue's phrases. Both start from the defaults
here: a bridge uses them until a catalogue arrives.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping
from typing import Annotated

import msgspec

from .messages import Message

__all__ = [
    "MAX_ACTIONS",
    "MAX_INTENTS",
    "MAX_PHRASES",
    "ActionSpec",
    "Catalogue",
    "catalogue_version",
    "default_actions",
    "default_vocabulary",
    "make_catalogue",
]

#: Bounds on a catalogue, so that its payload stays bounded (well under 1 MiB).
MAX_PHRASES = 2000
MAX_INTENTS = 256
MAX_ACTIONS = 128
Phrase = Annotated[str, msgspec.Meta(min_length=1, max_length=100)]
Intent = Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
ActionName = Annotated[str, msgspec.Meta(min_length=1, max_length=64)]


class ActionSpec(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True, kw_only=True):
    """What Pepper says and plays for one action."""

    say: Annotated[str, msgspec.Meta(max_length=1000)] = ""
    #: An ALAnimationPlayer path, e.g. ``animations/Stand/Gestures/Hey_1``.
    animation: Annotated[str, msgspec.Meta(max_length=200)] | None = None
    #: An ALRobotPosture posture, e.g. ``Stand``.
    posture: Annotated[str, msgspec.Meta(max_length=64)] | None = None
    #: False: the action is a decision to do nothing, and no command is sent.
    send: bool = True


class Catalogue(Message):
    """What the robot listens for and what it may be asked to do, from the dialogue service.

    ``vocabulary`` maps each phrase the recogniser listens for to the intent it
    means; ``intents`` are the intents the service's model tells apart (the values
    of its speech modality), so that a bridge can say which have no phrase;
    ``actions`` are what each action says and plays. ``version`` is a hash of the
    three (``catalogue_version``): the same content always has the same version.
    """

    version: Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
    vocabulary: Annotated[dict[Phrase, Intent], msgspec.Meta(max_length=MAX_PHRASES)]
    intents: Annotated[list[Intent], msgspec.Meta(max_length=MAX_INTENTS)]
    actions: Annotated[dict[ActionName, ActionSpec], msgspec.Meta(max_length=MAX_ACTIONS)]


def catalogue_version(vocabulary: Mapping[str, str], intents: Iterable[str], actions: Mapping[str, ActionSpec]) -> str:
    """A content hash (16 hex digits) of a catalogue's vocabulary, intents and actions.

    The order of the vocabulary's and the actions' entries does not count; the
    order of the intents does not either.
    """
    content = {
        "vocabulary": dict(vocabulary),
        "intents": sorted(intents),
        "actions": {name: msgspec.to_builtins(spec) for name, spec in actions.items()},
    }
    return hashlib.blake2b(msgspec.json.encode(content, order="sorted"), digest_size=8).hexdigest()


def make_catalogue(
    vocabulary: Mapping[str, str], intents: Iterable[str], actions: Mapping[str, ActionSpec]
) -> Catalogue:
    """The catalogue of this content, its version computed."""
    intents = list(dict.fromkeys(intents))
    return Catalogue(
        version=catalogue_version(vocabulary, intents, actions),
        vocabulary=dict(vocabulary),
        intents=intents,
        actions=dict(actions),
    )


def default_actions() -> dict[str, ActionSpec]:
    # The paper's lines (Table 1).
    return {
        "None": ActionSpec(send=False),
        "Call": ActionSpec(say="Come on, here!", animation="animations/Stand/Gestures/ComeOn_1"),
        "Speak to": ActionSpec(say="Let's talk with me.", animation="animations/Stand/Gestures/Explain_1"),
        "End": ActionSpec(say="Goodbye.", animation="animations/Stand/Gestures/BowShort_1", posture="Stand"),
        "Greet": ActionSpec(say="Hello.", animation="animations/Stand/Gestures/Hey_1"),
        "Cheer": ActionSpec(
            say="You look so sad! I will encourage you!", animation="animations/Stand/Waiting/FunnyDancer_1"
        ),
        "Enjoy": ActionSpec(
            say="That is fun! Let's enjoy it together.", animation="animations/Stand/Emotions/Positive/Laugh_1"
        ),
        "Shy": ActionSpec(say="I am shy", animation="animations/Stand/Emotions/Positive/Shy_1"),
        "Get down": ActionSpec(
            say="I am sorry. I will calm down.", animation="animations/Stand/Emotions/Negative/Sad_1"
        ),
    }


def default_vocabulary() -> dict[str, str]:
    """Phrases the speech recogniser listens for, and the intent each one means."""
    return {
        "hello": "greet",
        "hi": "greet",
        "good morning": "greet",
        "good afternoon": "greet",
        "nice to meet you": "greet",
        "thank you": "happy",
        "thanks": "happy",
        "i am happy": "happy",
        "great": "happy",
        "i love you": "happy",
        "i am sad": "sad",
        "i feel sad": "sad",
        "sad": "sad",
        "i am tired": "sad",
        "let's play": "fun",
        "play": "fun",
        "funny": "fun",
        "dance": "fun",
        "that's fun": "fun",
        "i am angry": "unhappy",
        "go away": "unhappy",
        "stop": "unhappy",
        "i don't like it": "unhappy",
    }
