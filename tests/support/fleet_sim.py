"""Sharing services, their robots and the bus between them, on a simulated clock: no zenoh, no threads.

Each service is a ``Fleet`` carried out as ``service.app`` carries it out:
subscribed from its start, its sharing token shown ``SUBSCRIPTIONS_SETTLE``
later, then ``start`` with the members a liveliness query finds; stopping,
``leave`` and then its session closed once every robot is handed over (or
``HAND_OVER_BY`` + 0.5 s passed); killed, its tokens go when zenoh's lease
runs out and it sends nothing more.

The bus is as zenoh keeps order: first in, first out between one sender and
one receiver for one key on one lane, nothing across keys or senders, and no
promise between a session's declarations (liveliness tokens), its data and
its urgent data, which here are three lanes with latencies of their own.
Each delivery's latency is drawn: mostly a fraction of a millisecond, now
and then tens of milliseconds (a busy host).

Each robot's person plays the paper's acts at human pace (``people``),
stamped and numbered by the bridge. Each robot's bridge holds its token (every service sees it when
it subscribes), follows the services' tokens and hand-overs with the
bridge's rule (``Owners(left_grace=0)``, the services it found on starting
(none) known, as ``bridge_naoqi.bridge`` does), drops a command from a service that does not
serve its robot (``refused``) or one it did before, and reports each one it
does done 50 to 300 ms later; a command from a service that does not serve
its robot yet waits ``HANDOVER_HOLD_S`` for that service to get it, as there.
"""

from __future__ import annotations

import heapq
import json
import random
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from pepper_pomdp.bridge_naoqi.bridge import HANDOVER_HOLD_S
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.actions import Expect, Hold, Publish, Release
from pepper_pomdp.dialogue.fleet import Fleet
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.schemas import encode, keys
from pepper_pomdp.schemas.ownership import HAND_OVER_BY, Owners
from tests.support.paper import PAPER_ACTIONS, PAPER_TURNS
from tests.support.samples import STAMP0, Item

__all__ = ["PAPER_ACTIONS", "STAMP0", "Item", "Sim"]

#: As service.app: between subscribing and showing the sharing token.
SUBSCRIPTIONS_SETTLE = 0.5
#: How long zenoh takes to see a killed session's tokens go (its lease, about).
LEASE = 0.5
STEP = 0.002


def _kind(key: str) -> str | None:
    """The kind a sharing service's subscription gives a sample of ``key``, None if it has none."""
    if "/obs/" in key:
        return "obs"
    for suffix, kind in (("/result", "result"), ("/state/belief", "belief"), ("/state/owner", "handover")):
        if key.endswith(suffix):
            return kind
    return None


@dataclass
class Service:
    zid: str
    fleet: Fleet
    started_at: float
    state: str = "subscribed"  # then "sharing", "leaving", "closed"
    inbox: list[Item] = field(default_factory=list)  # delivered before ``start``: the hand-off holds them
    tokens: set[str] = field(default_factory=set)
    stop_by: float = float("inf")


