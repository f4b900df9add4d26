"""The view's log lines about input it refuses: at most one per kind per ``LOG_INTERVAL``, never a traceback.

A request aiohttp's parser refuses is answered by aiohttp (400) and logged in
one line, at a bounded rate; so are wrong page messages, pages cut off or
turned away, and messages over the payload cap.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import structlog

try:
    from aiohttp.http_exceptions import HttpProcessingError
except ImportError:  # pragma: no cover - the view says what to install (listen.require_aiohttp)
    HttpProcessingError = None  # type: ignore[assignment,misc]

__all__ = ["LOG_INTERVAL", "ServerLog", "Throttled"]

log = structlog.get_logger("pepper_pomdp.view")

#: Seconds between two log lines about the same kind of refused input.
LOG_INTERVAL = 10.0


class Throttled:
    """Log lines about refused input, at most one per ``interval`` per kind, with how many were not logged."""

    def __init__(self, interval: float = LOG_INTERVAL) -> None:
        self.interval = interval
        self._last: dict[str, float] = {}
        self._quiet: dict[str, int] = {}

    def __call__(self, kind: str, message: str, **fields: Any) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -math.inf) < self.interval:
            self._quiet[kind] = self._quiet.get(kind, 0) + 1
            return
        self._last[kind] = now
        unlogged = self._quiet.pop(kind, 0)
        log.warning(message, **fields, **({"not_logged_since": unlogged} if unlogged else {}))


class ServerLog(logging.LoggerAdapter):
    """aiohttp's server logger: a request its parser refuses (too long a line, bad headers) is the
    client's fault, answered 400 by aiohttp; it gets a throttled line, not a traceback. Anything
    else is a bug in the view and keeps its traceback."""

    def __init__(self, throttled: Throttled, counters: dict[str, int]) -> None:
        super().__init__(logging.getLogger("aiohttp.server"), {})
        self.throttled, self.counters = throttled, counters

    def exception(self, msg: object, *args: object, exc_info: Any = True, **kwargs: Any) -> None:
        if isinstance(exc_info, HttpProcessingError) and exc_info.code < 500:
            self.counters["bad_requests"] += 1
            self.throttled(
                "bad_request",
                "the view refused a malformed HTTP request",
                status=exc_info.code,
                reason=str(exc_info.message)[:120],
                bad_requests=self.counters["bad_requests"],
            )
            return
        super().exception(msg, *args, exc_info=exc_info, **kwargs)
