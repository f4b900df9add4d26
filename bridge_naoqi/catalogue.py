"""The bridge's side of the catalogue: what it takes from the service, and what it refuses.

The dialogue service is the single source of the vocabulary and of the
actions (``pepper_pomdp.schemas.catalogue``); the bridge fetches the service's
``Catalogue`` and uses it, within its own allow-lists of animations and
postures: the robot's defence against whoever can reach the bus. An action
whose animation or posture they do not allow (or whose line is longer than
``max_say``) is refused: reported once by
name (a log line, and ``refused`` on ``pepper/{robot}/state/bridge``), and
commands for it are rejected. Until a catalogue comes, the shipped defaults
are used, so that a bridge works as before with a service that serves none.

No I/O here: ``Catalogues.adopt`` takes a catalogue and says what is in use.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Iterable
from dataclasses import dataclass, field

import structlog

from pepper_pomdp.schemas.catalogue import (
    ActionSpec,
    Catalogue,
    catalogue_version,
    default_actions,
    default_vocabulary,
    make_catalogue,
)

__all__ = ["Catalogues", "InUse", "animation_allowed", "default_catalogue", "refusal", "verified"]

log = structlog.get_logger("pepper_pomdp.bridge")

#: At most this many refused actions are named in a health message.
MAX_REPORTED = 32


def default_catalogue() -> Catalogue:
    """The shipped defaults as a catalogue: what a bridge uses until its service gives one."""
    vocabulary = default_vocabulary()
    return make_catalogue(vocabulary, dict.fromkeys(vocabulary.values()), default_actions())


def animation_allowed(animation: str, patterns: Iterable[str]) -> bool:
    """Whether one of ``patterns`` (exact paths, or with ``*``, which also matches ``/``)
    allows ``animation``; a path that climbs out of its folder (``..``) never is."""
    if ".." in animation.split("/"):
        return False
    return any(fnmatch.fnmatchcase(animation, pattern) for pattern in patterns)


def refusal(
    name: str, spec: ActionSpec, postures: frozenset[str], animations: Iterable[str], max_say: int | None = None
) -> str:
    """Why the allow-lists refuse action ``name`` as ``spec`` has it, or "" if they do not."""
    if max_say is not None and len(spec.say) > max_say:
        return f"its line is {len(spec.say)} characters, more than max_say ({max_say})"
    if spec.posture is not None and spec.posture not in postures:
        return f"posture {spec.posture[:64]!r} is not in this robot's postures"
    if spec.animation is not None and not animation_allowed(spec.animation, animations):
        return f"animation {spec.animation[:120]!r} is not in this robot's animations"
    return ""


@dataclass(frozen=True)
class InUse:
    """The catalogue a bridge works with, as its allow-lists leave it."""

    version: str  # the service's catalogue version; "" for the shipped defaults
    actions: dict[str, ActionSpec]  # the actions a command may name
    refused: dict[str, str]  # action → why the allow-lists refuse it
    vocabulary: list[str]  # the phrases given to the recogniser
    intents: list[str]  # what the service's model tells apart
    missing: list[str] = field(default_factory=list)  # intents no phrase means

    @property
    def source(self) -> str:
        return "service" if self.version else "shipped defaults"


class Catalogues:
    """What a bridge uses of each catalogue it gets; each refusal is logged once."""

    def __init__(
        self, postures: Iterable[str], animations: Iterable[str], robot: str, max_say: int | None = None
    ) -> None:
        self.postures = frozenset(postures)
        self.animations = tuple(animations)
        self.max_say = max_say
        self.log = log.bind(robot=robot)
        self._reported: set[tuple[str, str]] = set()

    def adopt(self, catalogue: Catalogue | None) -> InUse:
        """What is in use with ``catalogue`` (None: the shipped defaults)."""
        source = catalogue if catalogue is not None else default_catalogue()
        actions: dict[str, ActionSpec] = {}
        refused: dict[str, str] = {}
        for name, spec in source.actions.items():
            if not spec.send:
                continue
            why = refusal(name, spec, self.postures, self.animations, self.max_say)
            if why:
                refused[name] = why
            else:
                actions[name] = spec
        for name, why in refused.items():
            if (name, why) not in self._reported:
                self._reported.add((name, why))
                self.log.warning(
                    "catalogue action refused by this robot's allow-lists: commands for it will be rejected",
                    action=name[:64],
                    why=why,
                    catalogue=source.version if catalogue is not None else "shipped defaults",
                )
        vocabulary = list(source.vocabulary)
        meant = set(source.vocabulary.values())
        missing = [intent for intent in source.intents if intent not in meant]
        return InUse(
            version=source.version if catalogue is not None else "",
            actions=actions,
            refused=refused,
            vocabulary=vocabulary,
            intents=list(source.intents),
            missing=missing,
        )


def verified(catalogue: Catalogue) -> str:
    """ "" if the catalogue's version is the hash of its content; what is wrong otherwise."""
    expected = catalogue_version(catalogue.vocabulary, catalogue.intents, catalogue.actions)
    if catalogue.version != expected:
        return f"its version {catalogue.version[:64]!r} is not the hash of its content ({expected})"
    return ""
