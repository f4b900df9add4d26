"""What the view knows about every robot, folded from the bus's messages (no I/O here).

Each robot keeps a bounded log of events (turns, commands, results, liveliness
changes, health reports), numbered in arrival order, so that a page can ask
for "everything after event n" and never miss a turn however busy the view
is; and a summary (status colour, last turn, last action) for the fleet list.

A command's ``lost`` status is not on the bus: the view gives it, by the
service's rule, to a command with no final result within its ``timeout``.

Bounds (a hostile peer on the bus cannot grow the view):

- a message larger than ``max_payload`` bytes is refused unread and counted
  (``oversized``), the robot it names not even created;
- an event is kept as the JSON a page is sent (encoded once, when it is
  added), so what the view holds is what it measures: a robot's log keeps at
  most ``max_events`` events and ``robot_bytes`` bytes, and every robot's log
  at most its share of ``max_bytes`` (``max_bytes`` / robots seen), the oldest
  events going first (each log keeps its newest event whatever its size, at
  most ``max_payload`` and a little);
- at most ``max_robots`` robots (``robots_refused`` counts the rest), each
  with at most ``MAX_COMMANDS`` commands remembered;
- at most ``MAX_SERVICES`` services sharing the robots (``owners``).

Who serves each robot (its owner, hand-overs included: ``Handover`` on
``pepper/{robot}/state/owner``) and the count of robots per service: ``owners``.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

import msgspec

from pepper_pomdp.schemas import (
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    BridgeHealth,
    Handover,
    decoder_for,
    keys,
)
from pepper_pomdp.view.health import health_counters
from pepper_pomdp.view.owners import MAX_SERVICE_ID, Owners

__all__ = ["FINAL", "Fleet", "RobotView", "Status", "health_counters"]

#: A command's statuses that end it.
FINAL = frozenset({"done", "failed", "rejected", "lost"})
#: The service's default command timeout, for a command that gives none.
DEFAULT_TIMEOUT = 15.0
#: A robot whose last command went wrong stays amber this long.
TROUBLE_MEMORY = 30.0
TROUBLE = frozenset({"failed", "rejected", "lost"})
#: Commands a robot remembers (finished ones go first, then the oldest).
MAX_COMMANDS = 256
#: Finished commands a robot keeps, for a result that comes late.
KEEP_FINISHED = 64
#: A message larger than this is refused unread (``--view-max-payload``).
MAX_PAYLOAD = 64 * 1024
#: What a robot's event log may hold, in bytes of JSON (what a page is sent when it selects the robot).
ROBOT_BYTES = 4 * 1024 * 1024
#: What all the robots' event logs may hold together (``--view-max-memory``).
MAX_BYTES = 128 * 1024 * 1024
_encoder = msgspec.json.Encoder()

Status = Literal["ok", "acting", "trouble", "down", "unknown"]
Event = dict[str, Any]


@dataclass(slots=True)
class _Command:
    id: str
    action: str
    turn: int
    sent: float
    timeout: float
    status: str = "sent"
    shown: bool = False  # its "command" event was added (not only known from its snapshot or a result)


@dataclass
class RobotView:
    """One robot as the view shows it.

    ``log`` holds its events as (seq, JSON bytes), oldest first; ``events`` decodes them.
    """

    robot: str
    max_events: int
    max_bytes: int = ROBOT_BYTES
    service: bool | None = None  # None: never seen either way
    bridge: bool | None = None
    turn: int | None = None
    action: str | None = None
    last_status: str | None = None
    last_status_at: float = 0.0
    health: dict[str, float] = field(default_factory=dict)
    health_at: float | None = None
    #: The bridge's own report (``pepper/{robot}/state/bridge``): what the robot can hear.
    hearing: dict[str, Any] | None = None
    #: The ``service`` of its last command that had one (the zenoh id of the service that sent it).
    commanded_by: str | None = None
    #: Who serves it, as last worked out (``owners.Owners.owner``): (its inputs, (owner, source)).
    owner_cache: tuple[tuple[int, bool | None, str | None], tuple[str | None, str | None]] | None = None
    log: deque[tuple[int, bytes]] = field(default_factory=deque)
    log_bytes: int = 0
    next_seq: int = 1
    commands: dict[str, _Command] = field(default_factory=dict)
    updated_at: float = 0.0
    #: Changes whenever the summary may have (for the fleet list's encoded summaries).
    version: int = 0
    _summary: tuple[int, bytes] | None = None

    def add(self, kind: str, now: float, **content: Any) -> Event:
        event = {"seq": self.next_seq, "kind": kind, "at": now, **content}
        encoded = _encoder.encode(event)
        self.next_seq += 1
        self.log.append((event["seq"], encoded))
        self.log_bytes += len(encoded)
        self.trim(self.max_bytes)
        self.updated_at = now
        self.version += 1
        return event

    def trim(self, max_bytes: int) -> None:
        """Forget the oldest events beyond ``max_events`` or ``max_bytes`` (the newest one stays)."""
        log = self.log
        while len(log) > 1 and (len(log) > self.max_events or self.log_bytes > max_bytes):
            self.log_bytes -= len(log.popleft()[1])

    @property
    def events(self) -> list[Event]:
        """The log, decoded (for tests and tools; the view itself sends the bytes)."""
        return [msgspec.json.decode(encoded) for _, encoded in self.log]

    def since(self, seq: int) -> tuple[bool, list[tuple[int, bytes]]]:
        """(reset, events): the events after event ``seq``, as (seq, JSON); reset when some of those are gone already."""
        if not self.log:
            return False, []
        first = self.log[0][0]
        if seq < first - 1:
            return True, list(self.log)
        return False, list(itertools.islice(self.log, max(0, seq - first + 1), None))

    def status(self, now: float) -> Status:
        if self.service is False or self.bridge is False:
            return "down"
        if self.last_status in TROUBLE and now - self.last_status_at < TROUBLE_MEMORY:
            return "trouble"
        if any(c.status in ("sent", "started") for c in self.commands.values()):
            return "acting"
        if self.service is None and self.turn is None and not self.commands:
            return "unknown"
        return "ok"

    def drops(self) -> float:
        """The health report's counters of lost input and lost commands, added up."""
        return sum(v for k, v in self.health.items() if any(w in k.lower() for w in ("drop", "lost", "overflow")))

    def summary(self, now: float, owner: str | None = None) -> dict[str, Any]:
        return {
            "robot": self.robot,
            "status": self.status(now),
            "service": self.service,
            "bridge": self.bridge,
            "turn": self.turn,
            "action": self.action,
            "last_status": self.last_status,
            "drops": self.drops(),
            "owner": owner,
        }

    def summary_json(self, now: float, owner: str | None = None) -> bytes:
        """``summary`` as JSON, encoded once per change (every page's fleet list gets the same bytes)."""
        cached = self._summary
        if cached is None or cached[0] != self.version:
            cached = self._summary = (self.version, _encoder.encode(self.summary(now, owner)))
        return cached[1]

    def detail(self, owner: str | None = None, owner_from: str | None = None) -> dict[str, Any]:
        return {
            "robot": self.robot,
            "service": self.service,
            "bridge": self.bridge,
            "health": self.health,
            "health_at": self.health_at,
            "hearing": self.hearing,
            "owner": owner,
            "owner_from": owner_from,
            "commanded_by": self.commanded_by,
        }


