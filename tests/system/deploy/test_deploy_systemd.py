"""The systemd units in deploy/systemd/: systemd accepts them, and they say what we rely on.

``systemd-analyze verify`` checks that every ExecStart binary exists, so each
unit is copied to a temporary directory with ``/opt/pepper-pomdp/venv/bin/``
rewritten to stub executables there: what is verified is the unit file, not
an installation.
"""

from __future__ import annotations

import json
import os
import platform
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
SYSTEMD = REPO / "deploy" / "systemd"
UNITS = ("pepper-pomdp.service", "pepper-bridge.service", "pepper-router.service")
#: One service per configuration, for several sharing the robots: pepper-pomdp@a reads service-a.toml.
TEMPLATE = "pepper-pomdp@.service"
INSTALL_BIN = "/opt/pepper-pomdp/venv/bin/"


def _parse_unit(path: Path) -> dict[str, list[tuple[str, str]]]:
    """Sections of a unit file as ordered (key, value) lists: keys may repeat."""
    sections: dict[str, list[tuple[str, str]]] = {}
    current: list[tuple[str, str]] | None = None
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], [])
            continue
        assert current is not None, f"{path.name}: {line!r} before any section"
        key, sep, value = line.partition("=")
        assert sep, f"{path.name}: {line!r} is not KEY=VALUE"
        current.append((key.strip(), value.strip()))
    return sections


def _values(unit: dict[str, list[tuple[str, str]]], section: str, key: str) -> list[str]:
    return [v for k, v in unit.get(section, []) if k == key]


def _one(unit: dict[str, list[tuple[str, str]]], section: str, key: str) -> str:
    values = _values(unit, section, key)
    assert len(values) == 1, f"[{section}] {key}= expected once, found {values}"
    return values[0]


def _executables(unit_text: str) -> set[str]:
    return set(re.findall(re.escape(INSTALL_BIN) + r"([\w.-]+)", unit_text))


@pytest.fixture(scope="module")
def systemd_analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("systemd-analyze is not installed (Debian package: systemd)")
    return exe


DROPINS = sorted(p.name for p in (SYSTEMD / "dropins").glob("*.conf"))


def _unit_of(dropin: str) -> str:
    return dropin.rsplit("-", 1)[0] + ".service"


@pytest.mark.parametrize(
    ("name", "dropin"),
    [(unit, None) for unit in UNITS] + [(_unit_of(d), d) for d in DROPINS],
    ids=[*UNITS, *DROPINS],
)
@pytest.mark.timeout(60)
def test_systemd_analyze_verify(systemd_analyze: str, tmp_path: Path, name: str, dropin: str | None) -> None:
    text = (SYSTEMD / name).read_text()
    bindir = tmp_path / "bin"
    bindir.mkdir()
    for exe in _executables(text):
        stub = bindir / exe
        stub.write_text("#!/bin/sh\nexit 0\n")
        stub.chmod(0o755)
    unit = tmp_path / name
    unit.write_text(text.replace(INSTALL_BIN, f"{bindir}/"))
    if dropin is not None:
        # systemd-analyze reads drop-ins from <unit>.d/ beside the unit file.
        conf_dir = tmp_path / f"{name}.d"
        conf_dir.mkdir()
        # A drop-in that replaces ExecStart names the venv too (the router's).
        (conf_dir / dropin).write_text((SYSTEMD / "dropins" / dropin).read_text().replace(INSTALL_BIN, f"{bindir}/"))
    result = subprocess.run(
        [systemd_analyze, "verify", "--man=no", str(unit)],
        capture_output=True,
        text=True,
        timeout=50,
        env={**os.environ, "SYSTEMD_LOG_COLOR": "0", "SYSTEMD_PAGER": ""},
    )
    output = result.stdout + result.stderr
    ours = [line for line in output.splitlines() if any(u in line for u in (*UNITS, *DROPINS))]
    assert result.returncode == 0, output
    assert ours == [], "systemd-analyze verify complained:\n" + "\n".join(ours)


