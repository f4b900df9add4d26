"""Every robot one service serves, as one object that does no I/O.

``Fleet`` takes what the bus brings (observations, action results, the
bridges' liveliness), each with the time it is handled at, and returns what
to do about it: ``Publish`` a payload, ``Hold`` a liveliness token,
``Expect`` keys that samples will arrive on, ``Release`` a robot's keys. It
owns who is served (admission, the robot cap, refusals), each robot's
deadlines, expiry and the health messages; the caller (``app``, on the bus,
or a loop on a simulated clock) carries the actions out and calls ``tick``
at ``next_deadline()`` and ``housekeep`` about once a second.

Who is served:

- robots listed in ``robots``, always, from ``start``;
- with ``"*"`` in ``robots``, up to ``limits.robots`` others at once, by
  this rule: **a robot whose bridge holds its token** (``pepper/{robot}/alive/bridge``)
  is admitted when the token appears, and when the places are all taken it
  takes the place of the robot with no bridge that was heard least recently
  (``evicted``); **a robot with no bridge** (observations alone: a tool,
  a person at ``zenoh put``) is admitted on its first input only while there
  is room. So ids made up by a flood of observations can fill the places,
  but never keep a robot with a bridge out: only bridges can, and on a
  secured bus only bridges may hold ``alive/bridge`` tokens.
  A robot not admitted is *waiting*: its input is refused and counted
  (``robot_cap``), not kept (a reading that waited would be judged late or
  open a turn about a moment gone); a waiting robot whose bridge is up is
  admitted as soon as a place frees. A robot served on the fly with no input
  for ``limits.idle_expiry`` seconds and no bridge up is forgotten;
- a key whose robot id is not valid (``schemas.keys``) is never served and
  never used to build another key: it is counted, and logged once per key
  per minute.

Shared (``share``): the services that hold ``pepper/@service/{id}/shared``
split the robots by rendezvous hashing over their ids, and each serves, by the
rules above, only the robots it gets; the others' inputs are refused as
``not_served``. It learns who shares from the liveliness of those tokens
(``alive`` inputs on them), keeps every robot's last ``BeliefSnapshot``
(``belief`` inputs) and hands robots over at turn boundaries (``handover``
inputs): see ``dialogue.sharing``. Its commands carry its id
(``ActionCommand.service``), so that a bridge obeys only the service that
serves its robot.
"""

from __future__ import annotations

import heapq
import itertools
from collections import defaultdict
from collections.abc import Callable, Iterable, KeysView, Mapping, Sequence
from typing import Protocol

import structlog

from pepper_pomdp.dialogue.actions import Action, Expect, Hold, Publish, Release
from pepper_pomdp.dialogue.fleet_reports import FleetReports
from pepper_pomdp.dialogue.robot import RobotDialogue
from pepper_pomdp.dialogue.settings import DialogueSettings, LimitSpec
from pepper_pomdp.dialogue.sharing import Sharing
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.schemas import (
    OBSERVATION_TYPES,
    keys,
)

__all__ = ["REFUSALS", "Action", "Expect", "Fleet", "Hold", "Input", "Publish", "Release"]

log = structlog.get_logger("pepper_pomdp.service")

#: Reasons an input is refused before any robot takes it.
REFUSALS = ("invalid_key", "robot_cap", "not_served", "overflow")
#: A robot refused for want of room counts as waiting for this long after it was last heard.
WAITING_MEMORY = 60.0
#: Robots remembered as waiting, and bridges remembered as up while not served, at most
#: (beyond, they are counted and not remembered: a flood of ids does not grow the service).
WAITING_REMEMBERED = 4096


class Input(Protocol):
    """What the fleet needs of a sample or liveliness change (``runtime.bus.Inbound`` is one)."""

    @property
    def kind(self) -> str: ...  # "obs", "result", "alive" or (shared) "belief" and "handover"
    @property
    def key(self) -> str: ...
    @property
    def payload(self) -> bytes: ...
    @property
    def bus_stamp(self) -> float | None: ...
    @property
    def arrival(self) -> float: ...
    @property
    def alive(self) -> bool: ...
    @property
    def size(self) -> int: ...


