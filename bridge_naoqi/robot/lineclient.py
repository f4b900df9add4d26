"""One line client of the robot side's server: a bounded reader, and a writer thread fed by a bounded queue.

``LineClient`` is what ``server.LineServer`` keeps for each connection (a TCP
socket, or stdin/stdout with ``stream_reader``); a client that does not read
its lines is dropped rather than let block the robot side.
"""

import logging
import os
import socket
import threading
import time

from .compat import Full, TaskQueue, shorten
from .wire import MAX_LINE, READ_CHUNK, LineReader, encode_line

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Dict  # noqa: F401  # novm

# Its lines are the server's: one logger for everything about line clients.
log = logging.getLogger("bridge_naoqi.robot.server")

DRAIN_S = 1.0  # a dropped client's input is read and discarded this long, so it gets its error line


class LineClient(object):
    """One line client: a bounded reader, and a writer thread fed by a bounded queue.

    A client whose queue overflows (it does not read) is dropped, so a slow
    client never blocks the robot side.
    """

    def __init__(self, name, recv, write, close, max_line=MAX_LINE, backlog=1000, sock=None):
        # type: (str, Callable[[int], bytes], Callable[[bytes], None], Callable[[], None], int, int, Any) -> None
        self.name = name
        self.reader = LineReader(recv, max_line)
        self.sock = sock
        self.candidate = False  # in the place kept for the PC side, not claimed yet
        self.bad = 0  # bad lines it sent
        self._write = write
        self._close = close
        self._out = TaskQueue(backlog)
        self._unwritten = 0
        self._count = threading.Lock()
        self.alive = True
        self._writer = threading.Thread(target=self._drain, name="line-writer")
        self._writer.daemon = True
        self._writer.start()

    def send(self, message):
        # type: (Dict[str, Any]) -> bool
        return self.send_data(encode_line(message))

    def send_data(self, data):
        # type: (bytes) -> bool
        if not self.alive:
            return False
        try:
            with self._count:
                self._unwritten += 1
            self._out.put_nowait(data)
            return True
        except Full:
            with self._count:
                self._unwritten -= 1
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
                    log.warning("client %s dropped: %s", self.name, shorten(exc))
                self.close()
                return
            finally:
                with self._count:
                    self._unwritten -= 1

    def flush(self, timeout=2.0):
        # type: (float) -> None
        """Wait (up to ``timeout``) until the queued lines are written."""
        deadline = time.time() + timeout
        while self.alive and self._unwritten > 0 and time.time() < deadline:
            time.sleep(0.01)

    def finish(self, timeout=DRAIN_S):
        # type: (float) -> None
        """Write what is queued, end the output, and read and discard the input for up to
        ``timeout`` (so that a peer still sending gets its last lines rather than a reset)."""
        self.flush(timeout)
        sock = self.sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_WR)
                deadline = time.time() + timeout
                while True:
                    remaining = deadline - time.time()
                    if remaining <= 0:
                        break
                    sock.settimeout(remaining)
                    if not sock.recv(READ_CHUNK):
                        break
            except Exception:
                pass
        self.close()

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



def stream_reader(stream):
    # type: (Any) -> Callable[[int], bytes]
    """``recv(n)`` for a byte stream: what is there now, up to ``n`` bytes (``os.read`` on its
    file descriptor; a file's ``read`` would wait for all ``n`` on Python 2.7)."""
    try:
        fd = stream.fileno()
    except Exception:
        fd = None
    if fd is not None:
        return lambda size: os.read(fd, size)
    return getattr(stream, "read1", stream.read)