@pytest.mark.parametrize("dropin", [None, "pepper-pomdp-acl.conf", "pepper-pomdp-mtls.conf"])
@pytest.mark.timeout(60)
def test_systemd_analyze_verify_the_template_as_an_instance(
    systemd_analyze: str, tmp_path: Path, dropin: str | None
) -> None:
    """``pepper-pomdp@a.service``, from the template beside it, with the service's drop-ins where they
    go for it (``pepper-pomdp@.service.d/``): systemd accepts them all."""
    text = (SYSTEMD / TEMPLATE).read_text()
    bindir = tmp_path / "bin"
    bindir.mkdir()
    for exe in _executables(text):
        stub = bindir / exe
        stub.write_text("#!/bin/sh\nexit 0\n")
        stub.chmod(0o755)
    (tmp_path / TEMPLATE).write_text(text.replace(INSTALL_BIN, f"{bindir}/"))
    if dropin is not None:
        conf_dir = tmp_path / f"{TEMPLATE}.d"
        conf_dir.mkdir()
        (conf_dir / dropin).write_text((SYSTEMD / "dropins" / dropin).read_text())
    result = subprocess.run(
        [systemd_analyze, "verify", "--man=no", str(tmp_path / "pepper-pomdp@a.service")],
        capture_output=True,
        text=True,
        timeout=50,
        env={**os.environ, "SYSTEMD_LOG_COLOR": "0", "SYSTEMD_PAGER": ""},
    )
    output = result.stdout + result.stderr
    ours = [line for line in output.splitlines() if "pepper-pomdp@" in line or (dropin and dropin in line)]
    assert result.returncode == 0, output
    assert ours == [], "systemd-analyze verify complained:\n" + "\n".join(ours)


@pytest.mark.parametrize("name", [*UNITS, TEMPLATE])
def test_unit_runs_from_the_documented_venv(name: str) -> None:
    unit = _parse_unit(SYSTEMD / name)
    (exec_start,) = [v for v in _values(unit, "Service", "ExecStart") if v]
    command = exec_start.split()[0]
    assert command.startswith(INSTALL_BIN), exec_start
    assert command.removeprefix(INSTALL_BIN) in {"pepper-pomdp", "pepper-bridge"}


@pytest.mark.parametrize("name", [*UNITS, TEMPLATE])
def test_notify_watchdog_restart(name: str) -> None:
    unit = _parse_unit(SYSTEMD / name)
    assert _one(unit, "Service", "Type") == "notify"
    assert _one(unit, "Service", "NotifyAccess") == "main"
    assert _one(unit, "Service", "WatchdogSec") == "10"
    assert _one(unit, "Service", "Restart") == "on-failure"
    assert _one(unit, "Service", "RestartSec")
    assert _one(unit, "Install", "WantedBy") == "multi-user.target"


HARDENING = {
    "DynamicUser": "yes",
    "NoNewPrivileges": "yes",
    "CapabilityBoundingSet": "",
    "ProtectSystem": "strict",
    "ProtectHome": "yes",
    "PrivateTmp": "yes",
    "PrivateDevices": "yes",
    "ProtectKernelTunables": "yes",
    "ProtectKernelModules": "yes",
    "ProtectKernelLogs": "yes",
    "ProtectControlGroups": "yes",
    "RestrictAddressFamilies": "AF_UNIX AF_INET AF_INET6",
    "LockPersonality": "yes",
    "MemoryDenyWriteExecute": "yes",
    "ConfigurationDirectory": "pepper-pomdp",
}


@pytest.mark.parametrize("name", [*UNITS, TEMPLATE])
def test_hardening(name: str) -> None:
    unit = _parse_unit(SYSTEMD / name)
    for key, value in HARDENING.items():
        assert _one(unit, "Service", key) == value, key
    assert _values(unit, "Service", "SystemCallFilter")[0] == "@system-service"


