"""The hand-off from zenoh's threads to the event loop (runtime/bus.py: Handoff)."""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from pepper_pomdp.runtime.bus import Handoff, Inbound

THREADS = 4
PER_THREAD = 10_000


def obs(thread: int, i: int) -> Inbound:
    return Inbound("obs", f"pepper/r{thread}/obs/speech", str(i).encode(), None, 0.0)


def result(thread: int, i: int) -> Inbound:
    return Inbound("result", f"pepper/r{thread}/evt/action", str(i).encode(), None, 0.0)


def alive(thread: int, i: int) -> Inbound:
    return Inbound("alive", f"pepper/r{thread}/alive/bridge", str(i).encode(), None, 0.0, alive=i % 2 == 0)


def push(handoff: Handoff[Inbound], item: Inbound) -> None:
    """As the service pushes: observations are the droppable items."""
    handoff.push(item, droppable=item.kind == "obs")


def origin(item: Inbound) -> tuple[int, int]:
    """(thread, index) of an item built above."""
    return int(item.key.split("/")[1][1:]), int(item.payload)


class CountingLoop:
    """The loop as Handoff sees it, counting the wake-ups it is asked for."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.wakes = 0

    def call_soon_threadsafe(self, callback: Callable[..., Any], *args: Any) -> asyncio.Handle:
        self.wakes += 1
        return self.loop.call_soon_threadsafe(callback, *args)

    def call_soon(self, callback: Callable[..., Any], *args: Any) -> asyncio.Handle:
        return self.loop.call_soon(callback, *args)


def start_pushers(
    handoff: Handoff[Inbound], make: Callable[[int, int], Inbound], n: int = PER_THREAD
) -> list[threading.Thread]:
    barrier = threading.Barrier(THREADS)

    def push_all(thread: int) -> None:
        barrier.wait()
        for i in range(n):
            push(handoff, make(thread, i))

    threads = [threading.Thread(target=push_all, args=(t,), daemon=True) for t in range(THREADS)]
    for t in threads:
        t.start()
    return threads


async def join(threads: list[threading.Thread]) -> None:
    def join_all() -> None:
        for t in threads:
            t.join(timeout=30)

    await asyncio.to_thread(join_all)
    assert not any(t.is_alive() for t in threads)


async def collect_until(
    handoff: Handoff[Inbound], done: Callable[[list[Inbound]], bool], timeout: float = 20.0
) -> tuple[list[Inbound], int]:
    """Batches until ``done(items)``; also how many batches it took."""
    items: list[Inbound] = []
    batches = 0

    async def run() -> None:
        nonlocal items, batches
        while not done(items):
            items += await handoff.batch()
            batches += 1

    await asyncio.wait_for(run(), timeout)
    return items, batches


def by_thread(items: list[Inbound], kind: str) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {t: [] for t in range(THREADS)}
    for item in items:
        if item.kind == kind:
            thread, i = origin(item)
            out[thread].append(i)
    return out


# -- concurrency -----------------------------------------------------------------


@pytest.mark.asyncio
async def test_below_capacity_nothing_is_lost_and_each_threads_order_is_kept() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=THREADS * PER_THREAD)
    handoff.bind(asyncio.get_running_loop())
    threads = start_pushers(handoff, obs)
    items, batches = await collect_until(handoff, lambda items: len(items) >= THREADS * PER_THREAD)
    await join(threads)

    assert len(items) == THREADS * PER_THREAD
    assert by_thread(items, "obs") == {t: list(range(PER_THREAD)) for t in range(THREADS)}
    assert handoff.dropped == 0
    assert batches < len(items), "items arriving together are taken together"
    with pytest.raises(asyncio.TimeoutError):
        await asyncio.wait_for(handoff.batch(), 0.05)  # and nothing more is left


@pytest.mark.asyncio
async def test_under_overflow_from_many_threads_only_observations_are_dropped_and_counted() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=64)
    handoff.bind(asyncio.get_running_loop())

    def mixed(thread: int, i: int) -> Inbound:
        return result(thread, i) if i % 100 == 0 else alive(thread, i) if i % 100 == 50 else obs(thread, i)

    items: list[Inbound] = []

    async def slow_consumer() -> None:
        while True:
            items.extend(await handoff.batch())
            await asyncio.sleep(0.001)  # the loop falls behind

    consumer = asyncio.create_task(slow_consumer())
    try:
        await join(start_pushers(handoff, mixed))
    finally:
        consumer.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await consumer
    with contextlib.suppress(asyncio.TimeoutError):  # what the consumer had not taken yet
        items.extend(await asyncio.wait_for(handoff.batch(), 0.05))

    observations = THREADS * PER_THREAD * 98 // 100
    assert handoff.dropped > 0, "the scenario must overflow"
    received = by_thread(items, "obs")
    assert sum(map(len, received.values())) + handoff.dropped == observations
    for thread, seen in received.items():
        assert seen == sorted(set(seen)), f"thread {thread}'s observations are out of order or repeated"
    # Results and liveliness changes are never dropped, and keep each thread's order.
    assert by_thread(items, "result") == {t: list(range(0, PER_THREAD, 100)) for t in range(THREADS)}
    assert by_thread(items, "alive") == {t: list(range(50, PER_THREAD, 100)) for t in range(THREADS)}


# -- the overflow rule -------------------------------------------------------------


@pytest.mark.asyncio
@pytest.mark.parametrize(
    ("capacity", "pushed"),
    [(10, 5), (10, 10), (10, 11), (10, 25), (1, 4)],
    ids=["below", "at-capacity", "one-over", "far-over", "capacity-one"],
)
async def test_beyond_capacity_the_oldest_observations_are_dropped_and_counted(capacity: int, pushed: int) -> None:
    handoff: Handoff[Inbound] = Handoff(capacity)
    handoff.bind(asyncio.get_running_loop())
    for i in range(pushed):  # the loop is busy here: nothing is drained meanwhile
        push(handoff, obs(0, i))
    items = await asyncio.wait_for(handoff.batch(), 1.0)
    kept = max(0, pushed - capacity)
    assert [origin(i)[1] for i in items] == list(range(kept, pushed))
    assert handoff.dropped == kept


@pytest.mark.asyncio
async def test_results_and_liveliness_survive_overflow_and_do_not_use_capacity() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=3)
    handoff.bind(asyncio.get_running_loop())
    pushed_control = []
    for i in range(20):
        push(handoff, obs(0, i))
        if i % 4 == 0:
            item = result(0, i) if i % 8 == 0 else alive(0, i)
            push(handoff, item)
            pushed_control.append(item)
    items = await asyncio.wait_for(handoff.batch(), 1.0)
    assert [i for i in items if i.kind != "obs"] == pushed_control
    assert [origin(i)[1] for i in items if i.kind == "obs"] == [17, 18, 19]
    assert handoff.dropped == 17


@pytest.mark.asyncio
async def test_dropped_counts_across_batches() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=2)
    handoff.bind(asyncio.get_running_loop())
    for i in range(5):
        push(handoff, obs(0, i))
    assert [origin(i)[1] for i in await handoff.batch()] == [3, 4]
    for i in range(5, 8):
        push(handoff, obs(0, i))
    assert [origin(i)[1] for i in await handoff.batch()] == [6, 7]
    assert handoff.dropped == 4


# -- waking the loop -----------------------------------------------------------------


@pytest.mark.asyncio
async def test_batch_waits_while_there_is_nothing() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=10)
    handoff.bind(asyncio.get_running_loop())
    with pytest.raises(asyncio.TimeoutError):
        await asyncio.wait_for(handoff.batch(), 0.05)
    push(handoff, obs(0, 1))  # a batch cancelled while waiting leaves the hand-off usable
    assert [origin(i) for i in await asyncio.wait_for(handoff.batch(), 1.0)] == [(0, 1)]


@pytest.mark.asyncio
async def test_batch_wakes_promptly_when_another_thread_pushes() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=10)
    handoff.bind(asyncio.get_running_loop())
    waiting = asyncio.create_task(handoff.batch())
    await asyncio.sleep(0.05)
    assert not waiting.done()

    pushed_at: list[float] = []

    def push_later() -> None:
        time.sleep(0.02)
        pushed_at.append(time.monotonic())
        push(handoff, result(0, 7))

    pusher = threading.Thread(target=push_later)
    pusher.start()
    items = await asyncio.wait_for(waiting, 2.0)
    woke_at = time.monotonic()
    pusher.join()
    assert [origin(i) for i in items] == [(0, 7)]
    assert woke_at - pushed_at[0] < 0.25


@pytest.mark.asyncio
async def test_one_wake_per_batch_however_many_items_arrive() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=1000)
    loop = CountingLoop(asyncio.get_running_loop())
    handoff.bind(loop)  # type: ignore[arg-type]

    def push_burst(start: int) -> None:
        for i in range(start, start + 100):
            push(handoff, obs(0, i))

    for round_, start in enumerate([0, 100]):
        waiting = asyncio.create_task(handoff.batch())
        await asyncio.sleep(0)  # the batch is now waiting
        pusher = threading.Thread(target=push_burst, args=(start,))
        pusher.start()
        pusher.join()  # blocks the loop: the whole burst arrives before it runs again
        items = await asyncio.wait_for(waiting, 1.0)
        assert [origin(i)[1] for i in items] == list(range(start, start + 100))
        assert loop.wakes == round_ + 1

    # Items arriving while the loop is not waiting cost no wake: the next batch takes them at once.
    pusher = threading.Thread(target=push_burst, args=(200,))
    pusher.start()
    pusher.join()
    items = await asyncio.wait_for(handoff.batch(), 1.0)
    assert len(items) == 100
    assert loop.wakes == 2


@pytest.mark.asyncio
async def test_items_pushed_before_the_first_batch_are_returned_at_once() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=10)
    loop = CountingLoop(asyncio.get_running_loop())
    handoff.bind(loop)  # type: ignore[arg-type]
    push(handoff, alive(0, 0))
    push(handoff, obs(0, 1))
    items = await asyncio.wait_for(handoff.batch(), 1.0)
    assert sorted(origin(i) for i in items) == [(0, 0), (0, 1)]
    assert loop.wakes == 0


def test_pushing_after_the_loop_closed_does_not_raise() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=10)
    loop = asyncio.new_event_loop()
    try:
        handoff.bind(loop)
        with pytest.raises(asyncio.TimeoutError):
            loop.run_until_complete(asyncio.wait_for(handoff.batch(), 0.01))
    finally:
        loop.close()
    errors: list[BaseException] = []

    def zenoh_thread_during_shutdown() -> None:
        try:
            push(handoff, obs(0, 1))
            push(handoff, result(0, 2))
        except BaseException as exc:  # pragma: no cover - the failure being tested for
            errors.append(exc)

    pusher = threading.Thread(target=zenoh_thread_during_shutdown)
    pusher.start()
    pusher.join()
    assert errors == []
    push(handoff, obs(0, 3))
    assert handoff.dropped == 0


# -- generic items and direct delivery ------------------------------------------------


@pytest.mark.asyncio
async def test_items_of_any_type_cross_and_the_dropped_ones_are_handed_to_on_drop() -> None:
    lost: list[tuple[str, int]] = []
    handoff: Handoff[tuple[str, int]] = Handoff(capacity=2, on_drop=lost.append)
    handoff.bind(asyncio.get_running_loop())
    for i in range(4):
        handoff.push(("reading", i), droppable=True)
    handoff.push(("event", 9))
    assert await asyncio.wait_for(handoff.batch(), 1.0) == [("event", 9), ("reading", 2), ("reading", 3)]
    assert lost == [("reading", 0), ("reading", 1)] and handoff.dropped == 2


@pytest.mark.asyncio
async def test_delivery_to_a_callback_takes_one_wake_per_batch_and_keeps_order() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=THREADS * PER_THREAD)
    loop = CountingLoop(asyncio.get_running_loop())
    handoff.bind(loop)  # type: ignore[arg-type]
    push(handoff, obs(0, 0))  # before delivery starts: delivered as soon as it does
    batches: list[list[Inbound]] = []
    all_there = asyncio.Event()

    def take(items: list[Inbound]) -> None:
        batches.append(items)
        if sum(map(len, batches)) == THREADS * PER_THREAD + 1:
            all_there.set()

    handoff.deliver_to(take)
    await asyncio.sleep(0.01)
    assert [[origin(i) for i in b] for b in batches] == [[(0, 0)]]
    threads = start_pushers(handoff, obs)
    await join(threads)
    await asyncio.wait_for(all_there.wait(), 10)
    items = [i for b in batches[1:] for i in b]
    assert by_thread(items, "obs") == {t: list(range(PER_THREAD)) for t in range(THREADS)}
    assert loop.wakes <= len(batches)  # never a wake without a batch


@pytest.mark.asyncio
async def test_inline_delivery_decides_in_the_pushing_thread_when_free_and_queues_when_busy() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=THREADS * PER_THREAD)
    loop = CountingLoop(asyncio.get_running_loop())
    handoff.bind(loop)  # type: ignore[arg-type]
    state = threading.Lock()
    seen: list[tuple[int, int]] = []
    where: list[bool] = []
    loop_thread = threading.get_ident()

    def take(items: list[Inbound]) -> None:
        assert state.locked(), "the callback always runs under the state's lock"
        where.append(threading.get_ident() != loop_thread)
        seen.extend(origin(i) for i in items)

    handoff.deliver_to(take, inline=state)
    pusher = threading.Thread(target=push, args=(handoff, obs(0, 0)))
    pusher.start()
    pusher.join()
    assert seen == [(0, 0)] and where == [True] and loop.wakes == 0  # at once, no loop wake
    with state:  # the loop (or another thread) is busy with the robots: the item waits
        push(handoff, obs(0, 1))
        assert seen == [(0, 0)]
    await asyncio.sleep(0.01)
    assert seen == [(0, 0), (0, 1)] and where[-1] is False and loop.wakes == 1
    # Many threads at once: every item once, each thread's in order, inline or queued.
    await join(start_pushers(handoff, obs))
    await asyncio.sleep(0.05)
    got = seen[2:]
    assert sorted(got) == sorted((t, i) for t in range(THREADS) for i in range(PER_THREAD))
    for t in range(THREADS):
        assert [i for th, i in got if th == t] == list(range(PER_THREAD))


@pytest.mark.asyncio
async def test_a_drained_batch_is_decided_in_the_drainer_with_what_waited_first() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=4)
    loop = CountingLoop(asyncio.get_running_loop())
    handoff.bind(loop)  # type: ignore[arg-type]
    state = threading.Lock()
    batches: list[tuple[bool, list[tuple[str, int]]]] = []
    loop_thread = threading.get_ident()

    def take(items: list[Inbound]) -> None:
        assert state.locked(), "the callback always runs under the state's lock"
        batches.append((threading.get_ident() != loop_thread, [(i.kind, int(i.payload)) for i in items]))

    handoff.deliver_to(take, inline=state)
    with state:  # busy: a result waits in the hand-off, and so does a first drained batch
        handoff.push(result(0, 7))
        handoff.push_many([obs(0, 1), obs(0, 2)])
    drainer = threading.Thread(target=handoff.push_many, args=([obs(0, 3), obs(0, 4)],))
    drainer.start()
    drainer.join()
    # In the drainer's thread, at once: what waited (the result first), then the new samples.
    assert batches == [(True, [("result", 7), ("obs", 1), ("obs", 2), ("obs", 3), ("obs", 4)])]
    await asyncio.sleep(0.01)
    assert len(batches) == 1  # the loop's wake, if one was asked for, finds nothing left


@pytest.mark.asyncio
async def test_a_drained_batch_that_finds_the_state_busy_queues_under_the_overflow_rule() -> None:
    handoff: Handoff[Inbound] = Handoff(capacity=3)
    handoff.bind(asyncio.get_running_loop())
    state = threading.Lock()
    taken: list[int] = []
    dropped: list[int] = []
    handoff.on_drop = lambda item: dropped.append(int(item.payload))
    handoff.deliver_to(lambda items: taken.extend(int(i.payload) for i in items), inline=state)
    with state:
        handoff.push_many([obs(0, i) for i in range(5)])
        handoff.drop(obs(0, 99))  # what a drainer sheds before pushing is counted the same way
    await asyncio.sleep(0.01)
    assert taken == [2, 3, 4] and dropped == [0, 1, 99] and handoff.dropped == 3
