"""structlog set-up: readable console lines on a terminal, JSON lines otherwise.

Logs go to stderr so that stdout stays for what a command prints.
"""

from __future__ import annotations

import logging
import sys
from typing import Literal, TextIO

import structlog

from pepper_pomdp.files import Table

__all__ = ["LogFormat", "LogSpec", "configure_logging"]

LogFormat = Literal["auto", "console", "json"]


class LogSpec(Table):
    format: LogFormat = "auto"
    level: Literal["debug", "info", "warning", "error"] = "info"


class _Unbreakable:
    """A log stream that a closed reader cannot break (``serve | head``, a dead collector).

    Losing log lines is better than losing the service: a write to a closed
    pipe is dropped instead of raising into whatever was being logged.
    """

    def __init__(self, stream: TextIO) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except (BrokenPipeError, ValueError):  # ValueError: the stream was closed
            return 0

    def flush(self) -> None:
        try:
            self._stream.flush()
        except (BrokenPipeError, ValueError):
            pass

    def isatty(self) -> bool:
        try:
            return self._stream.isatty()
        except ValueError:
            return False


def configure_logging(fmt: LogFormat = "auto", level: str = "info", stream: TextIO | None = None) -> None:
    """Configure structlog once for a process."""
    stream = stream or sys.stderr
    if fmt == "auto":
        fmt = "console" if stream.isatty() else "json"
    processors: list[structlog.typing.Processor] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    if fmt == "json":
        processors += [structlog.processors.format_exc_info, structlog.processors.JSONRenderer()]
    else:
        processors.append(structlog.dev.ConsoleRenderer(colors=stream.isatty()))
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(logging.getLevelNamesMapping()[level.upper()]),
        logger_factory=structlog.PrintLoggerFactory(_Unbreakable(stream)),  # type: ignore[arg-type]
        cache_logger_on_first_use=False,
    )
