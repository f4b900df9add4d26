"""Sharing the robots with other services: who gets which, hand-overs at turn boundaries, snapshots kept.

The part of ``Fleet`` that only a service with ``[fleet] share = true`` uses,
without I/O like the rest. The services holding ``pepper/@service/{id}/shared``
split the robots by rendezvous hashing (``schemas.ownership.Owners``); a robot
that changes hands between two live services does so at a turn boundary:

- the one that served it (*leaving* it) goes on serving it until no turn is
  open, no act waits and no command is under way, then publishes a
  ``Handover`` (its last snapshot, the latest stamp of a reading it took) on
  ``pepper/{robot}/state/owner`` and lets go; ``HAND_OVER_BY`` seconds after
  the change it lets go whatever the turn;
- the one that gets it (*arriving*) holds the robot's service token at once
  (so its bridge never sees the robot unserved), keeps the robot's
  observations meanwhile (at most ``ARRIVING_KEPT``), and takes the robot when
  the ``Handover`` comes: from its snapshot, skipping the readings the other
  weighed, then the observations kept. When the other is gone, or
  ``HANDOVER_WAIT`` seconds passed, it takes the robot from the last snapshot
  it kept;
- every service keeps the last few observations of each robot it neither
  serves nor awaits (``OVERHEARD_KEPT``, for ``OVERHEARD_FOR`` seconds): a
  reading can reach it before it learns that the robot comes its way (the
  other one left, and its hand-over was quicker than its token), and reach
  the one letting the robot go only after it did, or not at all (it died).
  Taking the robot, it weighs those stamped after what the other weighed
  (the hand-over's ``taken_until``, else the last snapshot's: a sharing
  service publishes a turn's snapshot at its decision as well as at its
  commit, so that one taking over from a service that died knows what it
  decided).

A service that stops cleanly holds ``pepper/@service/{id}/leaving`` first
(``leave``): the others stop counting it, and it hands every robot over so.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Protocol

import msgspec
import structlog

from pepper_pomdp.dialogue.actions import Action, Hold, Publish, Release
from pepper_pomdp.dialogue.robot import RobotDialogue
from pepper_pomdp.errors import PepperPomdpError
from pepper_pomdp.schemas import BeliefSnapshot, Handover, decoder_for, encode, keys
from pepper_pomdp.schemas.ownership import HAND_OVER_BY, Owners

__all__ = ["ARRIVING_KEPT", "SNAPSHOTS_REMEMBERED", "Sharing"]

log = structlog.get_logger("pepper_pomdp.service")

#: Robots whose last belief snapshot is kept when shared, at most (the least recently updated go).
SNAPSHOTS_REMEMBERED = 4096
#: Observations of an arriving robot kept until it is taken, at most (the oldest go).
ARRIVING_KEPT = 32
#: Arriving robots whose observations are kept, at most (beyond, they are refused as not served).
ARRIVING_REMEMBERED = 4096
#: Observations kept of each robot neither served nor awaited, at most, and for how long (seconds).
OVERHEARD_KEPT = 8
OVERHEARD_FOR = 2.0
#: Robots whose observations are overheard so, at most (the first heard go first).
OVERHEARD_REMEMBERED = 4096
#: Seconds a robot's service token is still held after its hand-over: the next service holds its
#: own by then (its Handover and the token come by different ways), so the bridge never sees
#: the robot unserved and sends it to its idle posture.
TOKEN_LINGER = 1.0


class _Stamped(msgspec.Struct):
    """What tells two snapshots of one robot apart: the later one is newer."""

    stamp: float | None = None
    turn: int = 0


_STAMPED = msgspec.json.Decoder(_Stamped)


class _Item(Protocol):
    @property
    def kind(self) -> str: ...
    @property
    def payload(self) -> bytes: ...
    @property
    def size(self) -> int: ...


class Sharing:
    """Mixed into ``Fleet``: the robots it shares with other services (see the module)."""

    # What the fleet provides.
    robots: dict[str, RobotDialogue]
    listed: frozenset[str]
    share: bool
    clock: Callable[[], float]
    _say: Callable[..., object]

    if TYPE_CHECKING:

        def _serve(self, robot_id: str, now: float, out: list[Action]) -> RobotDialogue: ...
        def _forget(self, robot_id: str, out: list[Action], keep_token: bool = False) -> None: ...
        def _admit_bridged(self, now: float, out: list[Action]) -> None: ...
        def _note_deadline(self, robot_id: str) -> None: ...

    def _init_sharing(self) -> None:
        self.owners = Owners()
        self._service_id = ""
        self._snapshots: dict[str, bytes] = {}  # robot → its last BeliefSnapshot, oldest first
        #: robot → the snapshot the service serving it gave when this one joined (``keep_fetched``);
        #: used only while no snapshot of that robot came on the bus since.
        self._fetched: dict[str, bytes] = {}
        self._arriving: dict[str, list[tuple[str, _Item]]] = {}  # robot → (modality, observation) kept
        self._overheard: dict[str, list[tuple[float, str, _Item]]] = {}  # robot → (when, modality, observation)
        self._leaving = False
        self._handing: set[str] = set()  # robots served that another service now gets
        self._lingering: dict[str, float] = {}  # robots handed over → when their token is released
        #: Robots handed to another service, taken from a snapshot, and taken from a hand-over.
        self.handed_over = 0
        self.restored = 0
        self.taken_over = 0
        #: Snapshots the others gave when this service joined (``keep_fetched``).
        self.fetched = 0

    @property
    def members(self) -> frozenset[str]:
        """The ids of the services sharing the robots now (this one's included, unless it is leaving)."""
        return self.owners.members

    def owns(self, robot_id: str, now: float) -> bool:
        """Whether this service serves ``robot_id`` at ``now`` (always, unless shared)."""
        return not self.share or self.owners.owner(robot_id, now) == self._service_id

    def _join(self, service_id: str, members: Iterable[str] | None, now: float) -> None:
        """Start sharing beside ``members`` (None: nobody answered in time, there may be some): they
        served the robots before this one came, and hand over, each at a turn boundary, what it gets."""
        owners = self.owners
        owners.me = service_id
        others = sorted(set(members or ()) - {service_id})
        for member in others:
            owners.token(member, "shared", True, now)
        owners.token(service_id, "shared", True, now)
        if others or members is None:
            owners.joining(now, None if members is None else others)

    def leave(self, now: float) -> list[Action]:
        """Stop cleanly: count out of the sharing, and hand every robot over, each at a turn boundary."""
        out: list[Action] = []
        if not self.share or self._leaving:
            return out
        self._leaving = True
        out.append(Hold(keys.service_leaving(self._service_id)))
        self._on_member(self._service_id, "leaving", True, now, out)
        return out

    @property
    def gone(self) -> bool:
        """Left (``leave``) with every robot handed over."""
        return self._leaving and not self.robots

    def _sharing_deadline(self) -> float | None:
        """When what waits on the last change of members is due: hand-overs to make, robots to take."""
        changed = self.owners.changed_at
        if changed == float("-inf"):
            return None
        due = [changed + HAND_OVER_BY] if self._handing else []
        deadline = self.owners.deadline()
        if self._arriving and deadline is not None:
            due.append(deadline)
        if self._lingering:
            due.append(next(iter(self._lingering.values())))  # the first one is due first
        return min(due, default=None)

    def _sharing_tick(self, now: float, out: list[Action]) -> None:
        """Hand over, and take, what is due by ``now``."""
        changed = self.owners.changed_at
        self.owners.forget_left(now)
        for robot_id in list(self._handing):
            self._hand_over_if_ready(robot_id, now, out, force=now >= changed + HAND_OVER_BY)
        for robot_id in list(self._arriving):
            if self.owns(robot_id, now):
                self._take(robot_id, None, now, out)
        for robot_id, at in list(self._lingering.items()):
            if at <= now:
                del self._lingering[robot_id]
                if robot_id not in self.robots and robot_id not in self._arriving:
                    out.append(Release((keys.alive(robot_id, "service"),)))

    # -- inputs ------------------------------------------------------------------

    def _on_member(self, member: str, kind: str, alive: bool, now: float, out: list[Action]) -> None:
        """A service's sharing or leaving token came or went: hand over, and take, what changed hands."""
        if member == self._service_id and kind == "shared":
            return
        if not self.owners.token(member, kind, alive, now):
            return
        before = set(self.robots)
        self._handing = {r for r in self.robots if self.owners.next_owner(r) != self._service_id}
        for robot_id in list(self._handing):
            self._hand_over_if_ready(robot_id, now, out)
        for robot_id in list(self._arriving):
            if self.owners.next_owner(robot_id) != self._service_id:
                self._stop_arriving(robot_id, out)
        if not self._leaving:
            for robot_id in sorted(self.listed - self.robots.keys()):
                if self.owns(robot_id, now):
                    self._take(robot_id, None, now, out)
                elif self.owners.next_owner(robot_id) == self._service_id:
                    self._arrive(robot_id, out)
            self._admit_bridged(now, out)
        log.info(
            "services sharing the robots changed",
            service=member,
            token=kind,
            alive=alive,
            services=len(self.owners.members),
            handed_over=len(before - self.robots.keys()),
            handing_over=len(self._handing),
            taken=len(self.robots.keys() - before),
            arriving=len(self._arriving),
            served=len(self.robots),
        )

    def _arrive(self, robot_id: str, out: list[Action]) -> bool:
        """``robot_id`` is this service's once another hands it over: hold its token now; False if full."""
        if robot_id in self._arriving:
            return True
        if len(self._arriving) >= ARRIVING_REMEMBERED:
            return False
        self._arriving[robot_id] = []
        out.append(Hold(keys.alive(robot_id, "service")))  # no moment unserved for its bridge
        return True

    def _overhear(self, robot_id: str, modality: str, item: _Item, now: float) -> None:
        heard = self._overheard.get(robot_id)
        if heard is None:
            if self._leaving:
                return
            if len(self._overheard) >= OVERHEARD_REMEMBERED:
                del self._overheard[next(iter(self._overheard))]
            heard = self._overheard[robot_id] = []
        heard.append((now, modality, item))
        if len(heard) > OVERHEARD_KEPT:
            del heard[0]

    def _stop_arriving(self, robot_id: str, out: list[Action]) -> None:
        del self._arriving[robot_id]
        if robot_id not in self.robots:
            out.append(Release((keys.alive(robot_id, "service"),)))

    def _wait_for_handover(self, robot_id: str, modality: str, item: _Item, now: float, out: list[Action]) -> bool:
        """An observation of a robot another service still finishes a turn of: kept for the hand-over.

        False when the robot is not this service's to get: then it is only overheard."""
        if self._leaving or self.owners.next_owner(robot_id) != self._service_id:
            self._overhear(robot_id, modality, item, now)
            return False
        if not self._arrive(robot_id, out):
            return False
        kept = self._arriving[robot_id]
        kept.append((modality, item))
        if len(kept) > ARRIVING_KEPT:
            del kept[0]
        return True

    def _on_handover(self, robot_id: str, item: _Item, now: float, out: list[Action]) -> None:
        try:
            handover = decoder_for(Handover).decode(item.payload)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            log.warning("hand-over not readable: ignored", robot=robot_id, error=str(exc)[:200])
            return
        if handover.robot != robot_id or handover.previous == self._service_id:
            return  # its own, come back
        self.owners.handed_over(robot_id, handover.previous, handover.service, now)
        if handover.snapshot is not None and handover.snapshot.robot == robot_id:
            self._keep(robot_id, encode(handover.snapshot))
        if handover.service == self._service_id and robot_id not in self.robots and not self._leaving:
            self._take(robot_id, handover, now, out)

    def _keep_snapshot(self, robot_id: str, item: _Item) -> None:
        """The robot's latest belief snapshot, kept for the service that may take it over."""
        if item.size > len(item.payload):  # over the bus's payload cap: not kept whole
            return
        self._keep(robot_id, item.payload)

    def _keep(self, robot_id: str, payload: bytes) -> None:
        snapshots = self._snapshots
        snapshots.pop(robot_id, None)
        snapshots[robot_id] = payload
        if len(snapshots) > SNAPSHOTS_REMEMBERED:
            del snapshots[next(iter(snapshots))]
        if self._fetched:
            self._fetched.pop(robot_id, None)  # what the bus brings is newer

    def keep_fetched(self, replies: Iterable[tuple[str, bytes, str | None]]) -> int:
        """Joining: the last snapshots the other services give of the robots (replies to
        ``pepper/*/state/belief``: key, snapshot, and the id of the service that answered when it
        serves that robot, None when it only heard the snapshot on the bus), kept until that robot's
        next one comes on the bus. So a robot whose service dies before its next turn continues from
        its belief, not from b0, on the one taking it over, even when its service died before it
        could answer; and who answered for a robot serves it, so that when it dies within this one's
        joining wait, its robots are adopted at once rather than once the wait is over. A snapshot
        from the robot's service wins over heard ones, and of those the latest wins. Replies of
        robots this service serves, or with a key that names no robot, are left out; how many robots
        had a snapshot kept."""
        served: dict[str, bytes] = {}
        heard: dict[str, tuple[tuple[float, int], bytes]] = {}
        for key, payload, service in replies:
            try:
                robot_id = keys.parse(key).robot
            except ValueError:
                continue
            if robot_id in self.robots:
                continue
            if service is not None:
                if service != self._service_id:
                    self.owners.serving(robot_id, service)
                served[robot_id] = payload
                continue
            try:
                stamped = _STAMPED.decode(payload)
            except (msgspec.DecodeError, msgspec.ValidationError):
                continue  # refused when it is restored anyway
            order = (stamped.stamp or 0.0, stamped.turn)
            if robot_id not in heard or order > heard[robot_id][0]:
                heard[robot_id] = (order, payload)
        kept = 0
        for robot_id, payload in [*served.items(), *((r, p) for r, (_s, p) in heard.items() if r not in served)]:
            if robot_id in self._snapshots:
                continue
            self._fetched[robot_id] = payload
            kept += 1
            self.fetched += 1
            if len(self._fetched) > SNAPSHOTS_REMEMBERED:
                del self._fetched[next(iter(self._fetched))]
        return kept

    def heard_snapshots(self) -> list[tuple[str, bytes]]:
        """The last snapshot heard on the bus of each robot not served here: (robot, payload), what a
        joining service is also given, for a robot whose service died before it could answer."""
        return [(robot_id, payload) for robot_id, payload in self._snapshots.items() if robot_id not in self.robots]

    def served_snapshots(self) -> list[BeliefSnapshot]:
        """The last snapshot of each robot served that has had a turn: what a joining service asks for."""
        return [r.last_snapshot for r in self.robots.values() if r.last_snapshot is not None]

    # -- changing hands ----------------------------------------------------------

    def _hand_over_if_ready(self, robot_id: str, now: float, out: list[Action], force: bool = False) -> None:
        """Let a robot another service now gets go, at a turn boundary (or at once with ``force``)."""
        robot = self.robots[robot_id]
        if not (force or robot.at_turn_boundary()):
            return
        to = self.owners.next_owner(robot_id)
        if to is not None:
            handover = Handover(
                robot=robot_id,
                service=to,
                previous=self._service_id,
                turn=robot.controller.turn,
                snapshot=robot.last_snapshot,
                taken_until=robot.taken_until,
                stamp=self.clock(),
            )
            out.append(Publish(keys.handover(robot_id), encode(handover), urgent=True))
            self.owners.handed_over(robot_id, self._service_id, to)
            self.handed_over += 1
            self._say("robot handed over", robot=robot_id, to=to, turn=robot.controller.turn, forced=force)
            self._lingering.pop(robot_id, None)  # kept in the order they are due
            self._lingering[robot_id] = now + TOKEN_LINGER
            self._forget(robot_id, out, keep_token=True)
        else:
            self._say("robot let go: no other service shares the robots", robot=robot_id, turn=robot.controller.turn)
            self._forget(robot_id, out)

    def _take(self, robot_id: str, handover: Handover | None, now: float, out: list[Action]) -> None:
        """Serve a robot this service now gets: from the hand-over's snapshot, or the last one kept,
        then the observations kept meanwhile that the service before did not weigh."""
        kept = self._arriving.pop(robot_id, [])
        heard = self._overheard.pop(robot_id, [])
        if robot_id in self.robots:
            return
        robot = self._serve(robot_id, now, out)
        if handover is not None:
            robot.continue_after(handover.taken_until)
            self.taken_over += 1
        # Heard before this service knew the robot came its way (kept ones come after): those
        # stamped after what the other weighed (the hand-over's, or the snapshot's) are weighed.
        kept = [(modality, item) for at, modality, item in heard if at >= now - OVERHEARD_FOR] + kept
        if kept:
            out += robot.observe_batch(kept, now)  # type: ignore[arg-type]
            self._note_deadline(robot_id)

    def _restore(self, robot: RobotDialogue) -> None:
        """A robot taken over continues from its last snapshot, when one is kept and fits."""
        payload = self._snapshots.get(robot.robot) or self._fetched.pop(robot.robot, None)
        if payload is None:
            return
        try:
            snapshot = decoder_for(BeliefSnapshot).decode(payload)
            robot.controller.restore(snapshot)
        except (msgspec.DecodeError, msgspec.ValidationError, PepperPomdpError) as exc:
            log.warning("belief snapshot not usable: the dialogue starts from b0", robot=robot.robot, error=str(exc))
            return
        robot.last_snapshot = snapshot
        robot.continue_after(snapshot.taken_until)
        self.restored += 1
        self._say("dialogue continued from its last belief snapshot", robot=robot.robot, turn=snapshot.turn)
