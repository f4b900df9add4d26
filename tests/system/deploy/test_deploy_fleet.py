"""Topology (c) of deploy/README.md with the real dialogue service: a fleet.

Two routers in child processes (router-fleet-a.json5, router-fleet-b.json5,
ports moved to free loopback ports, B connected to A), two
``python -m pepper_pomdp serve`` processes as clients of router B
(service-client.json5, pointed at B), one serving ``["r1", "r2"]`` and one
``["r3"]``, and a bridge-like client session on router A
(bridge-client.json5) that publishes distance observations for all three
robots and watches the commands and the services' liveliness tokens.

The first service is given the zenoh file and router B's endpoint as flags
(``--zenoh-config FILE --connect ENDPOINT``), the second in its TOML
configuration (``[zenoh] config`` and ``connect``): both documented ways.

Every child process is started before this process opens a zenoh session.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import pytest

from tests.support.zenoh_router_proc import (
    DEPLOY_ZENOH,
    REPO,
    Inbox,
    ZenohProcess,
    deploy_config,
    free_port,
)

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.timeout(60)

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
READY_TIMEOUT = 20.0
WAIT = 10.0  # bound on every wait for something that should happen
SETTLE = 0.8  # how long to wait for something that should not happen


def _tcp(port: int) -> str:
    return f'["tcp/127.0.0.1:{port}"]'


class ServiceProcess:
    """``python -m pepper_pomdp --log-format json serve ...``; both pipes drained by threads, stderr kept."""

    def __init__(self, name: str, args: list[str]) -> None:
        self.name = name
        self.argv = [
            sys.executable,
            "-m",
            "pepper_pomdp",
            "--log-format",
            "json",
            "--log-level",
            "debug",
            "serve",
            *args,
        ]
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            self.argv,
            cwd=REPO,
            env=ENV,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self._readers = [
            threading.Thread(target=self._read, args=(pipe, keep), daemon=True)
            for pipe, keep in ((self.proc.stdout, False), (self.proc.stderr, True))
        ]
        for reader in self._readers:
            reader.start()

    def _read(self, pipe: Any, keep: bool) -> None:
        for line in pipe:
            if keep:
                with self._cond:
                    self.lines.append(line.rstrip("\n"))
                    self._cond.notify_all()

    def events(self) -> list[dict[str, Any]]:
        """The JSON log lines so far (anything else on stderr, e.g. zenoh's log with RUST_LOG, is skipped)."""
        with self._cond:
            lines = list(self.lines)
        out = []
        for line in lines:
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if isinstance(record, dict):
                out.append(record)
        return out

    def wait_event(self, event: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not any(f'"{event}"' in line for line in self.lines):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.proc.poll() is not None:
                    tail = "\n".join(self.lines[-20:])
                    raise AssertionError(
                        f"{self.name}: no {event!r} within {timeout} s (exit {self.proc.poll()}); "
                        f"{' '.join(self.argv)}\n{tail}"
                    )
                self._cond.wait(min(remaining, 0.2))

    def robots(self, event: str) -> list[str]:
        return [str(e.get("robot")) for e in self.events() if e.get("event") == event]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        for reader in self._readers:
            reader.join(timeout=5)
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()


@contextmanager
def service(name: str, args: list[str]) -> Iterator[ServiceProcess]:
    proc = ServiceProcess(name, args)
    try:
        proc.wait_event("service ready", READY_TIMEOUT)
        yield proc
    finally:
        proc.stop()


def _wait(predicate: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_c_fleet_of_real_services_shares_the_robots(tmp_path: Path) -> None:
    port_a, port_b = free_port(), free_port()
    endpoint_b = f"tcp/127.0.0.1:{port_b}"
    service_client = DEPLOY_ZENOH / "service-client.json5"

    config_1 = tmp_path / "service-1.toml"
    config_1.write_text('robots = ["r1", "r2"]\n')
    config_2 = tmp_path / "service-2.toml"
    config_2.write_text(
        f'robots = ["r3"]\n[zenoh]\nconfig = {json.dumps(str(service_client))}\nconnect = [{json.dumps(endpoint_b)}]\n'
    )

    with ExitStack() as stack:
        stack.enter_context(ZenohProcess("router-fleet-a.json5", {"listen/endpoints": _tcp(port_a)}))
        stack.enter_context(
            ZenohProcess(
                "router-fleet-b.json5",
                {"listen/endpoints": _tcp(port_b), "connect/endpoints": _tcp(port_a)},
            )
        )
        first = stack.enter_context(
            service(
                "service 1",
                [
                    "--config",
                    str(config_1),
                    "--zenoh-config",
                    str(service_client.relative_to(REPO)),
                    "--connect",
                    endpoint_b,
                ],
            )
        )
        second = stack.enter_context(service("service 2", ["--config", str(config_2)]))

        # From here on this process has a zenoh session: no more children but through subprocess.
        bridge = stack.enter_context(
            zenoh.open(deploy_config("bridge-client.json5", {"connect/endpoints": _tcp(port_a)}))
        )
        commands, beliefs, alive = Inbox(), Inbox(), Inbox()
        bridge.declare_subscriber("pepper/*/cmd/action", commands)
        bridge.declare_subscriber("pepper/*/state/belief", beliefs)
        bridge.liveliness().declare_subscriber("pepper/*/alive/**", alive, history=True)

        robots = ("r1", "r2", "r3")
        tokens = {f"pepper/{r}/alive/service" for r in robots}
        assert alive.wait_for(lambda items: tokens <= {i.key for i in items if i.kind == "PUT"}, WAIT), alive.items
        publishers = {r: bridge.declare_publisher(f"pepper/{r}/obs/distance") for r in robots}
        assert _wait(lambda: all(p.matching_status.matching for p in publishers.values()), WAIT), {
            r: p.matching_status.matching for r, p in publishers.items()
        }

        seq = dict.fromkeys(robots, 0)

        def send(robot: str, band: str) -> None:
            seq[robot] += 1
            publishers[robot].put(json.dumps({"band": band, "seq": seq[robot]}), timestamp=bridge.new_timestamp())

        def actions(robot: str) -> list[str]:
            return [json.loads(i.payload)["action"] for i in commands.items if i.key == f"pepper/{robot}/cmd/action"]

        def step(bands: dict[str, str], want: dict[str, list[str]]) -> None:
            """Send one band per robot; wait until each robot has the commands in ``want``."""
            for robot, band in bands.items():
                send(robot, band)
            ok = commands.wait_for(lambda _: all(len(actions(r)) >= len(w) for r, w in want.items()), WAIT)
            assert ok, {r: actions(r) for r in robots}

        # Phase 1: both services up. far -> Call; far again changes nothing; near -> Speak to.
        step(dict.fromkeys(robots, "far"), dict.fromkeys(robots, ["Call"]))
        for robot in robots:
            send(robot, "far")
        time.sleep(SETTLE)
        assert {r: actions(r) for r in robots} == dict.fromkeys(robots, ["Call"])
        step(dict.fromkeys(robots, "near"), dict.fromkeys(robots, ["Call", "Speak to"]))
        time.sleep(SETTLE)
        assert {r: actions(r) for r in robots} == dict.fromkeys(robots, ["Call", "Speak to"])

        calls = [json.loads(i.payload) for i in commands.items if json.loads(i.payload)["action"] == "Call"]
        assert {c["say"] for c in calls} == {"Come on, here!"}
        ids = [json.loads(i.payload)["id"] for i in commands.items]
        assert len(ids) == len(set(ids)), ids
        # One belief snapshot per turn, on each robot's own key.
        assert beliefs.wait_for(
            lambda items: all(sum(i.key == f"pepper/{r}/state/belief" for i in items) >= 2 for r in robots), WAIT
        ), [i.key for i in beliefs.items]
        assert sorted(i.key for i in beliefs.items) == sorted(f"pepper/{r}/state/belief" for r in robots for _ in "12")

        # Which process did what: its own JSON log lines.
        assert sorted(first.robots("serving robot")) == ["r1", "r2"]
        assert second.robots("serving robot") == ["r3"]
        assert sorted(first.robots("turn")) == ["r1", "r1", "r2", "r2"]
        assert second.robots("turn") == ["r3", "r3"]
        for proc in (first, second):
            assert not [e for e in proc.events() if e.get("level") in ("warning", "error")], proc.lines

        # Phase 2: service 2 dies without a word. Its token goes; its robot gets no more commands.
        os.kill(second.proc.pid, signal.SIGKILL)
        second.proc.wait(timeout=5)
        assert alive.wait_for(
            lambda items: any(i.kind == "DELETE" and i.key == "pepper/r3/alive/service" for i in items), WAIT
        ), alive.items
        step(
            {"r1": "none", "r2": "none", "r3": "far"},
            {"r1": ["Call", "Speak to", "End"], "r2": ["Call", "Speak to", "End"]},
        )
        time.sleep(SETTLE)
        assert {r: actions(r) for r in robots} == {
            "r1": ["Call", "Speak to", "End"],
            "r2": ["Call", "Speak to", "End"],
            "r3": ["Call", "Speak to"],
        }
        assert sorted(first.robots("turn")) == ["r1"] * 3 + ["r2"] * 3
        gone = [i.key for i in alive.items if i.kind == "DELETE"]
        assert gone == ["pepper/r3/alive/service"], alive.items
        assert first.proc.poll() is None
