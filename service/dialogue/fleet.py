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
split the robots by rendezvous hashing over their ids (``schemas.ownership``),
and each serves, by the rules above, only the robots it gets; the others'
inputs are refused as ``not_served``. It learns who shares from the liveliness
of those tokens (``alive`` inputs on them); when one comes or goes, it lets go
of the robots it no longer gets and takes those it now gets: a listed robot at
once, one served on the fly when its bridge is up or on its next input. It keeps
the last ``BeliefSnapshot`` of every robot (``belief`` inputs, at most
``SNAPSHOTS_REMEMBERED``) and a robot it takes continues from it, not from b0.
Its commands carry its id (``ActionCommand.service``), so that a bridge obeys
only the service that serves its robot.
"""

from __future__ import annotations

import hashlib
import heapq
import itertools
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Protocol

import msgspec
import structlog

from pepper_pomdp.dialogue.robot import Publish, RobotDialogue
from pepper_pomdp.dialogue.settings import DialogueSettings, LimitSpec
from pepper_pomdp.errors import PepperPomdpError
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.schemas import (
    OBSERVATION_TYPES,
    BeliefSnapshot,
    RobotHealth,
    ServiceHealth,
    decoder_for,
    encode,
    keys,
)
from pepper_pomdp.schemas.ownership import owner

__all__ = ["REFUSALS", "Action", "Expect", "Fleet", "Hold", "Input", "Publish", "Release"]

log = structlog.get_logger("pepper_pomdp.service")

#: Reasons an input is refused before any robot takes it.
REFUSALS = ("invalid_key", "robot_cap", "not_served", "overflow")
#: Invalid keys remembered for "once per key per minute"; beyond, they are only counted.
INVALID_KEYS_REMEMBERED = 4096
#: A robot refused for want of room counts as waiting for this long after it was last heard.
WAITING_MEMORY = 60.0
#: Robots remembered as waiting, and bridges remembered as up while not served, at most
#: (beyond, they are counted and not remembered: a flood of ids does not grow the service).
WAITING_REMEMBERED = 4096
#: Robots whose last belief snapshot is kept when shared, at most (the least recently updated go).
SNAPSHOTS_REMEMBERED = 4096


class Input(Protocol):
    """What the fleet needs of a sample or liveliness change (``runtime.bus.Inbound`` is one)."""

    @property
    def kind(self) -> str: ...  # "obs", "result", "alive" or (shared) "belief"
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


def input_keys(robot_id: str) -> tuple[str, ...]:
    """The keys a robot's input arrives on: one per modality, and its results."""
    return (*(keys.observation(robot_id, m) for m in OBSERVATION_TYPES), keys.result(robot_id))


