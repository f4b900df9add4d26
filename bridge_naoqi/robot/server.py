"""The robot side's end of the line protocol: serve one ``NaoqiLink`` to line clients.

``LineServer(link)`` starts the link, then ``serve_tcp(host, port)`` serves
TCP clients (each gets a ``hello``, the current ``state`` and the current
``asr`` status; observations, results, state and ASR changes go to every
client), or ``serve_stdio()`` talks to one client on stdin/stdout.
Observations that come while no client is connected are dropped (stale
observations would mislead the dialogue).

Limits, so that no client can spend the robot's memory, threads or log:

- one PC side at a time: the first client to send ``cmd``, ``stop``, ``idle``,
  ``vocabulary`` or ``{"type": "ping", "role": "pc"}`` (``LineProtoLink``
  sends that first) is the PC side until it goes; another client that sends
  one of those is refused with an ``error`` line and closed. Other clients
  are watchers (they read, and may ``ping``): ``line_watchers`` (3) of them.
  While no PC side is connected, one more place is kept for it: a
  connection that takes it must claim it with its first line, within
  ``CLAIM_S`` (5 s), or is closed, so that watchers cannot shut the PC side
  out. A connection beyond those is refused with an ``error`` line and
  closed in the accepting thread (two threads per served client, none per
  refused one);
- a line longer than ``line_max_bytes`` (1 MiB) is refused with an ``error``
  line and its client dropped, having never held more than that plus one
  read chunk; any other bad line (not UTF-8, not JSON, nested deeper than
  ``wire.MAX_DEPTH``, too many values, outsized numbers, not an object, unknown type,
  wrong fields) gets an ``error`` line, one log line (the first ten of a
  client; then they are counted) and the client stays served;
- a TCP client that sends nothing for ``line_idle_s`` (60 s) is dropped
  with an ``error`` line (``hello`` says so, and ``LineProtoLink`` pings);
- a client that lets 1000 lines pile up unread is dropped.
"""

import logging
import socket
import sys
import threading
import time

from .compat import shorten, string_types, text
from .lineclient import LineClient, stream_reader
from .wire import MAX_LINE, PROTOCOL_VERSION, LineTooLong, decode_line, encode_line

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot.server")

CONTROL = ("cmd", "stop", "idle", "vocabulary")  # what only the PC side sends
MAX_ID = 200  # characters of a command id (it is sent back to every client) or a posture
LOGGED_BAD_LINES = 10  # per client; the rest are counted
REFUSALS_LOG_S = 10.0  # at most one log line this often about refused connections
CLAIM_S = 5.0  # a connection in the place kept for the PC side must claim it this soon


