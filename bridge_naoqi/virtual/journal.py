"""The journal: every call a client made to the virtual Pepper, in arrival order.

Thread-safe. Times are ``time.monotonic()`` seconds of the virtual
Pepper's process (on Linux the same clock for every process of the
machine, so a test in another process can compare them with its own
``time.monotonic()``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["Call", "Journal", "plain"]


def plain(value: Any) -> Any:
    """``value`` as JSON-able Python: tuples become lists, bytes become text."""
    if isinstance(value, (list, tuple)):
        return [plain(item) for item in value]
    if isinstance(value, dict):
        return {str(plain(k)): plain(v) for k, v in value.items()}
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return value


class Call:
    """One call: when it came (``t``), where to (``service``, ``method``), with what (``args``).

    ``end`` is when it returned (``None`` while it runs), ``error`` the error
    text it returned, if any. ``seq`` numbers calls from 0 in arrival order.
    """

    __slots__ = ("args", "end", "error", "method", "seq", "service", "t")

    def __init__(self, seq: int, t: float, service: str, method: str, args: list[Any]) -> None:
        self.seq = seq
        self.t = t
        self.service = service
        self.method = method
        self.args = args
        self.end: float | None = None
        self.error: str | None = None

    @property
    def name(self) -> str:
        return f"{self.service}.{self.method}"

    @property
    def duration(self) -> float | None:
        return None if self.end is None else self.end - self.t

    def row(self) -> list[Any]:
        """``[t, service, method, args]``: the remote form (``VirtualPepperControl.journal``)."""
        return [self.t, self.service, self.method, list(self.args)]

    def __repr__(self) -> str:
        args = ", ".join(repr(a) for a in self.args)
        state = "running" if self.end is None else f"{self.end - self.t:.3f} s"
        if self.error is not None:
            state += f", error {self.error!r}"
        return f"<Call #{self.seq} {self.name}({args}) at {self.t:.3f} ({state})>"


Listener = Callable[[Call], object]


class Journal:
    """Calls in arrival order, with waits on arrivals and on completions.

    Keeps at most ``maxlen`` calls (the oldest half is dropped past that);
    ``seq`` numbers keep counting, so ``since=`` arguments stay valid.
    """

    def __init__(self, maxlen: int = 200_000) -> None:
        self._cond = threading.Condition()
        self._calls: list[Call] = []
        self._done: list[Call] = []  # in completion order
        self._first_seq = 0
        self._first_done = 0
        self._next_seq = 0
        self._maxlen = max(10, maxlen)
        self._on_call: list[Listener] = []
        self._on_done: list[Listener] = []

    # --- writing (the services) ----------------------------------------------

    def record(self, service: str, method: str, args: Any) -> Call:
        with self._cond:
            call = Call(self._next_seq, time.monotonic(), service, method, plain(list(args)))
            self._next_seq += 1
            self._calls.append(call)
            if len(self._calls) > self._maxlen:
                cut = len(self._calls) // 2
                del self._calls[:cut]
                self._first_seq += cut
            self._cond.notify_all()
            listeners = list(self._on_call)
        for listener in listeners:
            listener(call)
        return call

    def finish(self, call: Call, error: str | None = None) -> None:
        with self._cond:
            if call.end is not None:
                return
            call.end = time.monotonic()
            call.error = error
            self._done.append(call)
            if len(self._done) > self._maxlen:
                cut = len(self._done) // 2
                del self._done[:cut]
                self._first_done += cut
            self._cond.notify_all()
            listeners = list(self._on_done)
        for listener in listeners:
            listener(call)

    def on_call(self, listener: Listener) -> None:
        """``listener(call)`` on every new call, in the calling (qi) thread: keep it short."""
        with self._cond:
            self._on_call.append(listener)

    def on_done(self, listener: Listener) -> None:
        """``listener(call)`` when a call returns (``call.end`` set)."""
        with self._cond:
            self._on_done.append(listener)

    # --- reading --------------------------------------------------------------

    def calls(self, service: str | None = None, method: str | None = None, since: int = 0) -> list[Call]:
        """The calls (``seq >= since``), optionally of one service and/or method."""
        with self._cond:
            start = max(0, since - self._first_seq)
            selected = self._calls[start:]
        return [
            c for c in selected if (service is None or c.service == service) and (method is None or c.method == method)
        ]

    def __len__(self) -> int:
        """The number of calls ever recorded (the next call's ``seq``)."""
        with self._cond:
            return self._next_seq

    def __iter__(self) -> Iterator[Call]:
        return iter(self.calls())

    def __getitem__(self, index: int) -> Call:
        return self.calls()[index]

    def rows(self, since: int = 0) -> list[list[Any]]:
        return [c.row() for c in self.calls(since=since)]

    def clear(self) -> None:
        """Forget the recorded calls (``seq`` keeps counting)."""
        with self._cond:
            self._first_seq = self._next_seq
            self._calls.clear()
            self._first_done += len(self._done)
            self._done.clear()

    def done_mark(self) -> int:
        """A mark for ``wait_done``: only calls that finish after it count."""
        with self._cond:
            return self._first_done + len(self._done)

    def wait_for(
        self, service: str | None = None, method: str | None = None, since: int = 0, timeout: float = 5.0
    ) -> Call | None:
        """The first call (``seq >= since``) of that service/method, waiting up to ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                start = max(0, since - self._first_seq)
                for call in self._calls[start:]:
                    if (service is None or call.service == service) and (method is None or call.method == method):
                        return call
                since = self._next_seq
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def wait_done(
        self, match: Callable[[Call], bool], mark: int, timeout: float, cancelled: threading.Event | None = None
    ) -> Call | None:
        """The first call matching ``match`` that finished after ``mark`` (see ``done_mark``)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                start = max(0, mark - self._first_done)
                for call in self._done[start:]:
                    if match(call):
                        return call
                mark = self._first_done + len(self._done)
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (cancelled is not None and cancelled.is_set()):
                    return None
                self._cond.wait(min(remaining, 0.1))

    def wake(self) -> None:
        """Wake every waiter (after setting a cancellation event)."""
        with self._cond:
            self._cond.notify_all()
