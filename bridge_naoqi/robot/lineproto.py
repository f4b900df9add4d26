"""The JSON-lines protocol between the robot side and the bus side, and its client.

See the PROTOCOL section of ``bridge_naoqi.robot``. ``encode_line`` and
``decode_line`` are shared by both ends; ``LineProtoLink`` is the bus
side's ``RobotLink`` over that protocol (a TCP connection to ``python -m
bridge_naoqi.robot --listen HOST:PORT``, or the stdin/stdout of a
``... --stdio`` command it starts, e.g. through ``ssh``). It reconnects
by itself with back-off (0.2 s doubling up to 5 s); while the line is
down it reports ``on_state("disconnected", ...)`` and ``on_asr`` unknown,
and rejects commands. The vocabulary given to ``set_vocabulary`` is sent
on every (re)connection, so a restarted robot side hears it again.

Both ends read through ``LineReader``, which never holds more than one
line's cap (``MAX_LINE``, 1 MiB, plus a read chunk), and decode with
``decode_line``, which refuses deep nesting and oversized numbers before
``json`` sees them. ``LineProtoLink`` drops a connection whose robot side
sends a line over its ``max_line``, does not send a message longer than
the robot side reads, and pings before the robot side's idle timeout
(both announced in its ``hello``).
"""

import json
import logging
import os
import re
import socket
import subprocess
import threading
import time

from .compat import shorten, text
from .config import check_vocabulary
from .link import RobotLink

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot.lineproto")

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


_BUS_SIDE_CAP = "bus side's LineProtoLink max_line"


class _SocketTransport(object):
    def __init__(self, host, port, timeout, max_line):
        # type: (str, int, float, int) -> None
        self.sock = socket.create_connection((host, port), timeout)
        self.sock.settimeout(None)
        self.reader = LineReader(self.sock.recv, max_line, setting=_BUS_SIDE_CAP)
        self.name = "%s:%d" % (host, port)

    def keepalive(self, period):
        # type: (Optional[float]) -> bool
        """Make reads time out after ``period`` s (then the caller pings); False where it cannot."""
        self.sock.settimeout(period)
        return True

    def write(self, data):
        # type: (bytes) -> None
        self.sock.sendall(data)

    def close(self):
        for closer in (lambda: self.sock.shutdown(socket.SHUT_RDWR), self.sock.close):
            try:
                closer()
            except Exception:
                pass


class _ProcessTransport(object):
    def __init__(self, command, max_line):
        # type: (List[str], int) -> None
        process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE)  # type: Any
        self.process = process
        fd = process.stdout.fileno()
        self.reader = LineReader(lambda size: os.read(fd, size), max_line, setting=_BUS_SIDE_CAP)
        self.name = " ".join(command)

    def keepalive(self, period):
        # type: (Optional[float]) -> bool
        return False  # the robot side drops no --stdio client for being quiet

    def write(self, data):
        # type: (bytes) -> None
        self.process.stdin.write(data)
        self.process.stdin.flush()

    def close(self, grace=3.0):
        # type: (float) -> None
        """Close its stdin (the robot side then ends by itself); terminate it after ``grace`` s."""
        try:
            self.process.stdin.close()
        except Exception:
            pass
        deadline = time.time() + grace
        while self.process.poll() is None and time.time() < deadline:
            time.sleep(0.02)
        if self.process.poll() is None:
            try:
                self.process.terminate()
            except Exception:
                pass
        try:
            self.process.wait()
        except Exception:
            pass
        try:
            self.process.stdout.close()
        except Exception:
            pass


