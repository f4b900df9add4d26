"""The dialogue service: one event loop serving any number of robots over zenoh.

The hot path: a thread per observation subscription takes the samples zenoh
has queued and, when the fleet's lock is free, has the fleet decide at once
in that thread (``_on_batch``); when it is busy they wait in the hand-off, which calls
``_on_batch`` on the loop once per batch (one ``call_soon_threadsafe``, no
task woken in between). Results and liveliness changes come by the hand-off
from zenoh's own threads. A batch is dispatched to the robots it names; only
those robots' deadlines are looked at again (a heap of deadlines and one loop
timer for the earliest), so the work per batch is proportional to the batch,
not to the number of robots served.

Who is served, and when a robot waits for room, is the fleet's to decide:
see ``dialogue.fleet`` (the service does no more than carry out what it
returns, and call it back at its deadlines and once a second).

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

With ``[fleet] share = true`` it also holds ``pepper/@service/{zenoh id}/shared``,
watches the others' (asking for those already there before it serves anyone,
the query bounded in time), and subscribes to ``pepper/*/state/belief``: the
fleet (``dialogue.fleet``) splits the robots among the services holding that
token and continues a robot it takes over from its last snapshot.
"""

from __future__ import annotations

import asyncio
import os
import threading
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import anyio
import structlog
import zenoh

from pepper_pomdp.config import ServiceConfig
from pepper_pomdp.dialogue.actions import Action, Expect, Hold, Release
from pepper_pomdp.dialogue.catalogue import catalogue_of
from pepper_pomdp.dialogue.fleet import Fleet
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.robot import Publish, RobotDialogue
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.runtime import sdnotify
from pepper_pomdp.runtime.bus import Bus, Inbound
from pepper_pomdp.runtime.health import CapSnapshot, RobotSnapshot, Snapshot, status_line
from pepper_pomdp.runtime.lifecycle import run_until_signalled
from pepper_pomdp.schemas import encode, keys
from pepper_pomdp.schemas.ownership import HAND_OVER_BY

if TYPE_CHECKING:
    from pepper_pomdp.runtime.metrics import MetricsEndpoint

__all__ = ["SERVICE_TOKEN_PREFIX", "DialogueService"]

log = structlog.get_logger("pepper_pomdp.service")

#: The service's own liveliness token is this plus its zenoh session id (``keys.service``).
SERVICE_TOKEN_PREFIX = keys.service("").rstrip("/")
#: Up to this many listed robots get subscriptions of their own; more share wildcard ones.
OWN_SUBSCRIPTIONS_UP_TO = 16
#: Seconds between two rounds of housekeeping (expiry, health, status, metrics).
HOUSEKEEPING_PERIOD = 1.0
#: A sample arriving within this long of the last one decided in zenoh's thread goes
#: through the loop instead: under load, batches on the loop beat one at a time.
INLINE_IDLE_GAP = 0.0002
#: Seconds the services already sharing the robots are asked for at start (the query is bounded:
#: a liveliness query was seen to hang inside zenoh).
MEMBERS_QUERY_TIMEOUT = 1.0
#: The attachment of a snapshot given to a joining service that its robot's service did not give.
HEARD = b"heard"
#: Seconds a service joining others waits for their robots' last belief snapshots.
SNAPSHOTS_QUERY_TIMEOUT = 1.0
#: Seconds a sharing service waits between subscribing and showing it shares (see ``run``).
SUBSCRIPTIONS_SETTLE = 0.5

# -- the service ------------------------------------------------------------------------


