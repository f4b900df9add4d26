"""The dialogue service: one event loop serving any number of robots over zenoh.

The hot path: a thread per observation subscription takes the samples zenoh
has queued and, when the robots' lock is free, decides at once in that thread
(``_on_batch``); when it is busy they wait in the hand-off, which calls
``_on_batch`` on the loop once per batch (one ``call_soon_threadsafe``, no
task woken in between). Results and liveliness changes come by the hand-off
from zenoh's own threads. A batch is dispatched to the robots it names; only
those robots' deadlines are looked at again (a heap of deadlines and one loop
timer for the earliest), so the work per batch is proportional to the batch,
not to the number of robots served.

Who is served:

- robots listed in ``robots`` always, from the start, whatever else arrives;
- with ``"*"`` in ``robots``, any other valid robot id as it first speaks, up
  to ``limits.robots`` at once; one idle for ``limits.idle_expiry`` seconds,
  with no bridge up, is forgotten (its token and publishers go), making room
  for others;
- a key whose robot id is not valid (``schemas.keys``) is never served and
  never used to build another key: it is counted, and logged once per key
  per minute.

The service answers ``pepper/{robot}/cfg/catalogue`` for every robot it
serves (a queryable per listed robot, or one on the wildcard key that
answers any valid robot id when it serves any), with the ``Catalogue`` of
its configuration and model: the vocabulary and actions the bridges use.
It also puts that catalogue once at start, so that bridges already up
fetch it again.

The service holds ``pepper/@service/{zenoh id}`` for as long as it runs,
from before it is ready. ``@service`` is a verbatim chunk: no wildcard
matches it (so it never answers ``pepper/*/alive/*`` or ``pepper/**``) and
no robot id can be it.
"""

from __future__ import annotations

import asyncio
import hashlib
import heapq
import itertools
import os
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import anyio
import structlog
import zenoh

from pepper_pomdp import __version__
from pepper_pomdp.config import ServiceConfig
from pepper_pomdp.dialogue.catalogue import catalogue_of
from pepper_pomdp.dialogue.evidence import check_against_model
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.robot import Publish, RobotDialogue
from pepper_pomdp.errors import PepperPomdpError
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.io.policy_file import load_policy
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.pomdp.solvers import default_policy
from pepper_pomdp.runtime import sdnotify
from pepper_pomdp.runtime.bus import Bus, Inbound
from pepper_pomdp.runtime.health import (
    RobotHealth,
    RobotSnapshot,
    Snapshot,
    health_key,
    status_line,
)
from pepper_pomdp.runtime.lifecycle import run_until_signalled
from pepper_pomdp.schemas import OBSERVATION_TYPES, encode, keys

if TYPE_CHECKING:
    from pepper_pomdp.runtime.metrics import MetricsEndpoint

__all__ = ["SERVICE_TOKEN_PREFIX", "DialogueService", "load_brain", "policy_cache_path"]

log = structlog.get_logger("pepper_pomdp.service")

#: The service's own liveliness token is this plus its zenoh session id.
SERVICE_TOKEN_PREFIX = f"{keys.PREFIX}/@service"
#: Up to this many listed robots get subscriptions of their own; more share wildcard ones.
OWN_SUBSCRIPTIONS_UP_TO = 16
#: Seconds between two rounds of housekeeping (expiry, health, status, metrics).
HOUSEKEEPING_PERIOD = 1.0
#: A sample arriving within this long of the last one decided in zenoh's thread goes
#: through the loop instead: under load, batches on the loop beat one at a time.
INLINE_IDLE_GAP = 0.0002
#: Invalid keys remembered for "once per key per minute"; beyond, they are only counted.
INVALID_KEYS_REMEMBERED = 4096

# -- the model and policy -------------------------------------------------------------


