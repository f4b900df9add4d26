"""Every command block of README.md, docs/ and deploy/README.md, run as written.

Blocks are found and their markers read by ``tests.support.docs_blocks``
(its docstring lists the markers). Each group of blocks runs in bash in a
scratch folder that links every top-level entry of the checkout (so
``.venv/bin/pepper-pomdp``, ``service/models/paper.toml`` and
``deploy/...`` are where the page says, and what a command writes stays in
the scratch folder), with the checkout's ``.venv/bin`` first on ``PATH``.
Where ``unshare`` may make namespaces, a group runs in a network and a
process namespace of its own, so that its service may listen on
``tcp/127.0.0.1:7447`` as the documents say, whatever else runs on this
machine, and nothing it started outlives it; elsewhere a group with a
background block is skipped while a port the documents use is taken.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.docs_blocks import Block, all_blocks, check_deferral, deferred_to, groups
from tests.support.paths import REPO

pytestmark = pytest.mark.timeout(150)

BIN = Path(sys.executable).parent
GROUPS = groups(all_blocks())
#: Seconds a background block has to say it is ready, and a group to finish.
READY_TIMEOUT = 60
GROUP_TIMEOUT = 120

DRIVER = r"""
set -u
ip link set lo up 2>/dev/null || true
set -m  # each background block in a process group of its own, so that it can be stopped whole
started=()
stop() {
  for pid in "${started[@]}"; do kill -TERM -- "-$pid" 2>/dev/null; done
  for pid in "${started[@]}"; do
    for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL -- "-$pid" 2>/dev/null
  done
}
trap stop EXIT
ready() {  # LOG PID TEXT: wait until LOG holds TEXT, while PID runs
  local end=$((SECONDS + READY_TIMEOUT))
  until grep -qF -- "$3" "$1"; do
    if ! kill -0 "$2" 2>/dev/null; then echo "--- $1 exited before printing '$3':"; cat "$1"; return 1; fi
    if [ "$SECONDS" -ge "$end" ]; then echo "--- no '$3' from $1 within $READY_TIMEOUT s:"; cat "$1"; return 1; fi
    sleep 0.1
  done
}
"""


def _namespace() -> list[str]:
    """``unshare`` into a network namespace of our own, when this machine allows it."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:  # ip brings its loopback up
        return []
    # A pid namespace too, with unshare's child as its init: when the group is killed (a timeout),
    # whatever it started goes with it.
    command = ["unshare", "-rn", "--pid", "--fork", "--kill-child"]
    probe = subprocess.run([*command, "true"], capture_output=True)
    return command if probe.returncode == 0 else []


NAMESPACE = _namespace()


#: The ports the documents' programs listen on by default: zenoh, the view, metrics, NAOqi, the line protocol.
PORTS = (7447, 8470, 9464, 9559, 9600)


def _ports_taken() -> list[int]:
    taken = []
    for port in PORTS:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                taken.append(port)
    return taken


