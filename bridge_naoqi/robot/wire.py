"""The line protocol's wire format, shared by both ends: limits, the bounded reader, lines.

See the PROTOCOL section of ``bridge_naoqi.robot``. ``encode_line`` and
``decode_line`` are used by the robot side's server and by the bus side's
``lineproto.LineProtoLink`` alike. Both ends read through ``LineReader``,
which never holds more than one line's cap (``MAX_LINE``, 1 MiB, plus a
read chunk), and decode with ``decode_line``, which refuses deep nesting
and oversized numbers before ``json`` sees them.
"""

import json
import re

from .compat import shorten, text

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Dict, Optional, Tuple  # noqa: F401  # novm

PROTOCOL_VERSION = 1
DEFAULT_PORT = 9600
MAX_LINE = 1 << 20  # bytes of one line, without its newline; the robot side's line_max_bytes
MAX_DEPTH = 32  # arrays and objects nested in one line (the protocol's own need 3)
MAX_CONTAINERS = 10000  # arrays and objects in one line: each costs far more memory than its bytes
MAX_VALUES = 20000  # values in one line (a vocabulary has at most 1000)
MAX_NUMBER = 100  # characters of one number
READ_CHUNK = 1 << 16

ROBOT_TO_BUS = ("listening", "hello", "obs", "result", "state", "asr", "pong", "error")
BUS_TO_ROBOT = ("cmd", "stop", "idle", "vocabulary", "ping")

# A string (its closing quote optional, so that an unterminated one ends the scan in one
# step), an opening or a closing bracket, a comma. Unambiguous, so the scan is linear.
_TOKENS = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"?|[\[{]|[\]}]|,', re.DOTALL)


class LineTooLong(ValueError):
    """Raised when a line is longer than the cap; the connection it came on cannot be read on."""

    def __init__(self, limit, setting="line_max_bytes"):
        # type: (int, str) -> None
        ValueError.__init__(self, "line longer than %d bytes (the %s setting)" % (limit, setting))
        self.limit = limit


class LineReader(object):
    """Lines from a byte stream, never holding more than ``max_line`` plus one read chunk.

    ``recv(n)`` returns up to ``n`` bytes, ``b""`` at the end of the stream
    (``socket.recv``, or ``os.read`` on a pipe). ``readline()`` returns the
    next line with its newline, the last bytes without one at the end of the
    stream, then ``b""``; a line longer than ``max_line`` raises
    ``LineTooLong`` as soon as that many bytes came without a newline (the
    stream is then out of step: drop it). An exception from ``recv`` (a
    timeout) leaves the reader as it was, to be called again.
    """

    def __init__(self, recv, max_line=MAX_LINE, chunk=READ_CHUNK, setting="line_max_bytes"):
        # type: (Callable[[int], bytes], int, int, str) -> None
        self._recv = recv
        self.max_line = int(max_line)
        self._chunk = int(chunk)
        self._setting = setting
        self._buf = bytearray()
        self._start = 0  # where the next line begins in _buf
        self._scanned = 0  # _buf[_start:_scanned] holds no newline

    def readline(self):
        # type: () -> bytes
        while True:
            end = self._buf.find(b"\n", self._scanned)
            if end >= 0:
                if end - self._start > self.max_line:
                    raise LineTooLong(self.max_line, self._setting)
                line = bytes(self._buf[self._start:end + 1])
                self._start = self._scanned = end + 1
                return line
            self._scanned = len(self._buf)
            if self._scanned - self._start > self.max_line:
                raise LineTooLong(self.max_line, self._setting)
            if self._start:
                del self._buf[:self._start]
                self._scanned -= self._start
                self._start = 0
            data = self._recv(self._chunk)
            if not data:
                rest = bytes(self._buf)
                del self._buf[:]
                self._scanned = 0
                return rest
            self._buf.extend(data)


def encode_line(message):
    # type: (Dict[str, Any]) -> bytes
    """One message dict as one line of ASCII JSON bytes, ending in ``\\n``."""
    return (json.dumps(message, ensure_ascii=True, allow_nan=False, separators=(",", ":"),
                       sort_keys=True) + "\n").encode("ascii")


