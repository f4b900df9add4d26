"""deploy/config/*.toml load with the programs' own loaders, and the programs keep the units' promise.

The systemd units are ``Type=notify`` with ``WatchdogSec=``: systemd kills a
program that does not say READY=1 in time or stops pinging. Here the real
``pepper-pomdp serve`` and ``pepper-bridge`` run with the shipped configs
(deploy/config/*.toml naming deploy/zenoh/peer-loopback*.json5, ports moved
to a free one) against a fake NOTIFY_SOCKET, and must send READY=1, ping at
half the watchdog interval, keep the container heartbeat file fresh, and say
STOPPING=1 and exit 0 on SIGTERM.
"""

from __future__ import annotations

import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.zenoh_router_proc import free_port

REPO = Path(__file__).resolve().parents[3]
CONFIG = REPO / "deploy" / "config"
ZENOH_DIR = REPO / "deploy" / "zenoh"
ETC_ZENOH = "/etc/pepper-pomdp/zenoh/"


def test_service_toml_loads() -> None:
    from pepper_pomdp.config import load_config

    config = load_config(CONFIG / "service.toml")
    assert config.robots == ["*"]
    assert config.zenoh.config == ETC_ZENOH + "peer-loopback.json5"


def test_bridge_toml_loads() -> None:
    from pepper_pomdp.bridge_naoqi.config import load_bridge_config

    config = load_bridge_config(CONFIG / "bridge.toml").check()
    assert config.zenoh.config == ETC_ZENOH + "peer-loopback-bridge.json5"


@pytest.mark.parametrize("name", ["service.toml", "bridge.toml"])
def test_named_zenoh_files_are_shipped(name: str) -> None:
    named = re.findall(re.escape(ETC_ZENOH) + r"([\w.-]+\.json5)", (CONFIG / name).read_text())
    assert len(named) >= 4
    for file in named:
        assert (ZENOH_DIR / file).is_file(), file


class FakeSystemd:
    """A unix datagram socket in tmp_path, like the NOTIFY_SOCKET systemd gives a Type=notify unit."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []

    def collect(self, until: float, stop_when: str | None = None) -> None:
        while time.monotonic() < until:
            try:
                data = self.sock.recv(4096).decode()
            except TimeoutError:
                continue
            self.messages.append((time.monotonic(), data))
            if stop_when is not None and stop_when in data.splitlines():
                return

    def states(self) -> list[str]:
        return [line for _, data in self.messages for line in data.splitlines()]

    def close(self) -> None:
        self.sock.close()


def _collect_both(a: FakeSystemd, b: FakeSystemd, until: float) -> None:
    """Receive on both sockets as datagrams arrive, so that each is stamped when it was sent."""
    while (left := until - time.monotonic()) > 0:
        ready, _, _ = select.select([a.sock, b.sock], [], [], left)
        for sd in (a, b):
            if sd.sock in ready:
                sd.messages.append((time.monotonic(), sd.sock.recv(4096).decode()))


def _rewrite(toml: Path, tmp_path: Path) -> Path:
    """The shipped TOML with /etc/pepper-pomdp/zenoh/ pointing at deploy/zenoh/ in this checkout."""
    out = tmp_path / toml.name
    out.write_text(toml.read_text().replace(ETC_ZENOH, f"{ZENOH_DIR}/"))
    return out


def _start(
    argv: list[str], tmp_path: Path, name: str, notify: Path, watchdog_usec: int
) -> tuple[subprocess.Popen[bytes], Path]:
    heartbeat = tmp_path / f"{name}.heartbeat"
    env = {
        **os.environ,
        "NOTIFY_SOCKET": str(notify),
        "WATCHDOG_USEC": str(watchdog_usec),
        "PEPPER_HEARTBEAT_FILE": str(heartbeat),
        "QI_LOG_LEVEL": "error",
    }
    env.pop("WATCHDOG_PID", None)
    log = (tmp_path / f"{name}.log").open("wb")
    try:
        proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
    finally:
        log.close()
    return proc, heartbeat


def _stop(proc: subprocess.Popen[bytes]) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
            return -9
    return proc.returncode


@pytest.mark.timeout(90)
def test_programs_notify_ready_ping_the_watchdog_and_stop_cleanly(tmp_path: Path) -> None:
    pytest.importorskip("qi", reason="the bridge needs the [robot] extra (qi)")
    port = free_port()
    robot_port = free_port()  # nothing listens there: the bridge starts with its robot away
    watchdog_usec = 1_000_000  # 1 s: pings every 0.5 s
    service_sd = FakeSystemd(tmp_path / "service.sock")
    bridge_sd = FakeSystemd(tmp_path / "bridge.sock")
    service = bridge = None
    try:
        service, service_beat = _start(
            [
                sys.executable,
                "-m",
                "pepper_pomdp",
                "serve",
                "--config",
                str(_rewrite(CONFIG / "service.toml", tmp_path)),
                "--listen",
                f"tcp/127.0.0.1:{port}",
            ],
            tmp_path,
            "service",
            service_sd.path,
            watchdog_usec,
        )
        service_sd.collect(time.monotonic() + 45, stop_when="READY=1")
        assert "READY=1" in service_sd.states(), (tmp_path / "service.log").read_text()[-3000:]

        bridge, bridge_beat = _start(
            [
                sys.executable,
                "-m",
                "pepper_pomdp.bridge_naoqi",
                "--config",
                str(_rewrite(CONFIG / "bridge.toml", tmp_path)),
                "--robot-url",
                f"tcp://127.0.0.1:{robot_port}",
                "--robot",
                "r1",
                "--connect",
                f"tcp/127.0.0.1:{port}",
            ],
            tmp_path,
            "bridge",
            bridge_sd.path,
            watchdog_usec,
        )
        bridge_sd.collect(time.monotonic() + 30, stop_when="READY=1")
        assert "READY=1" in bridge_sd.states(), (tmp_path / "bridge.log").read_text()[-3000:]

        # Watch both for two seconds: pings every half interval, heartbeat files fresh.
        window_start = time.monotonic()
        _collect_both(service_sd, bridge_sd, window_start + 2.0)
        for name, sd, beat in (("service", service_sd, service_beat), ("bridge", bridge_sd, bridge_beat)):
            pings = [t for t, data in sd.messages if "WATCHDOG=1" in data.splitlines() and t >= window_start]
            assert len(pings) >= 3, f"{name}: {len(pings)} watchdog pings in 2 s"
            gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
            assert max(gaps) < 0.9, f"{name}: watchdog gaps {gaps}"
            assert beat.exists() and time.time() - beat.stat().st_mtime < 2.0, name
    finally:
        codes = {}
        for name, proc, sd in (("bridge", bridge, bridge_sd), ("service", service, service_sd)):
            if proc is not None:
                codes[name] = _stop(proc)
                sd.collect(time.monotonic() + 0.3)
        service_sd.close()
        bridge_sd.close()
    assert codes == {"bridge": 0, "service": 0}, codes
    assert "STOPPING=1" in service_sd.states()
    assert "STOPPING=1" in bridge_sd.states()
