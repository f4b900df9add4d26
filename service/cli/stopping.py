"""Ctrl-C and SIGTERM in a long computation: finish with what was found so far, then say so.

``solve`` and ``train`` run for minutes. The first SIGINT or SIGTERM asks the
solver to stop at its next step; the command then writes the best policy it
has, says where, and exits with the conventional status (128 + the signal's
number: 130 for SIGINT, 143 for SIGTERM). A second signal stops at once.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

__all__ = ["StopRequest", "stop_on_signals"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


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