def _parse_int(digits):
    # type: (str) -> int
    if len(digits) > MAX_NUMBER:  # Python 2.7 takes seconds to convert a million digits
        raise ValueError("a number of more than %d characters" % MAX_NUMBER)
    return int(digits)


def _parse_float(digits):
    # type: (str) -> float
    if len(digits) > MAX_NUMBER:
        raise ValueError("a number of more than %d characters" % MAX_NUMBER)
    value = float(digits)
    if value - value != 0:  # inf: beyond a double's range
        raise ValueError("a number out of range: %s" % digits)
    return value


def _parse_constant(name):
    # type: (str) -> Any
    raise ValueError("%s is not a JSON number" % name)


def check_structure(line, max_depth=MAX_DEPTH, max_containers=MAX_CONTAINERS, max_values=MAX_VALUES):
    # type: (Any, int, int, int) -> None
    """Raise ValueError when the JSON text ``line`` nests deeper than ``max_depth``, or holds
    more than ``max_containers`` arrays and objects or more than about ``max_values`` values
    (brackets and commas inside strings do not count).

    Both Python 2.7's and 3's ``json`` recurse once per level, so this runs first; and a
    1 MiB line of many small values would cost tens of MB once parsed. It is one
    regular-expression scan, and none at all for a line with few brackets and commas.
    """
    if line.count("[") + line.count("{") <= max_depth and line.count(",") < max_values:
        return
    depth = containers = commas = 0
    for match in _TOKENS.finditer(line):
        char = line[match.start()]
        if char == '"':
            continue
        if char == ",":
            commas += 1
            if commas >= max_values:
                raise ValueError("more than %d values" % max_values)
        elif char in "[{":
            depth += 1
            containers += 1
            if depth > max_depth:
                raise ValueError("nested deeper than %d" % max_depth)
            if containers > max_containers:
                raise ValueError("more than %d arrays and objects" % max_containers)
        else:
            depth -= 1


def decode_line(line, max_line=MAX_LINE):
    # type: (Any, int) -> Dict[str, Any]
    """The message dict of one line (bytes or text); ValueError says what is wrong.

    Refused, each with a short reason: a line longer than ``max_line``, bytes
    that are not UTF-8, JSON nested deeper than ``MAX_DEPTH`` or with more than
    ``MAX_CONTAINERS`` arrays and objects or ``MAX_VALUES`` values, numbers of
    more than ``MAX_NUMBER`` characters or beyond a double's range, NaN and
    Infinity, anything but an object, an unknown ``type``.
    """
    if len(line) > max_line + 1:  # its newline aside
        raise LineTooLong(max_line)
    if isinstance(line, (bytes, bytearray)):
        try:
            line = bytes(line).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError("not UTF-8: %s" % exc)
    else:
        line = text(line)
    check_structure(line)
    try:
        message = json.loads(line, parse_int=_parse_int, parse_float=_parse_float,
                             parse_constant=_parse_constant)
    except RuntimeError as exc:  # RecursionError on 3; a safety net, check_structure refuses these first
        raise ValueError("nested too deep: %s" % exc)
    except ValueError as exc:
        raise ValueError("not JSON: %s" % exc)
    if not isinstance(message, dict):
        raise ValueError("a line must hold a JSON object, got %s" % type(message).__name__)
    kind = message.get("type")
    if kind not in ROBOT_TO_BUS + BUS_TO_ROBOT:
        raise ValueError("unknown message type %s" % shorten(repr(kind), 60))
    return message


def parse_address(address, default_host="127.0.0.1", default_port=DEFAULT_PORT):
    # type: (Optional[str], str, int) -> Tuple[str, int]
    """``"HOST:PORT"``, ``":PORT"``, ``"PORT"`` or ``"[v6]:PORT"`` -> ``(host, port)``."""
    address = text(address).strip()
    host, port = default_host, default_port
    if address.startswith("["):
        end = address.index("]")
        host = address[1:end]
        rest = address[end + 1:]
        if rest.startswith(":"):
            port = int(rest[1:])
    elif ":" in address:
        head, tail = address.rsplit(":", 1)
        host = head or default_host
        port = int(tail)
    elif address:
        port = int(address)
    return host, port