def policy_cache_path(model: Model) -> Path:
    """Where a policy trained at start for ``model`` is kept: the user's cache directory."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pepper-pomdp" / "policies" / f"{model.content_hash()[:32]}-qlearning-seed0-{__version__}.json"


def load_brain(config: ServiceConfig) -> tuple[Model, Policy]:
    """The model and policy the configuration names.

    With no policy file, Q-learning (seed 0) is trained at the first start and
    cached by the model's content hash, so later starts load it in milliseconds.
    """
    model = load_model(config.model)
    for note in model.notes:
        log.info("model loaded with rescaled rows", note=note)
    check_against_model(config, model)
    if config.policy:
        return model, load_policy(config.policy, model)
    cached = policy_cache_path(model)
    if cached.is_file():
        try:
            return model, load_policy(cached, model)
        except PepperPomdpError as exc:
            log.warning("cached policy unusable; training again", path=str(cached), error=str(exc))
    log.info("no policy file: training Q-learning with seed 0", cache=str(cached))
    policy = default_policy(model)
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        policy.save(cached)  # atomic: a concurrent start reads the old file or the whole new one
    except (OSError, PepperPomdpError) as exc:  # a read-only home, a full disk: serve all the same
        log.info("policy not cached", path=str(cached), error=str(exc))
    return model, policy


# -- the service ------------------------------------------------------------------------


class DialogueService:
    def __init__(
        self,
        config: ServiceConfig,
        zenoh_config: zenoh.Config,
        model: Model,
        policy: Policy,
        *,
        metrics_listen: str | None = None,
        decide_in_callback: bool | None = None,
        clock: Callable[[], float] = time.time,
        new_id: Callable[[], str] | None = None,
    ) -> None:
        self.config = config
        self.zenoh_config = zenoh_config
        self.model = model
        self.policy = policy
        self.limits = config.limits
        #: What the robots' bridges get on pepper/{robot}/cfg/catalogue (ConfigError over its bounds).
        self.catalogue = catalogue_of(config, model)
        self._catalogue_payload = encode(self.catalogue)
        self._result_cap = config.limits.payload_cap("result")
        self.any_robot = "*" in config.robots
        self.listed = frozenset(r for r in config.robots if r != "*")
        self.robots: dict[str, RobotDialogue] = {}
        self.clock = clock
        self.new_id = new_id if new_id is not None else CommandIds()
        self.internal_errors = 0
        self.expired = 0
        #: Inputs no robot took, by reason (see ``runtime.metrics``).
        self.refused: dict[str, int] = dict.fromkeys(("invalid_key", "robot_cap", "not_served", "overflow"), 0)
        self.metrics_listen = metrics_listen
        if decide_in_callback is None:  # a diagnostic switch, for comparing the two hand-offs
            decide_in_callback = os.environ.get("PEPPER_POMDP_DECIDE_ON_LOOP", "") != "1"
        self.decide_in_callback = decide_in_callback
        #: The robots' state: held by the loop's callbacks, and by a zenoh thread deciding inline.
        self._state = threading.Lock()
        self._loop_thread: int | None = None
        self.metrics: MetricsEndpoint | None = None
        if metrics_listen:
            # prometheus-client is imported only when asked for. Listening from here, so that
            # a bad or taken address is refused in one line before anything starts.
            from pepper_pomdp.runtime.metrics import MetricsEndpoint

            self.metrics = MetricsEndpoint(metrics_listen)
            self.metrics.start()
        self.token_key: str | None = None
        self._bus: Bus[Inbound] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._last_input: dict[str, float] = {}  # robots created on the fly → monotonic time of their last input
        self._deadlines: list[tuple[float, int, str]] = []
        self._due: dict[str, float] = {}  # robot → the deadline its valid heap entry carries
        self._tiebreak = itertools.count()
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = float("inf")
        self._overflow: dict[str, int] = {}  # filled on zenoh's threads (under _overflow_lock)
        self._overflow_lock = threading.Lock()
        #: Overflow drops since the last line about them, and the robots they were for.
        self._overflow_since = 0
        self._overflow_robots: set[str] = set()
        self._invalid_logged: dict[str, float] = {}
        #: Keys already taken apart, of robots served (a key is parsed once, not per sample).
        self._parsed: dict[str, keys.BusKey] = {}
        self._parsed_cap = 8 * (len(self.listed) + (self.limits.robots if self.any_robot else 0)) + 64
        self._refusal_logged: dict[str, float] = {}
        self._health_sent: dict[str, tuple[int, float]] = {}
        self._status = ""
        self._housekeeping_handle: asyncio.TimerHandle | None = None
        self.snapshot = Snapshot()

    def _now(self) -> float:
        return self._loop.time() if self._loop is not None else time.monotonic()

    # -- per-robot state -------------------------------------------------------

    def _robot(self, robot_id: str, now: float) -> RobotDialogue | None:
        """The robot's dialogue, made on its first input if it may be served; None if not."""
        robot = self.robots.get(robot_id)
        if robot is not None:
            if robot_id in self._last_input:
                self._last_input[robot_id] = now
            return robot
        listed = robot_id in self.listed
        if not listed:
            if not self.any_robot:
                self.refused["not_served"] += 1  # another service's robot on a shared wildcard: not ours
                return None
            if len(self._last_input) >= self.limits.robots:
                self._refuse("robot_cap", now, robot=robot_id, limit=self.limits.robots)
                return None
        robot = self.robots[robot_id] = RobotDialogue(
            robot_id, self.config, self.model, self.policy, clock=self.clock, new_id=self.new_id, limits=self.limits,
        )
        if not listed:
            self._last_input[robot_id] = now
        if self._bus is not None:
            self._bus.token(keys.alive(robot_id, "service"))
            self._bus.expect(self._input_keys(robot_id))
        log.info("serving robot", robot=robot_id, listed=listed)
        return robot

    @staticmethod
    def _input_keys(robot_id: str) -> list[str]:
        """The keys a robot's input arrives on: one per modality, and its results."""
        return [*(keys.observation(robot_id, m) for m in OBSERVATION_TYPES), keys.result(robot_id)]

    def _forget(self, robot_id: str) -> None:
        self._parsed = {k: v for k, v in self._parsed.items() if v.robot != robot_id}
        self.robots.pop(robot_id, None)
        self._last_input.pop(robot_id, None)
        self._due.pop(robot_id, None)
        self._health_sent.pop(robot_id, None)
        if self._bus is not None:
            self._bus.release([keys.alive(robot_id, "service"), keys.command(robot_id), keys.belief(robot_id),
                               health_key(robot_id), *self._input_keys(robot_id)])
        self.expired += 1
        log.info("robot forgotten after idling", robot=robot_id, idle_expiry=self.limits.idle_expiry)

    def _refuse(self, reason: str, now: float, **why: object) -> None:
        """Count an input no robot takes; one log line per reason per ``limits.log_interval``."""
        self.refused[reason] += 1
        last = self._refusal_logged.get(reason)
        if last is None or now >= last + self.limits.log_interval:
            self._refusal_logged[reason] = now
            log.warning(f"input refused: {reason.replace('_', ' ')}", reason=reason, total=self.refused[reason], **why)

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
        log.warning("sample on a key with no valid robot id: ignored", key=shown, total=self.refused["invalid_key"])

    # -- the loop ----------------------------------------------------------------

    async def run(self, *, task_status: anyio.abc.TaskStatus[None] = anyio.TASK_STATUS_IGNORED) -> None:
        caps = self.limits.payload_bytes.values()
        metrics = self.metrics
        bus: Bus[Inbound]
        try:
            async with Bus[Inbound](self.zenoh_config, capacity=self.config.turns.queue_size,
                                    max_payload=max(caps, default=None)) as bus:
                self._bus = bus
                self._loop = asyncio.get_running_loop()
                assert bus.session is not None
                self.token_key = f"{SERVICE_TOKEN_PREFIX}/{bus.session.zid()}"
                bus.token(self.token_key)  # at once, whoever is served
                bus.handoff.on_drop = self._on_overflow
                self._subscribe(bus)
                self._serve_catalogue(bus)
                now = self._now()
                for robot in sorted(self.listed):
                    self._robot(robot, now)
                self.snapshot = self._snapshot()  # the metrics are right from the start
                if metrics is not None:
                    metrics.snapshot = self.snapshot
                self._loop_thread = threading.get_ident()
                bus.handoff.deliver_to(self._on_batch, inline=self._state if self.decide_in_callback else None,
                                       idle_gap=INLINE_IDLE_GAP)
                self._housekeeping_handle = self._loop.call_later(HOUSEKEEPING_PERIOD, self._housekeeping, metrics)
                log.info("service ready", robots=self.config.robots, model=self.model.source, policy=self.policy.method,
                         token=self.token_key, metrics=self.metrics_listen)
                sdnotify.ready(status_line(len(self.robots), {}, {}))
                task_status.started()
                try:
                    async with anyio.create_task_group() as tg:
                        tg.start_soon(sdnotify.watchdog_loop)
                        await anyio.sleep_forever()
                finally:
                    if self._housekeeping_handle is not None:
                        self._housekeeping_handle.cancel()
                    if self._timer is not None:
                        self._timer.cancel()
                    sdnotify.stopping()
                    bus.handoff.stop()
                    with self._state:  # an inline decision under way ends before the bus closes
                        self._bus = None
        finally:
            if metrics is not None:
                metrics.stop()

    def _subscribe(self, bus: Bus[Inbound]) -> None:
        if self.any_robot or len(self.listed) > OWN_SUBSCRIPTIONS_UP_TO:
            patterns = ["*"]  # one subscription per kind for every robot
        else:
            patterns = sorted(self.listed)
        for robot in patterns:
            bus.subscribe(keys.observation(robot, "*"), "obs", droppable=True)
            bus.subscribe(keys.result(robot), "result")
            bus.watch_liveliness(keys.alive(robot, "bridge"))

    def _serve_catalogue(self, bus: Bus[Inbound]) -> None:
        """A queryable for the catalogue of every robot served, and one put of it now."""
        shared = self.any_robot or len(self.listed) > OWN_SUBSCRIPTIONS_UP_TO
        for robot in ["*"] if shared else sorted(self.listed):
            bus.answer(keys.catalogue(robot), self._catalogue_replies)
        announced = [keys.catalogue(r) for r in sorted(self.listed)] + ([keys.catalogue("*")] if self.any_robot else [])
        for key in announced:
            bus.put(key, self._catalogue_payload, reliable=True)
        log.info("catalogue served", version=self.catalogue.version, phrases=len(self.catalogue.vocabulary),
                 actions=len(self.catalogue.actions))

    def _catalogue_replies(self, key: str) -> list[tuple[str, bytes]]:
        """The replies to a catalogue query on ``key`` (the bus's answering thread: reads only what never changes).

        A key naming a robot: its catalogue if that robot is served. A key with a
        wildcard for the robot: one reply per listed robot it covers (robots taken
        on the fly are not listed).
        """
        try:
            asked = zenoh.KeyExpr(key)
        except Exception:  # not a key expression zenoh takes: nothing to say
            return []
        parts = key.split("/")
        if len(parts) > 1 and keys.is_robot_id(parts[1]):
            robots = [parts[1]] if parts[1] in self.listed or self.any_robot else []
        else:
            robots = sorted(self.listed)
        return [(keys.catalogue(r), self._catalogue_payload) for r in robots
                if asked.intersects(zenoh.KeyExpr(keys.catalogue(r)))]

    def _on_overflow(self, item: Inbound) -> None:
        """The hand-off dropped ``item`` (on a zenoh thread, under its lock): count it by robot."""
        parts = item.key.split("/", 2)
        robot = parts[1] if len(parts) > 2 and keys.is_robot_id(parts[1]) else ""
        with self._overflow_lock:
            self._overflow[robot] = self._overflow.get(robot, 0) + 1

    def _on_batch(self, batch: list[Inbound]) -> None:
        """One batch from the hand-off: dispatch, publish, re-arm the timer.

        Called with ``_state`` held: on the loop, or inline on the zenoh thread that
        received the sample (then the timer is re-armed by the loop, if it must be).
        """
        try:
            now = self._now()
            out, touched = self._dispatch(batch, now)
            out += self._poll(touched, now)
            self._publish(out)
        except Exception:
            self.internal_errors += 1
            log.exception("internal error; the service goes on")
        if threading.get_ident() == self._loop_thread:
            self._arm()
        elif self._deadlines and self._deadlines[0][0] < self._timer_at and self._loop is not None:
            self._timer_at = self._deadlines[0][0]  # asked for once until the loop has armed it
            self._loop.call_soon_threadsafe(self._arm_locked)

    def _arm_locked(self) -> None:
        with self._state:
            self._timer_at = float("inf") if self._timer is None else self._timer.when()
            self._arm()

    def handle(self, batch: Iterable[Inbound], now: float) -> list[Publish]:
        """Dispatch one batch and close what it made due (for callers without the loop)."""
        out, touched = self._dispatch(batch, now)
        return out + self._poll(touched, now)

    def tick(self, now: float) -> list[Publish]:
        """Close what is due by ``now`` for the robots whose deadlines have passed."""
        due: set[str] = set()
        heap = self._deadlines
        while heap and heap[0][0] <= now:
            deadline, _, robot_id = heapq.heappop(heap)
            if self._due.get(robot_id) == deadline:
                del self._due[robot_id]
                due.add(robot_id)
        return self._poll(due, now)

    def next_deadline(self) -> float | None:
        """The earliest time ``tick`` has something to do."""
        self._arm()
        return self._deadlines[0][0] if self._deadlines else None

    def _dispatch(self, batch: Iterable[Inbound], now: float) -> tuple[list[Publish], set[str]]:
        """Results and liveliness first, then each robot's observations in stamp order.

        Returns what to publish and the robots still to be polled: those the
        batch touched but whose observations did not end in a poll already.
        """
        out: list[Publish] = []
        observations: dict[str, list[tuple[str, Inbound]]] = defaultdict(list)
        result_cap = self._result_cap
        touched: set[str] = set()
        parsed = self._parsed
        for item in batch:
            key = parsed.get(item.key)
            if key is None:
                try:
                    key = keys.parse(item.key)
                except ValueError:
                    self._invalid_key(item.key, now)
                    continue
            robot = self._robot(key.robot, now)
            if robot is None:
                continue
            if len(parsed) < self._parsed_cap:  # keys of robots served only: bounded
                parsed[item.key] = key
            if item.kind == "obs":  # checked against its cap by the robot, in arrival order
                observations[key.robot].append((key.name, item))
                continue
            touched.add(key.robot)
            try:
                if item.kind == "alive":
                    out += robot.on_bridge(item.alive, now)
                elif item.size > result_cap:
                    robot.drop("over_cap", now, key=item.key, error=f"payload of {item.size} bytes, over the cap of {result_cap}")
                else:
                    out += robot.on_result(item.payload, now)
            except Exception:
                self._internal_error(key.robot, item.key)
        robots = self.robots
        for robot_id, items in observations.items():
            try:
                out += robots[robot_id].observe_batch(items, now)  # ends with a poll at ``now``
            except Exception:
                self._internal_error(robot_id, keys.observation(robot_id, "*"))
                touched.add(robot_id)
            else:
                self._note_deadline(robot_id)
        return out, touched - observations.keys()

    def _poll(self, robot_ids: Iterable[str], now: float) -> list[Publish]:
        """Close what is due for these robots, and note their next deadlines."""
        out: list[Publish] = []
        for robot_id in robot_ids:
            robot = self.robots.get(robot_id)
            if robot is None:
                continue
            try:
                out += robot.poll(now)
            except Exception:
                self._internal_error(robot_id, keys.observation(robot_id, "*"))
            self._note_deadline(robot_id)
        return out

    def _note_deadline(self, robot_id: str) -> None:
        deadline = self.robots[robot_id].deadline()
        if deadline is None:
            self._due.pop(robot_id, None)
        elif self._due.get(robot_id) != deadline:
            self._due[robot_id] = deadline
            heapq.heappush(self._deadlines, (deadline, next(self._tiebreak), robot_id))

    def _arm(self) -> None:
        """One loop timer, for the earliest deadline of any robot."""
        heap = self._deadlines
        while heap and self._due.get(heap[0][2]) != heap[0][0]:
            heapq.heappop(heap)  # superseded: that robot's deadline moved or went
        if not heap or self._loop is None:
            return
        when = heap[0][0]
        if self._timer is not None and self._timer_at <= when:
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer_at = when
        self._timer = self._loop.call_at(when, self._on_timer)

    def _on_timer(self) -> None:
        with self._state:
            self._timer, self._timer_at = None, float("inf")
            try:
                self._publish(self.tick(self._now()))
            except Exception:
                self.internal_errors += 1
                log.exception("internal error; the service goes on")
            self._arm()

    def _internal_error(self, robot: str, key: str) -> None:
        """A bug met while handling one robot's input is logged; the service goes on."""
        self.internal_errors += 1
        log.exception("internal error; the service goes on", robot=robot, key=key)

    def _publish(self, out: list[Publish]) -> None:
        """Congestion control per key, so that no slow peer ever blocks the loop:

        - commands: DROP, at interactive-high priority (ahead of every data-priority
          sample on the link). A command lost on a congested link is caught by the
          command timeout like one the robot never answered;
        - belief snapshots and health: DROP at data priority; the next one supersedes it.
        """
        bus = self._bus
        if bus is None:
            return
        for message in out:
            bus.put(message.key, message.payload, urgent=message.urgent)

    # -- housekeeping: expiry, health, status, metrics ----------------------------------

    def _housekeeping(self, metrics: MetricsEndpoint | None) -> None:
        loop = self._loop
        if loop is None:
            return
        with self._state:
            self._housekeep(metrics)
        self._housekeeping_handle = loop.call_later(HOUSEKEEPING_PERIOD, self._housekeeping, metrics)

    def _housekeep(self, metrics: MetricsEndpoint | None) -> None:
        try:
            now = self._now()
            self._count_overflow(now)
            self._expire(now)
            self._send_health(now)
            self._update_status()
            self.snapshot = self._snapshot()
            if metrics is not None:
                metrics.snapshot = self.snapshot
        except Exception:
            self.internal_errors += 1
            log.exception("internal error in housekeeping; the service goes on")

    def _count_overflow(self, now: float) -> None:
        """Overflow drops, counted per robot; logged as one line for them all per ``log_interval``.

        An overload is the service's, not a robot's: a thousand robots behind one
        full queue make one line, not a thousand.
        """
        with self._overflow_lock:
            counts, self._overflow = self._overflow, {}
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
            log.warning("input dropped: overflow", cause="overflow", dropped=self._overflow_since,
                        robots=len(self._overflow_robots), example=min(self._overflow_robots),
                        queue_size=self.config.turns.queue_size)
            self._overflow_since, self._overflow_robots = 0, set()

    def _expire(self, now: float) -> None:
        if self.limits.idle_expiry <= 0:
            return
        limit = now - self.limits.idle_expiry
        # A robot whose bridge is up is a robot, however quiet: forgetting it would take away
        # the token its bridge watches, and send the robot to its safe idle.
        idle = [r for r, t in self._last_input.items()
                if t < limit and self.robots[r].pending is None and not self.robots[r].bridge_alive]
        for robot_id in idle:
            self._forget(robot_id)

    def _send_health(self, now: float) -> None:
        interval = self.limits.health_interval
        bus = self._bus
        if bus is None:
            return
        for robot_id, robot in self.robots.items():
            version = robot.drops.version + robot.counts["lost"]
            sent = self._health_sent.get(robot_id, (0, float("-inf")))
            if sent[0] == version or now < sent[1] + interval:
                continue  # nothing new to say (a robot that never dropped anything says nothing)
            self._health_sent[robot_id] = (version, now)
            health = RobotHealth(robot=robot_id, dropped=dict(robot.drops.counts), observations=robot.counts["observations"],
                                 commands=robot.counts["commands"], lost=robot.counts["lost"],
                                 bridge_alive=robot.bridge_alive, stamp=self.clock())
            bus.put(health_key(robot_id), encode(health))

    def _update_status(self) -> None:
        dropped: dict[str, int] = defaultdict(int)
        for robot in self.robots.values():
            for cause, n in robot.drops.counts.items():
                dropped[cause] += n
        text = status_line(len(self.robots), dropped, self.refused)
        if text != self._status:
            self._status = text
            sdnotify.status(text)

    def _snapshot(self) -> Snapshot:
        return Snapshot(
            robots=tuple(
                RobotSnapshot(r, dict(d.drops.counts), d.counts["observations"], d.counts["commands"], d.counts["lost"])
                for r, d in self.robots.items()
            ),
            refused=dict(self.refused),
            expired=self.expired,
        )


async def serve(service: DialogueService) -> None:
    """Run until SIGINT or SIGTERM; stop cleanly."""
    await run_until_signalled(service.run)