class Sim:
    """A bus, its services and its robots; ``run`` until a time, then read ``commands``."""

    def __init__(self, brain: tuple[Any, Any], robots: list[str], seed: int, *, slow: float = 0.05) -> None:
        self.brain = brain
        self.robots = robots
        self.draw = random.Random(seed)
        self.slow = slow  # the share of deliveries a busy host delays
        self.now = 0.0
        self._queue: list[tuple[float, int, str, Item]] = []  # (when, order, to, item)
        self._lanes: dict[tuple[str, str, str, str], float] = {}  # last delivery per (from, to, lane, key)
        self._order = 0
        self._later: list[tuple[float, int, Item]] = []  # the bridge's results, sent once the robot acted
        self.services: dict[str, Service] = {}
        #: Per robot, the commands its bridge did, in order: (action, id, service); and those it dropped.
        self.commands: dict[str, list[tuple[str, str, str]]] = defaultdict(list)
        self.refused: dict[str, list[tuple[str, str, str]]] = defaultdict(list)
        self._owners = {r: self._bridge_rule() for r in robots}
        self._held: dict[str, tuple[dict[str, Any], float]] = {}
        self._seq = dict.fromkeys(robots, 0)
        self.acts: list[tuple[float, str, str, dict[str, Any]]] = []
        self._people: list[tuple[float, str, str, dict[str, Any]]] = []  # as drawn, for ``alone``
        self.config = parse_config(f"robots = {json.dumps(robots)}\n[fleet]\nshare = true\n".encode(), "sim.toml")

    @staticmethod
    def _bridge_rule() -> Owners:
        """A bridge's rule as it starts before any service: it asked, and found nobody sharing."""
        rule = Owners(assume_before=False, left_grace=0.0)
        rule.found(())
        return rule

    # -- the people ---------------------------------------------------------------

    def people(self, start: tuple[float, float] = (0.0, 1.5)) -> None:
        """Every robot's person plays the paper's dialogue at human pace, each on a schedule of its own:
        0.8 to 1.6 s between acts, a pat 0.1 to 0.9 s after "thank you", and words heard with a
        confidence of 0.5 to 0.95, so not every dialogue need be the paper's: compare with ``alone``.
        (Lower, a barely heard "thank you" followed closely by the next act answers Shy or not by
        milliseconds of latency, and two runs of one service alone differ.)"""
        for robot in self.robots:
            t = self.draw.uniform(*start)
            for modality, body in PAPER_TURNS:
                if modality == "speech":
                    body = {**body, "confidence": round(self.draw.uniform(0.5, 0.95), 2)}
                self.acts.append((t, robot, modality, body))
                if modality == "speech" and body["text"] == "thank you":
                    self.acts.append((t + self.draw.uniform(0.1, 0.9), robot, "touch", {"part": "head"}))
                t += self.draw.uniform(0.8, 1.6)
        heapq.heapify(self.acts)
        self._people = list(self.acts)

    # -- the services -------------------------------------------------------------

    def start(self, zid: str) -> None:
        fleet = Fleet(
            self.config,
            self.brain[0],
            self.brain[1],
            robots=self.config.robots,
            clock=lambda: STAMP0 + self.now,
            new_id=CommandIds(zid[:4]),
            limits=self.config.limits,
            share=True,
        )
        self.services[zid] = Service(zid, fleet, self.now)
        for robot in self.robots:  # the bridges' tokens, found by its liveliness subscription
            self._send(f"bridge:{robot}", zid, Item("alive", keys.alive(robot, "bridge")), "declarations")

    def stop(self, zid: str) -> None:
        service = self.services[zid]
        service.state = "leaving"
        service.stop_by = self.now + HAND_OVER_BY + 0.5
        self._carry_out(service, service.fleet.leave(self.now))

    def kill(self, zid: str) -> None:
        service = self.services[zid]
        service.state = "closed"
        self._close(service, after=LEASE)

    def _show_token(self, service: Service) -> None:
        key = keys.service_member(service.zid)
        service.tokens.add(key)
        self._declare(service.zid, key, True)
        members = [s.zid for s in self.services.values() if key_of(s) in s.tokens and s is not service]
        if members:  # the others' robots' last snapshots, asked for before it starts (``app``)
            answering = [s for s in self.services.values() if s.zid in members]
            replies: list[tuple[str, bytes, str | None]] = [
                (keys.belief(snapshot.robot), encode(snapshot), s.zid)
                for s in answering
                for snapshot in s.fleet.served_snapshots()
            ]
            replies += [
                (keys.belief(robot), payload, None) for s in answering for robot, payload in s.fleet.heard_snapshots()
            ]
            service.fleet.keep_fetched(replies)
        service.state = "sharing"
        self._carry_out(service, service.fleet.start(self.now, service_id=service.zid, members=members))
        held, service.inbox = service.inbox, []
        if held:
            self._carry_out(service, service.fleet.handle(held, self.now))

    def _close(self, service: Service, after: float = 0.0) -> None:
        for key in sorted(service.tokens):
            self._declare(service.zid, key, False, extra=after)
        service.tokens.clear()

    # -- the bus ------------------------------------------------------------------

    def _latency(self) -> float:
        if self.draw.random() < self.slow:
            return self.draw.uniform(0.005, 0.04)
        return self.draw.uniform(0.0001, 0.001)

    def _send(self, sender: str, to: str, item: Item, lane: str, extra: float = 0.0) -> None:
        lane_of_key = (sender, to, lane, item.key)
        when = max(self.now + extra + self._latency(), self._lanes.get(lane_of_key, 0.0))
        self._lanes[lane_of_key] = when
        heapq.heappush(self._queue, (when, self._next(), to, item))

    def _next(self) -> int:
        self._order += 1
        return self._order

    def _to_services(self, sender: str, item: Item, lane: str, extra: float = 0.0) -> None:
        # The sender's own subscriptions too: zenoh delivers a session's publications and tokens
        # to the session itself (a service sees its own snapshots, hand-overs and tokens come back).
        for service in self.services.values():
            if service.state != "closed":
                self._send(sender, service.zid, item, lane, extra)

    def _declare(self, sender: str, key: str, alive: bool, extra: float = 0.0) -> None:
        if keys.service_token(key) is not None:
            item = Item("alive", key, alive=alive)
            self._to_services(sender, item, "declarations", extra)
            for robot in self.robots:  # every bridge watches the services' tokens
                self._send(sender, f"bridge:{robot}", item, "declarations", extra)

    def _carry_out(self, service: Service, actions: list[Any]) -> None:
        for action in actions:
            if isinstance(action, Publish):
                kind = _kind(action.key)
                lane = "urgent" if action.urgent else "data"
                if action.key.endswith("/cmd/action"):
                    bridge = f"bridge:{keys.robot_of(action.key)}"
                    self._send(service.zid, bridge, Item("cmd", action.key, action.payload), lane)
                elif kind in ("belief", "handover"):
                    item = Item(kind, action.key, action.payload, size=len(action.payload))
                    self._to_services(service.zid, item, lane)
                    if kind == "handover":
                        self._send(service.zid, f"bridge:{keys.robot_of(action.key)}", item, lane)
            elif isinstance(action, Hold):
                if keys.service_token(action.key) is not None:
                    service.tokens.add(action.key)
                    self._declare(service.zid, action.key, True)
            elif isinstance(action, Release):
                for key in action.keys:
                    if key in service.tokens:
                        service.tokens.discard(key)
                        self._declare(service.zid, key, False)
            elif not isinstance(action, Expect):
                raise AssertionError(f"an action the simulation does not carry out: {action!r}")

    def _bridge(self, robot: str, item: Item) -> None:
        """What a robot's bridge does with what reaches it: as ``bridge_naoqi.bridge.Bridge``."""
        owners = self._owners[robot]
        if item.kind == "alive":
            member = keys.service_token(item.key)
            assert member is not None
            owners.token(member[0], member[1], item.alive, self.now)
        elif item.kind == "handover":
            handover = json.loads(item.payload)
            owners.handed_over(robot, handover["previous"], handover["service"], self.now)
        else:
            self._obey(robot, json.loads(item.payload))
            return
        held = self._held.get(robot)  # the one it serves may have changed
        if held is not None:
            if self.now >= held[1] + HANDOVER_HOLD_S:
                del self._held[robot]
            elif held[0]["service"] == owners.owner(robot, self.now):
                self._obey(robot, held[0])

    def _obey(self, robot: str, command: dict[str, Any]) -> None:
        owners = self._owners[robot]
        said = (command["action"], command["id"], command.get("service", ""))
        if command["id"] in {i for _, i, _ in self.commands[robot]}:
            self.refused[robot].append(said)
            return
        if command["service"] != owners.owner(robot, self.now):
            self._held[robot] = (command, self.now)  # kept, in case its service gets the robot
            self.refused[robot].append(said)
            return
        self._held.pop(robot, None)
        owners.serving(robot, command["service"])
        self.commands[robot].append(said)
        result = json.dumps({"id": command["id"], "status": "done", "action": command["action"]}).encode()
        done = Item("result", keys.result(robot), result, size=len(result))
        heapq.heappush(self._later, (self.now + self.draw.uniform(0.05, 0.3), self._next(), done))

    def _reading(self, robot: str, modality: str, body: dict[str, Any]) -> None:
        self._seq[robot] += 1
        payload = json.dumps({**body, "stamp": STAMP0 + self.now, "seq": self._seq[robot]}).encode()
        item = Item("obs", keys.observation(robot, modality), payload, arrival=STAMP0 + self.now, size=len(payload))
        for zid, service in self.services.items():
            if service.state != "closed" and self.now >= service.started_at + 0.01:  # its subscriptions reached us
                self._send(f"bridge:{robot}", zid, item, "data")

    # -- time ---------------------------------------------------------------------

    def run(self, until: float, events: Sequence[tuple[float, str, str]] = ()) -> None:
        """Step the clock to ``until``: the people act, the bus delivers, each service handles
        what came in one batch per step and what fell due; ``events`` are (time, "start"|"stop"|"kill", id)."""
        pending = sorted(events)
        while self.now < until:
            self.now = round(self.now + STEP, 6)
            while pending and pending[0][0] <= self.now:
                _, verb, zid = pending.pop(0)
                getattr(self, verb)(zid)
            while self._later and self._later[0][0] <= self.now:
                done = heapq.heappop(self._later)[2]
                self._to_services(f"bridge:{keys.robot_of(done.key)}", done, "data")
            while self.acts and self.acts[0][0] <= self.now:
                _, robot, modality, body = heapq.heappop(self.acts)
                self._reading(robot, modality, body)
            batches: dict[str, list[Item]] = defaultdict(list)
            while self._queue and self._queue[0][0] <= self.now:
                _, _, to, item = heapq.heappop(self._queue)
                if to.startswith("bridge:"):
                    self._bridge(to.removeprefix("bridge:"), item)
                else:
                    batches[to].append(item)
            for zid, service in self.services.items():
                if service.state == "closed":
                    continue
                if service.state == "subscribed":
                    service.inbox += batches.get(zid, [])
                    if self.now >= service.started_at + SUBSCRIPTIONS_SETTLE:
                        self._show_token(service)
                    continue
                out = service.fleet.handle(batches[zid], self.now) if zid in batches else []
                deadline = service.fleet.next_deadline()
                if deadline is not None and deadline <= self.now:
                    out += service.fleet.tick(self.now)
                self._carry_out(service, out)
                if service.state == "leaving" and (service.fleet.gone or self.now >= service.stop_by):
                    service.state = "closed"
                    self._close(service)

    def alone(self, until: float) -> dict[str, list[str]]:
        """Each robot's actions when the same people talk to one service that nothing disturbs."""
        reference = Sim(self.brain, self.robots, 0, slow=self.slow)
        reference.acts = list(self._people)
        reference.start("f0" * 16)
        reference.run(until)
        return {robot: reference.actions(robot) for robot in self.robots}

    def actions(self, robot: str) -> list[str]:
        return [action for action, _, _ in self.commands[robot]]


def key_of(service: Service) -> str:
    return keys.service_member(service.zid)
