"""Python 2.7 / 3 helpers: text decoding, native strings for qi, a small blocking queue.

On the robot (Python 2.7, NAOqi 2.5 SDK) strings from qi arrive as UTF-8
``str`` (bytes) and JSON gives ``unicode``; on Python 3 both are ``str``.
"""

import collections
import sys
import threading
import time

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

PY2 = sys.version_info[0] == 2

# Spelled without the names ``unicode`` and ``long``, which Python 3 lacks.
text_type = type(b"".decode("ascii"))  # unicode on py2, str on py3
binary_type = bytes  # str on py2
string_types = (str, text_type) if PY2 else (str,)
integer_types = (int, type(2 ** 64)) if PY2 else (int,)  # (int, long) on py2


def text(value):
    # type: (Any) -> Any
    """``value`` as text (``unicode`` on py2, ``str`` on py3); bytes are decoded as UTF-8."""
    if isinstance(value, text_type):
        return value
    if isinstance(value, (binary_type, bytearray)):
        return bytes(value).decode("utf-8", "replace")
    return text_type(value)


def shorten(value, limit=200):
    # type: (Any, int) -> Any
    """``value`` as text of at most about ``limit`` characters (the rest elided), for logs and errors."""
    value = text(value)
    if len(value) <= limit:
        return value
    return "%s... (%d characters)" % (value[:limit], len(value))


def native(value):
    # type: (Any) -> Any
    """``value`` as the interpreter's native ``str`` (UTF-8 bytes on py2), for passing to qi."""
    if PY2 and isinstance(value, text_type):  # pragma: no cover - py2 only
        return value.encode("utf-8")
    if not PY2 and isinstance(value, (bytes, bytearray)):
        return bytes(value).decode("utf-8", "replace")
    return value


def is_number(value):
    # type: (Any) -> bool
    """True for int/float (not bool)."""
    return isinstance(value, (float,) + integer_types) and not isinstance(value, bool)


class Empty(Exception):
    """``TaskQueue.get`` timed out."""


class Full(Exception):
    """``TaskQueue.put_nowait`` on a full queue."""


class TaskQueue(object):
    """A FIFO for handing work between threads (``Queue``/``queue`` differ by name on 2 and 3)."""

    def __init__(self, maxsize=0):
        # type: (int) -> None
        self._items = collections.deque()  # type: Deque[Any]
        self._cond = threading.Condition(threading.Lock())
        self.maxsize = maxsize

    def put(self, item):
        # type: (Any) -> None
        with self._cond:
            self._items.append(item)
            self._cond.notify()

    def put_nowait(self, item):
        # type: (Any) -> None
        with self._cond:
            if self.maxsize and len(self._items) >= self.maxsize:
                raise Full()
            self._items.append(item)
            self._cond.notify()

    def get(self, timeout=None):
        # type: (Optional[float]) -> Any
        """The oldest item; raises ``Empty`` after ``timeout`` seconds (``None``: wait forever)."""
        deadline = None if timeout is None else time.time() + timeout
        with self._cond:
            while not self._items:
                if deadline is None:
                    self._cond.wait(1.0)
                    continue
                remaining = deadline - time.time()
                if remaining <= 0:
                    raise Empty()
                self._cond.wait(remaining)
            return self._items.popleft()

    def empty(self):
        # type: () -> bool
        with self._cond:
            return not self._items