class Fleet:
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
        self._invalid_logged: dict[str, float] = {}
        #: Keys already taken apart, of robots served (a key is parsed once, not per sample).
        self._parsed: dict[str, keys.BusKey] = {}
        self._parsed_of: dict[str, list[str]] = defaultdict(list)  # robot → its keys in ``_parsed``
        self._parsed_cap = 8 * (len(self.listed) + (self.limits.robots if self.any_robot else 0)) + 64
        self._refusal_logged: dict[str, float] = {}
        self._overflow_since = 0
        self._overflow_robots: set[str] = set()
        self._health_sent: dict[str, tuple[int, float]] = {}
        self._service_health_key: str | None = None
        self._service_id = ""
        self._service_sent: tuple[tuple[int, ...], float] = ((), float("-inf"))
        self.share = share
        #: The ids of the services sharing the robots (this one's included), when shared.
        self.members: set[str] = set()
        self._snapshots: dict[str, bytes] = {}  # robot → its last BeliefSnapshot, oldest first
        #: Robots let go because another service now gets them, and robots taken from a snapshot.
        self.handed_over = 0
        self.restored = 0

    # -- the caller's verbs -------------------------------------------------------

    def start(self, now: float, service_id: str | None = None, members: Iterable[str] = ()) -> list[Action]:
        """Serve the listed robots; ``service_id`` (a zenoh id) names the service's health key.

        Shared: ``members`` are the other services known to share the robots now.
        """
        if service_id is not None:
            self._service_id = service_id
            self._service_health_key = keys.service_health(service_id)
        if self.share:
            self.members = {self._service_id, *members}
        out: list[Action] = []
        for robot_id in sorted(self.listed):
            if self.owns(robot_id):
                self._serve(robot_id, now, out)
        return out

    def owns(self, robot_id: str) -> bool:
        """Whether this service gets ``robot_id`` (always, unless shared)."""
        return not self.share or owner(robot_id, self.members) == self._service_id

    def handle(self, batch: Iterable[Input], now: float) -> list[Action]:
        """Dispatch one batch, and close what it made due."""
        out, touched = self._dispatch(batch, now)
        if touched:
            self._poll(touched, now, out)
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
        return out

    def next_deadline(self) -> float | None:
        """The earliest time ``tick`` has something to do."""
        heap = self._deadlines
        while heap and self._due.get(heap[0][2]) != heap[0][0]:
            heapq.heappop(heap)  # superseded: that robot's deadline moved or went
        return heap[0][0] if heap else None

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

    # -- what the fleet is, for health and metrics -------------------------------

    @property
    def waiting(self) -> int:
        """Robots heard in the last ``WAITING_MEMORY`` seconds, or with a bridge up, not served."""
        return len(self._waiting.keys() | self._bridges.keys())

    @property
    def bridged(self) -> int:
        return sum(1 for r in self.robots.values() if r.bridge_alive)

    def dropped(self) -> dict[str, int]:
        """Drops summed over every robot served, by cause."""
        total: dict[str, int] = defaultdict(int)
        for robot in self.robots.values():
            for cause, n in robot.drops.counts.items():
                total[cause] += n
        return dict(total)

    def service_health(self) -> ServiceHealth:
        return ServiceHealth(
            service=self._service_id or "-",
            served=len(self.robots),
            listed=len(self.listed),
            bridged=self.bridged,
            cap=self.limits.robots if self.any_robot else 0,
            waiting=self.waiting,
            refused=dict(self.refused),
            evicted=self.evicted,
            expired=self.expired,
            stamp=self.clock(),
        )

    # -- admission -----------------------------------------------------------------

    def _robot(self, robot_id: str, now: float, out: list[Action], bridged: bool = False) -> RobotDialogue | None:
        """The robot's dialogue, made on its input if it may be served; None if not."""
        robot = self.robots.get(robot_id)
        if robot is not None:
            if robot_id in self._last_input:
                self._last_input[robot_id] = now
            return robot
        if self.share and not self.owns(robot_id):
            self.refused["not_served"] += 1  # another service's robot
            return None
        if robot_id in self.listed:
            return self._serve(robot_id, now, out)
        if not self.any_robot:
            self.refused["not_served"] += 1  # another service's robot on a shared wildcard: not ours
            return None
        bridged = bridged or robot_id in self._bridges
        if len(self._last_input) >= self.limits.robots and not (bridged and self._evict(now, out)):
            self._wait(robot_id, now)
            return None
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
            for robot_id in [r for r in self._bridges if self.owns(r)]:
                if robot_id in self.listed or (self.any_robot and len(self._last_input) < self.limits.robots):
                    self._serve(robot_id, now, out)
            return
        while self._bridges and len(self._last_input) < self.limits.robots:
            robot_id = next(iter(self._bridges))
            self._serve(robot_id, now, out)

    def _forget(self, robot_id: str, out: list[Action]) -> None:
        for key in self._parsed_of.pop(robot_id, ()):
            del self._parsed[key]
        robot = self.robots.pop(robot_id, None)
        self._last_input.pop(robot_id, None)
        self._due.pop(robot_id, None)
        self._health_sent.pop(robot_id, None)
        if robot is not None and robot.bridge_alive:
            self._bridges[robot_id] = None
        out.append(
            Release(
                (
                    keys.alive(robot_id, "service"),
                    keys.command(robot_id),
                    keys.belief(robot_id),
                    keys.health(robot_id),
                    *input_keys(robot_id),
                )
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

    # -- refusals ----------------------------------------------------------------

    def _refuse(self, reason: str, now: float, **why: object) -> None:
        """Count an input no robot takes; one log line per reason per ``limits.log_interval``."""
        self.refused[reason] += 1
        last = self._refusal_logged.get(reason)
        if last is None or now >= last + self.limits.log_interval:
            self._refusal_logged[reason] = now
            log.warning(
                f"input refused: {reason.replace('_', ' ')}",
                reason=reason,
                total=self.refused[reason],
                **why,
            )

    def _invalid_key(self, key: str, now: float) -> None:
        self.refused["invalid_key"] += 1
        shown = key if len(key) <= 120 else key[:117] + "..."
        memo = hashlib.blake2b(key.encode(errors="replace"), digest_size=16).hexdigest()
        last = self._invalid_logged.get(memo)
        if last is not None and now < last + 60.0:
            return
        if last is None and len(self._invalid_logged) >= INVALID_KEYS_REMEMBERED:
            self._invalid_logged = {k: t for k, t in self._invalid_logged.items() if now < t + 60.0}
            if len(self._invalid_logged) >= INVALID_KEYS_REMEMBERED:
                return  # a flood of distinct keys: counted, not each logged
        self._invalid_logged[memo] = now
        log.warning(
            "sample on a key with no valid robot id: ignored",
            key=shown,
            total=self.refused["invalid_key"],
        )

    def _count_overflow(self, counts: Mapping[str, int], now: float) -> None:
        """Overflow drops, counted per robot; logged as one line for them all per ``log_interval``.

        An overload is the service's, not a robot's: a thousand robots behind one
        full queue make one line, not a thousand.
        """
        for robot_id, n in counts.items():
            robot = self.robots.get(robot_id)
            if robot is not None:
                robot.drops.note("overflow", now, n)
                self._overflow_since += n
                self._overflow_robots.add(robot_id)
            else:
                self.refused["overflow"] += n
        last = self._refusal_logged.get("overflow drops")
        if self._overflow_since and (last is None or now >= last + self.limits.log_interval):
            self._refusal_logged["overflow drops"] = now
            log.warning(
                "input dropped: overflow",
                cause="overflow",
                dropped=self._overflow_since,
                robots=len(self._overflow_robots),
                example=min(self._overflow_robots),
                queue_size=self.config.turns.queue_size,
            )
            self._overflow_since, self._overflow_robots = 0, set()

    # -- dispatch ----------------------------------------------------------------

    def _dispatch(self, batch: Iterable[Input], now: float) -> tuple[list[Action], set[str]]:
        """Results and liveliness first, then each robot's observations in stamp order.

        Returns what to do and the robots still to be polled: those the batch
        touched but whose observations did not end in a poll already.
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
                    member = keys.service_member_id(item.key) if self.share else None
                    if member is not None and item.kind == "alive":
                        self._on_member(member, item.alive, now, out)
                    else:
                        self._invalid_key(item.key, now)
                    continue
            kind = item.kind
            if kind == "belief":
                self._keep_snapshot(key.robot, item)
                continue
            if kind == "alive":
                robot = self._on_liveliness(key, item.alive, now, out)
            else:
                robot = self._robot(key.robot, now, out)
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
        return out, (touched - observations.keys()) if touched else touched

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

    # -- sharing the robots with other services ---------------------------------

    def _on_member(self, member: str, alive: bool, now: float, out: list[Action]) -> None:
        """A service sharing the robots came or went: let go of, and take, what changed hands."""
        if member == self._service_id or (member in self.members) == alive:
            return
        if alive:
            self.members.add(member)
        else:
            self.members.discard(member)
        gone = [r for r in self.robots if not self.owns(r)]
        for robot_id in gone:
            self._forget(robot_id, out)
            self.handed_over += 1
        served = len(self.robots)
        for robot_id in sorted(self.listed - self.robots.keys()):
            if self.owns(robot_id):
                self._serve(robot_id, now, out)
        self._admit_bridged(now, out)
        log.info(
            "services sharing the robots changed",
            service=member,
            alive=alive,
            services=len(self.members),
            let_go=len(gone),
            taken=len(self.robots) - served,
            served=len(self.robots),
        )

    def _keep_snapshot(self, robot_id: str, item: Input) -> None:
        """The robot's latest belief snapshot, kept for the service that may take it over."""
        snapshots = self._snapshots
        if item.size > len(item.payload):  # over the bus's payload cap: not kept whole
            return
        snapshots.pop(robot_id, None)
        snapshots[robot_id] = item.payload
        if len(snapshots) > SNAPSHOTS_REMEMBERED:
            del snapshots[next(iter(snapshots))]

    def _restore(self, robot: RobotDialogue) -> None:
        """A robot taken over continues from its last snapshot, when one is kept and fits."""
        payload = self._snapshots.get(robot.robot)
        if payload is None:
            return
        try:
            snapshot = decoder_for(BeliefSnapshot).decode(payload)
            robot.controller.restore(snapshot)
        except (msgspec.DecodeError, msgspec.ValidationError, PepperPomdpError) as exc:
            log.warning("belief snapshot not usable: the dialogue starts from b0", robot=robot.robot, error=str(exc))
            return
        self.restored += 1
        self._say("dialogue continued from its last belief snapshot", robot=robot.robot, turn=snapshot.turn)

    # -- health ------------------------------------------------------------------

    def _health(self, now: float, out: list[Action]) -> None:
        """Each robot's counters when they changed, and the fleet's, at most once per ``health_interval``."""
        interval = self.limits.health_interval
        for robot_id, robot in self.robots.items():
            version = robot.drops.version + robot.counts["lost"]
            sent = self._health_sent.get(robot_id, (0, float("-inf")))
            if sent[0] == version or now < sent[1] + interval:
                continue  # nothing new to say (a robot that never dropped anything says nothing)
            self._health_sent[robot_id] = (version, now)
            health = RobotHealth(
                robot=robot_id,
                dropped=dict(robot.drops.counts),
                observations=robot.counts["observations"],
                commands=robot.counts["commands"],
                lost=robot.counts["lost"],
                bridge_alive=robot.bridge_alive,
                stamp=self.clock(),
            )
            out.append(Publish(keys.health(robot_id), encode(health)))
        if self._service_health_key is None:
            return
        state = (
            len(self.robots),
            self.bridged,
            self.waiting,
            *self.refused.values(),
            self.evicted,
            self.expired,
        )
        sent_state, sent_at = self._service_sent
        if state != sent_state and now >= sent_at + interval:
            self._service_sent = (state, now)
            out.append(Publish(self._service_health_key, encode(self.service_health())))
