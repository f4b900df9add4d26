"""The commands README.md and deploy/README.md give for the router, init, the demo and completion, as written.

Each block is read from the documents and run by bash, with what a test
machine must change and nothing else: ``/etc/`` is a folder of the test,
``/opt/pepper-pomdp/src/`` this checkout and ``/opt/pepper-pomdp/venv/bin/``
this interpreter's; ``sudo`` runs its command; ``systemctl`` and ``docker``
are stand-ins that check what they are given (the unit file is in place;
``docker compose -f FILE up`` becomes ``docker-compose -f FILE config``, as
there is no engine here). Programs that run until stopped run until they
say they are ready, on free ports. A line of those kinds that no test here
runs fails ``test_every_such_command_is_run_here``.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.processes import Process
from tests.support.zenoh_router_proc import free_port

pytest.importorskip("zenoh")

pytestmark = pytest.mark.timeout(90)

REPO = Path(__file__).resolve().parents[3]
DOCS = {"README.md": REPO / "README.md", "deploy/README.md": REPO / "deploy" / "README.md"}
BIN = Path(sys.executable).parent
#: What marks a command line as one of the first hour's.
KINDS = re.compile(r"pepper-router|pepper-pomdp (?:router|init)|compose\.demo\.yaml|register-python-argcomplete")


def _blocks(doc: str) -> list[str]:
    return re.findall(r"^```sh\n(.*?)^```", DOCS[doc].read_text(encoding="utf-8"), re.MULTILINE | re.DOTALL)


def _block(doc: str, *anchors: str) -> str:
    """The one sh block of ``doc`` that holds every anchor."""
    found = [b for b in _blocks(doc) if all(a in b for a in anchors)]
    assert len(found) == 1, f"{doc}: {len(found)} blocks hold {anchors}"
    return found[0]


def _commands(block: str) -> list[str]:
    """A block's command lines: comments and blank lines left out, continuations joined."""
    text = block.replace("\\\n", " ")
    return [line.split("  #")[0].strip() for line in text.splitlines() if line.strip() and not line.startswith("#")]


#: The blocks the tests below run, by document and anchor: what test_every_such_command_is_run_here
#: counts as run (each test runs every line of its block of these kinds).
RUN = [
    (
        "deploy/README.md",
        "pepper-router.service /etc/systemd/system/\nsudo systemctl daemon-reload\nsudo systemctl enable --now",
    ),
    ("deploy/README.md", "pepper-router-acl.conf"),
    ("deploy/README.md", "pepper-router-mtls.conf"),
    ("deploy/README.md", "PEPPER_ROUTER_ARGS="),
    ("deploy/README.md", "router --config plain --listen"),
    ("deploy/README.md", "pepper-pomdp init secured"),
    ("deploy/README.md", "compose.demo.yaml up"),
    ("README.md", "pepper-pomdp init secured"),
    ("README.md", "register-python-argcomplete"),
]


# --- bash with stand-ins ------------------------------------------------------------------------

STANDINS = {
    "systemctl": """#!/bin/sh
echo "systemctl $*" >> "$ROOT/calls"
case "$1" in
  daemon-reload) exit 0 ;;
  enable|restart|start|status)
    for unit in "$@"; do
      case "$unit" in *.service) [ -f "$ROOT/etc/systemd/system/$unit" ] || { echo "no unit $unit" >&2; exit 1; } ;; esac
    done ;;
esac
""",
    "docker": """#!/bin/sh
echo "docker $*" >> "$ROOT/calls"
if [ "$1" = compose ]; then
  shift; file=""
  while [ $# -gt 0 ]; do case "$1" in -f) file=$2; shift 2 ;; *) shift ;; esac; done
  exec docker-compose -f "$file" config -q
fi
""",
}