def test_dropins_cover_both_units_and_both_secured_topologies() -> None:
    assert DROPINS == sorted(
        f"{u}-{t}.conf" for u in ("pepper-pomdp", "pepper-bridge", "pepper-router") for t in ("acl", "mtls")
    )


@pytest.mark.parametrize("dropin", [d for d in DROPINS if not d.startswith("pepper-router-")])
def test_dropin_credentials_are_where_the_zenoh_configs_look(dropin: str) -> None:
    """LoadCredential=NAME:SOURCE lands in /run/credentials/UNIT/NAME: the path the configs name."""
    import json

    import zenoh

    unit = _unit_of(dropin)
    (credential,) = _values(_parse_unit(SYSTEMD / "dropins" / dropin), "Service", "LoadCredential")
    name, _, source = credential.partition(":")
    assert source.startswith("/etc/pepper-pomdp/"), source
    landed = f"/run/credentials/{unit}/{name}"
    who = "service" if unit == "pepper-pomdp.service" else "bridge"
    toml = (REPO / "deploy" / "config" / f"{who}.toml").read_text()
    if dropin.endswith("-acl.conf"):
        assert source == f"/etc/pepper-pomdp/zenoh/{who}-client-acl.json5"
        assert f'config = "{landed}"' in toml  # named, commented, in the example TOML
    else:
        config = zenoh.Config.from_file(str(REPO / "deploy" / "zenoh" / f"{who}-client-mtls.json5"))
        assert json.loads(config.get_json("transport/link/tls/connect_private_key")) == landed
        assert source == f"/etc/pepper-pomdp/tls/{name}"


#: What an instance of the template has of its own; everything else is the service unit's.
PER_INSTANCE = {"Description", "ExecStart", "EnvironmentFile", "StateDirectory", "WorkingDirectory"}


def test_the_template_is_the_service_unit_but_for_its_configuration() -> None:
    """Hardening, watchdog, restarts and ordering as pepper-pomdp.service; per instance only its
    configuration (service-%i.toml), its flags (/etc/default/pepper-pomdp-%i) and its state directory."""
    single, template = _parse_unit(SYSTEMD / "pepper-pomdp.service"), _parse_unit(SYSTEMD / TEMPLATE)
    assert single.keys() == template.keys()
    for section in single:
        shared = [(k, v) for k, v in single[section] if k not in PER_INSTANCE]
        assert [(k, v) for k, v in template[section] if k not in PER_INSTANCE] == shared, section
    assert _one(template, "Service", "ExecStart") == _one(single, "Service", "ExecStart").replace(
        "/etc/pepper-pomdp/service.toml", "/etc/pepper-pomdp/service-%i.toml"
    )
    assert _values(template, "Service", "EnvironmentFile") == [
        "-/etc/default/pepper-pomdp",
        "-/etc/default/pepper-pomdp-%i",  # read last: an instance's own flags win
    ]
    # Each instance a state directory of its own: a dynamic user per instance, none handed another's files.
    assert _one(template, "Service", "StateDirectory") == "pepper-pomdp-%i"
    assert _one(template, "Service", "WorkingDirectory") == "/var/lib/pepper-pomdp-%i"
    assert "%i" in _one(template, "Unit", "Description")


def test_an_instances_command_is_one_serve_accepts() -> None:
    """``pepper-pomdp@a``'s ExecStart, %i expanded and with the flags an instance's file may add."""
    import shlex

    from pepper_pomdp.cli import build_parser

    exec_start = _one(_parse_unit(SYSTEMD / TEMPLATE), "Service", "ExecStart")
    flags = "--metrics-listen 127.0.0.1:9465"
    argv = shlex.split(exec_start.replace("%i", "a").replace("$PEPPER_SERVICE_ARGS", flags))
    args = build_parser(argv[1:]).parse_args(argv[1:])
    assert args.config == "/etc/pepper-pomdp/service-a.toml" and args.metrics_listen == "127.0.0.1:9465"


