"""A raw client of the robot side's line protocol, the robot side as a process, and what
``/proc/<pid>/status`` says of a process (memory, threads)."""

from __future__ import annotations

import json
import socket
import sys
import time
from pathlib import Path
from typing import Any

from tests.support.naoqi_robot import REPO, python27, require_qi
from tests.support.processes import Process

CHUNK = b"x" * (1 << 16)


def proc_status(pid: int) -> dict[str, int]:
    """``VmRSS`` and ``VmHWM`` (KiB) and ``Threads`` of process ``pid``."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "VmHWM", "Threads"):
            fields[name] = int(value.split()[0])
    return fields


def interpreter_or_skip(interpreter: str) -> str:
    """The Python for ``interpreter`` ("python3": this one, which has qi; "python2.7"), or skip."""
    import pytest

    if interpreter == "python3":
        require_qi()
        return sys.executable
    python = python27()
    if python is None:
        pytest.skip("no Python 2.7 interpreter (pyenv prefix 2.7.18 / python2.7)")
    return python


class RobotSide:
    """``python -m bridge_naoqi.robot --listen 127.0.0.1:0`` from the checkout, as on the robot."""

    def __init__(self, python: str, url: str, *settings: str) -> None:
        argv = [python, "-B", "-m", "bridge_naoqi.robot", "--url", url, "--listen", "127.0.0.1:0"]
        for setting in settings:
            argv += ["--set", setting]
        self.process = Process(argv, ready='"type":"listening"', timeout=30, cwd=REPO)
        ready = self.process.wait_line(lambda line: '"type":"listening"' in line, 1)
        self.port = int(json.loads(ready)["port"])
        self.pid = self.process.proc.pid

    def status(self) -> dict[str, int]:
        return proc_status(self.pid)

    def log(self) -> list[str]:
        return list(self.process.lines)

    def stop(self) -> None:
        self.process.stop()


class LinePeer:
    """One TCP connection to the robot side: lines in, lines out, nothing checked."""

    def __init__(self, port: int, timeout: float = 5.0) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout)
        self.sock.settimeout(timeout)
        self._buf = b""
        self.closed = False

    def send(self, message: dict[str, Any] | bytes) -> None:
        data = message if isinstance(message, bytes) else json.dumps(message).encode()
        self.sock.sendall(data + b"\n")

    def line(self, timeout: float | None = None) -> dict[str, Any] | None:
        """The next line as a dict; None once the robot side closed the connection."""
        if timeout is not None:
            self.sock.settimeout(timeout)
        while b"\n" not in self._buf:
            try:
                data = self.sock.recv(1 << 16)
            except ConnectionResetError:
                data = b""
            if not data:
                self.closed = True
                return None
            self._buf += data
        line, self._buf = self._buf.split(b"\n", 1)
        return dict(json.loads(line))

    def until(self, kind: str, timeout: float = 5.0) -> dict[str, Any] | None:
        """The next line of ``type`` ``kind`` (skipping others), None if the connection ends first."""
        deadline = time.monotonic() + timeout
        while True:
            message = self.line(max(0.01, deadline - time.monotonic()))
            if message is None or message.get("type") == kind:
                return message

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass
