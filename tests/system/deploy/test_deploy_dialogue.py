"""The whole dialogue through each shipped router: plain (b), passwords and ACL (d), mutual TLS (e).

Every part is the product, in its own process, as deploy/README.md sets it
up: a router (router.json5, router-acl.json5 or router-mtls.json5 in a child
process, listen endpoint moved to a free loopback port, file paths pointed at
test files), ``pepper-pomdp serve`` with the shipped service client config,
``pepper-bridge`` with the shipped bridge client config and a virtual Pepper
playing the paper's scenario, and two ``pepper-pomdp watch`` processes: one
with a watcher's credentials and one with *another robot's bridge's*
credentials (r2's), which must see nothing of r1's beliefs. After the
dialogue, r2's credentials are used to command r1 with the programs' own
``Bus`` (declared publisher, a forged ``alive/service`` token): the robot
must not say a word of it; and to publish another robot's observation with
``pepper-pomdp inject``: the service must never hear of that robot.

The plain router is the control: there the same snooping and forging succeed,
which is what deploy/README.md says of topology (b), and which shows that
the denials under (d) and (e) are the router's doing.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.support.paper import PAPER_SAYS
from tests.support.processes import Process, said, virtual_pepper
from tests.support.processes import bridge_config as write_bridge_config
from tests.support.zenoh_router_proc import DEPLOY_ZENOH, REPO, ZenohProcess, free_port, json5_str

pytest.importorskip("zenoh")
pytest.importorskip("qi")

pytestmark = pytest.mark.timeout(150)

CREDENTIALS = DEPLOY_ZENOH / "credentials.txt.example"
FORGE_SECONDS = 2.0


@dataclass
class Topology:
    """How each role connects through one router: zenoh flags per role."""

    name: str
    endpoint: str
    flags: dict[str, list[str]] = field(default_factory=dict)
    secured: bool = True


def _cfg(key: str, value: str) -> list[str]:
    return ["--cfg", f"{key}:{json5_str(value)}"]


def _plain(tmp: Path) -> Iterator[Topology]:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with ZenohProcess("router.json5", {"listen/endpoints": f'["{endpoint}"]'}):
        service = ["--zenoh-config", str(DEPLOY_ZENOH / "service-client.json5"), "--connect", endpoint]
        bridge = ["--zenoh-config", str(DEPLOY_ZENOH / "bridge-client.json5"), "--connect", endpoint]
        yield Topology(
            "plain",
            endpoint,
            {"service": service, "bridge-r1": bridge, "bridge-r2": bridge, "watch": bridge},
            secured=False,
        )


def _acl(tmp: Path) -> Iterator[Topology]:
    dictionary = tmp / "credentials.txt"
    shutil.copyfile(CREDENTIALS, dictionary)
    dictionary.chmod(0o600)
    passwords = dict(line.split(":", 1) for line in CREDENTIALS.read_text().splitlines())
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    overrides = {
        "listen/endpoints": f'["{endpoint}"]',
        "transport/auth/usrpwd/dictionary_file": json5_str(str(dictionary)),
    }
    with ZenohProcess("router-acl.json5", overrides):

        def as_user(config: str, user: str) -> list[str]:
            return [
                "--zenoh-config",
                str(DEPLOY_ZENOH / config),
                "--connect",
                endpoint,
                *_cfg("transport/auth/usrpwd/user", user),
                *_cfg("transport/auth/usrpwd/password", passwords[user]),
            ]

        yield Topology(
            "acl",
            endpoint,
            {
                "service": ["--zenoh-config", str(DEPLOY_ZENOH / "service-client-acl.json5"), "--connect", endpoint],
                "bridge-r1": ["--zenoh-config", str(DEPLOY_ZENOH / "bridge-client-acl.json5"), "--connect", endpoint],
                "bridge-r2": as_user("bridge-client-acl.json5", "pepper-bridge-r2"),
                "watch": as_user("bridge-client-acl.json5", "pepper-watch"),
            },
        )


def _mtls(tmp: Path) -> Iterator[Topology]:
    if shutil.which("openssl") is None or shutil.which("bash") is None:
        pytest.skip("openssl and bash are needed to make test certificates")
    ca = tmp / "tls"
    made = subprocess.run(
        ["bash", str(REPO / "deploy" / "make-test-ca.sh"), str(ca), "r1", "r2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert made.returncode == 0, made.stderr
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    overrides = {
        "listen/endpoints": f'["{endpoint}"]',
        "transport/link/tls/root_ca_certificate": json5_str(str(ca / "ca.pem")),
        "transport/link/tls/listen_certificate": json5_str(str(ca / "router.pem")),
        "transport/link/tls/listen_private_key": json5_str(str(ca / "router.key")),
    }
    with ZenohProcess("router-mtls.json5", overrides):

        def as_cn(config: str, cn: str) -> list[str]:
            return [
                "--zenoh-config",
                str(DEPLOY_ZENOH / config),
                "--connect",
                endpoint,
                *_cfg("transport/link/tls/root_ca_certificate", str(ca / "ca.pem")),
                *_cfg("transport/link/tls/connect_certificate", str(ca / f"{cn}.pem")),
                *_cfg("transport/link/tls/connect_private_key", str(ca / f"{cn}.key")),
            ]

        yield Topology(
            "mtls",
            endpoint,
            {
                "service": as_cn("service-client-mtls.json5", "pepper-service"),
                "bridge-r1": as_cn("bridge-client-mtls.json5", "pepper-bridge-r1"),
                "bridge-r2": as_cn("bridge-client-mtls.json5", "pepper-bridge-r2"),
                "watch": as_cn("bridge-client-mtls.json5", "pepper-watch"),
            },
        )


ROUTERS = {"plain": _plain, "acl": _acl, "mtls": _mtls}


@pytest.fixture(params=list(ROUTERS))
def topology(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Topology]:
    yield from ROUTERS[request.param](tmp_path)


def _pepper_pomdp(*args: str, ready: str) -> Process:
    return Process([sys.executable, "-m", "pepper_pomdp", "--log-format", "json", *args], ready=ready)


def _watch(flags: list[str]) -> Process:
    return Process([sys.executable, "-m", "pepper_pomdp", "watch", "r1", "--json", *flags], ready="watching")


def _beliefs(watch: Process) -> list[dict[str, object]]:
    return [
        json.loads(line.split(" ", 1)[1]) for line in list(watch.lines) if line.startswith("pepper/r1/state/belief ")
    ]


def test_the_dialogue_goes_through_and_other_credentials_get_nothing(topology: Topology, tmp_path: Path) -> None:
    qi_port = free_port()
    bridge_config = write_bridge_config(tmp_path / "bridge.toml", qi_port)
    started: list[Process] = []
    try:
        service = _pepper_pomdp("serve", *topology.flags["service"], ready="service ready")
        started.append(service)
        watcher = _watch(topology.flags["watch"])
        started.append(watcher)
        snooper = _watch(topology.flags["bridge-r2"])
        started.append(snooper)
        # At the scenario's own pace (not twice as fast as elsewhere): five processes
        # and a router share the machine here, and a late turn would merge two of the user's.
        pepper = virtual_pepper(qi_port, time_scale=1.0)
        started.append(pepper)
        bridge = Process(
            [
                sys.executable,
                "-m",
                "pepper_pomdp.bridge_naoqi",
                "--config",
                str(bridge_config),
                *topology.flags["bridge-r1"],
            ],
            ready="bridge ready",
        )
        started.append(bridge)

        try:
            pepper.wait_line(lambda line: '.say("Goodbye.")' in line, 90, what="the goodbye")
        except AssertionError as exc:
            tails = {name: "\n".join(p.lines[-15:]) for name, p in (("bridge", bridge), ("service", service))}
            raise AssertionError(f"{exc}\n--- bridge:\n{tails['bridge']}\n--- service:\n{tails['service']}") from None
        assert said(pepper) == PAPER_SAYS
        # The service's catalogue reached the bridge (its query, and the reply, went through).
        assert [line for line in bridge.lines if "catalogue from the service in use" in line], bridge.lines[-20:]
        # Every command had its result: nothing was lost on the way back.
        assert not [line for line in service.lines if "command lost" in line]
        # The watcher saw a belief snapshot for every turn of the dialogue.
        turns = {snapshot["turn"] for snapshot in _beliefs(watcher)}
        assert len(turns) >= len(PAPER_SAYS), sorted(turns)  # type: ignore[type-var]

        forger = Process(
            [sys.executable, "-m", "tests.support.forger", "r1", str(FORGE_SECONDS), *topology.flags["bridge-r2"]],
            ready="forging",
        )
        started.append(forger)
        forger.wait_line(lambda line: line.startswith("sent "), FORGE_SECONDS + 10, what="the forger's end")
        forged = [text for text in said(pepper) if text.startswith("FORGED")]
        # r2's bridge publishing observations of another robot, with the product's inject.
        injected = subprocess.run(
            [
                sys.executable,
                "-m",
                "pepper_pomdp",
                "inject",
                "r9",
                "speech",
                '{"text": "hello"}',
                *topology.flags["bridge-r2"],
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert injected.returncode == 0, injected.stderr  # a denied put is silent: it is the router that drops it
        time.sleep(1.0)
        served_r9 = [line for line in service.lines if "serving robot" in line and '"r9"' in line]
        if topology.secured:
            assert served_r9 == []
            # Another robot's credentials: none of r1's beliefs, and no say in what r1 does.
            assert _beliefs(snooper) == []
            assert forged == []
            assert not [line for line in bridge.lines if "forged-" in line]
        else:
            # Without access control anyone who reaches the router reads and commands.
            assert len(_beliefs(snooper)) == len(_beliefs(watcher))
            assert forged, "a forged command through the plain router should reach the robot"
            assert served_r9, "an observation through the plain router should reach the service"
    finally:
        for process in reversed(started):
            process.stop()
