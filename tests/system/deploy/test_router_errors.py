"""``pepper-pomdp router`` at its edges: one-line errors, --version, readiness for systemd, clean stops."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.zenoh_router_proc import free_port

pytest.importorskip("zenoh")

pytestmark = pytest.mark.timeout(60)

ROUTER = [sys.executable, "-m", "pepper_pomdp", "router"]


def _fails(*args: str) -> str:
    result = subprocess.run([*ROUTER, *args], capture_output=True, text=True, timeout=30)
    assert result.returncode == 1, result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("pepper-pomdp router: error: ")
    return line


def test_a_missing_credentials_file_is_one_line() -> None:
    assert "the user name and password dictionary /etc/pepper-pomdp/zenoh/credentials.txt does not exist" in _fails(
        "--config", "acl", "--listen", f"tcp/127.0.0.1:{free_port()}"
    )


def test_a_missing_certificate_is_one_line(tmp_path: Path) -> None:
    line = _fails(
        "--config",
        "mtls",
        "--listen",
        f"tls/127.0.0.1:{free_port()}",
        "--cfg",
        f'transport/link/tls/root_ca_certificate:"{tmp_path}/ca.pem"',
    )
    assert f"the TLS root CA certificate {tmp_path}/ca.pem does not exist" in line


def test_a_bad_file_and_an_unknown_name_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    assert "not a usable zenoh configuration" in _fails("--config", str(bad))
    assert "nor a shipped router configuration (those are: plain, acl, mtls, fleet-a, fleet-b)" in _fails(
        "--config", "nope"
    )
    assert "not a router's" in _fails("--config", str(Path(__file__).parents[3] / "deploy/zenoh/service-client.json5"))


def test_a_port_taken_is_one_line() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert f"cannot listen on tcp/127.0.0.1:{port}: Address already in use" in _fails(
            "--listen", f"tcp/127.0.0.1:{port}"
        )


def test_version_and_list() -> None:
    version = subprocess.run([*ROUTER, "--version"], capture_output=True, text=True, timeout=30)
    assert version.returncode == 0 and version.stdout.startswith("pepper-pomdp router ")
    assert "eclipse-zenoh" in version.stdout
    listed = subprocess.run([*ROUTER, "--list"], capture_output=True, text=True, timeout=30)
    assert [line.split()[0] for line in listed.stdout.splitlines()] == ["plain", "acl", "mtls", "fleet-a", "fleet-b"]
    assert all(Path(line.split()[1]).is_file() for line in listed.stdout.splitlines())


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ready_for_systemd_then_stops_cleanly(tmp_path: Path, signum: int) -> None:
    notify = tmp_path / "notify"
    port = free_port()
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(notify))
        sock.settimeout(20)
        router = subprocess.Popen(
            [*ROUTER, "--listen", f"tcp/127.0.0.1:{port}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "NOTIFY_SOCKET": str(notify)},
        )
        try:
            ready = sock.recv(4096).decode()
            assert "READY=1" in ready and f"STATUS=listening on tcp/127.0.0.1:{port}" in ready
            router.send_signal(signum)
            out, err = router.communicate(timeout=15)
        finally:
            if router.poll() is None:
                router.kill()
                router.wait()
        assert router.returncode == 0, err
        assert "STOPPING=1" in sock.recv(4096).decode()
    assert f"listening on tcp/127.0.0.1:{port}" in out
    assert "router stopped" in err