def test_only_the_service_has_a_state_directory() -> None:
    service = _parse_unit(SYSTEMD / "pepper-pomdp.service")
    bridge = _parse_unit(SYSTEMD / "pepper-bridge.service")
    assert _one(service, "Service", "StateDirectory") == "pepper-pomdp"
    assert _values(bridge, "Service", "StateDirectory") == []


def test_environment_files() -> None:
    service = _parse_unit(SYSTEMD / "pepper-pomdp.service")
    bridge = _parse_unit(SYSTEMD / "pepper-bridge.service")
    assert _one(service, "Service", "EnvironmentFile") == "-/etc/default/pepper-pomdp"
    # The bridge cannot run without a robot address: a missing file is an error, not a default.
    assert _one(bridge, "Service", "EnvironmentFile") == "/etc/default/pepper-pomdp"
    (exec_start,) = _values(bridge, "Service", "ExecStart")
    assert "${PEPPER_ROBOT_URL}" in exec_start and "${PEPPER_ROBOT_ID}" in exec_start


def test_bridge_waits_for_the_network() -> None:
    bridge = _parse_unit(SYSTEMD / "pepper-bridge.service")
    assert "network-online.target" in _values(bridge, "Unit", "After")
    assert "network-online.target" in _values(bridge, "Unit", "Wants")


