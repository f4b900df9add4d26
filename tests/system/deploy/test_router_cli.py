"""``pepper-pomdp router`` with each shipped configuration carries the paper's dialogue.

Every process is the product: ``pepper-pomdp router`` (the shipped
configurations by name: plain, acl, mtls, fleet-a and fleet-b, the listen
endpoint moved to a free loopback port), ``pepper-pomdp serve``,
``pepper-bridge`` and a virtual Pepper playing the paper's scenario. The
secured routers run with what ``pepper-pomdp init secured`` wrote: its
passwords or test certificates, and the bridge's and the service's zenoh
files as written; the mTLS topology's router is init's own router.json5, as
written, so that a secured topology written by init is seen to carry the
dialogue on one machine without an edit. One scenario run per configuration,
each at twice the pace, with the service's turn windows to match (the one
change made to init's service.toml; test_docs_first_hour.py runs it whole).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support.paper import PAPER_SAYS
from tests.support.processes import Process, said, virtual_pepper
from tests.support.processes import service_config as scaled_service_config
from tests.support.zenoh_router_proc import free_port

pytest.importorskip("zenoh")
pytest.importorskip("qi")

pytestmark = pytest.mark.timeout(120)

PEPPER_POMDP = [sys.executable, "-m", "pepper_pomdp"]


def _router(*args: str) -> Process:
    return Process([*PEPPER_POMDP, "router", *args], ready="listening on", timeout=30)


def _init(*args: str) -> str:
    made = subprocess.run([*PEPPER_POMDP, "init", *args], capture_output=True, text=True, timeout=120)
    assert made.returncode == 0, made.stderr
    return made.stdout


@dataclass
class Topology:
    """How the service and the bridge reach the routers; the pace the user is played at."""

    service: list[str]
    bridge: list[str]
    time_scale: float


def _plain(tmp: Path, stack: ExitStack) -> Topology:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stack.callback(_router("--config", "plain", "--listen", endpoint).stop)
    config = scaled_service_config(tmp / "service.toml")
    return Topology(
        ["--config", str(config), "--mode", "client", "--connect", endpoint],
        ["--mode", "client", "--connect", endpoint],
        0.5,
    )


def _fleet(tmp: Path, stack: ExitStack) -> Topology:
    a, b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    stack.callback(_router("--config", "fleet-a", "--listen", a).stop)
    stack.callback(_router("--config", "fleet-b", "--listen", b, "--connect", a).stop)
    config = scaled_service_config(tmp / "service.toml")
    # Services on B, bridges on A, as deploy/README.md's (c).
    return Topology(
        ["--config", str(config), "--mode", "client", "--connect", b], ["--mode", "client", "--connect", a], 0.5
    )


def _acl(tmp: Path, stack: ExitStack) -> Topology:
    port = free_port()
    folder = tmp / "secured"
    _init("secured", str(folder), "--auth", "acl", "--port", str(port))
    # The shipped router-acl.json5 by name, with init's passwords.
    dictionary = json.dumps(str(folder / "credentials.txt"))
    stack.callback(
        _router(
            "--config",
            "acl",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--cfg",
            f"transport/auth/usrpwd/dictionary_file:{dictionary}",
        ).stop
    )
    return Topology(["--config", str(_scaled(tmp, folder))], ["--config", str(folder / "bridge-r1.toml")], 0.5)


def _scaled(tmp: Path, folder: Path) -> Path:
    """init's service.toml with turn windows for a user played twice as fast: its own [zenoh] table
    (the zenoh file init wrote beside it) under the tests' scaled [turns]."""
    written = (folder / "service.toml").read_text()
    config = scaled_service_config(tmp / "service.toml")
    zenoh_table = written[written.index("[zenoh]") : written.index("[log]")]
    config.write_text(
        config.read_text() + "\n" + zenoh_table.replace('"service-zenoh.json5"', f'"{folder / "service-zenoh.json5"}"')
    )
    return config


def _mtls(tmp: Path, stack: ExitStack) -> Topology:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make test certificates")
    port = free_port()
    folder = tmp / "secured"
    _init("secured", str(folder), "--auth", "mtls", "--port", str(port))
    # init's router.json5 (the shipped router-mtls.json5 with its paths filled in), as written.
    stack.callback(_router("--config", str(folder / "router.json5")).stop)
    return Topology(["--config", str(_scaled(tmp, folder))], ["--config", str(folder / "bridge-r1.toml")], 0.5)


TOPOLOGIES = {"plain": _plain, "fleet": _fleet, "acl": _acl, "mtls": _mtls}


@pytest.fixture(params=list(TOPOLOGIES))
def topology(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Topology]:
    with ExitStack() as stack:
        yield TOPOLOGIES[request.param](tmp_path, stack)


def test_the_paper_dialogue_goes_through_the_router(topology: Topology) -> None:
    qi_port = free_port()
    started: list[Process] = []
    try:
        service = Process([*PEPPER_POMDP, "--log-format", "json", "serve", *topology.service], ready="service ready")
        started.append(service)
        pepper = virtual_pepper(qi_port, time_scale=topology.time_scale)
        started.append(pepper)
        bridge = Process(
            [
                sys.executable,
                "-m",
                "pepper_pomdp.bridge_naoqi",
                "--log-format",
                "json",
                *topology.bridge,
                "--robot",
                "r1",
                "--robot-url",
                f"tcp://127.0.0.1:{qi_port}",
            ],
            ready="bridge ready",
        )
        started.append(bridge)
        try:
            pepper.wait_line(lambda line: '.say("Goodbye.")' in line, 60, what="the goodbye")
        except AssertionError as exc:
            tails = {name: "\n".join(p.lines[-15:]) for name, p in (("bridge", bridge), ("service", service))}
            raise AssertionError(f"{exc}\n--- bridge:\n{tails['bridge']}\n--- service:\n{tails['service']}") from None
        assert said(pepper) == PAPER_SAYS
    finally:
        for process in reversed(started):
            process.stop()


def test_the_shipped_mtls_router_takes_init_certificates(tmp_path: Path) -> None:
    """router-mtls.json5 by name, pointed at init's test certificates, lets init's service in."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make test certificates")
    port = free_port()
    _init("secured", str(tmp_path), "--auth", "mtls", "--port", str(port))
    tls = tmp_path / "tls"
    cfg = [
        f"transport/link/tls/{key}:{json.dumps(str(tls / file))}"
        for key, file in (
            ("root_ca_certificate", "ca.pem"),
            ("listen_certificate", "router.pem"),
            ("listen_private_key", "router.key"),
        )
    ]
    router = _router("--config", "mtls", "--listen", f"tls/127.0.0.1:{port}", *(x for c in cfg for x in ("--cfg", c)))
    try:
        service = Process([*PEPPER_POMDP, "serve", "--config", str(tmp_path / "service.toml")], ready="service ready")
        service.stop()
    finally:
        router.stop()
    assert router.proc.returncode == 0
    assert any("router stopped" in line for line in router.lines)