def input_keys(robot_id: str) -> tuple[str, ...]:
    """The keys a robot's input arrives on: one per modality, and its results."""
    return (*(keys.observation(robot_id, m) for m in OBSERVATION_TYPES), keys.result(robot_id))


class Fleet(FleetReports, Sharing):
    """The robots served: admission, dispatch, deadlines, expiry, health.

    ``clock`` gives Unix time for the stamps written; every other time is the
    ``now`` passed in (any monotonic clock, simulated or not).
    """

    def __init__(
        self,
        config: DialogueSettings,
        model: Model,
        policy: Policy,
        *,
        robots: Sequence[str],
        clock: Callable[[], float],
        new_id: Callable[[], str],
        limits: LimitSpec | None = None,
        quiet: bool = False,
        share: bool = False,
    ) -> None:
        self.config = config
        self.model = model
        self.policy = policy
        self.limits = limits if limits is not None else LimitSpec()
        self.clock = clock
        self.new_id = new_id
        self.any_robot = "*" in robots
        self.listed = frozenset(r for r in robots if r != "*")
        self.robots: dict[str, RobotDialogue] = {}
        #: Robots served and let go are logged at debug level only (a replay of many robots).
        self._say = log.debug if quiet else log.info
        self.internal_errors = 0
        self.expired = 0
        self.evicted = 0
        #: Inputs no robot took, by reason.
        self.refused: dict[str, int] = dict.fromkeys(REFUSALS, 0)
        self._result_cap = self.limits.payload_cap("result")
        self._last_input: dict[str, float] = {}  # robots served on the fly → time of their last input
        self._bridges: dict[str, None] = {}  # robots not served whose bridge is up, oldest first
        self._waiting: dict[str, float] = {}  # robots refused for want of room → when last heard
        self._deadlines: list[tuple[float, int, str]] = []
        self._due: dict[str, float] = {}  # robot → the deadline its valid heap entry carries
        self._tiebreak = itertools.count()
        #: Keys already taken apart, of robots served (a key is parsed once, not per sample).
        self._parsed: dict[str, keys.BusKey] = {}
        self._parsed_of: dict[str, list[str]] = defaultdict(list)  # robot → its keys in ``_parsed``
        self._parsed_cap = 8 * (len(self.listed) + (self.limits.robots if self.any_robot else 0)) + 64
        self._service_health_key: str | None = None
        self.share = share
        self._init_sharing()
        self._init_reports()

    # -- the caller's verbs -------------------------------------------------------

    def start(self, now: float, service_id: str | None = None, members: Iterable[str] | None = ()) -> list[Action]:
        """Serve the listed robots; ``service_id`` (a zenoh id) names the service's health key.

        Shared: ``members`` are the other services known to share the robots now (None: not known).
        """
        if service_id is not None:
            self._service_id = service_id
            self._service_health_key = keys.service_health(service_id)
        out: list[Action] = []
        if self.share:
            self._join(self._service_id, members, now)
            # Every listed robot's inputs and snapshots reach every sharing service: declared, their
            # routes are cached, not matched afresh against every key per sample (``runtime.bus.expect``).
            out.extend(Expect((*input_keys(r), keys.belief(r), keys.handover(r))) for r in sorted(self.listed))
        for robot_id in sorted(self.listed):
            if self.owns(robot_id, now):
                self._serve(robot_id, now, out)
            elif self.share and self.owners.next_owner(robot_id) == self._service_id:
                self._arrive(robot_id, out)  # once the service serving it hands it over
        return out

    def handle(self, batch: Iterable[Input], now: float) -> list[Action]:
        """Dispatch one batch, and close what it made due."""
        out, touched, observed = self._dispatch(batch, now)
        if touched:
            self._poll(touched - observed, now, out)
        if self._handing:  # robots another service now gets, let go once their turn is over
            # (only its own input ends a robot's turn here; the others' are polled by ``tick``)
            for robot_id in self._handing & (touched | observed):
                self._hand_over_if_ready(robot_id, now, out)
        return out

    def restart(self, robot_id: str, now: float) -> list[Action]:
        """Start the robot's dialogue afresh (a recorded service that restarted); its bridge stays as it is."""
        out: list[Action] = []
        if robot_id in self.robots:
            self._forget(robot_id, out)
            self._serve(robot_id, now, out)
        return out

    def tick(self, now: float) -> list[Action]:
        """Close what is due by ``now`` for the robots whose deadlines have passed."""
        due: set[str] = set()
        heap = self._deadlines
        while heap and heap[0][0] <= now:
            deadline, _, robot_id = heapq.heappop(heap)
            if self._due.get(robot_id) == deadline:
                del self._due[robot_id]
                due.add(robot_id)
        out: list[Action] = []
        self._poll(due, now, out)
        if self.share:
            self._sharing_tick(now, out)
        return out

    def next_deadline(self) -> float | None:
        """The earliest time ``tick`` has something to do."""
        heap = self._deadlines
        while heap and self._due.get(heap[0][2]) != heap[0][0]:
            heapq.heappop(heap)  # superseded: that robot's deadline moved or went
        deadline = heap[0][0] if heap else None
        if self.share:
            shared = self._sharing_deadline()
            if shared is not None and (deadline is None or shared < deadline):
                return shared
        return deadline

    def housekeep(self, now: float, overflow: Mapping[str, int] | None = None) -> list[Action]:
        """About once a second: count what the hand-off dropped (by robot id), forget idle
        robots, admit waiting ones with a bridge, and say what changed on the health keys."""
        out: list[Action] = []
        self._count_overflow(overflow or {}, now)
        self._expire(now, out)
        self._forget_waiting(now)
        self._admit_bridged(now, out)
        self._health(now, out)
        return out

    # -- admission -----------------------------------------------------------------

    def _robot(
        self,
        robot_id: str,
        now: float,
        out: list[Action],
        bridged: bool = False,
        keep: tuple[str, Input] | None = None,
    ) -> RobotDialogue | None:
        """The robot's dialogue, made on its input if it may be served; None if not.

        Shared, ``keep`` (an observation) is kept for the hand-over of a robot another
        service still finishes a turn of, rather than refused."""
        robot = self.robots.get(robot_id)
        if robot is not None:
            if robot_id in self._last_input:
                self._last_input[robot_id] = now
            return robot
        if self.share and (self._leaving or not self.owns(robot_id, now)):
            # Leaving, it takes no robot: not even one it let go itself (the last to share, it hands
            # nothing over), which the rule still gives it while its tokens stand.
            if keep is None or not self._wait_for_handover(robot_id, *keep, now, out):
                self.refused["not_served"] += 1  # another service's robot
            return None
        if robot_id in self.listed:
            return self._start_serving(robot_id, now, out)
        if not self.any_robot:
            self.refused["not_served"] += 1  # another service's robot on a shared wildcard: not ours
            return None
        bridged = bridged or robot_id in self._bridges
        if len(self._last_input) >= self.limits.robots and not (bridged and self._evict(now, out)):
            self._wait(robot_id, now)
            return None
        return self._start_serving(robot_id, now, out)

    def _start_serving(self, robot_id: str, now: float, out: list[Action]) -> RobotDialogue:
        """Serve a robot now this service's: shared, as taken over (what was kept or overheard of it
        weighed), however it came (a reading, a bridge, the timer)."""
        if self.share:
            self._take(robot_id, None, now, out)
            return self.robots[robot_id]
        return self._serve(robot_id, now, out)

    def _serve(self, robot_id: str, now: float, out: list[Action]) -> RobotDialogue:
        robot = self.robots[robot_id] = RobotDialogue(
            robot_id,
            self.config,
            self.model,
            self.policy,
            clock=self.clock,
            new_id=self.new_id,
            limits=self.limits,
        )
        if self.share:
            robot.service = self._service_id
            self._lingering.pop(robot_id, None)  # back before its token went: it stays held
            self.owners.serving(robot_id, self._service_id)
            self._restore(robot)
        listed = robot_id in self.listed
        if not listed:
            self._last_input[robot_id] = now
        self._waiting.pop(robot_id, None)
        out.append(Hold(keys.alive(robot_id, "service")))
        out.append(Expect(input_keys(robot_id)))
        if self._bridges.pop(robot_id, False) is None:  # its bridge came first: say so at once
            out += robot.on_bridge(True, now)
        self._say("serving robot", robot=robot_id, listed=listed)
        return robot

    def _wait(self, robot_id: str, now: float) -> None:
        self._refuse("robot_cap", now, robot=robot_id, limit=self.limits.robots)
        if robot_id in self._waiting or len(self._waiting) < WAITING_REMEMBERED:
            self._waiting[robot_id] = now

    def _evict(self, now: float, out: list[Action]) -> bool:
        """Let the robot with no bridge heard least recently go, for one with a bridge; False if none."""
        robots = self.robots
        candidates = [(t, r) for r, t in self._last_input.items() if not robots[r].bridge_alive]
        if not candidates:
            return False
        _, robot_id = min(candidates)
        self._forget(robot_id, out)
        self.evicted += 1
        self._waiting[robot_id] = now  # it waits now, as any robot refused for want of room
        self._say(
            "robot with no bridge let go for one with a bridge",
            robot=robot_id,
            limit=self.limits.robots,
            evicted=self.evicted,
        )
        return True

    def _on_liveliness(self, key: keys.BusKey, alive: bool, now: float, out: list[Action]) -> RobotDialogue | None:
        """A bridge's token came or went: for a robot not served, that may admit it (or it waits)."""
        robot_id = key.robot
        robot = self.robots.get(robot_id)
        if robot is not None or key.name != "bridge":
            return robot
        if not alive:
            self._bridges.pop(robot_id, None)
            return None
        if (robot_id not in self.listed and self.any_robot) or self.share:
            if robot_id in self._bridges or len(self._bridges) < WAITING_REMEMBERED:
                self._bridges[robot_id] = None
        return self._robot(robot_id, now, out, bridged=True)

    def _admit_bridged(self, now: float, out: list[Action]) -> None:
        """Robots whose bridge is up and who waited: admitted while there is room (oldest first)."""
        if self.share:  # only those this service gets; a listed one whatever the room
            for robot_id in [r for r in self._bridges if self.owns(r, now)]:
                if robot_id in self.listed or (self.any_robot and len(self._last_input) < self.limits.robots):
                    self._start_serving(robot_id, now, out)
            return
        while self._bridges and len(self._last_input) < self.limits.robots:
            robot_id = next(iter(self._bridges))
            self._serve(robot_id, now, out)

    def _forget(self, robot_id: str, out: list[Action], keep_token: bool = False) -> None:
        """Let the robot go: its keys released (its service token too, unless ``keep_token``)."""
        self._handing.discard(robot_id)
        for key in self._parsed_of.pop(robot_id, ()):
            del self._parsed[key]
        robot = self.robots.pop(robot_id, None)
        self._last_input.pop(robot_id, None)
        self._due.pop(robot_id, None)
        self._health_sent.pop(robot_id, None)
        if robot is not None and robot.bridge_alive:
            self._bridges[robot_id] = None
        token = () if keep_token else (keys.alive(robot_id, "service"),)
        if self.share and robot_id in self.listed:  # its keys stay expected: it may come back (``start``)
            out.append(Release((*token, keys.command(robot_id), keys.health(robot_id))))
            return
        out.append(
            Release(
                (*token, keys.command(robot_id), keys.belief(robot_id), keys.health(robot_id), *input_keys(robot_id))
            )
        )

    def _expire(self, now: float, out: list[Action]) -> None:
        if self.limits.idle_expiry <= 0:
            return
        limit = now - self.limits.idle_expiry
        # A robot whose bridge is up is a robot, however quiet: forgetting it would take away
        # the token its bridge watches, and send the robot to its safe idle.
        idle = [
            r
            for r, t in self._last_input.items()
            if t < limit and self.robots[r].pending is None and not self.robots[r].bridge_alive
        ]
        for robot_id in idle:
            self._forget(robot_id, out)
            self.expired += 1
            self._say("robot forgotten after idling", robot=robot_id, idle_expiry=self.limits.idle_expiry)

    def _forget_waiting(self, now: float) -> None:
        limit = now - WAITING_MEMORY
        if any(t < limit for t in self._waiting.values()):
            self._waiting = {r: t for r, t in self._waiting.items() if t >= limit}

    # -- dispatch ----------------------------------------------------------------

    def _dispatch(self, batch: Iterable[Input], now: float) -> tuple[list[Action], set[str], KeysView[str]]:
        """Results and liveliness first, then each robot's observations in stamp order.

        Returns what to do, the robots the batch touched otherwise, and those it gave
        observations (whose ``observe_batch`` ended in a poll already).
        """
        out: list[Action] = []
        observations: dict[str, list[tuple[str, Input]]] = defaultdict(list)
        result_cap = self._result_cap
        touched: set[str] = set()
        parsed = self._parsed
        for item in batch:
            key = parsed.get(item.key)
            fresh = key is None
            if key is None:
                try:
                    key = keys.parse(item.key)
                except ValueError:
                    token = keys.service_token(item.key) if self.share else None
                    if token is not None and item.kind == "alive":
                        self._on_member(token[0], token[1], item.alive, now, out)
                    else:
                        self._invalid_key(item.key, now)
                    continue
            kind = item.kind
            if kind == "belief":
                self._keep_snapshot(key.robot, item)
                continue
            if kind == "handover":
                self._on_handover(key.robot, item, now, out)
                continue
            if kind == "alive":
                robot = self._on_liveliness(key, item.alive, now, out)
            else:
                robot = self._robot(
                    key.robot, now, out, keep=(key.name, item) if self.share and kind == "obs" else None
                )
            if robot is None:
                continue
            if fresh and len(parsed) < self._parsed_cap:  # keys of robots served only: bounded
                parsed[item.key] = key
                self._parsed_of[key.robot].append(item.key)
            if kind == "obs":  # checked against its cap by the robot, in arrival order
                observations[key.robot].append((key.name, item))
                continue
            touched.add(key.robot)
            try:
                if kind == "alive":
                    out += robot.on_bridge(item.alive, now)
                elif item.size > result_cap:
                    robot.drop(
                        "over_cap",
                        now,
                        key=item.key,
                        error=f"payload of {item.size} bytes, over the cap of {result_cap}",
                    )
                else:
                    out += robot.on_result(item.payload, now)
            except Exception:
                self._internal_error(key.robot, item.key)
        robots = self.robots
        for robot_id, items in observations.items():
            robot = robots.get(robot_id)
            if robot is None:  # let go for a robot with a bridge later in this batch: refused as it waits
                self.refused["robot_cap"] += len(items)
                continue
            try:
                out += robot.observe_batch(items, now)  # ends with a poll at ``now``
            except Exception:
                self._internal_error(robot_id, keys.observation(robot_id, "*"))
                touched.add(robot_id)
            else:
                self._note_deadline(robot_id)
        return out, touched, observations.keys()

    def _poll(self, robot_ids: Iterable[str], now: float, out: list[Action]) -> None:
        """Close what is due for these robots, and note their next deadlines."""
        for robot_id in robot_ids:
            robot = self.robots.get(robot_id)
            if robot is None:
                continue
            try:
                out += robot.poll(now)
            except Exception:
                self._internal_error(robot_id, keys.observation(robot_id, "*"))
            self._note_deadline(robot_id)

    def _note_deadline(self, robot_id: str) -> None:
        deadline = self.robots[robot_id].deadline()
        if deadline is None:
            self._due.pop(robot_id, None)
        elif self._due.get(robot_id) != deadline:
            self._due[robot_id] = deadline
            heapq.heappush(self._deadlines, (deadline, next(self._tiebreak), robot_id))

    def _internal_error(self, robot: str, key: str) -> None:
        """A bug met while handling one robot's input is logged; the service goes on."""
        self.internal_errors += 1
        log.exception("internal error; the service goes on", robot=robot, key=key)
