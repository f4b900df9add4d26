"""All zenoh I/O of the service: the session, subscriptions, publications, liveliness.

Samples cross into the event loop in exactly one place, ``Handoff``.
Observations, the many, are drained: zenoh queues them in a channel
without the GIL, and a thread per subscription takes all that came and
hands them on in one go, deciding at once when the robots' lock is free.
Results and liveliness changes, the few, call back on zenoh's thread,
which appends to a deque under a lock and wakes the loop once per batch
(``call_soon_threadsafe`` only when the loop is not already due to look).

Overflow rule: items pushed as droppable (observations) are bounded
(``capacity``); when the loop falls that far behind, the *oldest* is dropped
and counted — a dialogue cares about what the user does now. Action results
and liveliness changes are few and are never dropped.

Publishing never waits on a slow peer unless a key asks for it (``put``'s
``reliable``): each key's congestion control is chosen by its publisher.

Queries (``answer``) are answered on one thread of the bus's own, never on
zenoh's: zenoh's callback only queues the query (at most ``QUERY_BACKLOG``;
beyond, a query is let go unanswered and its querier's timeout tells it).
"""

from __future__ import annotations

import asyncio
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import anyio
import msgspec
import structlog
import zenoh

from .zenoh_config import open_session

__all__ = ["Bus", "Handoff", "Inbound"]

log = structlog.get_logger("pepper_pomdp.bus")

T = TypeVar("T")

#: Samples a drained subscription's channel holds while its drainer is busy (zenoh's
#: receiving thread waits beyond that: the overflow rule applies well before).
DRAIN_CHANNEL = 1 << 16
#: At most this many samples looked at in one go (beyond the hand-off's capacity, the oldest are dropped).
DRAIN_LIMIT = 1 << 16
#: Queries waiting for the answering thread; beyond, they go unanswered.
QUERY_BACKLOG = 256

#: What answers a query: the (key, payload) replies for the query's key expression (may be none).
#: The replies to a query: (key, payload), or (key, payload, attachment) where a reply says more.
Responder = Callable[[str], Sequence[tuple[str, bytes] | tuple[str, bytes, bytes]]]
#: A reply fetched: (key, payload, the zenoh id of the session that answered it or None, its attachment or None).
Fetched = tuple[str, bytes, str | None, bytes | None]


class Inbound(msgspec.Struct, frozen=True):
    """One zenoh sample or liveliness change as the loop sees it.

    ``kind`` is the label its subscription was declared with (``Bus.subscribe``),
    or ``"alive"`` for a liveliness change.
    """

    kind: str
    key: str
    payload: bytes
    bus_stamp: float | None
    arrival: float  # Unix time at which the producing thread made it
    alive: bool = True
    #: The payload's size in bytes; over ``Bus.max_payload`` the payload itself is left behind.
    size: int = 0


