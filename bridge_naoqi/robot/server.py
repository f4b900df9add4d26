"""The robot side's end of the line protocol: serve one ``NaoqiLink`` to line clients.

``LineServer(link)`` starts the link, then ``serve_tcp(host, port)`` accepts
any number of clients (each gets a ``hello``, the current ``state`` and
the current ``asr`` status; observations, results, state and ASR changes go
to every client; commands from any client are carried out, and the last
``vocabulary`` any client sent is the one listened for), or
``serve_stdio()`` talks to one client on stdin/stdout. Observations that come while no client is
connected are dropped (stale observations would mislead the dialogue).
A client that lets 1000 lines pile up unread is dropped.
"""

import logging
import socket
import sys
import threading
import time

from .compat import Full, TaskQueue, text
from .lineproto import PROTOCOL_VERSION, decode_line, encode_line

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot.server")


class _Client(object):
    """One line client: a reader, and a writer thread fed by a bounded queue.

    A client whose queue overflows (it does not read) is dropped, so a slow
    client never blocks the robot side.
    """

    def __init__(self, name, reader, write, close, backlog=1000):
        self.name = name
        self.reader = reader
        self._write = write
        self._close = close
        self._out = TaskQueue(backlog)
        self.alive = True
        self._writer = threading.Thread(target=self._drain, name="line-writer")
        self._writer.daemon = True
        self._writer.start()

    def send(self, message):
        # type: (Dict[str, Any]) -> bool
        if not self.alive:
            return False
        try:
            self._out.put_nowait(encode_line(message))
            return True
        except Full:
            log.warning("client %s dropped: it does not read its lines", self.name)
            self.close()
            return False

    def _drain(self):
        while True:
            data = self._out.get()
            if data is None:
                return
            try:
                self._write(data)
            except Exception as exc:
                if self.alive:
                    log.warning("client %s dropped: %s", self.name, exc)
                self.close()
                return

    def flush(self, timeout=2.0):
        # type: (float) -> None
        """Wait (up to ``timeout``) until the queued lines are written."""
        deadline = time.time() + timeout
        while self.alive and not self._out.empty() and time.time() < deadline:
            time.sleep(0.01)

    def close(self):
        # type: () -> None
        self.alive = False
        try:
            self._out.put_nowait(None)
        except Full:
            pass
        try:
            self._close()
        except Exception:
            pass


class LineServer(object):
    def __init__(self, link):
        # type: (Any) -> None
        self.link = link
        self._clients = []  # type: List[_Client]
        self._lock = threading.Lock()
        self._state = ("disconnected", "starting")
        self._asr = None  # type: Optional[Dict[str, Any]]
        self._closed = threading.Event()
        self._listener = None  # type: Any
        self.dropped = 0
        self.address = None

    def start(self):
        self.link.start(self._on_observation, self._on_result, self._on_state, self._on_asr)
        return self

    # --- link callbacks -------------------------------------------------------------

    def _broadcast(self, message):
        # type: (Dict[str, Any]) -> bool
        with self._lock:
            clients = list(self._clients)
        sent = False
        for client in clients:
            sent = client.send(message) or sent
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

    def _add(self, client):
        with self._lock:
            client.send({"type": "hello", "protocol": PROTOCOL_VERSION,
                         "url": self.link.config.url})
            client.send({"type": "state", "state": self._state[0], "reason": self._state[1]})
            if self._asr is not None:
                client.send(self._asr)
            self._clients.append(client)
        log.info("line client %s connected", client.name)

    def _remove(self, client):
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)
        client.close()
        log.info("line client %s gone", client.name)

    def handle(self, client, message):
        """Carry out one bus -> robot message."""
        kind = message.get("type")
        if kind == "cmd":
            command = message.get("command")
            if not isinstance(command, dict):
                client.send({"type": "error", "reason": "`cmd` needs a `command` object"})
                return
            self.link.execute(command)
        elif kind == "stop":
            self.link.stop_current()
        elif kind == "idle":
            self.link.go_idle(message.get("posture") or "Stand")
        elif kind == "vocabulary":
            try:
                self.link.set_vocabulary(message.get("words"))
            except (TypeError, ValueError) as exc:
                client.send({"type": "error",
                             "reason": "`vocabulary` needs `words`, a list of phrases: %s" % exc})
        elif kind == "ping":
            client.send({"type": "pong"})
        else:
            client.send({"type": "error", "reason": "not a bus -> robot message: %r" % (kind,)})

    def _read(self, client):
        try:
            while not self._closed.is_set():
                try:
                    line = client.reader.readline()
                except Exception as exc:
                    log.info("reading from %s failed: %s", client.name, exc)
                    break
                if not line:
                    break
                if not line.strip():
                    continue
                try:
                    message = decode_line(line)
                except ValueError as exc:
                    client.send({"type": "error", "reason": "bad line: %s" % exc})
                    continue
                try:
                    self.handle(client, message)
                except Exception as exc:
                    log.exception("handling %r", message)
                    client.send({"type": "error", "reason": "%s" % exc})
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
        listener.listen(4)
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
            except Exception:
                if self._closed.is_set():
                    break
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(None)
            client = _Client("%s:%s" % peer[:2], sock.makefile("rb"), sock.sendall,
                             self._socket_closer(sock))
            self._add(client)
            thread = threading.Thread(target=self._read, args=(client,), name="line-client")
            thread.daemon = True
            thread.start()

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
        """Serve one client on stdin/stdout until stdin ends."""
        stdin = stdin or getattr(sys.stdin, "buffer", sys.stdin)
        stdout = stdout or getattr(sys.stdout, "buffer", sys.stdout)

        def write(data):
            stdout.write(data)
            stdout.flush()
        client = _Client("stdio", stdin, write, lambda: None)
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
