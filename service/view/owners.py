"""Who serves each robot the view shows (its owner), and how many robots each service serves.

Who serves a robot (its *owner*, shown on its tile and in its detail) comes
from the services' sharing tokens (``pepper/@service/{id}/shared``) through
``schemas.ownership.owner``, the rule the services split the robots by and the
bridges obey: known before a robot's first command, and changed the moment a
service comes or goes, where a command's ``service`` field would name the
previous one until the next command. When the view sees no sharing token (a
single service, or a router whose rules keep the tokens from the view), the
owner is the ``service`` of the robot's last command, when it has one. The
detail also shows that last sender, so that a command from a service other
than the owner (during a hand-over, or across a split bus) is seen.

Bounds: at most ``MAX_SERVICES`` services sharing the robots, by ids of at
most ``MAX_SERVICE_ID`` characters (``services_refused`` counts the rest), and
one sender per robot (its last command's ``service``, cut to
``MAX_SERVICE_ID``): a flood of forged ids grows the view no further than
its robots do, and the list of services a page is sent is at most
``MAX_SERVICES`` long.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Protocol

from pepper_pomdp.schemas import keys
from pepper_pomdp.schemas.ownership import owner as rendezvous_owner

__all__ = ["MAX_SERVICES", "MAX_SERVICE_ID", "SHORT_ID", "Owned", "Owners", "short_id"]

#: Services sharing the robots the view follows at once, and the longest id it takes for one
#: (a zenoh id is 32 hexadecimal digits at most).
MAX_SERVICES = 64
MAX_SERVICE_ID = 64
#: Characters of a service's id shown (its short form).
SHORT_ID = 8

Found = tuple[str | None, str | None]


def short_id(service: str | None) -> str | None:
    """A service's zenoh id in short form: its first ``SHORT_ID`` characters."""
    return None if service is None else service[:SHORT_ID]


class Owned(Protocol):
    """What ``Owners`` reads of a robot (``fleet.RobotView``), and where it keeps its answer."""

    robot: str
    service: bool | None
    commanded_by: str | None
    owner_cache: tuple[tuple[int, bool | None, str | None], Found] | None


class Owners:
    """The services sharing the robots, and who serves each robot by them (no I/O here).

    ``counters`` is the fleet's: ``unexpected_keys`` and ``services_refused`` are counted in it.
    """

    def __init__(self, counters: dict[str, int]) -> None:
        self.counters = counters
        counters.setdefault("services_refused", 0)
        #: The services holding a sharing token (``pepper/@service/{id}/shared``), at most ``MAX_SERVICES``.
        self.sharing: set[str] = set()
        self.sharing_version = 0
        #: Changes whenever who serves a robot may have: the sharing services, a robot seen or its
        #: service token, or its last command's sender (the fleet counts the last three).
        self.version = 0
        self._services: tuple[int, list[dict[str, Any]]] | None = None

    def on_member(self, key: str, alive: bool) -> bool:
        """A service's sharing token came or went; whether the services sharing the robots changed."""
        member = keys.service_member_id(key)
        if member is None:
            self.counters["unexpected_keys"] += 1
            return False
        if (member in self.sharing) == alive:
            return False
        if alive and (len(member) > MAX_SERVICE_ID or len(self.sharing) >= MAX_SERVICES):
            self.counters["services_refused"] += 1
            return False
        if alive:
            self.sharing.add(member)
        else:
            self.sharing.discard(member)
        self.sharing_version += 1
        self.version += 1
        return True

    def owner(self, robot: Owned) -> Found:
        """(owner, where it comes from): ``"shared"`` when worked out from the sharing tokens (as
        the bridges do), ``"command"`` when it is the sender of the robot's last command;
        (None, None) when no service is known to serve it. Worked out once per change."""
        inputs = (self.sharing_version, robot.service, robot.commanded_by)
        cached = robot.owner_cache
        if cached is not None and cached[0] == inputs:
            return cached[1]
        found: Found = (None, None)
        # Served: its service token is up, or (not seen either way) a command was sent to it. A robot
        # whose token went is served by nobody, and one seen only by its bridge's report may be
        # waiting for room: the rule would give it an owner that does not serve it.
        served = robot.service is True or (robot.service is None and robot.commanded_by is not None)
        if served and self.sharing:
            found = (rendezvous_owner(robot.robot, self.sharing), "shared")
        elif served and robot.commanded_by is not None:
            found = (robot.commanded_by, "command")
        robot.owner_cache = (inputs, found)
        return found

    def services(self, robots: Iterable[Owned]) -> list[dict[str, Any]]:
        """Every service known to serve robots, with how many of ``robots`` each serves, most first:
        the sharing services (with none too) and the senders of the robots' last commands.
        Worked out once per change of who serves what; at most ``MAX_SERVICES`` of them."""
        cached = self._services
        if cached is not None and cached[0] == self.version:
            return cached[1]
        counts = dict.fromkeys(self.sharing, 0)
        for robot in robots:
            found = self.owner(robot)[0]
            if found is not None:
                counts[found] = counts.get(found, 0) + 1
        ranked = sorted(counts.items(), key=lambda item: (-item[1], item[0]))[:MAX_SERVICES]
        listed = [
            {"service": service, "short": short_id(service), "robots": count, "shared": service in self.sharing}
            for service, count in ranked
        ]
        self._services = (self.version, listed)
        return listed