class LineProtoLink(RobotLink):
    """``RobotLink`` over the line protocol.

    ``LineProtoLink(host="127.0.0.1", port=9600)`` connects to a robot side
    listening on TCP; ``LineProtoLink(command=[...])`` starts the robot side
    with ``--stdio`` and talks through its pipes.
    """

    def __init__(self, host="127.0.0.1", port=DEFAULT_PORT, command=None, connect_timeout=5.0,
                 reconnect_initial_s=0.2, reconnect_max_s=5.0, max_line=MAX_LINE):
        self.host, self.port, self.command = host, int(port), command
        self.max_line = int(max_line)  # robot lines longer than this drop the connection
        self.connect_timeout = connect_timeout
        self.reconnect_initial_s = reconnect_initial_s
        self.reconnect_max_s = reconnect_max_s
        self._on_observation = self._on_result = self._on_state = self._on_asr = None
        self._vocabulary = None  # type: Optional[List[Any]]  # sent on every connection once set
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._transport = None
        self._robot_state = None
        self._reported = None
        self._closed = threading.Event()
        self._thread = None
        self._unfinished = set()  # ids sent to the robot side with no final result yet
        self._peer_max_line = MAX_LINE  # what the robot side reads, as its hello says
        self._last_error = ""  # the robot side's last error line on this connection
        self._ping_every = None  # type: Optional[float]  # keep-alive period the robot side asks for
        self._last_sent = 0.0
        self.hello = None

    # --- RobotLink ----------------------------------------------------------------

    def start(self, on_observation, on_result=None, on_state=None, on_asr=None):
        # type: (Callable[[Dict[str, Any]], None], Optional[Callable[[str, str, str], None]], Optional[Callable[[str, str], None]], Optional[Callable[[Dict[str, Any]], None]]) -> LineProtoLink
        self._on_observation, self._on_result, self._on_state = on_observation, on_result, on_state
        self._on_asr = on_asr
        self._thread = threading.Thread(target=self._run, name="lineproto-client")
        self._thread.daemon = True
        self._thread.start()
        return self

    def execute(self, command):
        # type: (Dict[str, Any]) -> None
        command_id = text(command.get("id", "") if isinstance(command, dict) else "")
        message = {"type": "cmd", "command": command}
        try:
            size = len(encode_line(message)) - 1
        except (TypeError, ValueError) as exc:
            self._call(self._on_result, command_id, "rejected", "not a JSON command: %s" % shorten(exc))
            return
        if size > self._peer_max_line:
            self._call(self._on_result, command_id, "rejected",
                       "a command of %d bytes, more than the robot side reads (%d)" % (size, self._peer_max_line))
            return
        with self._lock:
            self._unfinished.add(command_id)
        if not self._send(message):
            with self._lock:
                self._unfinished.discard(command_id)
            self._call(self._on_result, command_id, "rejected", "robot link not connected")

    def set_vocabulary(self, words):
        # type: (List[str]) -> None
        words = check_vocabulary(words, allow_text=False)
        with self._lock:
            self._vocabulary = words
        self._send({"type": "vocabulary", "words": words})  # when the line is up; else at connection

    def stop_current(self):
        # type: () -> None
        self._send({"type": "stop"})

    def go_idle(self, posture="Stand"):
        # type: (str) -> None
        self._send({"type": "idle", "posture": posture})

    def ping(self):
        # type: () -> bool
        return self._send({"type": "ping"})

    def close(self):
        self._closed.set()
        with self._lock:
            transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)

    @property
    def connected(self):
        # type: () -> bool
        """True when the line is up and the robot side says it is connected to the robot."""
        with self._lock:
            return self._transport is not None and self._robot_state == "connected"

    # --- internals ----------------------------------------------------------------

    def _call(self, callback, *args):
        if callback is None or self._closed.is_set():
            return
        try:
            callback(*args)
        except Exception:
            log.exception("callback %r failed", callback)

    def _report_state(self, state, reason):
        # type: (Any, Any) -> None
        if state != self._reported:
            self._reported = state
            self._call(self._on_state, state, reason)

    def _send(self, message):
        # type: (Dict[str, Any]) -> bool
        with self._lock:
            transport = self._transport
        if transport is None:
            return False
        try:
            data = encode_line(message)
        except (TypeError, ValueError) as exc:
            log.warning("%s message not sent: not JSON: %s", message.get("type"), shorten(exc))
            return False
        if len(data) - 1 > self._peer_max_line:
            log.warning("%s message not sent: %d bytes, more than the robot side reads (%d)",
                        message.get("type"), len(data) - 1, self._peer_max_line)
            return False
        try:
            with self._write_lock:
                transport.write(data)
            self._last_sent = time.time()
            return True
        except Exception as exc:
            log.warning("writing to the robot side failed: %s", exc)
            transport.close()
            return False

    def _open(self):
        if self.command:
            return _ProcessTransport(self.command, self.max_line)
        return _SocketTransport(self.host, self.port, self.connect_timeout, self.max_line)

    def _run(self):
        # type: () -> None
        delay = self.reconnect_initial_s
        while not self._closed.is_set():
            try:
                transport = self._open()
            except Exception as exc:
                self._report_state("disconnected", "robot side unreachable: %s" % exc)
                if self._closed.wait(delay):
                    break
                delay = min(delay * 2, self.reconnect_max_s)
                continue
            with self._lock:
                if self._closed.is_set():
                    transport.close()
                    break
                self._transport = transport
                self._peer_max_line, self._last_error = MAX_LINE, ""
                self._ping_every, self._last_sent = None, time.time()
            log.info("line protocol up: %s", transport.name)
            self._send({"type": "ping", "role": "pc"})  # the PC side's place, kept for it
            with self._lock:
                vocabulary = self._vocabulary
            if vocabulary is not None:
                self._send({"type": "vocabulary", "words": vocabulary})
            delay = self.reconnect_initial_s
            reason = self._read(transport)
            with self._lock:
                if self._transport is transport:
                    self._transport = None
                self._robot_state = None
            transport.close()
            if self._closed.is_set():
                break
            log.warning("line protocol down: %s", reason)
            self._report_state("disconnected", "robot side link lost: %s" % reason)
            self._call(self._on_asr, {"state": "unknown", "reason": "robot side link lost: %s" % reason,
                                      "words": len(self._vocabulary or [])})
            # Commands in flight will never get their result over this line.
            with self._lock:
                unfinished, self._unfinished = sorted(self._unfinished), set()
            for command_id in unfinished:
                self._call(self._on_result, command_id, "failed", "robot side link lost: %s" % reason)
            if self._closed.wait(delay):
                break
            delay = min(delay * 2, self.reconnect_max_s)

    def _read(self, transport):
        while not self._closed.is_set():
            if self._ping_every and time.time() - self._last_sent >= self._ping_every:
                self._send({"type": "ping"})  # sent nothing for a while: show the robot side we are here
            try:
                line = transport.reader.readline()
            except socket.timeout:  # read nothing for a keep-alive period
                continue
            except LineTooLong as exc:  # logged once, as the reason the line is down
                return "%s from the robot side" % exc
            except Exception as exc:
                return "read failed: %s" % exc
            if not line:
                return "end of stream" + (" after: %s" % self._last_error if self._last_error else "")
            if not line.strip():
                continue
            try:
                message = decode_line(line, self.max_line)
            except ValueError as exc:
                log.warning("bad line from the robot side (%s): %r", exc, line[:200])
                continue
            self._handle(message)
            if message["type"] == "hello":
                self._keep_alive(transport, message)
        return "closed"

    def _keep_alive(self, transport, hello):
        # type: (Any, Dict[str, Any]) -> None
        """Follow the limits the robot side's hello announces: its line cap, and its idle
        timeout, before which a ping goes out whenever nothing else did."""
        max_line, idle_s = hello.get("max_line"), hello.get("idle_s")
        if isinstance(max_line, int) and not isinstance(max_line, bool) and max_line > 0:
            self._peer_max_line = max_line
        if isinstance(idle_s, (int, float)) and not isinstance(idle_s, bool) and idle_s > 0:
            period = max(0.05, idle_s / 4.0)
            if transport.keepalive(period):
                self._ping_every = period

    def _handle(self, message):
        # type: (Dict[str, Any]) -> None
        kind = message["type"]
        if kind == "obs":
            self._call(self._on_observation,
                       {"modality": message.get("modality"), "payload": message.get("payload")})
        elif kind == "result":
            if message.get("status") in ("done", "failed", "rejected"):
                with self._lock:
                    self._unfinished.discard(text(message.get("id", "")))
            self._call(self._on_result, message.get("id"), message.get("status"),
                       message.get("reason", ""))
        elif kind == "state":
            with self._lock:
                self._robot_state = message.get("state")
            self._report_state(message.get("state"), message.get("reason", ""))
        elif kind == "asr":
            words = message.get("words")
            self._call(self._on_asr, {"state": message.get("state"), "reason": message.get("reason", ""),
                                      "words": words if isinstance(words, int) else 0})
        elif kind == "hello":
            self.hello = message
            if message.get("protocol") != PROTOCOL_VERSION:
                log.warning("robot side speaks protocol %r, this client %d",
                            message.get("protocol"), PROTOCOL_VERSION)
        elif kind == "error":
            self._last_error = shorten(message.get("reason"), 300)
            log.warning("robot side: %s", self._last_error)
