"""A flood of made-up robot ids on the open bus does not keep a real robot out.

The service, the virtual Pepper and the bridge run as processes, peers on
loopback. 2,000 made-up ids send an observation each, with no bridge: 1,000
are served (the cap), the others wait. Then a real bridge comes up for a new
robot: its token takes the place of a made-up id, and the robot gets its Call.
"""

from __future__ import annotations

import json
import sys
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from pepper_pomdp.bridge_naoqi.demo import service_config
from pepper_pomdp.schemas import keys
from tests.support.naoqi_robot import require_qi
from tests.support.processes import SCALE, Process, bridge_config, said, serve, virtual_pepper
from tests.support.zenoh_probe import Probe, free_port

require_qi()  # the virtual Pepper runs on libqi

pytestmark = pytest.mark.timeout(240)

FLOOD = 2000
CAP = 1000  # limits.robots, the default


def wait_for(condition: Callable[[], bool], what: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout} s")
        time.sleep(0.1)


def scrape(url: str) -> dict[str, float]:
    out: dict[str, float] = {}
    with urllib.request.urlopen(url, timeout=5) as response:
        for line in response.read().decode().splitlines():
            if line and not line.startswith("#"):
                name, value = line.rsplit(" ", 1)
                out[name] = float(value)
    return out


def test_a_real_robot_gets_its_call_after_2000_made_up_ids(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    qi_port = free_port()
    metrics = f"127.0.0.1:{free_port()}"
    config = tmp_path / "service.toml"
    config.write_text('robots = ["*"]\n' + service_config(SCALE), encoding="utf-8")
    started: list[Process] = []
    probe: Probe | None = None
    health: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on_health(sample: zenoh.Sample) -> None:
        with lock:
            health.append(json.loads(sample.payload.to_bytes()))

    def last() -> dict[str, Any]:
        with lock:
            return health[-1] if health else {}

    try:
        started.append(serve("--config", str(config), "--listen", endpoint, "--metrics-listen", metrics))
        probe = Probe(endpoint)
        sub = probe.session.declare_subscriber(keys.service_health("*"), on_health)
        for n in range(FLOOD):
            probe.put(f"made-up-{n}", "distance", {"band": "far"})
            if n % 250 == 249:
                time.sleep(0.05)
        wait_for(
            lambda: last().get("served") == CAP and last().get("waiting", 0) >= FLOOD - CAP,
            "fleet at its cap with the rest waiting",
            60,
        )
        flooded = last()
        assert flooded["bridged"] == 0 and flooded["refused"]["robot_cap"] >= FLOOD - CAP

        # The real robot: a virtual Pepper with the paper's user, and its bridge.
        pepper = virtual_pepper(qi_port)
        started.append(pepper)
        started.append(
            Process(
                [
                    sys.executable,
                    "-m",
                    "pepper_pomdp.bridge_naoqi",
                    "--config",
                    str(bridge_config(tmp_path / "bridge.toml", qi_port, robot="newbie")),
                    "--connect",
                    endpoint,
                ],
                ready="bridge ready",
            )
        )
        pepper.wait_line(lambda line: '.say("Come on, here!")' in line, 60, what="the Call")
        assert said(pepper)[0] == "Come on, here!"
        assert probe.actions("newbie")[:1] == ["Call"]
        wait_for(lambda: last().get("bridged") == 1, "the bridged robot on the health key", 10)
        state = last()
        assert state["served"] == CAP and state["evicted"] == 1 and state["cap"] == CAP
        assert state["waiting"] >= FLOOD - CAP + 1  # the made-up id let go waits with the others
        seen = scrape(f"http://{metrics}/metrics")
        assert seen["pepper_pomdp_robots"] == CAP and seen["pepper_pomdp_robots_cap"] == CAP
        assert seen["pepper_pomdp_robots_waiting"] >= FLOOD - CAP + 1
        assert seen["pepper_pomdp_robots_bridged"] == 1 and seen["pepper_pomdp_robots_evicted_total"] == 1
        assert seen['pepper_pomdp_refused_total{reason="robot_cap"}'] >= FLOOD - CAP
        sub.undeclare()
    finally:
        for p in reversed(started):
            p.stop()
        if probe is not None:
            probe.close()
