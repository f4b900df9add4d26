"""What the fleet asks its caller to do: publish, hold a token, expect keys, release them."""

from __future__ import annotations

import msgspec

from pepper_pomdp.dialogue.robot import Publish

__all__ = ["Action", "Expect", "Hold", "Publish", "Release"]


class Hold(msgspec.Struct, frozen=True):
    """Declare a liveliness token on ``key`` and hold it until released."""

    key: str


class Expect(msgspec.Struct, frozen=True):
    """Samples will arrive on these concrete keys (through a wildcard subscription)."""

    keys: tuple[str, ...]


class Release(msgspec.Struct, frozen=True):
    """Undeclare whatever is held on these keys: publishers, tokens, expected keys."""

    keys: tuple[str, ...]


#: What the fleet asks its caller to do.
Action = Publish | Hold | Expect | Release
