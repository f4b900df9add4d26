"""docs/ros2.md's commands, run as written, against a stand-in for rmw_zenoh's router on tcp/127.0.0.1:7447.

Every ``$ `` line of the page's ``console`` blocks is a command of this
project; ROS 2's own commands (``ros2 run rmw_zenoh_cpp rmw_zenohd``,
``ros2 topic echo``) are in ``text`` blocks, since no ROS 2 is installed
here: a zenoh router session stands for rmw_zenohd, and a ROS 2 node as
rmw_zenoh makes one (``tests.support.ros2_peer``) for the ROS 2 side.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from tests.support.paths import REPO

DOC = REPO / "docs" / "ros2.md"
ROUTER = """
import sys, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"router"')
c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:7447"]')
c.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(c):
    print("READY", flush=True)
    sys.stdin.read()
"""
#: What a long-running command logs once it is up.
READY = {"serve": "service ready", "ros2": "ros2 adapter ready"}


class Started:
    """A child process, once it has printed its ``ready`` line; one that exits first fails at once."""

    def __init__(self, args: list[str], ready: str, *, cwd: Path | None = None, timeout: float = 60.0) -> None:
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=cwd,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + timeout
        with self._cond:
            while not any(ready in line for line in self.lines):
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    self.stop()
                    raise AssertionError(f"no {ready!r} from {args[-1][:80]}:\n" + "\n".join(self.lines[-20:]))
                self._cond.wait(0.2)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        code = self.proc.wait()
        self._reader.join(5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return code


def documented_commands() -> list[str]:
    text = DOC.read_text(encoding="utf-8")
    blocks = re.findall(r"```console\n(.*?)```", text, re.S)
    return [line.strip()[2:] for block in blocks for line in block.splitlines() if line.strip().startswith("$ ")]


def _shell(command: str) -> list[str]:
    bin_dir = str(Path(sys.executable).parent)
    return ["env", f"PATH={bin_dir}:{os.environ.get('PATH', '')}", "bash", "-c", command]


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as zenoh binds: TIME_WAIT is no obstacle
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def test_the_page_shows_only_this_projects_commands_in_console_blocks() -> None:
    commands = documented_commands()
    assert len(commands) >= 6
    assert all(re.match(r"^(\w+=\S+ )*pepper-pomdp (ros2|serve)\b", c) for c in commands), commands


def test_every_command_of_the_page_runs_as_written(tmp_path: Path) -> None:
    if not _port_free(7447):
        pytest.skip("tcp/127.0.0.1:7447 is taken: the page's commands use rmw_zenoh's default port")
    commands = documented_commands()
    short = [c for c in commands if "--print-config" in c or "--types" in c]
    after = [c for c in commands if "--export" in c]  # the recordings the others leave
    for command in short:
        done = subprocess.run(_shell(command), cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, (command, done.stderr)
        if "--types" in command:
            assert "hri_msgs/msg/Expression  hri_msgs::msg::dds_::Expression_  RIHS01_411b88e0" in done.stdout
    assert (tmp_path / "ros2.toml").read_text().startswith("# pepper-pomdp ros2")
    # Every process first (nothing is forked once this process has a zenoh session).
    router = Started([sys.executable, "-c", ROUTER], "READY")
    running: list[Started] = []
    try:
        for command in (c for c in commands if c not in short and c not in after):
            kind = "serve" if " serve " in f" {command} " else "ros2"
            running.append(Started(_shell(command), READY[kind], cwd=tmp_path))
        from pepper_pomdp.ros2.rmw import parse_endpoint_token
        from tests.support.ros2_peer import STORE, RosPeer, header

        peer = RosPeer("tcp/127.0.0.1:7447")
        other_domain = RosPeer("tcp/127.0.0.1:7447", domain=3)
        try:
            peer.subscribe("/pepper/decision", "std_msgs/msg/String")
            peer.wait(lambda: any("/NN/%/%/pepper_pomdp" in k for k in peer.graph))

            # Both adapters of domain 0 (one records) must hear the service's decision: each declares its
            # subscriptions to the service's keys before its last input's token (/hand_touch), in order.
            def hand_touch_readers() -> set[str]:
                tokens = [parse_endpoint_token(k) for k in list(peer.graph)]
                return {t.zid for t in tokens if t and t.domain == 0 and t.kind == "MS" and t.topic == "/hand_touch"}

            peer.wait(lambda: len(hand_touch_readers()) >= 2, timeout=15)
            # `ros2 node list` in domain 3 shows /pepper1/pepper_pomdp, and its topics are under /pepper1.
            other_domain.wait(
                lambda: any(
                    k.startswith("@ros2_lv/3/") and k.endswith("/NN/%/%pepper1/pepper_pomdp")
                    for k in other_domain.graph
                )
            )
            other_domain.wait(
                lambda: any("/MP/%/%pepper1/pepper_pomdp/%pepper1%pepper%decision/" in k for k in other_domain.graph)
            )  # its publishers' tokens come after the node's
            time.sleep(0.5)
            level = STORE.types["hri_msgs/msg/EngagementLevel"](header=header(), level=1)  # far: Call
            peer.publish("/humans/persons/p1/engagement_status", "hri_msgs/msg/EngagementLevel", level)
            # both adapters of domain 0 publish it (the one that records, too, once it has recorded it)
            peer.wait(lambda: len(peer.received["/pepper/decision"]) >= 2, timeout=15)
            assert [m.data for m, *_ in peer.received["/pepper/decision"]] == ["Call", "Call"]
        finally:
            peer.close()
            other_domain.close()
    finally:
        status = [(process, process.stop()) for process in reversed(running)]
        router.stop()
    for process, code in status:
        assert code == 0, "\n".join(process.lines[-20:])
    # The adapter run with --record left a rosbag2 folder with what it said.
    from rosbags.highlevel import AnyReader

    from tests.support.ros2_peer import STORE as store

    with AnyReader([tmp_path / "pepper-bag"], default_typestore=store) as reader:
        messages: list[Any] = [
            reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic == "/pepper/decision"
        ]
    said = [m.data for m in messages]
    assert said == ["Call"]
    # The service's own recording, exported for ROS 2.
    for command in after:
        done = subprocess.run(_shell(command), cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, (command, done.stderr)
        assert "dialogue-bag: " in done.stdout
    with AnyReader([tmp_path / "dialogue-bag"], default_typestore=store) as reader:
        exported: list[Any] = [
            reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic == "/pepper/action"
        ]
    assert [m.action for m in exported] == ["Call"]
