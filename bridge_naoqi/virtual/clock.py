"""One timer thread for everything the virtual Pepper does "later".

A long ``say`` must not hold one of libqi's worker threads: libqi runs
about five blocking calls at once and queues the rest, so a robot that
sleeps in ``say`` starves its own ``ALMemory.getData`` (measured: a ping
waited 2.3 s behind five sleeping calls). The services therefore return
a ``qi.Future`` at once and this scheduler sets it when the action is
over; the scheduler's thread only runs short callbacks.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
import traceback
from collections.abc import Callable

__all__ = ["Scheduler", "Timer"]


class Timer:
    """A scheduled callback; ``cancel()`` before it runs and it never runs."""

    __slots__ = ("callback", "cancelled", "deadline")

    def __init__(self, deadline: float, callback: Callable[[], object]) -> None:
        self.deadline = deadline
        self.callback = callback
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class Scheduler:
    """Runs callbacks at ``time.monotonic()`` deadlines, in deadline order, on one thread."""

    def __init__(self, name: str = "virtual-pepper-clock") -> None:
        self._heap: list[tuple[float, int, Timer]] = []
        self._counter = itertools.count()
        self._cond = threading.Condition()
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def call_at(self, deadline: float, callback: Callable[[], object]) -> Timer:
        timer = Timer(deadline, callback)
        with self._cond:
            if self._stopped:
                timer.cancelled = True
                return timer
            heapq.heappush(self._heap, (deadline, next(self._counter), timer))
            self._cond.notify()
        return timer

    def call_later(self, delay: float, callback: Callable[[], object]) -> Timer:
        return self.call_at(time.monotonic() + max(0.0, delay), callback)

    def stop(self) -> list[Timer]:
        """Stop the thread; returns the timers that never ran (not cancelled ones)."""
        with self._cond:
            self._stopped = True
            pending = [timer for _d, _n, timer in self._heap if not timer.cancelled]
            self._heap.clear()
            self._cond.notify()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        return pending

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stopped:
                    if self._heap and self._heap[0][2].cancelled:
                        heapq.heappop(self._heap)
                        continue
                    now = time.monotonic()
                    if self._heap and self._heap[0][0] <= now:
                        break
                    timeout = self._heap[0][0] - now if self._heap else None
                    self._cond.wait(timeout)
                if self._stopped:
                    return
                _deadline, _n, timer = heapq.heappop(self._heap)
            if timer.cancelled:
                continue
            try:
                timer.callback()
            except Exception:  # a bug in one action must not stop the clock
                traceback.print_exc()
