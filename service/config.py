"""The service's configuration: one TOML file, a default for every setting.

``pepper-pomdp serve`` with no file runs on one machine: the shipped paper
model, any robot id, zenoh in peer mode listening on loopback only.
Example (every key optional)::

    robots = ["r1", "r2"]          # or ["*"] for any robot id
    model = "paper"                # or a model file (a relative path is read from this file's folder)
    policy = ""                    # a policy file, ditto; empty: Q-learning at start (seed 0), cached
                                   # by model hash in $XDG_CACHE_HOME/pepper-pomdp/policies

    [zenoh]
    config = ""                    # a zenoh JSON5 config file; flags override it
    mode = "peer"
    listen = ["tcp/127.0.0.1:7447"]
    connect = []

    [turns]
    window = 0.5                   # seconds a turn stays open for more evidence
    command_timeout = 15.0         # seconds without a result before a command is lost

    [limits]
    robots = 1000                  # robots served at once beyond those listed
    idle_expiry = 600.0            # seconds before an idle unlisted robot is forgotten

    [fleet]
    share = false                  # true: services with this configuration split the robots (docs/fleet.md)

    [observations.speech]
    vocabulary = { "howdy" = "greet", "hi" = "" }   # added to the defaults; "" takes one out
    replace_vocabulary = false     # true: this table is the whole vocabulary

    [actions.Greet]                # changes only the fields it names: Greet keeps its animation
    say = "Hi there."

    [actions.Wave]                 # an action of the model's that has no default
    say = "Bye!"
    animation = "animations/Stand/Gestures/Hey_3"   # "" removes a default's animation (or posture)

The vocabulary and the actions are what the service's bridges get from it
(``pepper/{robot}/cfg/catalogue``): change them here, and only here.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import msgspec

from pepper_pomdp.dialogue.settings import DialogueSettings, LimitSpec
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.files import Table, decode_toml, read_file
from pepper_pomdp.pomdp.io.model_file import PAPER_MODEL
from pepper_pomdp.runtime.logs import LogSpec
from pepper_pomdp.runtime.zenoh_config import ZenohSpec
from pepper_pomdp.schemas import keys
from pepper_pomdp.schemas.catalogue import default_actions, default_vocabulary

__all__ = ["FleetSpec", "ServiceConfig", "load_config", "parse_config"]


class FleetSpec(Table):
    """How this service stands with others on the same bus."""

    #: Share the robots with every service that shares them too: each serves the robots
    #: rendezvous hashing gives it, and takes over those of one that goes, from their
    #: last belief snapshot. Give them all the same configuration.
    share: bool = False


class ServiceConfig(DialogueSettings):
    """The dialogue's settings and what the running service needs besides."""

    robots: list[str] = msgspec.field(default_factory=lambda: ["*"])
    model: str = "paper"
    policy: str = ""
    zenoh: ZenohSpec = msgspec.field(default_factory=ZenohSpec)
    log: LogSpec = msgspec.field(default_factory=LogSpec)
    limits: LimitSpec = msgspec.field(default_factory=LimitSpec)
    fleet: FleetSpec = msgspec.field(default_factory=FleetSpec)


def _over_defaults(raw: dict[str, Any]) -> None:
    """The file's tables laid over the defaults, field by field, in place (before validation).

    ``[actions.Greet] say = "..."`` changes Greet's line and keeps its animation;
    a vocabulary table adds phrases to the default ones unless
    ``replace_vocabulary = true``. Anything not shaped as expected is left for
    the validation to name.
    """
    actions = raw.get("actions")
    if isinstance(actions, dict):
        merged: dict[str, Any] = {name: msgspec.to_builtins(spec) for name, spec in default_actions().items()}
        for name, table in actions.items():
            default = merged.get(name)
            merged[name] = {**default, **table} if isinstance(default, dict) and isinstance(table, dict) else table
        raw["actions"] = merged
    speech = raw.get("observations", {}).get("speech") if isinstance(raw.get("observations"), dict) else None
    if isinstance(speech, dict) and isinstance(speech.get("vocabulary"), dict):
        phrases = speech["vocabulary"]
        if speech.get("replace_vocabulary") is not True:
            phrases = {**default_vocabulary(), **phrases}
        speech["vocabulary"] = {phrase: intent for phrase, intent in phrases.items() if intent != ""}


def parse_config(text: str | bytes, source: str) -> ServiceConfig:
    raw = decode_toml(text, dict[str, Any], source, ConfigError)
    _over_defaults(raw)
    try:
        config = msgspec.convert(raw, ServiceConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    if "actions" not in raw:
        config.actions = default_actions()
    for spec in config.actions.values():  # "" takes out what the default had
        spec.animation = spec.animation or None
        spec.posture = spec.posture or None
    config.source = source
    bands = config.observations.distance.bands
    if not bands or bands[-1].below is not None or any(b.below is None for b in bands[:-1]):
        raise ConfigError(
            f"{source}: observations.distance.bands: every band but the last needs 'below'; the last has none"
        )
    limits = [b.below for b in bands[:-1] if b.below is not None]
    if limits != sorted(limits) or len(set(limits)) != len(limits):
        raise ConfigError(f"{source}: observations.distance.bands: 'below' must increase, got {limits}")
    if not config.robots:
        raise ConfigError(f'{source}: robots: empty; list the robot ids served, or ["*"] for any')
    for robot in config.robots:
        if robot != "*" and not keys.is_robot_id(robot):
            try:
                keys.check_robot_id(robot)
            except ValueError as exc:
                raise ConfigError(f'{source}: robots: {exc} (or "*" for any robot)') from None
    return config


def _beside(path: str, folder: Path) -> str:
    """``path`` as written in a file of ``folder``: a relative one is read from that folder."""
    return path if not path or Path(path).is_absolute() else str(folder / path)


def load_config(path: str | os.PathLike[str] | None) -> ServiceConfig:
    """The configuration in ``path``, or the defaults when it is None.

    The files it names (``model``, ``policy``, ``[zenoh] config``) are read
    relative to the configuration's folder when they are relative paths, so
    the service finds them whatever its working directory.
    """
    if path is None:
        return ServiceConfig()
    config = parse_config(read_file(path, "configuration", ConfigError), str(path))
    folder = Path(path).parent
    if config.model != PAPER_MODEL:
        config.model = _beside(config.model, folder)
    config.policy = _beside(config.policy, folder)
    config.zenoh.config = _beside(config.zenoh.config, folder)
    return config