def _kill_session(session: int) -> None:
    """SIGKILL every process of the session the group's driver leads (its background blocks included)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == session:  # the fields after the name: state, ppid, pgrp, session
            with contextlib.suppress(ProcessLookupError):
                os.kill(int(stat.parent.name), signal.SIGKILL)


def _scratch(tmp_path: Path) -> Path:
    """A folder that looks like the checkout: each top-level entry a link to it."""
    work = tmp_path / "work"
    work.mkdir()
    for entry in REPO.iterdir():
        if entry.name not in {".git", "build"} and not entry.name.endswith(".egg-info"):
            (work / entry.name).symlink_to(entry)
    return work


def _driver(group: list[Block], work: Path) -> str:
    lines = [DRIVER, f"READY_TIMEOUT={READY_TIMEOUT}", f"cd {shlex.quote(str(work))}"]
    for number, block in enumerate(group):
        script = work.parent / f"block{number}.sh"
        script.write_text(block.script(), encoding="utf-8")
        log = shlex.quote(str(work.parent / f"block{number}.log"))
        name = shlex.quote(block.name)
        if "background" in block.options:
            lines += [
                f"bash -x {shlex.quote(str(script))} > {log} 2>&1 &",
                f"pid{number}=$!",
                "started+=($!)",
                f"ready {log} $! {shlex.quote(block.options['ready'])} || {{ echo 'in '{name}; exit 1; }}",
            ]
        else:
            lines += [
                f"bash -e -x {shlex.quote(str(script))} > {log} 2>&1 < /dev/null"
                f" || {{ status=$?; echo '--- '{name}' failed ('$status'):'; cat {log}; exit 1; }}"
            ]
    for number, block in enumerate(group):  # what the background blocks show once the others are done
        if "expect" in block.options:
            log = shlex.quote(str(work.parent / f"block{number}.log"))
            expect = shlex.quote(block.options["expect"])
            lines.append(f"ready {log} $pid{number} {expect} || {{ echo 'in '{shlex.quote(block.name)}; exit 1; }}")
    return "\n".join(lines) + "\n"


def _needs_qi(group: list[Block]) -> bool:
    """The virtual Pepper, the bridge and the demo run on libqi (PyPI has it for Linux x86_64 only)."""
    words = {word for block in group for line in block.commands() for word in shlex.split(line, comments=True)}
    return bool({".venv/bin/pepper-bridge", "virtual-pepper", "demo", "make"} & words)


def _run(group: list[Block], tmp_path: Path) -> None:
    if _needs_qi(group) and importlib.util.find_spec("qi") is None:
        pytest.skip("needs the qi package (libqi), which PyPI has for Linux x86_64 and CPython 3.10-3.12 only")
    taken = _ports_taken() if not NAMESPACE and any("background" in b.options for b in group) else []
    if taken:
        pytest.skip(f"ports {taken} of 127.0.0.1 are taken here, and no network namespace can be made")
    work = _scratch(tmp_path)
    cache = tmp_path.parent.parent / "docs-cache"  # one policy cache for the whole session
    env = {
        **os.environ,
        "PATH": f"{REPO / '.venv' / 'bin'}:{BIN}:{os.environ['PATH']}",
        "XDG_CACHE_HOME": str(cache),
        "PYTHONUNBUFFERED": "1",
        "QI_LOG_LEVEL": "error",
    }
    env.pop("VIRTUAL_ENV", None)
    driver = tmp_path / "driver.sh"
    driver.write_text(_driver(group, work), encoding="utf-8")
    proc = subprocess.Popen(
        [*NAMESPACE, "bash", str(driver)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        start_new_session=True,
    )
    try:
        output, _ = proc.communicate(timeout=GROUP_TIMEOUT)
    except subprocess.TimeoutExpired:
        _kill_session(proc.pid)
        output, _ = proc.communicate()
        pytest.fail(f"{group[0].name}: not done within {GROUP_TIMEOUT} s\n{output}")
    assert proc.returncode == 0, output


def _group_id(group: list[Block]) -> str:
    return group[0].name + (f"+{len(group) - 1}" if len(group) > 1 else "")


@pytest.mark.parametrize("group", GROUPS, ids=[_group_id(g) for g in GROUPS])
def test_the_block_runs_as_written(group: list[Block], tmp_path: Path) -> None:
    first = group[0]
    if "skip" in first.options:
        pytest.skip(f"{first.name}: {first.options['reason']}")
    by = deferred_to(first)
    if by is not None:
        for block in group:
            check_deferral(block, deferred_to(block) or by)
        return
    _run(group, tmp_path)


def test_the_pages_have_blocks_and_every_marker_is_understood() -> None:
    """Parsing the markers raised nothing (collection did); and each page that holds commands is read."""
    pages = {block.page for group in GROUPS for block in group}
    assert {"README.md", "docs/service.md", "docs/models.md", "deploy/README.md"} <= pages


@pytest.mark.parametrize(("expect", "holds"), [("hello", True), ("goodbye", False)])
def test_a_background_block_must_print_what_it_expects(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, expect: str, holds: bool
) -> None:
    """The runner itself: a group fails when a background block never prints its ``expect``."""
    monkeypatch.setattr(sys.modules[__name__], "READY_TIMEOUT", 2)
    options = {"background": "", "ready": "up", "expect": expect}
    group = [
        Block("x.md", 1, "sh", "sh -c 'echo up; sleep 0.5; echo hello; sleep 30'\n", options),
        Block("x.md", 5, "sh", "true\n", {"after": "previous"}),
    ]
    if holds:
        _run(group, tmp_path)
    else:
        with pytest.raises(AssertionError, match="no 'goodbye'"):
            _run(group, tmp_path)