class Fleet:
    """Every robot seen on the bus, and the view's own counters."""

    def __init__(
        self,
        *,
        max_events: int = 400,
        max_robots: int = 1024,
        max_payload: int = MAX_PAYLOAD,
        robot_bytes: int = ROBOT_BYTES,
        max_bytes: int = MAX_BYTES,
    ) -> None:
        self.max_events = max_events
        self.max_robots = max_robots
        self.max_payload = max_payload
        self.robot_bytes = robot_bytes
        self.max_bytes = max_bytes
        self.robots: dict[str, RobotView] = {}
        self.counters = {
            "messages": 0,
            "undecodable": 0,
            "unexpected_keys": 0,
            "robots_refused": 0,
            "dropped": 0,
            "oversized": 0,
            "services_refused": 0,
        }
        #: Who serves each robot: the services sharing the robots, and the robots' senders.
        self.owners = Owners(self.counters)
        self.last_error: str | None = None
        #: The key and size of the last message refused as too large.
        self.last_oversized: tuple[str, int] | None = None
        self._last_tick = 0.0

    def robot(self, robot_id: str) -> RobotView | None:
        view = self.robots.get(robot_id)
        if view is None:
            if len(self.robots) >= self.max_robots:
                self.counters["robots_refused"] += 1
                return None
            view = self.robots[robot_id] = RobotView(robot_id, self.max_events)
            self.owners.version += 1  # one robot more to count for its owner
            share = self.share()
            for other in self.robots.values():  # one robot more: every log's share is smaller
                other.max_bytes = share
                other.trim(share)
        return view

    def share(self) -> int:
        """What each robot's log may hold now: ``robot_bytes``, or less when there are many robots."""
        return min(self.robot_bytes, self.max_bytes // max(1, len(self.robots)))

    def held(self) -> int:
        """Bytes of JSON held in every robot's log."""
        return sum(view.log_bytes for view in self.robots.values())

    def on_sample(self, key: str, payload: bytes, now: float, size: int | None = None) -> str | None:
        """Fold one sample in; the robot it concerns, or None when it was refused.

        ``size``: the payload's size as it came, when ``payload`` was left behind for being too large.
        """
        self.counters["messages"] += 1
        if (len(payload) if size is None else size) > self.max_payload:
            self.counters["oversized"] += 1
            self.last_oversized = (key, len(payload) if size is None else size)
            return None
        try:
            parsed = keys.parse(key)
        except ValueError:
            self.counters["unexpected_keys"] += 1
            return None
        view = self.robot(parsed.robot)
        if view is None:
            return None
        try:
            if not self._fold(view, parsed.channel, parsed.name, payload, now):
                self.counters["unexpected_keys"] += 1
                return None
        except (msgspec.ValidationError, msgspec.DecodeError, ValueError) as exc:
            self.counters["undecodable"] += 1
            self.last_error = f"{key}: {str(exc)[:200]}"
            return None
        return view.robot

    def on_alive(self, key: str, alive: bool, now: float) -> str | None:
        try:
            parsed = keys.parse(key)
        except ValueError:
            self.counters["unexpected_keys"] += 1
            return None
        view = self.robot(parsed.robot)
        if view is None or parsed.name not in ("service", "bridge"):
            return None
        if getattr(view, parsed.name) == alive:
            return None
        setattr(view, parsed.name, alive)
        if parsed.name == "service":
            self.owners.version += 1
        view.add("alive", now, who=parsed.name, up=alive)
        return view.robot

    def on_member(self, key: str, alive: bool, now: float) -> bool:
        """A service's sharing or leaving token came or went; whether the services sharing the robots
        changed (then any robot's owner may have, and every robot's summary is due again)."""
        if not self.owners.on_member(key, alive, now):
            return False
        self._owners_changed()
        return True

    def found_members(self, found_keys: Iterable[str]) -> None:
        """The services' sharing and leaving tokens alive as the view starts (``Owners.found``)."""
        self.owners.found(found_keys)
        self._owners_changed()

    def _owners_changed(self) -> None:
        for view in self.robots.values():
            view.version += 1  # its summary names its owner

    def owner(self, view: RobotView) -> tuple[str | None, str | None]:
        """(owner, where it comes from) of one robot (``Owners.owner``)."""
        return self.owners.owner(view)

    def services(self) -> list[dict[str, Any]]:
        """The services serving the robots seen, with how many each serves (``Owners.services``)."""
        return self.owners.services(self.robots.values())

    def detail(self, view: RobotView) -> dict[str, Any]:
        """What a page shows of one robot beside its events: liveliness, health, hearing, owner."""
        found, source = self.owner(view)
        detail = view.detail(found, source)
        detail["handing_over"] = self.owners.handing_over(view)
        return detail

    def tick(self, now: float) -> list[str]:
        """Commands past their timeout become lost; the robots that changed (that too, or
        whose trouble is now old enough to be forgotten)."""
        changed: list[str] = []
        if self.owners.tick(now):  # a hand-over's wait ended: a robot still with its old service has the new one
            self._owners_changed()
            changed.extend(self.robots)
        since, self._last_tick = self._last_tick, now
        for view in self.robots.values():
            if view.last_status in TROUBLE and since < view.last_status_at + TROUBLE_MEMORY <= now:
                view.version += 1  # amber turns green: its summary changes with no event
                changed.append(view.robot)
            for command in view.commands.values():
                if command.status not in FINAL and now > command.sent + command.timeout:
                    why = "no result within the command's timeout"
                    if not view.bridge:  # the service does not wait for a result then either
                        why += " (no bridge was up to carry it out)"
                    self._set_status(view, command, "lost", why, now)
                    changed.append(view.robot)
            self._forget_finished(view)
        return changed

    def summaries(self, robots: Iterable[str], now: float) -> list[dict[str, Any]]:
        views = [self.robots[r] for r in robots if r in self.robots]
        return [view.summary(now, self.owner(view)[0]) for view in views]

    def summaries_json(self, robots: Iterable[str], now: float) -> bytes:
        """``summaries`` as a JSON array, from each robot's encoded summary."""
        views = [self.robots[r] for r in robots if r in self.robots]
        return b"[" + b",".join(view.summary_json(now, self.owner(view)[0]) for view in views) + b"]"

    # -- folding -------------------------------------------------------------------

    def _fold(self, view: RobotView, channel: str, name: str, payload: bytes, now: float) -> bool:
        """Whether the key is one the view reads; raises on a bad payload."""
        if (channel, name) == ("state", "belief"):
            self._snapshot(view, decoder_for(BeliefSnapshot).decode(payload), now)
        elif (channel, name) == ("state", "health"):
            view.health = health_counters(payload)
            view.health_at = now
            view.add("health", now, counters=view.health)
        elif (channel, name) == ("state", "bridge"):
            hearing = msgspec.to_builtins(decoder_for(BridgeHealth).decode(payload))
            hearing.pop("stamp", None)
            if hearing != view.hearing:  # the bridge says it again now and then
                view.hearing = hearing
                view.add("hearing", now, **hearing)
        elif (channel, name) == ("state", "owner"):
            self._handover(view, decoder_for(Handover).decode(payload), now)
        elif (channel, name) == ("cmd", "action"):
            self._command(view, decoder_for(ActionCommand).decode(payload), now)
        elif (channel, name) == ("evt", "action"):
            self._result(view, decoder_for(ActionResult).decode(payload), now)
        else:
            return False
        return True

    def _snapshot(self, view: RobotView, snap: BeliefSnapshot, now: float) -> None:
        view.turn, view.action = snap.turn, snap.action
        if snap.command_id and snap.command_id not in view.commands and snap.action:
            # The command itself may be out of reach (a router's access rules can keep
            # cmd/ from watchers); the snapshot names it, so its statuses still show.
            view.commands[snap.command_id] = _Command(snap.command_id, snap.action, snap.turn, now, DEFAULT_TIMEOUT)
            self._forget_finished(view)
        view.add(
            "turn",
            now,
            turn=snap.turn,
            stamp=snap.stamp,
            action=snap.action,
            stratum=snap.acting_stratum,
            value=snap.value,
            command=snap.command_id,
            evidence=snap.evidence,
            strata=[msgspec.to_builtins(s) for s in snap.strata if s.active],
        )

    def _handover(self, view: RobotView, handover: Handover, now: float) -> None:
        if handover.robot != view.robot:
            raise ValueError(f"a hand-over of robot {handover.robot[:80]!r} on {view.robot!r}'s key")
        self.owners.on_handover(view.robot, handover, now)
        view.version += 1  # its summary names its owner
        previous, service = handover.previous[:MAX_SERVICE_ID], handover.service[:MAX_SERVICE_ID]
        view.add("handover", now, previous=previous, service=service, turn=handover.turn)

    def _command(self, view: RobotView, cmd: ActionCommand, now: float) -> None:
        if cmd.service is not None:
            self.owners.on_command(view.robot, cmd.service[:MAX_SERVICE_ID], now)
        if cmd.service is not None and cmd.service[:MAX_SERVICE_ID] != view.commanded_by:
            view.commanded_by = cmd.service[:MAX_SERVICE_ID]
            self.owners.version += 1
            view.version += 1  # its summary may name another owner
        known = view.commands.get(cmd.id)
        if known is not None and known.shown:
            return
        if known is None:
            # Sent by the service at its stamp; the view's clock decides when it is lost.
            view.commands[cmd.id] = _Command(
                cmd.id, cmd.action, cmd.turn, now, cmd.timeout or DEFAULT_TIMEOUT, shown=True
            )
        else:
            # Its snapshot or a result got here first (zenoh hands each key expression to a
            # thread of its own): the command is still shown, with its status so far.
            known.action, known.turn, known.timeout, known.shown = (
                cmd.action,
                cmd.turn,
                cmd.timeout or DEFAULT_TIMEOUT,
                True,
            )
        view.add("command", now, id=cmd.id, action=cmd.action, turn=cmd.turn, stratum=cmd.stratum, say=cmd.say)
        self._forget_finished(view)

    def _result(self, view: RobotView, result: ActionResult, now: float) -> None:
        command = view.commands.get(result.id)
        if command is None:  # a command sent before the view started, or another robot's
            command = view.commands[result.id] = _Command(result.id, result.action or "?", -1, now, DEFAULT_TIMEOUT)
            self._forget_finished(view)
        if command.status in FINAL and command.status != "lost":
            return
        self._set_status(view, command, result.status, result.reason, now)

    def _set_status(self, view: RobotView, command: _Command, status: str, reason: str, now: float) -> None:
        command.status = status
        view.last_status, view.last_status_at = status, now
        view.add("status", now, id=command.id, action=command.action, status=status, reason=reason)

    def _forget_finished(self, view: RobotView, keep: int = KEEP_FINISHED) -> None:
        if len(view.commands) > keep:
            for cid in [c.id for c in view.commands.values() if c.status in FINAL][: len(view.commands) - keep]:
                del view.commands[cid]
        while len(view.commands) > MAX_COMMANDS:  # unanswered ones too, the oldest first
            del view.commands[next(iter(view.commands))]