def test_example_environment_file_is_plain_assignments() -> None:
    """systemd reads KEY=value lines, without a shell: check the example is only that."""
    seen: set[str] = set()
    for number, raw in enumerate((SYSTEMD / "pepper-pomdp.env").read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        assert re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S.*", line), f"line {number}: {raw!r}"
        assert not line.startswith("export "), f"line {number}: {raw!r}"
        seen.add(line.split("=", 1)[0])
    assert {"PEPPER_ROBOT_URL", "PEPPER_ROBOT_ID"} <= seen


MDWE_PROBE = textwrap.dedent(
    """
    import ctypes, sys, threading, time
    libc = ctypes.CDLL(None, use_errno=True)
    PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN = 65, 1
    if libc.prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN, 0, 0, 0) != 0:
        print("unsupported", ctypes.get_errno()); sys.exit(3)
    import mmap
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    except OSError:
        pass
    else:
        print("W+X mapping was allowed: the probe is not effective"); sys.exit(4)
    import anyio, msgspec, numpy, structlog, zenoh
    a = numpy.random.default_rng(0).random((300, 300))
    assert (a @ a).shape == (300, 300)
    callback = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int)(lambda x: x + 1)
    assert callback(1) == 2
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    got = threading.Event()
    with zenoh.open(config) as session:
        sub = session.declare_subscriber("probe/**", lambda sample: got.set())
        token = session.liveliness().declare_token("probe/alive")
        session.put("probe/x", "1")
        assert got.wait(5)
    try:
        import qi
    except ImportError:
        pass
    else:
        s = qi.Session(); s.listenStandalone("tcp://127.0.0.1:0"); s.close()
    anyio.run(anyio.sleep, 0)
    print("ok")
    """
)


@pytest.mark.timeout(60)
@pytest.mark.skipif(sys.platform != "linux", reason="PR_SET_MDWE is Linux-only")
def test_dependencies_run_without_writable_executable_memory() -> None:
    """MemoryDenyWriteExecute=yes is safe: our stack runs with the kernel's MDWE switched on.

    systemd ≥ 254 implements MemoryDenyWriteExecute= with prctl(PR_SET_MDWE)
    where the kernel has it (Linux ≥ 6.3), older ones with a seccomp filter
    that refuses the same W+X mappings; this is the former, in a child process.
    """
    if platform.machine() not in {"x86_64", "aarch64"}:
        pytest.skip(f"not checked on {platform.machine()}")
    result = subprocess.run(
        [sys.executable, "-c", MDWE_PROBE],
        capture_output=True,
        text=True,
        timeout=50,
        env={**os.environ, "QI_LOG_LEVEL": "error"},
    )
    if result.returncode == 3:
        pytest.skip(f"the kernel has no PR_SET_MDWE (Linux ≥ 6.3): {result.stdout.strip()}")
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip().endswith("ok")


@pytest.mark.parametrize("dropin", [d for d in DROPINS if d.startswith("pepper-router-")])
def test_router_dropins_point_the_router_at_its_credential(dropin: str) -> None:
    """The secret LoadCredential= hands over (into %d, the unit's credentials directory) is the file
    the ExecStart's --cfg names, and that ExecStart is one the router command accepts."""
    import shlex

    from pepper_pomdp.cli import build_parser
    from pepper_pomdp.cli.router import build_router_config

    unit = _parse_unit(SYSTEMD / "dropins" / dropin)
    (credential,) = _values(unit, "Service", "LoadCredential")
    name, _, source = credential.partition(":")
    assert source.startswith("/etc/pepper-pomdp/"), source
    empty, exec_start = _values(unit, "Service", "ExecStart")
    assert empty == ""  # the unit's ExecStart is replaced, not added to
    argv = shlex.split(exec_start.replace("$PEPPER_ROUTER_ARGS", ""))
    assert argv[0] == INSTALL_BIN + "pepper-pomdp"
    assert f'"%d/{name}"' in exec_start
    args = build_parser(argv[1:]).parse_args(argv[1:])
    topology = dropin.removeprefix("pepper-router-").removesuffix(".conf")
    assert args.config == f"/etc/pepper-pomdp/zenoh/router-{topology}.json5"
    args.config = str(REPO / "deploy" / "zenoh" / f"router-{topology}.json5")
    args.cfg = [item.replace("%d", "/run/credentials/pepper-router.service") for item in args.cfg]
    config, _ = build_router_config(args)
    key = "transport/auth/usrpwd/dictionary_file" if topology == "acl" else "transport/link/tls/listen_private_key"
    assert json.loads(config.get_json(key)) == f"/run/credentials/pepper-router.service/{name}"


# --- deploy/README.md, (f) more than one service: its commands, run against a scratch /etc ---------

README = REPO / "deploy" / "README.md"


def _fleet_blocks() -> list[str]:
    """The shell blocks of section (f) that this file runs (the ones it is named to run)."""
    from tests.support.docs_blocks import page_blocks

    section = README.read_text().split("### (f) More than one service", 1)[1].split("\n## ", 1)[0]
    return [
        b.text
        for b in page_blocks("deploy/README.md")
        if b.options.get("by") == "tests/system/deploy/test_deploy_systemd.py" and b.text in section
    ]


def _run_as_root_on(root: Path, text: str) -> list[list[str]]:
    """A block's commands with /etc under ``root``, the checkout for /opt/pepper-pomdp/src, sudo running
    the command as it is and systemctl recording what it was asked; the systemctl calls."""
    bindir = root / "bin"
    bindir.mkdir(exist_ok=True)
    (bindir / "sudo").write_text('#!/bin/sh\nexec "$@"\n')
    (bindir / "systemctl").write_text(f'#!/bin/sh\necho "$@" >> {root}/systemctl.log\n')
    for stub in ("sudo", "systemctl"):
        (bindir / stub).chmod(0o755)
    script = text.replace("/opt/pepper-pomdp/src/", f"{REPO}/").replace("/etc/", f"{root}/etc/")
    result = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", script],
        capture_output=True,
        text=True,
        timeout=30,
        env={**os.environ, "PATH": f"{bindir}:{os.environ['PATH']}"},
    )
    assert result.returncode == 0, result.stdout + result.stderr
    log = root / "systemctl.log"
    return [line.split() for line in log.read_text().splitlines()] if log.exists() else []