class DialogueService:
    """The fleet (``dialogue.fleet``) on the bus: subscriptions, the timer, the threads.

    The fleet decides; this carries out what it returns (puts, tokens, expected
    keys, releases) and calls it back at its next deadline and once a second
    for its housekeeping.
    """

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
        self.clock = clock
        self.fleet = Fleet(
            config,
            model,
            policy,
            robots=config.robots,
            clock=clock,
            new_id=new_id if new_id is not None else CommandIds(),
            limits=self.limits,
            share=config.fleet.share,
        )
        self.any_robot = self.fleet.any_robot
        self.listed = self.fleet.listed
        self.metrics_listen = metrics_listen
        if decide_in_callback is None:  # a diagnostic switch, for comparing the two hand-offs
            decide_in_callback = os.environ.get("PEPPER_POMDP_DECIDE_ON_LOOP", "") != "1"
        self.decide_in_callback = decide_in_callback
        #: The fleet: held by the loop's callbacks, and by a zenoh thread deciding inline.
        self._state = threading.Lock()
        self._loop_thread: int | None = None
        self._errors = 0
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
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = float("inf")
        self._gone: asyncio.Event | None = None  # set once every robot is handed over, when stopping
        self._overflow: dict[str, int] = {}  # filled on zenoh's threads (under _overflow_lock)
        self._overflow_lock = threading.Lock()
        self._status = ""
        self._housekeeping_handle: asyncio.TimerHandle | None = None
        self.snapshot = Snapshot()

    # What the fleet counts, under the names the service has always had.
    @property
    def robots(self) -> dict[str, RobotDialogue]:
        return self.fleet.robots

    @property
    def refused(self) -> dict[str, int]:
        return self.fleet.refused

    @property
    def expired(self) -> int:
        return self.fleet.expired

    @property
    def internal_errors(self) -> int:
        return self.fleet.internal_errors + self._errors

    def _now(self) -> float:
        return self._loop.time() if self._loop is not None else time.monotonic()

    # -- the loop ----------------------------------------------------------------

    async def run(self, *, task_status: anyio.abc.TaskStatus[None] = anyio.TASK_STATUS_IGNORED) -> None:
        caps = self.limits.payload_bytes.values()
        metrics = self.metrics
        bus: Bus[Inbound]
        try:
            async with Bus[Inbound](
                self.zenoh_config, capacity=self.config.turns.queue_size, max_payload=max(caps, default=None)
            ) as bus:
                self._bus = bus
                self._loop = asyncio.get_running_loop()
                assert bus.session is not None
                zid = str(bus.session.zid())
                self.token_key = keys.service(zid)
                bus.token(self.token_key)  # at once, whoever is served
                bus.handoff.on_drop = self._on_overflow
                # Subscribed before the others can see it share: a robot another hands over at
                # once is heard from that moment on (what comes before the start waits in the hand-off).
                self._subscribe(bus)
                members: list[str] | None = []
                if self.fleet.share:
                    # On a mesh of peers the subscriptions reach the robots' publishers by other
                    # links than the token reaches the other services by: give them a moment, or a
                    # reading sent just as a robot is handed over reaches the one letting it go only.
                    await anyio.sleep(SUBSCRIPTIONS_SETTLE)
                    bus.answer(keys.belief("*"), self._snapshot_replies)
                    bus.token(keys.service_member(zid))
                    members = await _members_now(bus)
                    if members is None or set(members) - {zid}:  # others serve the robots now
                        await self._fetch_snapshots(bus)
                with self._state:
                    self._carry_out(self.fleet.start(self._now(), service_id=zid, members=members))
                self._serve_catalogue(bus)
                self.snapshot = self._snapshot()  # the metrics are right from the start
                if metrics is not None:
                    metrics.snapshot = self.snapshot
                    metrics.fleet = self.fleet  # who shares the robots, read live
                self._loop_thread = threading.get_ident()
                bus.handoff.deliver_to(
                    self._on_batch, inline=self._state if self.decide_in_callback else None, idle_gap=INLINE_IDLE_GAP
                )
                self._housekeeping_handle = self._loop.call_later(HOUSEKEEPING_PERIOD, self._housekeeping, metrics)
                log.info(
                    "service ready",
                    robots=self.config.robots,
                    model=self.model.source,
                    policy=self.policy.method,
                    token=self.token_key,
                    metrics=self.metrics_listen,
                )
                sdnotify.ready(status_line(len(self.robots), {}, {}))
                task_status.started()
                try:
                    async with anyio.create_task_group() as tg:
                        tg.start_soon(sdnotify.watchdog_loop)
                        await anyio.sleep_forever()
                finally:
                    if self.fleet.share:
                        with anyio.CancelScope(shield=True):
                            await self._hand_over_all()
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

    async def _hand_over_all(self) -> None:
        """Stopping while sharing: every robot handed to the others at a turn boundary, within a bound."""
        sdnotify.stopping()
        gone = self._gone = asyncio.Event()
        with self._state:
            self._carry_out(self.fleet.leave(self._now()))
            self._arm()
        with anyio.move_on_after(HAND_OVER_BY + 0.5):
            await gone.wait()
        log.info("robots handed over", handed_over=self.fleet.handed_over, left=len(self.fleet.robots))

    def _subscribe(self, bus: Bus[Inbound]) -> None:
        if self.any_robot or len(self.listed) > OWN_SUBSCRIPTIONS_UP_TO:
            patterns = ["*"]  # one subscription per kind for every robot
        else:
            patterns = sorted(self.listed)
        for robot in patterns:
            bus.subscribe(keys.observation(robot, "*"), "obs", droppable=True)
            bus.subscribe(keys.result(robot), "result")
            bus.watch_liveliness(keys.alive(robot, "bridge"))
        if self.fleet.share:
            bus.watch_liveliness(keys.service_member("*"))
            bus.watch_liveliness(keys.service_leaving("*"))
            # Every robot's snapshots, many: drained like the observations, not called back on
            # zenoh's thread (a snapshot lost to an overflow is superseded by the next one).
            bus.subscribe(keys.belief("*"), "belief", droppable=True)
            bus.subscribe(keys.handover("*"), "handover")

    async def _fetch_snapshots(self, bus: Bus[Inbound]) -> None:
        """Joining others: the last snapshot of each robot they serve, for a take-over before its next turn."""
        with anyio.move_on_after(SNAPSHOTS_QUERY_TIMEOUT + 1.0):
            replies = await anyio.to_thread.run_sync(
                bus.fetch, keys.belief("*"), SNAPSHOTS_QUERY_TIMEOUT, abandon_on_cancel=True
            )
            with self._state:
                kept = self.fleet.keep_fetched(
                    (key, payload, None if note == HEARD else replier) for key, payload, replier, note in replies
                )
            log.info("belief snapshots fetched from the services sharing the robots", snapshots=kept)
            return
        log.warning("no answer in time with the other services' belief snapshots: a take-over may start from b0")

    def _snapshot_replies(self, key: str) -> list[tuple[str, bytes] | tuple[str, bytes, bytes]]:
        """The replies to a query of belief snapshots on ``key`` (the bus's answering thread), for a
        service that joins: the last one of each robot served that it covers, and, marked ``HEARD``
        (they say nothing of who serves the robot), the last one heard of each other robot."""
        try:
            asked = zenoh.KeyExpr(key)
        except Exception:  # not a key expression zenoh takes: nothing to say
            return []
        with self._state:
            served = [(keys.belief(s.robot), encode(s)) for s in self.fleet.served_snapshots()]
            heard = [(keys.belief(robot), payload) for robot, payload in self.fleet.heard_snapshots()]
        replies: list[tuple[str, bytes] | tuple[str, bytes, bytes]] = [
            (belief_key, payload) for belief_key, payload in served if asked.intersects(zenoh.KeyExpr(belief_key))
        ]
        replies += [(k, payload, HEARD) for k, payload in heard if asked.intersects(zenoh.KeyExpr(k))]
        return replies

    def _serve_catalogue(self, bus: Bus[Inbound]) -> None:
        """A queryable for the catalogue of every robot served, and one put of it now."""
        shared = self.any_robot or len(self.listed) > OWN_SUBSCRIPTIONS_UP_TO
        for robot in ["*"] if shared else sorted(self.listed):
            bus.answer(keys.catalogue(robot), self._catalogue_replies)
        announced = [keys.catalogue(r) for r in sorted(self.listed)] + ([keys.catalogue("*")] if self.any_robot else [])
        for key in announced:
            bus.put(key, self._catalogue_payload, reliable=True)
        log.info(
            "catalogue served",
            version=self.catalogue.version,
            phrases=len(self.catalogue.vocabulary),
            actions=len(self.catalogue.actions),
        )

    def _catalogue_replies(self, key: str) -> list[tuple[str, bytes]]:
        """The replies to a catalogue query on ``key`` (the bus's answering thread: reads only what never changes).

        A key naming a robot: its catalogue if that robot may be served. A key with
        a wildcard for the robot: one reply per listed robot it covers (robots taken
        on the fly are not listed).
        """
        try:
            asked = zenoh.KeyExpr(key)
        except Exception:  # not a key expression zenoh takes: nothing to say
            return []
        try:
            robot = keys.robot_of(key)
        except ValueError:
            robot = "*"
        if keys.is_robot_id(robot):
            robots = [robot] if robot in self.listed or self.any_robot else []
        else:  # a wildcard asks for every robot
            robots = sorted(self.listed)
        return [
            (keys.catalogue(r), self._catalogue_payload)
            for r in robots
            if asked.intersects(zenoh.KeyExpr(keys.catalogue(r)))
        ]

    def _on_overflow(self, item: Inbound) -> None:
        """The hand-off dropped ``item`` (on a zenoh thread, under its lock): count it by robot."""
        if item.kind != "obs":
            return  # another service's belief snapshot: the next one supersedes it
        parts = item.key.split("/", 2)
        robot = parts[1] if len(parts) > 2 and keys.is_robot_id(parts[1]) else ""
        with self._overflow_lock:
            self._overflow[robot] = self._overflow.get(robot, 0) + 1

    def _on_batch(self, batch: list[Inbound]) -> None:
        """One batch from the hand-off: the fleet decides, this carries it out, re-arms the timer.

        Called with ``_state`` held: on the loop, or inline on the zenoh thread that
        received the sample (then the timer is re-armed by the loop, if it must be).
        """
        try:
            self._carry_out(self.fleet.handle(batch, self._now()))
        except Exception:
            self._errors += 1
            log.exception("internal error; the service goes on")
        if threading.get_ident() == self._loop_thread:
            self._arm()
        else:
            deadline = self.fleet.next_deadline()
            if deadline is not None and deadline < self._timer_at and self._loop is not None:
                self._timer_at = deadline  # asked for once until the loop has armed it
                self._loop.call_soon_threadsafe(self._arm_locked)

    def _arm_locked(self) -> None:
        with self._state:
            self._timer_at = float("inf") if self._timer is None else self._timer.when()
            self._arm()

    def handle(self, batch: Iterable[Inbound], now: float) -> list[Publish]:
        """What the fleet publishes for one batch (for callers without the loop; ``fleet`` gives all it asks)."""
        return [a for a in self.fleet.handle(batch, now) if type(a) is Publish]

    def tick(self, now: float) -> list[Publish]:
        """What the fleet publishes on closing what is due by ``now`` (for callers without the loop)."""
        return [a for a in self.fleet.tick(now) if type(a) is Publish]

    def next_deadline(self) -> float | None:
        return self.fleet.next_deadline()

    def _arm(self) -> None:
        """One loop timer, for the fleet's earliest deadline."""
        when = self.fleet.next_deadline()
        if when is None or self._loop is None:
            return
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
                self._carry_out(self.fleet.tick(self._now()))
            except Exception:
                self._errors += 1
                log.exception("internal error; the service goes on")
            self._arm()

    def _carry_out(self, actions: list[Action]) -> None:
        """What the fleet asked for, on the bus. Congestion control per key, so that no slow
        peer ever blocks the loop:

        - commands: DROP, at interactive-high priority (ahead of every data-priority
          sample on the link). A command lost on a congested link is caught by the
          command timeout like one the robot never answered;
        - belief snapshots and health: DROP at data priority; the next one supersedes it.
        """
        bus = self._bus
        if bus is None:
            return
        for action in actions:
            if type(action) is Publish:
                bus.put(action.key, action.payload, urgent=action.urgent)
            elif isinstance(action, Hold):
                bus.token(action.key)
            elif isinstance(action, Expect):
                bus.expect(list(action.keys))
            elif isinstance(action, Release):
                bus.release(list(action.keys))
        if self._gone is not None and self.fleet.gone and self._loop is not None:
            # Once the last hand-overs are put (this may run on a zenoh thread).
            self._loop.call_soon_threadsafe(self._gone.set)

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
            with self._overflow_lock:
                overflow, self._overflow = self._overflow, {}
            self._carry_out(self.fleet.housekeep(self._now(), overflow))
            self._arm()  # a robot admitted here may have a deadline
            self._update_status()
            self.snapshot = self._snapshot()
            if metrics is not None:
                metrics.snapshot = self.snapshot
        except Exception:
            self._errors += 1
            log.exception("internal error in housekeeping; the service goes on")

    def _update_status(self) -> None:
        text = status_line(len(self.robots), self.fleet.dropped(), self.refused, self.fleet.waiting)
        if text != self._status:
            self._status = text
            sdnotify.status(text)

    def _snapshot(self) -> Snapshot:
        fleet = self.fleet
        return Snapshot(
            robots=tuple(
                RobotSnapshot(r, dict(d.drops.counts), d.counts["observations"], d.counts["commands"], d.counts["lost"])
                for r, d in fleet.robots.items()
            ),
            refused=dict(fleet.refused),
            expired=fleet.expired,
            fleet=CapSnapshot(
                served=len(fleet.robots),
                listed=len(fleet.listed),
                bridged=fleet.bridged,
                cap=self.limits.robots if fleet.any_robot else 0,
                waiting=fleet.waiting,
                evicted=fleet.evicted,
            ),
        )


async def _members_now(bus: Bus[Inbound]) -> list[str] | None:
    """The ids of the services holding their sharing token now, asked once, within a bound (None: no answer)."""
    found = await bus.tokens_now(keys.service_member("*"), within=MEMBERS_QUERY_TIMEOUT)
    if found is None:
        log.warning("no answer in time to who shares the robots: waiting for the others' hand-overs")
        return None
    return sorted(m for key in found if (m := keys.service_member_id(key)) is not None)


async def serve(service: DialogueService) -> None:
    """Run until SIGINT or SIGTERM; stop cleanly."""
    await run_until_signalled(service.run)
