"""Every program that cannot open its zenoh session says so in one line, naming the endpoint and the cause.

Real processes of every command (``serve``, ``inject``, ``watch``,
``pepper-bridge``) against real failures on loopback: no router at the
address, the listen port already taken, credentials the router refuses (a
router-acl.json5 router in a child process), and zenoh settings zenoh
refuses. Each must exit 1 with one ``error:`` line on stderr and no
traceback.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.zenoh_router_proc import DEPLOY_ZENOH, ZenohProcess, free_port, json5_str

pytest.importorskip("zenoh")

pytestmark = pytest.mark.timeout(120)

COMMANDS = {
    "serve": [sys.executable, "-m", "pepper_pomdp", "serve"],
    "inject": [sys.executable, "-m", "pepper_pomdp", "inject", "r1", "touch", '{"part": "head"}'],
    "watch": [sys.executable, "-m", "pepper_pomdp", "watch", "r1"],
    "pepper-bridge": [sys.executable, "-m", "pepper_pomdp.bridge_naoqi"],
}


def _fails_in_one_line(argv: list[str]) -> str:
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if ": error: " in line]
    assert len(errors) == 1, proc.stderr
    return errors[0]


@pytest.fixture(scope="module")
def acl_router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    dictionary = tmp_path_factory.mktemp("acl") / "credentials.txt"
    shutil.copyfile(DEPLOY_ZENOH / "credentials.txt.example", dictionary)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with ZenohProcess(
        "router-acl.json5",
        {"listen/endpoints": f'["{endpoint}"]', "transport/auth/usrpwd/dictionary_file": json5_str(str(dictionary))},
    ):
        yield endpoint


@pytest.mark.parametrize("command", list(COMMANDS))
def test_no_router_there(command: str) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    line = _fails_in_one_line([*COMMANDS[command], "--mode", "client", "--connect", endpoint])
    assert f"cannot open the zenoh session (client) to {endpoint}: nothing listens there" in line
    assert ".rs:" not in line  # no location in zenoh's Rust source


@pytest.mark.parametrize("command", list(COMMANDS))
def test_credentials_refused(command: str, acl_router: str) -> None:
    line = _fails_in_one_line(
        [
            *COMMANDS[command],
            "--zenoh-config",
            str(DEPLOY_ZENOH / "service-client-acl.json5"),
            "--connect",
            acl_router,
            "--cfg",
            'transport/auth/usrpwd/password:"wrong"',
        ]
    )
    assert f"to {acl_router}: something listens there but refused the zenoh session" in line
    assert "password" in line


@pytest.mark.parametrize("command", ["serve", "pepper-bridge"])
def test_listen_port_taken(command: str) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        line = _fails_in_one_line([*COMMANDS[command], "--listen", endpoint])
    assert f"cannot listen on {endpoint}: Address already in use" in line


@pytest.mark.parametrize("command", list(COMMANDS))
def test_zenoh_settings_zenoh_refuses(command: str, tmp_path: Path) -> None:
    line = _fails_in_one_line([*COMMANDS[command], "--cfg", "transport/link/tx/lease:soon"])
    assert "--cfg transport/link/tx/lease:soon" in line
    missing = tmp_path / "nowhere.json5"
    line = _fails_in_one_line([*COMMANDS[command], "--zenoh-config", str(missing)])
    assert str(missing) in line and "zenoh configuration" in line


# --- the command line's own arguments -------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["watch", "r1/"], "ROBOT argument: 'r1/' is not a robot id"),
        (["inject", "r*", "touch", '{"part": "head"}'], "ROBOT argument: 'r*' is not a robot id"),
        (["inject", "a/b", "touch", '{"part": "head"}'], "ROBOT argument: 'a/b' is not a robot id"),
    ],
)
def test_a_robot_argument_that_is_not_a_robot_id(argv: list[str], message: str) -> None:
    assert message in _fails_in_one_line([sys.executable, "-m", "pepper_pomdp", *argv])


@pytest.mark.parametrize("robot", ["r*", "pepper/2", "$*"])
def test_the_bridge_refuses_a_robot_flag_that_is_not_a_robot_id(robot: str, tmp_path: Path) -> None:
    line = _fails_in_one_line([*COMMANDS["pepper-bridge"], "--robot", robot])
    assert f"--robot: {robot!r} is not a robot id" in line
    config = tmp_path / "bridge.toml"
    config.write_text(f"robot = {robot!r}\n".replace("'", '"'))
    line = _fails_in_one_line([*COMMANDS["pepper-bridge"], "--config", str(config)])
    assert f"{config}: robot: {robot!r} is not a robot id" in line


def test_log_flags_are_accepted_after_the_subcommand() -> None:
    """`serve --log-format json` (the global flag after the subcommand) is taken, and wins."""
    import json

    with socket.socket() as taken:  # serve logs while it loads the model, then cannot listen
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "pepper_pomdp",
                "--log-format",
                "console",
                "serve",
                "--log-format",
                "json",
                "--listen",
                endpoint,
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 1 and "usage:" not in proc.stderr, proc.stderr
    logs = [line for line in proc.stderr.splitlines() if ": error: " not in line]
    assert logs and all(json.loads(line)["event"] for line in logs), logs


# --- configuration files that are not files, or not sane ----------------------------------------


def _bad_config(kind: str, tmp_path: Path) -> tuple[str, str]:
    """A path of the given kind, and what the one-line error must say of it."""
    import os

    if kind == "fifo":  # would block a plain open() for ever
        path = tmp_path / "service.toml"
        os.mkfifo(path)
        return str(path), "it is a FIFO (named pipe), not a file"
    if kind == "device":  # never ends
        if not Path("/dev/zero").exists():
            pytest.skip("no /dev/zero here")
        return "/dev/zero", "it is a device, not a file"
    if kind == "directory":
        return str(tmp_path), "it is a directory"
    if kind == "deep":
        path = tmp_path / "deep.toml"
        path.write_text("robots = " + "[" * 10_000 + "]" * 10_000 + "\n")
        return str(path), "nested too deeply"
    path = tmp_path / "gret.toml"  # a misspelt action
    path.write_text('[actions.Gret]\nsay = "Hello."\n')
    return str(path), "actions.Gret: the model has no action 'Gret' (actions: Call, Cheer, End, Enjoy, Get down, Greet"


@pytest.mark.parametrize(
    ("command", "kind"),
    [(command, kind) for command in ("serve", "pepper-bridge") for kind in ("fifo", "device", "directory", "deep")]
    + [("serve", "action")],
)
def test_a_configuration_that_is_not_sane_is_one_line(command: str, kind: str, tmp_path: Path) -> None:
    path, message = _bad_config(kind, tmp_path)
    line = _fails_in_one_line([*COMMANDS[command], "--config", path])
    assert f"error: {path}: " in line and message in line, line