class Handoff(Generic[T]):
    """Thread-safe, batching hand-off of items of any type from other threads to the event loop.

    ``push(item, droppable=True)`` items are bounded by ``capacity`` (the oldest
    is dropped, counted and given to ``on_drop``, called under the lock: keep it
    to a counter); every other item is kept. A batch holds the kept items first,
    then the droppable ones, each in arrival order.

    The loop takes batches either by awaiting ``batch()`` or, with
    ``deliver_to(callback)``, by having ``callback(items)`` called on the loop
    once per batch (one ``call_soon_threadsafe``, no task to wake in between).
    """

    def __init__(self, capacity: int, on_drop: Callable[[T], None] | None = None) -> None:
        self.capacity = capacity
        self.dropped = 0
        self.on_drop = on_drop
        self._lock = threading.Lock()
        self._data: deque[T] = deque()
        self._control: deque[T] = deque()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._event: asyncio.Event | None = None
        self._callback: Callable[[list[T]], object] | None = None
        self._inline: threading.Lock | None = None
        self._idle_gap = 0.0
        self._inline_ended = float("-inf")
        self._wake_due = False

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    def deliver_to(
        self,
        callback: Callable[[list[T]], object],
        *,
        inline: threading.Lock | None = None,
        idle_gap: float = 0.0,
    ) -> None:
        """From now on, call ``callback(items)`` on the loop for every batch (call it on the loop).

        With ``inline`` (the lock of whatever ``callback`` touches), an item pushed
        while that lock is free and nothing waits here is given to ``callback([item])``
        at once, in the pushing thread, under the lock: no loop wake on the way. When
        the lock is busy or items wait, the item queues as usual, so order is kept
        and a backlog is still batched, bounded and counted. So is an item arriving
        less than ``idle_gap`` seconds after the last inline call ended: items that
        come back to back are a load, better taken in batches by the loop while the
        pushing thread goes back to receiving.
        """
        with self._lock:
            self._callback = callback
            self._inline = inline
            self._idle_gap = idle_gap
            pending = bool(self._control or self._data)
            self._wake_due = pending
        if pending and self._loop is not None:
            self._loop.call_soon(self._deliver)

    def stop(self) -> None:
        """Deliver nothing more (items are kept for ``batch()``); an inline call under way finishes."""
        with self._lock:
            self._callback = None
            self._inline = None

    def push(self, item: T, *, droppable: bool = False) -> None:
        """Called on any thread: never waits for the loop, never touches loop objects directly."""
        inline = self._inline
        if (
            inline is not None
            and time.perf_counter() >= self._inline_ended + self._idle_gap
            and inline.acquire(blocking=False)
        ):
            try:
                with self._lock:
                    idle = not (self._wake_due or self._control or self._data)
                    callback = self._callback
                if idle and callback is not None:
                    callback([item])
                    self._inline_ended = time.perf_counter()
                    return
            finally:
                inline.release()
        with self._lock:
            if droppable:
                if len(self._data) >= self.capacity:
                    lost = self._data.popleft()
                    self.dropped += 1
                    if self.on_drop is not None:
                        self.on_drop(lost)
                self._data.append(item)
            else:
                self._control.append(item)
            if self._wake_due or self._loop is None:
                return
            if self._callback is not None:
                wake: Callable[[], object] = self._deliver
            elif self._event is not None:
                wake = self._event.set
            else:
                return
            self._wake_due = True
            loop = self._loop
        try:
            loop.call_soon_threadsafe(wake)
        except RuntimeError:  # the loop is closing: the program is shutting down
            pass

    def drop(self, item: T) -> None:
        """Count a droppable item lost to the overflow rule before it was pushed."""
        with self._lock:
            self.dropped += 1
            if self.on_drop is not None:
                self.on_drop(item)

    def push_many(self, items: list[T]) -> None:
        """Droppable items taken together by one thread (a subscription's drainer).

        With ``inline`` and its lock free, the items and whatever waits here go to
        ``callback`` at once, in this thread: the drainer is not zenoh's receiving
        thread, so deciding here holds nothing up, and the loop is left alone.
        Otherwise they queue as ``push`` would, bounded and counted, with one wake.
        """
        inline = self._inline
        if inline is not None and inline.acquire(blocking=False):
            try:
                with self._lock:
                    callback = self._callback
                    waiting = self._take() if callback is not None and (self._control or self._data) else []
                if callback is not None:
                    callback(waiting + items if waiting else items)
                    return
            finally:
                inline.release()
        for item in items:
            self.push(item, droppable=True)

    def _take(self) -> list[T]:
        items = [*self._control, *self._data]
        self._control.clear()
        self._data.clear()
        return items

    def _deliver(self) -> None:
        inline = self._inline
        if inline is not None:
            with inline:
                self._deliver_now()
        else:
            self._deliver_now()

    def _deliver_now(self) -> None:
        with self._lock:
            items = self._take()
            self._wake_due = False
            callback = self._callback
        if items and callback is not None:
            callback(items)

    async def batch(self) -> list[T]:
        """Everything that arrived since the last call; waits while there is nothing."""
        while True:
            with self._lock:
                if self._control or self._data:
                    return self._take()
                self._event = asyncio.Event()
                self._wake_due = False
                event = self._event
            await event.wait()


def _stamp(sample: zenoh.Sample) -> float | None:
    ts = sample.timestamp
    return None if ts is None else ts.get_time_as_ntp64().as_secs_f64()


