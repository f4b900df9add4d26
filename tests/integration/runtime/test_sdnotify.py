"""pepper_pomdp.runtime.sdnotify against a real unix datagram socket standing in for systemd."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import anyio
import pytest

from pepper_pomdp.runtime import sdnotify


class FakeSystemd:
    """A bound unix datagram socket, like the one systemd passes in ``$NOTIFY_SOCKET``."""

    def __init__(self, sock: socket.socket, env_value: str) -> None:
        self.sock = sock
        self.env_value = env_value

    def received(self) -> list[str]:
        """Every datagram sent so far, in order (without waiting)."""
        out: list[str] = []
        while True:
            try:
                out.append(self.sock.recv(4096).decode())
            except BlockingIOError:
                return out


def _bind(address: str | bytes, env_value: str) -> Iterator[FakeSystemd]:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        sock.bind(address)
        sock.setblocking(False)
        yield FakeSystemd(sock, env_value)
    finally:
        sock.close()


@pytest.fixture
def path_socket(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeSystemd]:
    path = tmp_path / "notify.sock"
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    yield from _bind(str(path), str(path))


@pytest.fixture
def abstract_socket(monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeSystemd]:
    name = f"pepper-pomdp-test-{uuid.uuid4().hex}"
    monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
    yield from _bind(b"\0" + name.encode(), "@" + name)


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "PEPPER_HEARTBEAT_FILE"):
        monkeypatch.delenv(name, raising=False)


@pytest.mark.parametrize(
    ("call", "expected"),
    [
        (sdnotify.ready, "READY=1"),
        (sdnotify.stopping, "STOPPING=1"),
        (sdnotify.reloading, "RELOADING=1"),
        (sdnotify.watchdog_ping, "WATCHDOG=1"),
        (lambda: sdnotify.status("serving r1, r2"), "STATUS=serving r1, r2"),
        (lambda: sdnotify.ready("up"), "READY=1\nSTATUS=up"),
        (lambda: sdnotify.notify("READY=1\nMAINPID=42"), "READY=1\nMAINPID=42"),
    ],
    ids=["ready", "stopping", "reloading", "watchdog", "status", "ready-with-status", "raw"],
)
def test_sends_state_to_path_socket(path_socket: FakeSystemd, call, expected: str) -> None:
    assert call() is True
    assert path_socket.received() == [expected]


def test_abstract_namespace_socket(abstract_socket: FakeSystemd) -> None:
    assert os.environ["NOTIFY_SOCKET"].startswith("@")
    assert sdnotify.ready() is True
    assert sdnotify.status("ok") is True
    assert abstract_socket.received() == ["READY=1", "STATUS=ok"]


def test_status_stays_on_one_line(path_socket: FakeSystemd) -> None:
    assert sdnotify.status("first\nREADY=1")
    assert path_socket.received() == ["STATUS=first READY=1"]


def test_no_socket_is_a_noop_returning_false() -> None:
    assert "NOTIFY_SOCKET" not in os.environ
    assert sdnotify.ready() is False
    assert sdnotify.stopping() is False
    assert sdnotify.status("x") is False
    assert sdnotify.watchdog_ping() is False


@pytest.mark.parametrize("value", ["", "relative/path", "vsock:2:1234"])
def test_unusable_socket_values_return_false(monkeypatch: pytest.MonkeyPatch, value: str) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", value)
    assert sdnotify.ready() is False


def test_missing_socket_file_returns_false(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "gone.sock"))
    assert sdnotify.ready() is False


def test_unset_environment(path_socket: FakeSystemd) -> None:
    assert sdnotify.notify("READY=1", unset_environment=True) is True
    assert "NOTIFY_SOCKET" not in os.environ
    assert sdnotify.watchdog_ping() is False
    assert path_socket.received() == ["READY=1"]


@pytest.mark.parametrize(
    ("usec", "pid", "expected"),
    [
        (None, None, None),
        ("10000000", None, 10.0),
        ("500000", None, 0.5),
        ("10000000", "self", 10.0),
        ("10000000", "other", None),
        ("10000000", "not-a-pid", None),
        ("0", None, None),
        ("-5", None, None),
        ("ten", None, None),
    ],
    ids=["unset", "10s", "half-second", "pid-is-us", "pid-is-other", "pid-garbage", "zero", "negative", "garbage"],
)
def test_watchdog_interval(monkeypatch: pytest.MonkeyPatch, usec, pid, expected) -> None:
    if usec is not None:
        monkeypatch.setenv("WATCHDOG_USEC", usec)
    if pid == "self":
        monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    elif pid == "other":
        monkeypatch.setenv("WATCHDOG_PID", str(os.getpid() + 1))
    elif pid is not None:
        monkeypatch.setenv("WATCHDOG_PID", pid)
    assert sdnotify.watchdog_interval() == expected


def test_watchdog_loop_pings_at_half_the_interval(path_socket: FakeSystemd, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "4000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    sleeps: list[float] = []

    class Enough(Exception):
        """Ends the endless loop after three rounds."""

    async def fake_sleep(seconds: float) -> None:
        sleeps.append(seconds)
        if len(sleeps) == 3:
            raise Enough

    async def main() -> None:
        with pytest.raises(Enough):
            await sdnotify.watchdog_loop(sleep=fake_sleep)

    anyio.run(main)
    assert sleeps == [2.0, 2.0, 2.0]
    assert path_socket.received() == ["WATCHDOG=1"] * 3


def test_watchdog_loop_real_sleep(path_socket: FakeSystemd, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "100000")  # 0.1 s: a ping every 50 ms

    async def main() -> None:
        with anyio.move_on_after(0.32):
            await sdnotify.watchdog_loop()

    anyio.run(main)
    pings = path_socket.received()
    assert set(pings) == {"WATCHDOG=1"}
    assert 4 <= len(pings) <= 8


def test_watchdog_loop_returns_without_watchdog(path_socket: FakeSystemd) -> None:
    async def main() -> None:
        with anyio.fail_after(1):
            await sdnotify.watchdog_loop()

    anyio.run(main)
    assert path_socket.received() == []


def test_watchdog_loop_returns_without_socket(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "1000000")

    async def main() -> None:
        with anyio.fail_after(1):
            await sdnotify.watchdog_loop()

    anyio.run(main)


def test_watchdog_loop_for_another_pid_returns(path_socket: FakeSystemd, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "1000000")
    monkeypatch.setenv("WATCHDOG_PID", "1")

    async def main() -> None:
        with anyio.fail_after(1):
            await sdnotify.watchdog_loop()

    anyio.run(main)
    assert path_socket.received() == []


class _Rounds:
    """A fake sleep that records its periods and stops the loop after ``n`` rounds."""

    class Enough(Exception):
        """Raised by the fake sleep to end the endless loop."""

    def __init__(self, n: int, each=None) -> None:
        self.n = n
        self.each = each
        self.periods: list[float] = []

    async def __call__(self, seconds: float) -> None:
        self.periods.append(seconds)
        if self.each is not None:
            self.each()
        if len(self.periods) == self.n:
            raise self.Enough

    def run(self) -> None:
        async def main() -> None:
            with pytest.raises(self.Enough):
                await sdnotify.watchdog_loop(sleep=self)

        anyio.run(main)


def test_heartbeat_file_without_systemd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    beat = tmp_path / "heartbeat"
    monkeypatch.setenv("PEPPER_HEARTBEAT_FILE", str(beat))
    mtimes: list[float] = []

    def age_and_record() -> None:
        mtimes.append(beat.stat().st_mtime)
        os.utime(beat, (0, 0))  # make it look old: the next round must refresh it

    rounds = _Rounds(3, each=age_and_record)
    rounds.run()
    assert rounds.periods == [sdnotify.HEARTBEAT_PERIOD] * 3
    assert all(m > 0 for m in mtimes)
    assert sdnotify.heartbeat_file() == beat


def test_heartbeat_and_watchdog_use_the_shorter_period(
    path_socket: FakeSystemd, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "30000000")  # 30 s: pings every 15 s, heartbeat every 5 s
    monkeypatch.setenv("PEPPER_HEARTBEAT_FILE", str(tmp_path / "beat"))
    rounds = _Rounds(2)
    rounds.run()
    assert rounds.periods == [sdnotify.HEARTBEAT_PERIOD] * 2
    assert path_socket.received() == ["WATCHDOG=1"] * 2
    assert (tmp_path / "beat").exists()

    monkeypatch.setenv("WATCHDOG_USEC", "4000000")  # 4 s: pings every 2 s, shorter than 5 s
    rounds = _Rounds(2)
    rounds.run()
    assert rounds.periods == [2.0, 2.0]


def test_unwritable_heartbeat_does_not_stop_the_loop(
    path_socket: FakeSystemd, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("PEPPER_HEARTBEAT_FILE", str(tmp_path / "missing-dir" / "beat"))
    assert sdnotify.touch_heartbeat(tmp_path / "missing-dir" / "beat") is False
    rounds = _Rounds(3)
    rounds.run()
    assert path_socket.received() == ["WATCHDOG=1"] * 3
