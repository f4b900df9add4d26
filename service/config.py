"""The service's configuration: one TOML file, a default for every setting.

``pepper-pomdp serve`` with no file runs on one machine: the shipped paper
model, any robot id, zenoh in peer mode listening on loopback only.
Example (every key optional)::

    robots = ["r1", "r2"]          # or ["*"] for any robot id
    model = "paper"                # or a model file
    policy = ""                    # a policy file; empty: Q-learning at start (seed 0)

    [zenoh]
    config = ""                    # a zenoh JSON5 config file; flags override it
    mode = "peer"
    listen = ["tcp/127.0.0.1:7447"]
    connect = []

    [turns]
    window = 0.5                   # seconds a turn stays open for more evidence
    command_timeout = 15.0         # seconds without a result before a command is lost

    [observations.speech]
    vocabulary = { "hello" = "greet", "thank you" = "happy" }

    [actions.Greet]
    say = "Hello."
    animation = "animations/Stand/Gestures/Hey_1"
"""

from __future__ import annotations

import os
from typing import Annotated, Literal

import msgspec

from .errors import ConfigError
from .tomlfile import decode_toml, read_file

__all__ = [
    "ActionSpec",
    "Band",
    "DistanceSpec",
    "EmotionSpec",
    "ServiceConfig",
    "SpeechSpec",
    "TouchSpec",
    "TurnSpec",
    "ZenohSpec",
    "default_actions",
    "default_vocabulary",
    "load_config",
    "parse_config",
]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
Probability = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


class _Spec(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Strict: a misspelt key is reported, never silently ignored."""


class ZenohSpec(_Spec):
    config: str = ""
    mode: Literal["peer", "client", "router"] | None = None
    listen: list[str] | None = None
    connect: list[str] | None = None


class TurnSpec(_Spec):
    window: Positive = 0.5
    command_timeout: Positive = 15.0
    #: Hold dialogue observations while the robot is still carrying out a command.
    hold_while_busy: bool = True
    #: Observations waiting to enter the event loop; beyond it the oldest are dropped.
    queue_size: Annotated[int, msgspec.Meta(ge=1)] = 4096
    #: How many recent observation keys per modality are remembered to drop duplicates.
    duplicate_memory: Annotated[int, msgspec.Meta(ge=1)] = 256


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


def default_vocabulary() -> dict[str, str]:
    """Phrases the speech recogniser listens for, and the intent each one means."""
    return {
        "hello": "greet", "hi": "greet", "good morning": "greet", "good afternoon": "greet", "nice to meet you": "greet",
        "thank you": "happy", "thanks": "happy", "i am happy": "happy", "great": "happy", "i love you": "happy",
        "i am sad": "sad", "i feel sad": "sad", "sad": "sad", "i am tired": "sad",
        "let's play": "fun", "play": "fun", "funny": "fun", "dance": "fun", "that's fun": "fun",
        "i am angry": "unhappy", "go away": "unhappy", "stop": "unhappy", "i don't like it": "unhappy",
    }


class SpeechSpec(_Spec):
    modality: str = "speech"
    kind: Literal["state", "event"] = "event"
    max_age: NonNegative = 0.0
    min_confidence: Probability = 0.2
    vocabulary: dict[str, str] = msgspec.field(default_factory=default_vocabulary)


class EmotionSpec(_Spec):
    modality: str = "emotion"
    kind: Literal["state", "event"] = "state"
    #: Seconds an expression reading stays current for later turns. Pepper refreshes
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


class ActionSpec(_Spec):
    say: str = ""
    animation: str | None = None
    posture: str | None = None
    #: False: the action is a decision to do nothing, and no command is sent.
    send: bool = True


def default_actions() -> dict[str, ActionSpec]:
    # The paper's lines (Table 1).
    return {
        "None": ActionSpec(send=False),
        "Call": ActionSpec(say="Come on, here!", animation="animations/Stand/Gestures/ComeOn_1"),
        "Speak to": ActionSpec(say="Let's talk with me.", animation="animations/Stand/Gestures/Explain_1"),
        "End": ActionSpec(say="Goodbye.", animation="animations/Stand/Gestures/BowShort_1", posture="Stand"),
        "Greet": ActionSpec(say="Hello.", animation="animations/Stand/Gestures/Hey_1"),
        "Cheer": ActionSpec(say="You look so sad! I will encourage you!", animation="animations/Stand/Waiting/FunnyDancer_1"),
        "Enjoy": ActionSpec(say="That is fun! Let's enjoy it together.", animation="animations/Stand/Emotions/Positive/Laugh_1"),
        "Shy": ActionSpec(say="I am shy", animation="animations/Stand/Emotions/Positive/Shy_1"),
        "Get down": ActionSpec(say="I am sorry. I will calm down.", animation="animations/Stand/Emotions/Negative/Sad_1"),
    }


class LogSpec(_Spec):
    format: Literal["auto", "console", "json"] = "auto"
    level: Literal["debug", "info", "warning", "error"] = "info"


class ServiceConfig(_Spec):
    robots: list[str] = msgspec.field(default_factory=lambda: ["*"])
    model: str = "paper"
    policy: str = ""
    zenoh: ZenohSpec = msgspec.field(default_factory=ZenohSpec)
    turns: TurnSpec = msgspec.field(default_factory=TurnSpec)
    observations: ObservationSpec = msgspec.field(default_factory=ObservationSpec)
    actions: dict[str, ActionSpec] = msgspec.field(default_factory=default_actions)
    log: LogSpec = msgspec.field(default_factory=LogSpec)
    source: str = "<defaults>"

    def action(self, name: str) -> ActionSpec:
        """What to do for an action; an action not configured is sent with no line."""
        return self.actions.get(name, ActionSpec())


def parse_config(text: str | bytes, source: str) -> ServiceConfig:
    config = decode_toml(text, ServiceConfig, source, ConfigError)
    defaults = default_actions()
    # Actions named in the file replace the default of that action only.
    config.actions = {**defaults, **config.actions}
    config.source = source
    bands = config.observations.distance.bands
    if not bands or bands[-1].below is not None or any(b.below is None for b in bands[:-1]):
        raise ConfigError(f"{source}: observations.distance.bands: every band but the last needs 'below'; the last has none")
    limits = [b.below for b in bands[:-1] if b.below is not None]
    if limits != sorted(limits) or len(set(limits)) != len(limits):
        raise ConfigError(f"{source}: observations.distance.bands: 'below' must increase, got {limits}")
    for robot in config.robots:
        if robot != "*" and (not robot or any(c in robot for c in "/*$?#")):
            raise ConfigError(f"{source}: robots: {robot!r} is not a robot id (no '/', '*', '$', '?', '#')")
    return config


def load_config(path: str | os.PathLike[str] | None) -> ServiceConfig:
    """The configuration in ``path``, or the defaults when it is None."""
    if path is None:
        return ServiceConfig()
    return parse_config(read_file(path, "configuration", ConfigError), str(path))
