"""Who serves each robot the view shows (its owner), and how many robots each service serves.

Who serves a robot (its *owner*, shown on its tile and in its detail) follows
the rule the services split the robots by and the bridges obey,
``schemas.ownership.Owners``, fed as a bridge feeds it: the services' sharing
and leaving tokens (``pepper/@service/{id}/shared``, ``…/leaving``), the
hand-overs (``Handover`` on ``pepper/{robot}/state/owner``), and the
``service`` of each command a bridge would obey (it serves that robot). A robot
changing hands is shown with the service still finishing its turn until that
one hands it over (or ``HANDOVER_WAIT`` seconds have passed), then with the
next one. When the view sees no sharing token (a single service, or a router
whose rules keep the tokens from the view), the owner is the ``service`` of
the robot's last command, when it has one. The detail also shows that last
sender, so that a command from a service other than the owner (across a split
bus, say) is seen.

The rule has time in it: a hand-over nobody finished ends ``HANDOVER_WAIT``
seconds after the change, with no message on the bus. ``tick`` tells the
view's robots when that moment has passed, so that their owners are worked
out again.

Bounds: at most ``MAX_SERVICES`` services sharing the robots and as many
leaving, by ids of at most ``MAX_SERVICE_ID`` characters (``services_refused``
counts the rest); one sender per robot (its last command's ``service``, cut to
``MAX_SERVICE_ID``), and the rule remembers one current service per robot, at
most ``schemas.ownership.OWNERS_REMEMBERED``: a flood of forged ids grows the
view no further than its robots do, and the list of services a page is sent
is at most ``MAX_SERVICES`` long.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Protocol

from pepper_pomdp.schemas import Handover, keys, ownership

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
    Times are the fleet's (``now`` of the messages folded in).
    """

    def __init__(self, counters: dict[str, int]) -> None:
        self.counters = counters
        counters.setdefault("services_refused", 0)
        #: The rule itself, fed as a bridge feeds it: a service's token found on starting is no change of
        #: hands; once asked which tokens are alive (``found``), a change keeps a robot with its service.
        self.rule = ownership.Owners(assume_before=False, left_grace=0.0)
        #: The services holding a sharing token (``pepper/@service/{id}/shared``), at most ``MAX_SERVICES``.
        self.sharing: set[str] = set()
        #: The services holding a leaving token (``…/leaving``): stopping, they take no robot.
        self.leaving: set[str] = set()
        #: Changes whenever who serves a robot may have: the sharing services, a robot seen or its
        #: service token, its last command's sender, a hand-over, or the end of a hand-over's wait.
        self.version = 0
        #: The latest time the view was told (what the rule's answers are worked out for).
        self.now = float("-inf")
        self._waited: float | None = None  # the end of the last hand-over's wait told by ``tick``
        self._services: tuple[int, list[dict[str, Any]]] | None = None

    def on_member(self, key: str, alive: bool, now: float) -> bool:
        """A service's sharing or leaving token came or went; whether who serves the robots may have changed."""
        token = self._token(key)
        if token is None:
            return False
        service, kind, held = token
        self.now = max(self.now, now)
        if (service in held) == alive:
            return False
        if alive and not self._room_for(service, held):
            return False
        if alive:
            held.add(service)
            self.rule.token(service, kind, True, now)
        elif kind == "shared":  # gone, and its leaving token with it (the rule forgets both)
            self.sharing.discard(service)
            self.leaving.discard(service)
            self.rule.token(service, "shared", False, now)
        else:
            self.leaving.discard(service)
            if service not in self.sharing:
                # A leaving token with no sharing token: forgotten by the rule too (it took no robot).
                self.rule.token(service, "shared", False, now)
            # One that still shares stays leaving (its session closing token by token), as the rule has it.
        self.version += 1
        return True

    def found(self, found_keys: Iterable[str]) -> None:
        """The sharing and leaving tokens alive as the view starts (a liveliness query, as a bridge
        asks): the services as they stand, not a change of hands, within the same bounds as ``on_member``."""
        for key in found_keys:
            token = self._token(key)
            if token is None:
                continue
            service, _kind, held = token
            if service not in held and self._room_for(service, held):
                held.add(service)
        self.rule.found(self.sharing, self.leaving)
        self.version += 1

    def _token(self, key: str) -> tuple[str, str, set[str]] | None:
        """(service, "shared" or "leaving", the set of such services) for a token's key; None, counted
        as unexpected, for any other key."""
        token = keys.service_token(key)
        if token is None:
            self.counters["unexpected_keys"] += 1
            return None
        service, kind = token
        return service, kind, self.sharing if kind == "shared" else self.leaving

    def _room_for(self, service: str, held: set[str]) -> bool:
        """Whether ``service`` may be taken into ``held`` (an id not too long, a set not full); a refusal is counted."""
        if len(service) > MAX_SERVICE_ID or len(held) >= MAX_SERVICES:
            self.counters["services_refused"] += 1
            return False
        return True

    def on_handover(self, robot: str, handover: Handover, now: float) -> None:
        """``handover.previous`` handed ``robot`` to ``handover.service``: the new one has it from now on."""
        self.now = max(self.now, now)
        self.rule.handed_over(robot, handover.previous[:MAX_SERVICE_ID], handover.service[:MAX_SERVICE_ID], now)
        self.version += 1

    def on_command(self, robot: str, service: str, now: float) -> None:
        """A command for ``robot`` from ``service``: if it is one its bridge obeys, that service serves it.

        So is one that came before any sharing token (zenoh hands each key expression to a thread
        of its own: a service's first commands may overtake its token)."""
        self.now = max(self.now, now)
        if self.rule.owner(robot, now) in (service, None):
            self.rule.serving(robot, service)

    def tick(self, now: float) -> bool:
        """Time passes; True when a hand-over's wait ended since the last tick (any owner may be another)."""
        self.now = max(self.now, now)
        deadline = self.rule.deadline()
        if deadline is None or deadline > self.now or deadline == self._waited:
            return False
        self._waited = deadline
        self.version += 1
        return True

    def handing_over(self, robot: Owned) -> str | None:
        """The service ``robot`` goes to once the service still finishing its turn hands it over; else None."""
        found, source = self.owner(robot)
        if source != "shared":
            return None
        following = self.rule.next_owner(robot.robot)
        return following if following != found else None

    def owner(self, robot: Owned) -> Found:
        """(owner, where it comes from): ``"shared"`` when worked out from the sharing tokens (as
        the bridges do), ``"command"`` when it is the sender of the robot's last command;
        (None, None) when no service is known to serve it. Worked out once per change."""
        inputs = (self.version, robot.service, robot.commanded_by)
        cached = robot.owner_cache
        if cached is not None and cached[0] == inputs:
            return cached[1]
        found: Found = (None, None)
        # Served: its service token is up, or (not seen either way) a command was sent to it. A robot
        # whose token went is served by nobody, and one seen only by its bridge's report may be
        # waiting for room: the rule would give it an owner that does not serve it.
        served = robot.service is True or (robot.service is None and robot.commanded_by is not None)
        if served and self.sharing:
            serving = self.rule.owner(robot.robot, self.now)
            if serving is not None:
                found = (serving, "shared")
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
            {
                "service": service,
                "short": short_id(service),
                "robots": count,
                "shared": service in self.sharing,
                "leaving": service in self.leaving,
            }
            for service, count in ranked
        ]
        self._services = (self.version, listed)
        return listed
