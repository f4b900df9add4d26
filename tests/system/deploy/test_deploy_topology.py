"""The zenoh topologies of deploy/zenoh/, built for real on loopback.

Every config is one of the shipped files, loaded as it is; the tests change
only what must differ on a test machine (listen and connect endpoints: the
loopback address and free ports). Routers run in child processes
(tests/zenoh_router_proc.py), started before this process opens sessions.

  (a) peer-loopback.json5 + peer-loopback-bridge.json5: one machine, no router
  (b) router.json5 + service-client.json5 + bridge-client.json5
  (c) router-fleet-a.json5 <-> router-fleet-b.json5, bridges on A, services on B
"""

from __future__ import annotations

import os
import signal
import time
from contextlib import ExitStack
from functools import partial
from pathlib import Path
from typing import Any

import pytest

from pepper_pomdp.runtime.zenoh_config import TX_QUEUE_BATCHES, zenoh_config
from tests.support.zenoh_router_proc import (
    DEPLOY_ZENOH,
    Inbox,
    ZenohProcess,
    deliver,
    deploy_config,
    free_port,
)

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.timeout(60)


def _tcp(port: int) -> str:
    return f'["tcp/127.0.0.1:{port}"]'


# --- what every shipped file promises -----------------------------------------------------------

ALL_CONFIGS = sorted(p.name for p in DEPLOY_ZENOH.glob("*.json5"))
CLIENTS = [name for name in ALL_CONFIGS if "-client" in name]


def _json(config, key: str):
    import json

    return json.loads(config.get_json(key))


def test_every_shipped_config_is_listed() -> None:
    assert ALL_CONFIGS == sorted(
        [
            "bridge-client-acl.json5",
            "bridge-client-mtls.json5",
            "bridge-client.json5",
            "peer-loopback-bridge.json5",
            "peer-loopback.json5",
            "router-acl.json5",
            "router-fleet-a.json5",
            "router-fleet-b.json5",
            "router-mtls.json5",
            "router.json5",
            "service-client-acl.json5",
            "service-client-mtls.json5",
            "service-client.json5",
        ]
    )


@pytest.mark.parametrize("name", ALL_CONFIGS)
def test_no_multicast_scouting(name: str) -> None:
    assert _json(deploy_config(name), "scouting/multicast/enabled") is False


@pytest.mark.parametrize("name", ALL_CONFIGS)
def test_listening_beyond_loopback_is_said_out_loud(name: str) -> None:
    """A file that listens on anything but loopback says so, in capitals, in its comments."""
    config = deploy_config(name)
    endpoints = _json(config, "listen/endpoints")
    if isinstance(endpoints, dict):  # per-mode defaults: the file did not set any
        endpoints = endpoints.get(_json(config, "mode"), [])
    wide = [e for e in endpoints if "127.0.0.1" not in e and "[::1]" not in e and "localhost" not in e]
    if wide:
        assert all("0.0.0.0" in e for e in wide), wide
        assert "LISTENS ON EVERY IPv4 INTERFACE" in (DEPLOY_ZENOH / name).read_text()
    if name in CLIENTS:
        assert _json(config, "mode") == "client"
        assert endpoints == []


@pytest.mark.parametrize("name", [*CLIENTS, "peer-loopback.json5", "peer-loopback-bridge.json5"])
def test_short_lease(name: str) -> None:
    config = deploy_config(name)
    assert _json(config, "transport/link/tx/lease") == 1000
    assert _json(config, "transport/link/tx/keep_alive") == 4


SERVICE_CONFIGS = ["peer-loopback.json5", *(name for name in CLIENTS if name.startswith("service-"))]


@pytest.mark.parametrize("name", [*SERVICE_CONFIGS, None])
def test_the_services_links_have_room_for_a_burst_of_commands(name: str | None) -> None:
    """Commands and snapshots may queue 16 batches per link, not zenoh's 2 (None: the embedded default)."""
    config = zenoh_config("listen") if name is None else deploy_config(name)
    sizes = _json(config, "transport/link/tx/queue/size")
    assert sizes["interactive_high"] == sizes["data"] == TX_QUEUE_BATCHES == 16
    assert _json(config, "transport/link/tx/queue/allocation/mode") == "lazy"  # allocated only when needed


# --- (a) one machine, peers on loopback ---------------------------------------------------------


def test_a_peers_on_loopback(tmp_path: Path) -> None:
    """Bridge first, service later: the bridge keeps retrying; then all three peers reach each other."""
    port = free_port()
    service_cfg = deploy_config("peer-loopback.json5", {"listen/endpoints": _tcp(port)})
    spoke = {"connect/endpoints": _tcp(port)}
    from_bridge, to_bridge, to_watch, watch_sees_bridge = Inbox(), Inbox(), Inbox(), Inbox()
    with ExitStack() as stack:
        bridge = stack.enter_context(zenoh.open(deploy_config("peer-loopback-bridge.json5", spoke)))
        bridge.declare_subscriber("pepper/r1/cmd/action", to_bridge)
        time.sleep(0.5)  # the service is not there yet: the bridge's first attempt fails
        service = stack.enter_context(zenoh.open(service_cfg))
        service.declare_subscriber("pepper/*/obs/**", from_bridge)
        watch = stack.enter_context(zenoh.open(deploy_config("peer-loopback-bridge.json5", spoke)))
        watch.declare_subscriber("pepper/*/state/**", to_watch)
        watch.declare_subscriber("pepper/*/evt/**", watch_sees_bridge)

        deliver(lambda p: bridge.put("pepper/r1/obs/touch", p), from_bridge, "touch")
        deliver(lambda p: service.put("pepper/r1/cmd/action", p), to_bridge, "cmd")
        deliver(lambda p: service.put("pepper/r1/state/belief", p), to_watch, "belief")
        # Two peers that only connected to the service reach each other directly (gossip).
        deliver(lambda p: bridge.put("pepper/r1/evt/action", p), watch_sees_bridge, "evt")