def _bash(block: str, root: Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    for folder in ("etc/systemd/system", "etc/default"):  # what every host has
        (root / folder).mkdir(parents=True, exist_ok=True)
    stubs = root / "stubs"
    stubs.mkdir(exist_ok=True)
    for name, text in STANDINS.items():
        (stubs / name).write_text(text)
        (stubs / name).chmod(0o755)
    text = (
        block.replace("/opt/pepper-pomdp/venv/bin/", f"{BIN}/")
        .replace("/opt/pepper-pomdp/src/", f"{REPO}/")
        .replace("/etc/", f"{root}/etc/")
    )
    script = 'sudo() { "$@"; }\nset -e\n' + text
    env = {**os.environ, "ROOT": str(root), "PATH": f"{stubs}:{BIN}:{os.environ['PATH']}"}
    result = subprocess.run(
        ["bash", "-c", script], capture_output=True, text=True, timeout=60, env=env, cwd=cwd or root
    )
    assert result.returncode == 0, f"{text}\n--- stderr:\n{result.stderr}"
    return result


def _calls(root: Path) -> list[str]:
    return (root / "calls").read_text().splitlines() if (root / "calls").exists() else []


# --- deploy/README.md, section 2 and 3: the router unit ------------------------------------------


@pytest.mark.parametrize(
    ("anchor", "dropin"),
    [
        ("pepper-router.service /etc/systemd/system/\nsudo systemctl daemon-reload\nsudo systemctl enable --now", None),
        ("pepper-router-acl.conf", "pepper-router-acl.conf"),
        ("pepper-router-mtls.conf", "pepper-router-mtls.conf"),
    ],
    ids=["plain", "acl", "mtls"],
)
def test_router_unit_installs(tmp_path: Path, anchor: str, dropin: str | None) -> None:
    root = tmp_path
    block = _block("deploy/README.md", anchor)
    (root / "etc" / "pepper-pomdp" / "zenoh").mkdir(parents=True)  # (d) and (e) made it before
    _bash(block, root)
    unit = root / "etc" / "systemd" / "system" / "pepper-router.service"
    assert unit.read_text() == (REPO / "deploy" / "systemd" / "pepper-router.service").read_text()
    if dropin is not None:
        name = "zenoh-acl.conf" if "acl" in dropin else "zenoh-mtls.conf"
        installed = root / "etc" / "systemd" / "system" / "pepper-router.service.d" / name
        assert installed.read_text() == (REPO / "deploy" / "systemd" / "dropins" / dropin).read_text()
    assert "systemctl daemon-reload" in _calls(root)
    assert any(c.startswith("systemctl enable") and "pepper-router.service" in c for c in _calls(root))


def test_router_unit_starts_with_the_installed_file(tmp_path: Path) -> None:
    """What the plain unit's ExecStart runs, on the file (b) installs: a free port instead of 7447."""
    _bash(
        _block("deploy/README.md", "pepper-router.service /etc/systemd/system/\nsudo systemctl daemon-reload"), tmp_path
    )
    unit = (tmp_path / "etc" / "systemd" / "system" / "pepper-router.service").read_text()
    (exec_start,) = re.findall(r"^ExecStart=(.+)$", unit, re.MULTILINE)
    argv = shlex.split(
        exec_start.replace("$PEPPER_ROUTER_ARGS", "")
        .replace("/opt/pepper-pomdp/venv/bin/", f"{BIN}/")
        .replace("/etc/", f"{tmp_path}/etc/")
    )
    router = Process([*argv, "--listen", f"tcp/127.0.0.1:{free_port()}"], ready="listening on")
    router.stop()
    assert router.proc.returncode == 0


def test_fleet_router_is_selected_by_the_environment_file(tmp_path: Path) -> None:
    block = _block("deploy/README.md", "PEPPER_ROUTER_ARGS=")
    (tmp_path / "etc" / "systemd" / "system").mkdir(parents=True)
    shutil.copy(REPO / "deploy" / "systemd" / "pepper-router.service", tmp_path / "etc" / "systemd" / "system")
    _bash(block, tmp_path)
    line = (tmp_path / "etc" / "default" / "pepper-router").read_text().strip()
    assert line == f"PEPPER_ROUTER_ARGS=--config {tmp_path}/etc/pepper-pomdp/zenoh/router-fleet-b.json5"
    # What the unit then runs: its ExecStart with these flags after it (the later --config wins).
    from pepper_pomdp.cli import build_parser

    argv = ["router", "--config", "/etc/pepper-pomdp/zenoh/router.json5", *line.partition("=")[2].split()]
    assert build_parser(argv).parse_args(argv).config.endswith("/etc/pepper-pomdp/zenoh/router-fleet-b.json5")
    assert "systemctl restart pepper-router.service" in _calls(tmp_path)


def test_router_by_hand(tmp_path: Path) -> None:
    (line,) = _commands(_block("deploy/README.md", "router --config plain --listen"))
    port = free_port()
    argv = shlex.split(line.replace("/opt/pepper-pomdp/venv/bin/", f"{BIN}/").replace(":7447", f":{port}"))
    router = Process(argv, ready=f"listening on tcp/127.0.0.1:{port}")
    router.stop()
    assert router.proc.returncode == 0


# --- init: deploy/README.md (e) and README.md ------------------------------------------------------


def _first_hour(doc: str, block: str, tmp_path: Path, secured: str, scheme: str) -> None:
    """Run the init lines of ``block``, then its router and service as written on a free port."""
    lines = _commands(block)
    init = [line for line in lines if line.startswith("pepper-pomdp init")]
    _bash("\n".join(init) + "\n", tmp_path)
    port = free_port()
    started: list[Process] = []
    try:
        for line in lines:
            argv = shlex.split(line)
            if argv[:2] == ["pepper-pomdp", "router"]:
                started.append(
                    Process(
                        [str(BIN / argv[0]), *argv[1:], "--listen", f"{scheme}/127.0.0.1:{port}"],
                        ready="listening on",
                        cwd=tmp_path,
                    )
                )
            elif argv[:2] == ["pepper-pomdp", "serve"]:
                started.append(
                    Process(
                        [str(BIN / argv[0]), *argv[1:], "--connect", f"{scheme}/127.0.0.1:{port}"],
                        ready="service ready",
                        cwd=tmp_path,
                    )
                )
            elif argv[0] == "pepper-bridge":
                started.append(
                    Process(
                        [str(BIN / argv[0]), *argv[1:], "--connect", f"{scheme}/127.0.0.1:{port}"],
                        ready="bridge ready",
                        cwd=tmp_path,
                    )
                )
            else:
                continue
    finally:
        for process in reversed(started):
            process.stop()
    assert (tmp_path / secured / "router.json5").is_file()


def test_readme_first_hour(tmp_path: Path) -> None:
    block = _block("README.md", "pepper-pomdp init secured")
    lines = _commands(block)
    _first_hour("README.md", block, tmp_path, "pepper-secured", "tcp")
    from pepper_pomdp.config import load_config

    load_config(tmp_path / "service.toml")  # init service's file, beside the secured set
    (compose,) = [line for line in lines if "compose.demo.yaml" in line]
    if shutil.which("docker-compose") is None:
        pytest.skip("docker-compose is not installed (apt-get install docker-compose)")
    _bash(compose + "\n", tmp_path, cwd=REPO)
    assert any("compose.demo.yaml up --build" in c for c in _calls(tmp_path))


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")
def test_deploy_guide_mtls_on_one_machine(tmp_path: Path) -> None:
    block = _block("deploy/README.md", "pepper-pomdp init secured")
    _first_hour("deploy/README.md", block, tmp_path, "pepper-secured", "tls")


def test_demo_compose_command(tmp_path: Path) -> None:
    if shutil.which("docker-compose") is None:
        pytest.skip("docker-compose is not installed (apt-get install docker-compose)")
    block = _block("deploy/README.md", "compose.demo.yaml up")
    _bash(block, tmp_path, cwd=REPO)
    assert _calls(tmp_path) == ["docker compose -f deploy/docker/compose.demo.yaml up --build"]


def test_image_runs_the_router() -> None:
    """deploy/README.md's docker run line: what follows the image is a router command line the CLI takes."""
    (line,) = re.findall(r"`(docker run [^`]*pepper-pomdp router[^`]*)`", DOCS["deploy/README.md"].read_text())
    argv = shlex.split(line)
    command = argv[argv.index("pepper-pomdp") + 1 :]
    from pepper_pomdp.cli import build_parser

    args = build_parser(command).parse_args(command)
    assert args.config == "plain"


# --- completion: README.md -----------------------------------------------------------------------


@pytest.mark.skipif(shutil.which("bash") is None, reason="bash is not installed")
def test_completion_lines(tmp_path: Path) -> None:
    block = _block("README.md", "register-python-argcomplete")
    result = _bash(block + "complete -p pepper-pomdp pepper-bridge\n", tmp_path)
    assert "_python_argcomplete pepper-pomdp" in result.stdout
    assert "_python_argcomplete pepper-bridge" in result.stdout


# --- every such line is one of these --------------------------------------------------------------


def test_every_such_command_is_run_here() -> None:
    """Every line of those kinds in README.md and deploy/README.md is a line of a block that a test
    here runs (the pages of docs/ have tests of their own)."""
    blocks = [b for doc in DOCS for b in _blocks(doc)]
    wanted = {line for block in blocks for line in _commands(block) if KINDS.search(line)}
    ran = {line for doc, anchor in RUN for line in _commands(_block(doc, anchor))}
    missing = wanted - ran
    assert not missing, "commands of the documents that no test runs:\n" + "\n".join(sorted(missing))
