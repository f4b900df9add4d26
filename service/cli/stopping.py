"""Ctrl-C and SIGTERM in a long computation: finish with what was found so far, then say so.

``solve`` and ``train`` run for minutes. The first SIGINT or SIGTERM asks the
solver to stop at its next step; the command then writes the best policy it
has, says where, and exits with the conventional status (128 + the signal's
number: 130 for SIGINT, 143 for SIGTERM). A second signal stops at once.

Commands that only wait for a signal (``router``, ``ros2``) wait with
``wait_until_set``, never with an unbounded ``Event.wait()``.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

__all__ = ["StopRequest", "stop_on_signals", "wait_until_set"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: How long the main thread may sleep before it looks for a signal's handler to run.
SIGNAL_POLL_S = 0.2


def wait_until_set(event: threading.Event, timeout: float | None = None) -> bool:
    """``event.wait(timeout)``, waking at least every ``SIGNAL_POLL_S`` so that signal handlers run.

    The kernel gives a signal to any thread that does not block it: to one of
    zenoh's threads when the main thread has a signal pending already (a
    SIGCONT just before the SIGTERM, say). Python then runs the handler only
    once the main thread is back in the interpreter, which an unbounded wait
    on a lock never is: the process ignored SIGTERM until it was killed.
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    while True:
        left = SIGNAL_POLL_S if deadline is None else min(SIGNAL_POLL_S, deadline - time.monotonic())
        if left <= 0:
            return event.is_set()
        if event.wait(left):
            return True


class StopRequest:
    """Whether a signal asked to stop; called as a predicate by the solvers."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    @property
    def exit_status(self) -> int:
        return 128 + self.signum if self.signum is not None else 0


@contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """A ``StopRequest`` set by the first SIGINT or SIGTERM while the block runs."""
    request = StopRequest()

    def handler(signum: int, frame: FrameType | None) -> None:
        if request.signum is not None:
            raise KeyboardInterrupt  # asked twice: no waiting for the solver
        request.signum = signum

    previous = {s: signal.signal(s, handler) for s in _SIGNALS}
    try:
        yield request
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