def test_a_files_listen_on_loopback_only() -> None:
    assert _json(deploy_config("peer-loopback.json5"), "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    bridge = deploy_config("peer-loopback-bridge.json5")
    assert _json(bridge, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _json(bridge, "connect/endpoints") == ["tcp/127.0.0.1:7447"]


# --- (b) one router, bridge and service as its clients -------------------------------------------


def test_b_router_with_clients() -> None:
    port = free_port()
    with ZenohProcess("router.json5", {"listen/endpoints": _tcp(port)}), ExitStack() as stack:
        client = {"connect/endpoints": _tcp(port)}
        service = stack.enter_context(zenoh.open(deploy_config("service-client.json5", client)))
        bridge = stack.enter_context(zenoh.open(deploy_config("bridge-client.json5", client)))
        observations, commands = Inbox(), Inbox()
        service.declare_subscriber("pepper/*/obs/**", observations)
        bridge.declare_subscriber("pepper/r1/cmd/action", commands)

        deliver(lambda p: bridge.put("pepper/r1/obs/touch", p), observations, "touch")
        deliver(lambda p: service.put("pepper/r1/cmd/action", p), commands, "cmd")
        # The router stamps what passes through it: the service gets a common clock.
        assert all(item.timestamped for item in observations.items)
        assert {item.key for item in observations.items} == {"pepper/r1/obs/touch"}


def test_b_hung_client_is_dropped_after_the_short_lease() -> None:
    """A frozen bridge (SIGSTOP, its TCP connection still open) is seen gone after ~1 s."""
    port = free_port()
    client = {"connect/endpoints": _tcp(port)}
    with (
        ZenohProcess("router.json5", {"listen/endpoints": _tcp(port)}),
        ZenohProcess("bridge-client.json5", client, tokens=("pepper/r1/alive/bridge",)) as bridge,
        zenoh.open(deploy_config("service-client.json5", client)) as service,
    ):
        alive = Inbox()
        service.liveliness().declare_subscriber("pepper/*/alive/**", alive, history=True)
        assert alive.wait_for(lambda items: any(i.kind == "PUT" for i in items), 10), alive.items
        os.kill(bridge.pid, signal.SIGSTOP)
        frozen = time.monotonic()
        try:
            gone = alive.wait_for(lambda items: any(i.kind == "DELETE" for i in items), 8)
            elapsed = time.monotonic() - frozen
        finally:
            os.kill(bridge.pid, signal.SIGCONT)
        assert gone, "the frozen bridge's liveliness token was never dropped"
        # The lease (1 s), not a closed socket (~ms) and not the default lease (10 s).
        assert 0.5 < elapsed < 3.0, elapsed
        assert [i.key for i in alive.items] == ["pepper/r1/alive/bridge"] * 2


# --- (c) a fleet: two routers, bridges on A, services on B --------------------------------------


def test_c_fleet_each_service_gets_exactly_its_robots() -> None:
    port_a, port_b = free_port(), free_port()
    with (
        ZenohProcess("router-fleet-a.json5", {"listen/endpoints": _tcp(port_a)}),
        ZenohProcess(
            "router-fleet-b.json5",
            {"listen/endpoints": _tcp(port_b), "connect/endpoints": _tcp(port_a)},
        ),
        ExitStack() as stack,
    ):
        on_a = {"connect/endpoints": _tcp(port_a)}
        on_b = {"connect/endpoints": _tcp(port_b)}
        bridges = {
            robot: stack.enter_context(zenoh.open(deploy_config("bridge-client.json5", on_a))) for robot in ("r1", "r2")
        }
        services = {
            robot: stack.enter_context(zenoh.open(deploy_config("service-client.json5", on_b)))
            for robot in ("r1", "r2")
        }
        inbox = {robot: Inbox() for robot in services}
        commands = {robot: Inbox() for robot in bridges}
        for robot, session in services.items():
            session.declare_subscriber(f"pepper/{robot}/**", inbox[robot])
        for robot, session in bridges.items():
            session.declare_subscriber(f"pepper/{robot}/cmd/**", commands[robot])

        # Wait until each path A -> B works, then send a counted batch from both robots.
        for robot, session in bridges.items():
            deliver(partial(session.put, f"pepper/{robot}/obs/distance"), inbox[robot], f"warm-{robot}")
        sent = {robot: [f"{robot}-obs-{i}" for i in range(20)] for robot in bridges}
        for i in range(20):
            for robot, session in bridges.items():
                modality = ("touch", "speech", "emotion", "distance")[i % 4]
                session.put(f"pepper/{robot}/obs/{modality}", sent[robot][i])
        for robot in services:
            want = set(sent[robot])
            assert inbox[robot].wait_for(partial(_holds_all, want), 10), robot
        time.sleep(0.3)  # anything misrouted would have arrived by now
        for robot in services:
            got = {i.payload for i in inbox[robot].items if not i.payload.startswith("warm-")}
            assert got == set(sent[robot]), robot
            assert all(i.key.startswith(f"pepper/{robot}/") for i in inbox[robot].items)

        # Commands go back B -> A, each to its own robot's bridge only.
        for robot, session in services.items():
            deliver(partial(session.put, f"pepper/{robot}/cmd/action"), commands[robot], f"cmd-{robot}")
        time.sleep(0.2)
        for robot in bridges:
            assert all(i.payload.startswith(f"cmd-{robot}#") for i in commands[robot].items), robot


def _holds_all(wanted: set[str], items: list[Any]) -> bool:
    return wanted <= {i.payload for i in items}
