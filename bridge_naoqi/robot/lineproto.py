"""The bus side's client of the line protocol: ``LineProtoLink``, a ``RobotLink`` over JSON lines.

See the PROTOCOL section of ``bridge_naoqi.robot``, and ``wire`` for the
lines themselves. ``LineProtoLink`` is the bus side's ``RobotLink`` over
that protocol (a TCP connection to ``python -m bridge_naoqi.robot --listen
HOST:PORT``, or the stdin/stdout of a ``... --stdio`` command it starts,
e.g. through ``ssh``). It reconnects by itself with back-off (0.2 s
doubling up to 5 s); while the line is down it reports
``on_state("disconnected", ...)`` and ``on_asr`` unknown, and rejects
commands. The vocabulary given to ``set_vocabulary`` is sent on every
(re)connection, so a restarted robot side hears it again.

It reads through ``wire.LineReader`` and decodes with ``wire.decode_line``;
it drops a connection whose robot side sends a line over its ``max_line``,
does not send a message longer than the robot side reads, and pings before
the robot side's idle timeout (both announced in its ``hello``).
"""

import logging
import os
import socket
import subprocess
import threading
import time

from .compat import shorten, text
from .config import check_vocabulary
from .link import RobotLink
from .wire import DEFAULT_PORT, MAX_LINE, PROTOCOL_VERSION, LineReader, LineTooLong, decode_line, encode_line

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot.lineproto")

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