class Bus(Generic[T]):
    """An open zenoh session with its subscriptions, publishers and tokens.

    Samples and liveliness changes reach the loop as ``Inbound`` items through
    ``handoff``; a program may push items of its own type ``T`` there too.
    """

    def __init__(self, config: zenoh.Config, *, capacity: int = 4096, max_payload: int | None = None) -> None:
        self._config = config
        self.handoff: Handoff[Inbound | T] = Handoff(capacity)
        #: Payloads larger than this are not copied out of zenoh: the item carries only their size.
        self.max_payload = max_payload
        self.session: zenoh.Session | None = None
        self._declared: list[zenoh.Subscriber | zenoh.LivelinessToken | zenoh.Publisher | zenoh.Queryable] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._tokens: dict[str, zenoh.LivelinessToken] = {}
        self._expected: dict[str, zenoh.KeyExpr] = {}
        self._drainers: list[threading.Thread] = []
        self._queries: queue.Queue[tuple[zenoh.Query, Responder] | None] = queue.Queue(QUERY_BACKLOG)
        self._answerer: threading.Thread | None = None
        #: Queries let go unanswered because the answering thread was that far behind.
        self.unanswered = 0

    async def __aenter__(self) -> Bus[T]:
        self.handoff.bind(asyncio.get_running_loop())
        # ConfigError naming the endpoints and the cause when it cannot open.
        self.session = await anyio.to_thread.run_sync(open_session, self._config)
        return self

    async def __aexit__(self, *exc: object) -> None:
        # Shielded: leaving is usually a cancellation, and a session left open
        # keeps zenoh's callback threads alive, so the process would never exit.
        with anyio.CancelScope(shield=True):
            await anyio.to_thread.run_sync(self.close)

    def close(self) -> None:
        for item in reversed(self._declared):
            try:
                item.undeclare()
            except Exception:  # already gone with a closing session
                pass
        self._declared.clear()
        if self._answerer is not None:
            self._queries.put(None)  # waits for room: the thread is taking them
            self._answerer.join(timeout=5.0)
            self._answerer = None
        for thread in self._drainers:  # their channels closed with their subscriptions
            thread.join(timeout=5.0)
        self._drainers.clear()
        self._publishers.clear()
        self._tokens.clear()
        self._expected.clear()  # a key expression goes with its session
        if self.session is not None and not self.session.is_closed():
            self.session.close()

    def _open(self) -> zenoh.Session:
        assert self.session is not None, "use the Bus as an async context manager"
        return self.session

    def subscribe(self, key_expr: str, kind: str, *, droppable: bool = False) -> None:
        """Samples on ``key_expr`` become ``Inbound(kind, ...)`` items (bounded ones if ``droppable``).

        A droppable subscription (the observations: the many) is drained by a
        thread of its own: zenoh queues its samples in a channel without taking
        the GIL, and the drainer takes whatever has come in one go. A callback
        would take the GIL once per sample on zenoh's receiving thread, and under
        load wait for it behind the thread deciding: a convoy that capped the
        service near 15,000 samples/s. The others (results, few) call back.
        """
        limit = self.max_payload

        def inbound(sample: zenoh.Sample) -> Inbound:
            zbytes = sample.payload
            size = len(zbytes)
            payload = b"" if limit is not None and size > limit else zbytes.to_bytes()
            return Inbound(kind, str(sample.key_expr), payload, _stamp(sample), time.time(), size=size)

        session = self._open()
        if not droppable:
            push = self.handoff.push
            self._declared.append(session.declare_subscriber(key_expr, lambda sample: push(inbound(sample))))
            return
        subscriber = session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(DRAIN_CHANNEL))
        self._declared.append(subscriber)
        thread = threading.Thread(
            target=self._drain, args=(subscriber.handler, inbound), name=f"drain {key_expr}", daemon=True
        )
        thread.start()
        self._drainers.append(thread)

    def _drain(self, handler: zenoh.handlers.Handler[zenoh.Sample], inbound: Callable[[zenoh.Sample], Inbound]) -> None:
        """Until the subscription is undeclared: wait for a sample, take all that came, hand them on."""
        handoff = self.handoff
        while True:
            try:
                items = deque([inbound(handler.recv())])
                # All that came, the newest ``capacity`` of it: the overflow rule, as push() keeps it.
                for _ in range(DRAIN_LIMIT):
                    sample = handler.try_recv()
                    if sample is None:
                        break
                    items.append(inbound(sample))
                    if len(items) > handoff.capacity:
                        handoff.drop(items.popleft())
                handoff.push_many(list(items))
            except zenoh.ZError:
                return  # the channel is closed: undeclared with the bus
            except Exception:  # a bug: what this batch held is lost, the next ones are taken
                log.exception("internal error while taking samples; the subscription goes on")

    def watch_liveliness(self, key_expr: str) -> None:
        """Liveliness tokens under ``key_expr`` appearing (PUT) and vanishing (DELETE)."""
        push = self.handoff.push

        def on_change(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            push(Inbound("alive", str(sample.key_expr), b"", None, time.time(), alive))

        self._declared.append(self._open().liveliness().declare_subscriber(key_expr, on_change, history=True))

    async def tokens_now(self, *key_exprs: str, within: float = 1.0) -> list[str] | None:
        """The keys of the liveliness tokens under each of ``key_exprs`` alive now, each asked once
        (None: one had no answer ``within`` seconds and one more). Asked from a worker thread: zenoh's
        ``get`` blocks."""
        session = self._open()

        def ask(key_expr: str) -> list[str]:
            replies = session.liveliness().get(key_expr, timeout=within)
            return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

        found: list[str] = []
        for key_expr in key_exprs:
            with anyio.move_on_after(within + 1.0):
                found += await anyio.to_thread.run_sync(ask, key_expr, abandon_on_cancel=True)
                continue
            return None
        return found

    def answer(self, key_expr: str, respond: Responder) -> None:
        """Answer queries on ``key_expr`` with what ``respond(query's key expression)`` gives.

        ``respond`` runs on the bus's answering thread (one for every queryable of
        the bus), so it must only read what other threads do not change.
        """
        if self._answerer is None:
            self._answerer = threading.Thread(target=self._answer, name="answer queries", daemon=True)
            self._answerer.start()
        pending = self._queries

        def on_query(query: zenoh.Query) -> None:  # zenoh's thread: only queue it
            try:
                pending.put_nowait((query, respond))
            except queue.Full:
                self.unanswered += 1
                query.drop()  # the querier's get ends now, with no reply

        self._declared.append(self._open().declare_queryable(key_expr, on_query))

    def _answer(self) -> None:
        while True:
            item = self._queries.get()
            if item is None:
                return
            query, respond = item
            try:
                for key, payload, *attachment in respond(str(query.key_expr)):
                    query.reply(
                        key,
                        payload,
                        encoding=zenoh.Encoding.APPLICATION_JSON,
                        attachment=attachment[0] if attachment else None,
                    )
            except Exception:  # a bug, or a session closing under the reply: the next query is answered
                log.exception("internal error while answering a query", key=str(query.key_expr)[:120])
            finally:
                query.drop()

    def fetch(self, key_expr: str, timeout: float) -> list[Fetched]:
        """Every reply of every queryable matching ``key_expr`` (``Fetched``), within ``timeout`` s,
        none merged with another (two replies on one key both come). Blocks: call it from a worker
        thread. Error replies, and payloads over ``max_payload``, are left out."""
        replies = self._open().get(
            key_expr, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout
        )
        limit = self.max_payload
        return [
            (
                str(r.ok.key_expr),
                r.ok.payload.to_bytes(),
                None if r.replier_id is None else str(r.replier_id.zid),
                None if r.ok.attachment is None else r.ok.attachment.to_bytes(),
            )
            for r in replies
            if r.ok is not None and (limit is None or len(r.ok.payload) <= limit)
        ]

    def put(self, key: str, payload: bytes, *, reliable: bool = False, urgent: bool = False) -> None:
        """Publish on ``key`` through a publisher declared once and kept.

        ``reliable``: zenoh's BLOCK congestion control (the put waits for room
        rather than drop); otherwise DROP, so a slow or congested peer can never
        stall the caller. ``urgent``: zenoh's interactive-high priority, sent
        ahead of data-priority traffic on the same link.
        """
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._open().declare_publisher(
                key,
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.INTERACTIVE_HIGH if urgent else zenoh.Priority.DATA,
            )
            self._publishers[key] = publisher
            self._declared.append(publisher)
        publisher.put(payload)

    def expect(self, keys: list[str]) -> None:
        """Declare concrete keys that samples will arrive on through a wildcard subscription.

        Zenoh caches a sample's route on the key's resource in the session's
        tables; a key matched only by a wildcard has none, so every sample on it
        is routed afresh by matching it against every declared key expression,
        which at a thousand robots costs ~100 µs a sample and caps the service
        near 10,000 samples/s. Declaring the key makes the resource, so the
        route is computed once (see ``benchmarks/wildcard_routes.py``).
        """
        session = self._open()
        for key in keys:
            if key not in self._expected:
                self._expected[key] = session.declare_keyexpr(key)

    def token(self, key: str) -> None:
        """Hold a liveliness token on ``key`` for as long as the bus is open (or until ``release``)."""
        if key not in self._tokens:
            token = self._open().liveliness().declare_token(key)
            self._tokens[key] = token
            self._declared.append(token)

    def held(self) -> set[str]:
        """Every key this bus has a publisher, token or expected key declared on."""
        return {*self._publishers, *self._tokens, *self._expected}

    def release(self, keys: list[str]) -> None:
        """Undeclare the publishers, tokens and expected keys of ``keys`` (a robot that went away)."""
        session = self.session
        for key in keys:
            expected = self._expected.pop(key, None)
            if expected is not None and session is not None and not session.is_closed():
                try:
                    session.undeclare(expected)
                except Exception:  # the session is closing
                    pass
            for declared in (self._publishers.pop(key, None), self._tokens.pop(key, None)):
                if declared is not None:
                    self._declared.remove(declared)
                    try:
                        declared.undeclare()
                    except Exception:  # the session is closing
                        pass
