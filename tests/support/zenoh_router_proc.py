"""Zenoh helpers for the deploy tests, and a runner for one zenoh session in its own process.

As a script::

    python tests/zenoh_router_proc.py CONFIG.json5 [KEY=JSON5 ...] [--token KEYEXPR ...]

loads CONFIG (one of the shipped files in ``deploy/zenoh/``), applies each
``KEY=JSON5`` override with ``Config.insert_json5`` (endpoints on loopback,
test ports, test credentials), opens the session (usually a router;
``--token`` also declares liveliness tokens, for a client that a test then
freezes), prints ``READY <zid>`` on stdout and waits until its standard input
is closed or it gets SIGTERM/SIGINT, when it closes the session and exits 0.
If the session cannot be opened it prints ``FAILED <reason>`` and exits 1.

Routers run in their own processes, not in the test process, because a
tokio runtime must never be forked and because a test needs to kill or
freeze one. The tests start them with ``subprocess`` (fork and exec at once),
before they open sessions of their own.

As a module, for the tests: :class:`ZenohProcess` (start one of these
processes and wait for it), :func:`deploy_config` (a shipped config with
overrides, for in-process sessions), :func:`free_port`, and :class:`Inbox`
(a thread-safe sample collector with waits).
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
DEPLOY_ZENOH = REPO / "deploy" / "zenoh"
READY_TIMEOUT = 15.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def json5_str(value: str) -> str:
    """``value`` as a JSON5 string literal, for ``insert_json5``."""
    import json

    return json.dumps(value)


def deploy_config(name: str, overrides: Mapping[str, str] | None = None) -> Any:
    """``deploy/zenoh/<name>`` as a ``zenoh.Config``, with ``insert_json5`` overrides applied."""
    import zenoh

    config = zenoh.Config.from_file(str(DEPLOY_ZENOH / name))
    for key, value in (overrides or {}).items():
        config.insert_json5(key, value)
    return config


class ZenohProcess:
    """One zenoh session (router or client) from a shipped config, in a child process."""

    def __init__(
        self,
        config_name: str,
        overrides: Mapping[str, str] | None = None,
        tokens: tuple[str, ...] = (),
    ) -> None:
        argv = [sys.executable, __file__, str(DEPLOY_ZENOH / config_name)]
        argv += [f"{key}={value}" for key, value in (overrides or {}).items()]
        for token in tokens:
            argv += ["--token", token]
        self.name = config_name
        # zenoh's log (set RUST_LOG to see it) goes to a file, not a pipe nobody drains.
        self._stderr = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
        )
        self.zid = self._wait_ready()

    def _wait_ready(self) -> str:
        assert self.proc.stdout is not None
        deadline = time.monotonic() + READY_TIMEOUT
        line = ""
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.proc.stdout], [], [], 0.1)
            if ready:
                line = self.proc.stdout.readline().strip()
                break
            if self.proc.poll() is not None:
                break
        if line.startswith("READY "):
            return line.split()[1]
        self.stop()
        message = f"zenoh process for {self.name} did not start: {line or '(no output)'}\n{self.stderr()}"
        self._stderr.close()
        raise RuntimeError(message)

    def stderr(self) -> str:
        """What the process wrote on stderr so far."""
        if self._stderr.closed:
            return ""
        self._stderr.seek(0)
        return self._stderr.read()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stop(self) -> None:
        """Close its session and wait for it; kill it if it does not exit in time."""
        if self.proc.poll() is None:
            try:
                os.kill(self.proc.pid, signal.SIGCONT)  # in case a test froze it
                if self.proc.stdin is not None:
                    self.proc.stdin.close()
                self.proc.wait(timeout=5)
            except (subprocess.TimeoutExpired, OSError):
                self.proc.kill()
                self.proc.wait(timeout=5)
        for stream in (self.proc.stdout, self.proc.stdin):
            if stream is not None and not stream.closed:
                stream.close()

    def __enter__(self) -> ZenohProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self._stderr.close()


@dataclass(frozen=True)
class Received:
    """What a test keeps of a sample: key, payload text, kind and whether it was timestamped."""

    key: str
    payload: str
    kind: str
    timestamped: bool


class Inbox:
    """A callback for ``declare_subscriber`` that keeps what arrives, and waits on it.

    The callback runs on a zenoh thread: it only appends under a lock.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._items: list[Received] = []

    def __call__(self, sample: Any) -> None:
        item = Received(
            key=str(sample.key_expr),
            payload=sample.payload.to_string(),
            kind=str(sample.kind).rsplit(".", 1)[-1],
            timestamped=sample.timestamp is not None,
        )
        with self._cond:
            self._items.append(item)
            self._cond.notify_all()

    @property
    def items(self) -> list[Received]:
        with self._cond:
            return list(self._items)

    def payloads(self) -> list[str]:
        return [item.payload for item in self.items]

    def wait_for(self, predicate: Callable[[list[Received]], bool], timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self._items), timeout)

    def wait_payload(self, payload: str, timeout: float) -> bool:
        return self.wait_for(lambda items: any(i.payload == payload for i in items), timeout)


def deliver(publish: Callable[[str], None], inbox: Inbox, tag: str, timeout: float = 10.0) -> str:
    """Publish ``tag#1``, ``tag#2``, ... every 100 ms until one of them arrives; that payload.

    Routes through routers are set up asynchronously after the subscriber is
    declared: this is how a test knows a path works before it checks what
    else does or does not go through it.
    """
    deadline = time.monotonic() + timeout
    n = 0
    while time.monotonic() < deadline:
        n += 1
        publish(f"{tag}#{n}")
        if inbox.wait_for(lambda items: any(i.payload.startswith(tag + "#") for i in items), 0.1):
            return next(i.payload for i in inbox.items if i.payload.startswith(tag + "#"))
    raise AssertionError(f"nothing tagged {tag!r} arrived within {timeout} s ({n} sent)")


def main(argv: list[str]) -> int:
    import zenoh

    zenoh.try_init_log_from_env()  # silent unless RUST_LOG is set
    if not argv:
        sys.stderr.write("usage: zenoh_router_proc.py CONFIG.json5 [KEY=JSON5 ...] [--token KEYEXPR ...]\n")
        return 2
    tokens: list[str] = []
    overrides: list[tuple[str, str]] = []
    rest = iter(argv[1:])
    for item in rest:
        if item == "--token":
            tokens.append(next(rest))
            continue
        key, sep, value = item.partition("=")
        if not sep:
            sys.stderr.write(f"override {item!r} is not KEY=JSON5\n")
            return 2
        overrides.append((key, value))
    try:
        config = zenoh.Config.from_file(argv[0])
        for key, value in overrides:
            config.insert_json5(key, value)
        session = zenoh.open(config)
    except Exception as exc:  # report any failure to the parent, which shows it
        sys.stdout.write(f"FAILED {type(exc).__name__}: {exc}\n")
        sys.stdout.flush()
        return 1

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    signal.signal(signal.SIGINT, lambda signum, frame: stop.set())

    def _watch_stdin() -> None:
        sys.stdin.read()  # returns at EOF: the parent closed the pipe, or died
        stop.set()

    threading.Thread(target=_watch_stdin, daemon=True).start()
    try:
        declared = [session.liveliness().declare_token(token) for token in tokens]
        sys.stdout.write(f"READY {session.zid()}\n")
        sys.stdout.flush()
        while not stop.wait(0.2):  # bounded: a SIGTERM given to a zenoh thread runs its handler only here
            pass
        for token in declared:
            token.undeclare()
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
