"""`pepper-pomdp view` as an operator runs it: a process of its own beside a running service."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from tests.support.processes import Process
from tests.support.zenoh_probe import free_port

pytest.importorskip("aiohttp", reason="the view needs aiohttp (the view extra)")


def fleet(url: str) -> dict[str, Any]:
    with urllib.request.urlopen(url + "api/fleet", timeout=5) as response:
        return json.loads(response.read())


def test_view_shows_what_the_service_does_and_stops_on_sigterm(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = Process([sys.executable, "-m", "pepper_pomdp", "serve", "--listen", endpoint], ready="service ready")
    view = None
    try:
        port = free_port()
        view = Process(
            [sys.executable, "-m", "pepper_pomdp", "view", "--view-listen", f"127.0.0.1:{port}", "--connect", endpoint],
            ready="view on",
            stream="stdout",
        )
        url = f"http://127.0.0.1:{port}/"
        assert any(f"view on {url}" in line for line in view.lines)
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "pepper_pomdp",
                "inject",
                "r7",
                "distance",
                '{"band": "far"}',
                "--connect",
                endpoint,
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert done.returncode == 0, done.stderr
        deadline = time.monotonic() + 10
        while True:
            robots = {r["robot"]: r for r in fleet(url)["robots"]}
            if robots.get("r7", {}).get("turn") == 1:
                break
            assert time.monotonic() < deadline, robots
            time.sleep(0.1)
        assert robots["r7"]["action"] == "Call" and robots["r7"]["service"] is True
        view.proc.terminate()
        assert view.proc.wait(10) == 0
    finally:
        if view is not None:
            view.stop()
        service.stop()


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--view-listen", "somewhere"], "--view-listen 'somewhere': expected HOST:PORT"),
        (["--view-history", "0"], "--view-history 0: must be at least 1"),
        (["--view-max-robots", "0"], "--view-max-robots 0: must be at least 1"),
        (["--view-max-memory", "0"], "--view-max-memory 0: must be at least 1"),
        (["--view-max-payload", "10"], "--view-max-payload 10: must be at least 1024"),
        (["--view-credentials", "/nonexistent/users"], "/nonexistent/users: cannot read the credentials"),
        (["--view-certificate", "cert.pem"], "--view-certificate and --view-private-key go together"),
        (
            ["--view-certificate", "/nonexistent/c.pem", "--view-private-key", "/nonexistent/k.pem"],
            "/nonexistent/c.pem: no such file",
        ),
    ],
)
def test_view_flags_are_checked_with_one_line_errors(flags: list[str], message: str) -> None:
    for command in (["view", *flags], ["serve", "--view-listen", "127.0.0.1:0", *flags]):
        if command[0] == "serve" and flags[0] == "--view-listen":
            command = ["serve", *flags]
        done = subprocess.run(
            [sys.executable, "-m", "pepper_pomdp", *command], capture_output=True, text=True, timeout=30
        )
        assert done.returncode == 1, done
        [line] = done.stderr.strip().splitlines()
        assert line.startswith(f"pepper-pomdp {command[0]}: error: {message}"), done.stderr


def test_a_port_in_use_is_a_one_line_error() -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "pepper_pomdp",
                "view",
                "--view-listen",
                f"127.0.0.1:{port}",
                "--connect",
                f"tcp/127.0.0.1:{free_port()}",
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
    assert done.returncode == 1
    assert f"pepper-pomdp view: error: the view cannot listen on 127.0.0.1:{port}" in done.stderr
    assert "Traceback" not in done.stderr


def view_turn(url: str, robot: str, *, at_least: int, timeout: float = 3.0) -> int:
    """The robot's last turn in the view, once it has reached ``at_least`` (or the timeout)."""
    deadline = time.monotonic() + timeout
    while True:
        robots = {r["robot"]: r for r in fleet(url)["robots"]}
        turn = robots.get(robot, {}).get("turn") or 0
        if turn >= at_least or time.monotonic() > deadline:
            return int(turn)
        time.sleep(0.02)


@pytest.mark.timeout(150)
def test_the_demo_serves_the_view_while_the_scenario_plays() -> None:
    demo = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pepper_pomdp",
            "demo",
            "--time-scale",
            "0.5",
            "--zenoh-port",
            str(free_port()),
            "--view",
            "127.0.0.1:0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert demo.stdout is not None
        url = None
        turns_seen: list[int] = []
        for line in demo.stdout:
            if line.startswith("  live view: "):
                url = line.split()[2]
            if url and line.startswith("turn "):  # the demo printed a turn: the view has it too, soon
                turn = int(line.split()[1])
                turns_seen.append(view_turn(url, "pepper", at_least=turn))
            if line.startswith("Pepper did:"):
                break
        assert url is not None, "the demo did not print the view's address"
        assert turns_seen == [1, 2, 3, 4, 5, 6]
        assert demo.wait(30) == 0
    finally:
        if demo.poll() is None:
            demo.kill()
        demo.communicate(timeout=10)


@pytest.mark.parametrize(
    "missing, command, message",
    [
        ("aiohttp", ["view"], "the view needs aiohttp: pip install 'pepper-pomdp[view]'"),
        (
            "aiohttp",
            ["serve", "--view-listen", "127.0.0.1:0"],
            "the view needs aiohttp: pip install 'pepper-pomdp[view]'",
        ),
        (
            "matplotlib",
            ["simulate", "distance=far", "--plot", "out.svg"],
            "plots need matplotlib: pip install 'pepper-pomdp[plot]'",
        ),
    ],
)
def test_a_missing_extra_is_named_with_what_to_install(
    missing: str, command: list[str], message: str, tmp_path: Path
) -> None:
    hide = (
        f"import sys; sys.modules[{missing!r}] = None; from pepper_pomdp.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    done = subprocess.run(
        [sys.executable, "-c", hide, *command], capture_output=True, text=True, timeout=30, cwd=tmp_path
    )
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1] == f"pepper-pomdp {command[0]}: error: {message}"
