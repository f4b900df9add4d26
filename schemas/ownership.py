"""Who serves a robot when several services share the robots: rendezvous hashing.

A rule of the bus, like its keys: the services apply it to split the robots and
the bridges to obey only the service that serves theirs, so it lives with them.

Every instance and every bridge computes the same answer from the same two
things, the robot id and the ids of the live instances, with no coordinator:
each instance gets a weight per robot (a hash of both ids) and the heaviest
serves it (highest random weight, Thaler and Ravishankar 1998). The split is
even in expectation, and when an instance joins or leaves only the robots it
takes or held change hands; every other robot stays where it is.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

__all__ = ["owner", "weight"]


def weight(instance: str, robot: str) -> int:
    """The weight of ``instance`` for ``robot``: the same in every process and on every host."""
    digest = hashlib.blake2b(f"{instance}\x00{robot}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner(robot: str, instances: Iterable[str]) -> str | None:
    """The instance that serves ``robot`` among ``instances``; None when there is none.

    Ties (with 64-bit weights, in practice never) go to the greater instance id.
    """
    best: tuple[int, str] | None = None
    for instance in instances:
        candidate = (weight(instance, robot), instance)
        if best is None or candidate > best:
            best = candidate
    return None if best is None else best[1]
