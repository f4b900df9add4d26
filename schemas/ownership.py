"""Who serves a robot when several services share the robots: rendezvous hashing.

A rule of the bus, like its keys: the services apply it to split the robots and
the bridges to obey only the service that serves theirs, so it lives with them.

Every instance and every bridge computes the same answer from the same two
things, the robot id and the ids of the live instances, with no coordinator:
each instance gets a weight per robot (a hash of both ids) and the heaviest
serves it (highest random weight, Thaler and Ravishankar 1998). The split is
even in expectation, and when an instance joins or leaves only the robots it
takes or held change hands; every other robot stays where it is.

``Owners`` adds time: a robot that changes hands between two live services
stays with the one serving it until that one hands it over at a turn
boundary (``Handover``), or for ``HANDOVER_WAIT`` seconds at most (a service
that hangs, or is cut off, hands nothing over). Services and bridges follow it
alike, so a bridge obeys the service that still finishes a turn, not the one
that will serve the next.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Iterable

__all__ = ["ALONE_GRACE", "HANDOVER_WAIT", "HAND_OVER_BY", "LEFT_GRACE", "Owners", "owner", "weight"]

#: Seconds a robot stays with the live service that served it after it changed hands, at most.
HANDOVER_WAIT = 3.0
#: Seconds after a change by which a service hands over what it no longer gets, turn finished or not:
#: before anyone stops waiting for it (``HANDOVER_WAIT``), so that two never serve one robot.
HAND_OVER_BY = 2.0
#: Seconds a robot stays with a service that left cleanly, after its session closed: its
#: hand-overs were sent before, but need not arrive before its tokens are seen to go.
LEFT_GRACE = 0.25
#: Seconds after the last of the services a newcomer joined beside is gone before it takes the robots
#: it was told nothing of: time enough for the token of another newcomer, started with it, to arrive.
ALONE_GRACE = 0.2
#: Robots whose current service is remembered, at most (the least recently told forgotten).
OWNERS_REMEMBERED = 4096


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


class Owners:
    """Who serves each robot now, hand-overs included: one rule for services and bridges.

    ``token`` feeds it the liveliness of the services' ``shared`` and ``leaving``
    tokens (``schemas.keys.service_token``): the services that share and are not
    leaving are the *members*, and rendezvous hashing over them gives each
    robot's next owner. A robot's current owner is the service last known to
    serve it (``serving``, ``handed_over``), else (``assume_before``) the owner
    before the last change of members. While that one is alive and ``wait``
    seconds have not passed since the change, it keeps the robot; then, or once
    it hands the robot over, or when it is gone, the next owner has it. One that
    was leaving when it went keeps it ``LEFT_GRACE`` seconds more: its
    ``Handover`` is on the way.

    A service sets ``me`` to its own id: it knows which robots it serves, so a
    guess never makes it the one that served a robot it does not (it was the
    owner before the last change only on paper: the one before it, still
    finishing a turn, never handed that robot over to it).

    A bridge starts with ``assume_before=False``: the tokens it finds on
    starting come one by one, and are no change of hands. Once it has asked
    which tokens are alive (``found``), ``assume_before`` is set, so that on a
    later change a robot whose service it has not heard from yet (no command
    obeyed since it started) stays with the one that served it before, as the
    services have it. It also passes ``left_grace=0``: the next owner commands
    only once it has the hand-over, or its own grace is over.
    """

    def __init__(
        self, wait: float = HANDOVER_WAIT, *, assume_before: bool = True, left_grace: float = LEFT_GRACE
    ) -> None:
        self.wait = wait
        self.assume_before = assume_before
        self.left_grace = left_grace
        self.me: str | None = None
        self._shared: set[str] = set()
        self._leaving: set[str] = set()
        self.members: frozenset[str] = frozenset()
        self._before: frozenset[str] = frozenset()
        self.changed_at = float("-inf")
        self._current: OrderedDict[str, str] = OrderedDict()
        self._left: dict[str, float] = {}  # services gone after their leaving token → when
        self._named: dict[str, float] = {}  # services handed a robot before their token came → when
        #: Services whose sharing token went, the latest ``OWNERS_REMEMBERED``: a hand-over to one of
        #: them is void until its token comes again (a zenoh id is a session's, unless configured).
        self._gone: OrderedDict[str, None] = OrderedDict()
        self._unknown_until = float("-inf")
        #: The others this one joined beside (None: not known), and since when none of them shares.
        self._joined_beside: frozenset[str] | None = frozenset()
        self._alone_since = float("inf")
        #: Rendezvous over the members, by robot: asked for every sample a sharing service
        #: receives, its own robots' and the others' (cleared when the members change).
        self._next: dict[str, str | None] = {}

    def token(self, service: str, kind: str, alive: bool, now: float) -> bool:
        """A ``shared`` or ``leaving`` token of ``service`` came or went; True when the members changed."""
        adopted = False
        if kind == "shared":
            self._named.pop(service, None)
            if alive:
                self._shared.add(service)
                self._gone.pop(service, None)
                if service != self.me:
                    self._alone_since = float("inf")  # another shares after all
            else:  # gone: a service that left never comes back under the same id
                self._shared.discard(service)
                self._gone[service] = None
                if len(self._gone) > OWNERS_REMEMBERED:
                    self._gone.popitem(last=False)
                if self._joined_beside and not self._shared - {self.me}:
                    self._alone_since = min(self._alone_since, now)
                # Its robots are the others' now: unless a hand-over of theirs is still on its way
                # (it left, and its grace is not over), they are adopted by their next owner.
                adopted = service not in self._leaving or self.left_grace <= 0
                if service in self._leaving:
                    self._leaving.discard(service)
                    self.forget_left(now)
                    if self.left_grace > 0:
                        self._left[service] = now
        elif alive:
            self._leaving.add(service)
        # A leaving token that goes while its sharing token stays is a session closing token by token.
        members = frozenset(self._shared - self._leaving)
        if adopted:
            self._adopted(service, members)
        if members == self.members:
            return False
        self._before, self.members, self.changed_at = self.members, members, now
        self._next = {}
        return True

    def _adopted(self, gone: str, members: frozenset[str]) -> None:
        """The robots ``gone`` served are served by the members that adopt them, from now on: so that
        when another service joins before they have acted, they stay with their adopter until it hands
        them over, not with a service that no longer exists (and so at once with the newcomer)."""
        current = self._current
        for robot in [r for r, s in current.items() if s == gone]:
            adopter = owner(robot, members)
            if adopter is None:
                del current[robot]
            else:
                current[robot] = adopter

    def found(self, shared: Iterable[str], leaving: Iterable[str] = ()) -> None:
        """The tokens alive when this one started (asked with a liveliness query): the members as
        they stand, not a change of hands. Their tokens arriving one by one afterwards change nothing,
        and from now on a robot whose service is not known is taken to be with the one before a change."""
        self.assume_before = True
        self._shared.update(shared)
        self._leaving.update(leaving)
        self.members = self._before = frozenset(self._shared - self._leaving)
        self._next = {}

    def joining(self, now: float, beside: Iterable[str] | None = ()) -> None:
        """This one starts beside others (``beside``; None: there may be some, not known which): until
        ``wait`` seconds have passed, a robot it has not been told about is another's, still (the tokens
        it sees arrive one by one, and say nothing of who served what before). When every one of
        ``beside`` is gone and no other shares, ``ALONE_GRACE`` seconds later nobody can be serving
        it: it is this one's then."""
        self._unknown_until = now + self.wait
        self._joined_beside = None if beside is None else frozenset(beside) - {self.me}
        self._alone_since = float("inf")

    def next_owner(self, robot: str) -> str | None:
        """The member rendezvous hashing gives ``robot``: its owner once any hand-over is done."""
        cache = self._next
        found = cache.get(robot, "")
        if found == "":
            if len(cache) >= OWNERS_REMEMBERED:
                cache.clear()  # a flood of ids: computed afresh, never grown without bound
            found = cache[robot] = owner(robot, self.members)
        return found

    def owner(self, robot: str, now: float) -> str | None:
        """The service that serves ``robot`` at ``now``."""
        after = self.next_owner(robot)
        if not (self._left or self._named) and now >= self.changed_at + self.wait and now >= self._unknown_until:
            return after  # no hand-over under way: asked for every sample of the others' robots
        current = self._current.get(robot)
        if current is None and now < self._unknown_until and now < self._alone_since + ALONE_GRACE:
            return None  # served by one of the others, not known which
        if current is None and self.assume_before:
            current = self._guess(robot)
        if current is None or current == after:
            return after
        if current in self._shared and now < self.changed_at + self.wait:
            return current  # still finishing its turn
        if current in self._left and now < self._left[current] + self.left_grace:
            return current  # gone, its hand-over still on the way
        if current in self._named and now < self._named[current] + self.wait:
            return current  # handed the robot, its token still on the way
        return after

    def handing_over(self, robot: str, now: float) -> bool:
        """Whether ``robot`` is between two services: still with one, already given to the other."""
        return self.owner(robot, now) != self.next_owner(robot)

    def serving(self, robot: str, service: str) -> None:
        """``service`` serves ``robot`` (it said so, or it is this one)."""
        current = self._current
        current.pop(robot, None)
        current[robot] = service
        if len(current) > OWNERS_REMEMBERED:
            current.popitem(last=False)

    def handed_over(self, robot: str, previous: str, service: str, now: float | None = None) -> None:
        """``previous`` gave ``robot`` to ``service`` (a ``Handover``); from one that did not serve it, or to
        one whose sharing token went and has not come again (``previous`` saw it late), ignored.

        A hand-over and the sharing token of the service it names come by different ways: until
        that token comes (``wait`` seconds after ``now`` at most) the robot is that service's."""
        if service in self._gone:
            return
        current = self._current.get(robot)
        if current is None and self.assume_before:
            current = self._guess(robot)
        if current in (None, previous):
            self.serving(robot, service)
            if now is not None and service not in self._shared:
                self._named = {s: at for s, at in self._named.items() if at + self.wait > now}
                self._named[service] = now

    def forget_left(self, now: float) -> None:
        """Forget the services whose ``left_grace`` is over by ``now`` (``deadline`` no longer names it)."""
        if self._left:
            self._left = {s: at for s, at in self._left.items() if at + self.left_grace > now}

    def _guess(self, robot: str) -> str | None:
        """Who served ``robot`` when nobody said: its owner before the last change, never ``me``."""
        before = self._before
        if self.me is not None and self.me in before:
            before = before - {self.me}
        return owner(robot, before)

    def deadline(self) -> float | None:
        """When the hand-overs of the last change (or of joining) are over, whatever was handed;
        sooner, when what a service that left kept is the next owner's."""
        latest = max(self.changed_at + self.wait, self._unknown_until)
        alone = self._alone_since + ALONE_GRACE
        if alone < latest and not self._shared - {self.me}:
            latest = alone  # joined beside others, all gone: nobody left to wait for
        if self._left:
            left = max(self._left.values()) + self.left_grace
            if left < latest:
                return left  # then, asked again: the last change's end
        return latest if latest > float("-inf") else None