def test_the_guides_commands_for_more_than_one_service_install_instances_that_share(tmp_path: Path) -> None:
    """Section (f) of deploy/README.md, run: the template installed, one configuration per instance that
    shares the robots, a metrics port each, and the instances enabled; then (d)'s drop-in where the
    template reads it and each configuration naming where its instance gets the client file; then (e)'s
    client file per instance, naming where its instance gets the key."""
    import shlex

    import msgspec
    import zenoh

    from pepper_pomdp.cli import build_parser
    from pepper_pomdp.config import load_config

    install, acl, mtls = _fleet_blocks()
    etc = tmp_path / "etc"
    for folder in ("pepper-pomdp/zenoh", "default", "systemd/system"):
        (etc / folder).mkdir(parents=True)
    shutil.copy(REPO / "deploy" / "config" / "service.toml", etc / "pepper-pomdp" / "service.toml")
    shutil.copy(REPO / "deploy" / "zenoh" / "service-client-mtls.json5", etc / "pepper-pomdp" / "zenoh")

    calls = _run_as_root_on(tmp_path, install)
    assert (etc / "systemd" / "system" / TEMPLATE).read_text() == (SYSTEMD / TEMPLATE).read_text()
    assert ["enable", "--now", "pepper-pomdp@a.service", "pepper-pomdp@b.service"] in calls
    assert ["disable", "--now", "pepper-pomdp.service"] in calls  # the single service does not run beside them
    exec_start = _one(_parse_unit(SYSTEMD / TEMPLATE), "Service", "ExecStart")
    ports = set()
    for name in ("a", "b"):
        config = etc / "pepper-pomdp" / f"service-{name}.toml"
        assert f"/etc/pepper-pomdp/service-{name}.toml" == exec_start.split("--config ")[1].split()[0].replace(
            "%i", name
        )
        assert load_config(config).fleet.share is True
        (line,) = (etc / "default" / f"pepper-pomdp-{name}").read_text().splitlines()
        variable, _, flags = line.partition("=")
        assert variable == "PEPPER_SERVICE_ARGS" and "-/etc/default/pepper-pomdp-%i" in _values(
            _parse_unit(SYSTEMD / TEMPLATE), "Service", "EnvironmentFile"
        )
        argv = shlex.split(exec_start.replace("%i", name).replace("$PEPPER_SERVICE_ARGS", flags))
        ports.add(build_parser(argv[1:]).parse_args(argv[1:]).metrics_listen)
    assert len(ports) == 2  # one metrics port each

    _run_as_root_on(tmp_path, acl)
    dropin = etc / "systemd" / "system" / f"{TEMPLATE}.d" / "zenoh-acl.conf"
    assert dropin.read_text() == (SYSTEMD / "dropins" / "pepper-pomdp-acl.conf").read_text()
    (credential,) = _values(_parse_unit(dropin), "Service", "LoadCredential")
    for name in ("a", "b"):
        settings = msgspec.toml.decode((etc / "pepper-pomdp" / f"service-{name}.toml").read_bytes())
        # systemd puts an instance's credentials in /run/credentials/<its unit's full name>/
        assert settings["zenoh"]["config"] == f"/run/credentials/pepper-pomdp@{name}.service/{credential.split(':')[0]}"
        assert settings["fleet"]["share"] is True

    _run_as_root_on(tmp_path, mtls)
    (key,) = _values(_parse_unit(SYSTEMD / "dropins" / "pepper-pomdp-mtls.conf"), "Service", "LoadCredential")
    for name in ("a", "b"):
        client = etc / "pepper-pomdp" / "zenoh" / f"service-client-mtls-{name}.json5"
        zconf = zenoh.Config.from_file(str(client))
        landed = f"/run/credentials/pepper-pomdp@{name}.service/{key.split(':')[0]}"
        assert json.loads(zconf.get_json("transport/link/tls/connect_private_key")) == landed
        settings = msgspec.toml.decode((etc / "pepper-pomdp" / f"service-{name}.toml").read_bytes())
        assert settings["zenoh"]["config"] == str(client)  # /etc/... on the host: here, the scratch /etc