class LineServer(object):
    """Serve ``link`` to line clients; the limits come from ``link.config`` unless given."""

    def __init__(self, link, max_line=None, watchers=None, idle_s=None):
        # type: (Any, Optional[int], Optional[int], Optional[float]) -> None
        self.link = link
        config = getattr(link, "config", None)
        self.max_line = int(max_line if max_line is not None else getattr(config, "line_max_bytes", MAX_LINE))
        self.watchers = int(watchers if watchers is not None else getattr(config, "line_watchers", 3))
        self.idle_s = float(idle_s if idle_s is not None else getattr(config, "line_idle_s", 60.0))
        self._clients = []  # type: List[LineClient]
        self._pc = None  # type: Optional[LineClient]
        self._lock = threading.Lock()
        self._state = ("disconnected", "starting")
        self._asr = None  # type: Optional[Dict[str, Any]]
        self._closed = threading.Event()
        self._listener = None  # type: Any
        self.dropped = 0
        self.refused = 0  # connections refused for the cap
        self._refusals_logged = (0.0, 0)  # when the last line about them was logged, and the count then
        self.address = None

    @property
    def max_clients(self):
        # type: () -> int
        return 1 + self.watchers

    def start(self):
        self.link.start(self._on_observation, self._on_result, self._on_state, self._on_asr)
        return self

    # --- link callbacks -------------------------------------------------------------

    def _broadcast(self, message):
        # type: (Dict[str, Any]) -> bool
        data = encode_line(message)
        if len(data) - 1 > self.max_line:
            log.warning("%s line not sent: %d bytes, over the line cap (%d)",
                        message.get("type"), len(data) - 1, self.max_line)
            return False
        with self._lock:
            clients = list(self._clients)
        sent = False
        for client in clients:
            sent = client.send_data(data) or sent
        return sent

    def _on_observation(self, obs):
        # type: (Dict[str, Any]) -> None
        message = {"type": "obs", "modality": obs["modality"], "payload": obs["payload"]}
        if not self._broadcast(message):
            self.dropped += 1

    def _on_result(self, command_id, status, reason):
        # type: (str, str, str) -> None
        self._broadcast({"type": "result", "id": command_id, "status": status,
                         "reason": reason or ""})

    def _on_state(self, state, reason):
        # type: (str, str) -> None
        with self._lock:  # with _add: a new client gets the latest state, maybe twice
            self._state = (state, text(reason or ""))
        self._broadcast({"type": "state", "state": state, "reason": text(reason or "")})

    def _on_asr(self, status):
        # type: (Dict[str, Any]) -> None
        message = {"type": "asr", "state": status.get("state"), "reason": text(status.get("reason") or ""),
                   "words": int(status.get("words") or 0)}
        with self._lock:  # with _add: a new client gets the latest status, maybe twice
            self._asr = message
        self._broadcast(message)

    # --- clients ------------------------------------------------------------------

    def _add(self, client, idle_s=0.0):
        # type: (LineClient, float) -> None
        hello = {"type": "hello", "protocol": PROTOCOL_VERSION, "url": self.link.config.url,
                 "max_line": self.max_line}  # type: Dict[str, Any]
        if idle_s:
            hello["idle_s"] = idle_s
        with self._lock:
            client.send(hello)
            client.send({"type": "state", "state": self._state[0], "reason": self._state[1]})
            if self._asr is not None:
                client.send(self._asr)
            self._clients.append(client)
        log.info("line client %s connected", client.name)

    def _release(self, client):
        # type: (LineClient) -> None
        """Give up ``client``'s place (it gets no more broadcasts)."""
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)
            if self._pc is client:
                self._pc = None

    def _remove(self, client):
        # type: (LineClient) -> None
        self._release(client)
        client.close()
        unlogged = client.bad - LOGGED_BAD_LINES
        log.info("line client %s gone%s", client.name,
                 " (%d more bad lines)" % unlogged if unlogged > 0 else "")

    def _claim(self, client):
        # type: (LineClient) -> Optional[LineClient]
        """Make ``client`` the PC side if none is; returns the PC side it must give way to, or None."""
        with self._lock:
            if self._pc is not None and self._pc is not client:
                return self._pc
            if self._pc is None:
                self._pc = client
                log.info("line client %s is the PC side", client.name)
            return None

    def _drop(self, client, reason):
        # type: (LineClient, str) -> None
        """Send ``client`` one ``error`` line saying why, and close it."""
        log.warning("line client %s dropped: %s", client.name, reason)
        self._release(client)  # its place is free at once, while its last lines go out
        client.send({"type": "error", "reason": reason})
        client.finish()

    def _kept(self):
        # type: () -> str
        return ("%d watchers are connected (the line_watchers setting) and the last place is kept "
                "for the PC side, claimed by a first line that controls (cmd, stop, idle, vocabulary) "
                "or is {\"type\": \"ping\", \"role\": \"pc\"}" % self.watchers)

    def _bad_line(self, client, reason):
        # type: (LineClient, str) -> None
        client.bad += 1
        client.send({"type": "error", "reason": reason})
        if client.bad <= LOGGED_BAD_LINES:
            log.warning("line client %s: %s", client.name, reason)
        elif client.bad == LOGGED_BAD_LINES + 1:
            log.warning("line client %s: more bad lines, counted when it goes", client.name)

    def handle(self, client, message):
        """Carry out one bus -> robot message (a malformed one gets an ``error`` line)."""
        kind = message.get("type")
        if kind == "cmd":
            command = message.get("command")
            if not isinstance(command, dict):
                self._bad_line(client, "`cmd` needs a `command` object")
                return
            command_id = command.get("id")
            if isinstance(command_id, string_types) and len(command_id) > MAX_ID:
                self._bad_line(client, "`cmd`: an `id` of more than %d characters: %s"
                               % (MAX_ID, shorten(command_id, 60)))
                return
            self.link.execute(command)
        elif kind == "stop":
            self.link.stop_current()
        elif kind == "idle":
            posture = message.get("posture")
            if posture is not None and (not isinstance(posture, string_types) or len(posture) > MAX_ID):
                self._bad_line(client, "`idle` takes a `posture` name, got %s" % shorten(repr(posture), 60))
                return
            self.link.go_idle(posture or "Stand")
        elif kind == "vocabulary":
            try:
                self.link.set_vocabulary(message.get("words"))
            except (TypeError, ValueError) as exc:
                self._bad_line(client, "`vocabulary` needs `words`, a list of phrases: %s" % shorten(exc))
        elif kind == "ping":
            client.send({"type": "pong"})
        else:
            self._bad_line(client, "not a bus -> robot message: %r" % (kind,))

    def _read(self, client):
        # type: (LineClient) -> None
        try:
            while not self._closed.is_set():
                try:
                    line = client.reader.readline()
                except LineTooLong as exc:
                    self._drop(client, "%s: connection closed" % exc)
                    break
                except socket.timeout:
                    if client.candidate:
                        self._drop(client, "%s, which this connection did not claim within %g s: "
                                           "connection closed" % (self._kept(), CLAIM_S))
                    else:
                        self._drop(client, "nothing received for %g s (the line_idle_s setting; send "
                                           "ping to stay): connection closed" % self.idle_s)
                    break
                except Exception as exc:
                    log.info("reading from %s failed: %s", client.name, shorten(exc))
                    break
                if not line:
                    break
                if not line.strip():
                    continue
                try:
                    message = decode_line(line, self.max_line)
                except ValueError as exc:
                    if client.candidate:
                        self._drop(client, "bad line: %s; %s: connection closed" % (shorten(exc), self._kept()))
                        break
                    self._bad_line(client, "bad line: %s" % shorten(exc))
                    continue
                kind = message.get("type")
                claim = kind in CONTROL or (kind == "ping" and message.get("role") == "pc")
                if client.candidate and not claim:
                    self._drop(client, "%s: connection closed" % self._kept())
                    break
                if claim:
                    holder = self._claim(client)
                    if holder is not None:
                        self._drop(client, "another PC side is connected (%s), one at a time: "
                                           "connection closed" % holder.name)
                        break
                    if client.candidate:
                        client.candidate = False
                        if client.sock is not None:
                            client.sock.settimeout(self.idle_s or None)
                try:
                    self.handle(client, message)
                except Exception as exc:  # a fault of the robot side's, not of the line
                    log.error("line client %s: %s failed: %s: %s", client.name, kind,
                              type(exc).__name__, shorten(exc))
                    log.debug("%s failed", kind, exc_info=True)
                    client.send({"type": "error", "reason": "%s failed: %s" % (kind, shorten(exc))})
        finally:
            self._remove(client)

    # --- serving ------------------------------------------------------------------

    def listen(self, host="127.0.0.1", port=0):
        # type: (str, int) -> Any
        """Bind and listen; returns ``(host, port)`` (the real port when 0 was asked)."""
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        listener = socket.socket(family, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((host, port))
        listener.listen(128)  # a burst of connections waits here, to be accepted or refused
        self._listener = listener
        self.address = listener.getsockname()[:2]
        return self.address

    def serve_tcp(self):
        # type: () -> None
        """Accept clients until ``close()``; call ``listen`` first."""
        listener = self._listener
        while not self._closed.is_set():
            try:
                sock, peer = listener.accept()
            except Exception as exc:
                if self._closed.is_set():
                    break
                log.debug("accept failed: %s", exc)
                self._closed.wait(0.05)  # e.g. out of file descriptors: do not spin
                continue
            name = "%s:%s" % peer[:2]
            place = self._place()
            if place is None:
                self._refuse(sock, name)
                continue
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.settimeout(CLAIM_S if place == "candidate" else (self.idle_s or None))
                client = LineClient(name, sock.recv, sock.sendall, self._socket_closer(sock),
                                 self.max_line, sock=sock)
            except Exception as exc:  # gone already
                log.info("line client %s: %s", name, shorten(exc))
                self._socket_closer(sock)()
                continue
            client.candidate = place == "candidate"
            self._add(client, self.idle_s)
            thread = threading.Thread(target=self._read, args=(client,), name="line-client")
            thread.daemon = True
            thread.start()

    def _place(self):
        # type: () -> Optional[str]
        """Where a new connection goes: ``"watcher"``, ``"candidate"`` (the place kept for the PC
        side, while none is connected: it must claim it with its first line), or None: refused."""
        with self._lock:
            others = [c for c in self._clients if c is not self._pc]
            if len(others) < self.watchers:
                return "watcher"
            if self._pc is None and not any(c.candidate for c in others):
                return "candidate"
            return None

    def _refuse(self, sock, name):
        # type: (Any, str) -> None
        """One ``error`` line to a connection over the cap, then close it; no thread, no wait."""
        reason = ("the robot side serves %d clients at a time (the PC side and %d watchers, the "
                  "line_watchers setting), all connected: connection refused" % (self.max_clients, self.watchers))
        try:
            sock.setblocking(False)
            sock.send(encode_line({"type": "error", "reason": reason}))
        except Exception:
            pass
        self._socket_closer(sock)()
        self.refused += 1
        now = time.time()
        logged_at, logged_count = self._refusals_logged
        if now - logged_at >= REFUSALS_LOG_S:
            log.warning("line client %s refused: %d clients served; %d refused since the last such line",
                        name, self.max_clients, self.refused - logged_count)
            self._refusals_logged = (now, self.refused)

    @staticmethod
    def _socket_closer(sock):
        def close():
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except Exception:
                pass
            sock.close()
        return close

    def serve_stdio(self, stdin=None, stdout=None):
        """Serve one client, the PC side, on stdin/stdout until stdin ends."""
        stdin = stdin or getattr(sys.stdin, "buffer", sys.stdin)
        stdout = stdout or getattr(sys.stdout, "buffer", sys.stdout)

        def write(data):
            stdout.write(data)
            stdout.flush()
        client = LineClient("stdio", stream_reader(stdin), write, lambda: None, self.max_line)
        self._claim(client)
        self._add(client)
        self._read(client)

    def close(self):
        # type: () -> None
        self._closed.set()
        if self._listener is not None:
            # shutdown first: on Linux a close alone leaves an accept() blocked in
            # another thread, and the port bound, until a client comes
            for closer in (lambda: self._listener.shutdown(socket.SHUT_RDWR), self._listener.close):
                try:
                    closer()
                except Exception:
                    pass
        self.link.close()
        with self._lock:
            clients, self._clients = list(self._clients), []
        for client in clients:
            client.flush()
            client.close()
