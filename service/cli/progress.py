"""Progress of long work: a bar on a terminal, a line every few seconds otherwise.

On a terminal it is tqdm's bar (as ``solve`` shows). Anywhere else (a pipe,
a log file, CI, a container's log) a bar would be one line redrawn with
carriage returns, or nothing at all; there a thread writes one plain line
every ``$PEPPER_PROGRESS_INTERVAL`` seconds (default 5), also while one long
step runs, and nothing for work that ends sooner. Both go to stderr, so stdout keeps what the command prints.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from types import TracebackType
from typing import TextIO

from tqdm import tqdm

__all__ = ["DEFAULT_INTERVAL", "Progress"]

DEFAULT_INTERVAL = 5.0


def _interval() -> float:
    try:
        value = float(os.environ.get("PEPPER_PROGRESS_INTERVAL", DEFAULT_INTERVAL))
    except ValueError:
        return DEFAULT_INTERVAL
    return value if value > 0 else DEFAULT_INTERVAL


class Progress:
    """``with Progress("learn", total=10, unit="start") as p: ... p.update(1, "stratum S")``."""

    def __init__(
        self, desc: str, total: float | None, unit: str, *, quiet: bool = False, stream: TextIO | None = None
    ) -> None:
        self.desc, self.total, self.unit = desc, total, unit
        self.done = 0.0
        self.status = ""
        self._stream = stream or sys.stderr
        self._quiet = quiet
        self._terminal = not quiet and self._stream.isatty()
        self._bar: tqdm[object] | None = None
        self._interval = _interval()
        self._start = time.monotonic()
        self._lines = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    def __enter__(self) -> Progress:
        if self._terminal:
            self._bar = tqdm(total=self.total, unit=self.unit, desc=self.desc, file=self._stream)
        elif not self._quiet:
            # A line every interval, even while one long step runs (a single batch, one EM start).
            self._ticker = threading.Thread(target=self._tick, name="progress", daemon=True)
            self._ticker.start()
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.close()
        if self._ticker is not None:
            self._stop.set()
            self._ticker.join()
            if self._lines and kind is None:
                self._line()  # the last state, when lines were shown

    def update(self, n: float = 1, status: str | None = None) -> None:
        """``n`` more done, and what is being done now (shown beside the count)."""
        with self._lock:
            self.done += n
            if status is not None:
                self.status = status
        if self._bar is not None:
            if status is not None:
                self._bar.set_postfix_str(status, refresh=False)
            self._bar.update(n)

    def _tick(self) -> None:
        while not self._stop.wait(self._interval):
            self._line()

    def _line(self) -> None:
        with self._lock:
            self._lines += 1
            elapsed = time.monotonic() - self._start
            done = f"{self.done:g}"
            if self.total:
                done += f"/{self.total:g} {self.unit} ({100 * self.done / self.total:.0f}%)"
            else:
                done += f" {self.unit}"
            status = f", {self.status}" if self.status else ""
        try:
            print(f"{self.desc}: {done}{status}, {elapsed:.0f} s", file=self._stream, flush=True)
        except (BrokenPipeError, ValueError):  # a closed reader does not stop the work
            pass
