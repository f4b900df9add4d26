"""docs/robot.md's "On the robot itself" route, with its commands as written: the paper's six actions.

The robot side runs from a copy of ``bridge_naoqi/__init__.py`` and
``bridge_naoqi/robot/`` (what the page says to copy onto the robot), on
this machine's Python 3 since there is no ``qi`` for Python 2.7 here, against
the virtual Pepper; the PC side is ``pepper-bridge --robot pepper
--robot-side HOST:PORT`` and the service ``pepper-pomdp serve``, each its
own process. The commands are read from the page, so that the page
cannot drift from what works; only the ports (and the bus the test owns)
are changed.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.naoqi_robot import python27, require_qi
from tests.support.paper import PAPER_ACTIONS, PAPER_SAYS
from tests.support.paths import REPO
from tests.support.processes import SCALE, Process, robot_calls, said, serve, service_config, virtual_pepper
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.timeout(180)


def readme_robot_commands() -> tuple[list[str], list[str]]:
    """The robot side's and the PC side's command lines of docs/robot.md's "On the robot itself"."""
    text = (REPO / "docs" / "robot.md").read_text(encoding="utf-8")
    section = text[text.index("**On the robot itself**") :]
    block = section[section.index("```sh") :]
    block = block[: block.index("```", 5)]
    lines = [line.strip() for line in block.splitlines()]
    robot = next(line for line in lines if line.startswith("python") and "bridge_naoqi.robot" in line)
    pc = next(line for line in lines if line.startswith("pepper-bridge"))
    return shlex.split(robot), shlex.split(pc)


def robot_tree(tmp_path: Path) -> Path:
    """What the page has one copy onto the robot: bridge_naoqi/__init__.py and bridge_naoqi/robot/."""
    root = tmp_path / "robot-home"
    (root / "bridge_naoqi").mkdir(parents=True)
    shutil.copy(REPO / "bridge_naoqi" / "__init__.py", root / "bridge_naoqi" / "__init__.py")
    shutil.copytree(
        REPO / "bridge_naoqi" / "robot",
        root / "bridge_naoqi" / "robot",
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
    )
    return root


def with_ports(argv: list[str], qi_port: int, line_port: int) -> list[str]:
    out = []
    for arg in argv:
        arg = re.sub(r"(127\.0\.0\.1):9559\b", rf"\g<1>:{qi_port}", arg)
        arg = re.sub(r"(127\.0\.0\.1):9600\b", rf"\g<1>:{line_port}", arg)
        out.append(arg)
    return out


def test_the_readme_commands_name_modules_that_exist() -> None:
    robot, pc = readme_robot_commands()
    assert robot[:3] == ["python", "-m", "bridge_naoqi.robot"], robot
    assert "--url" in robot and "--listen" in robot
    assert pc[:1] == ["pepper-bridge"] and "--robot-side" in pc


@pytest.mark.parametrize("interpreter", ["python3", "python2.7"])
def test_help_works_from_a_copied_tree(tmp_path: Path, interpreter: str) -> None:
    """``python -m bridge_naoqi.robot --help`` where only the copied files are (no qi needed for it)."""
    python = sys.executable if interpreter == "python3" else python27()
    if python is None:
        pytest.skip("no Python 2.7 interpreter (pyenv prefix 2.7.18 / python2.7)")
    robot, _ = readme_robot_commands()
    proc = subprocess.run(
        [python, *robot[1:3], "--help"],
        cwd=robot_tree(tmp_path),
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 0, proc.stderr
    assert "Usage: python -m bridge_naoqi.robot" in proc.stdout
    assert "hear_feedback" in proc.stdout  # the settings --set takes are listed


@pytest.fixture
def route(tmp_path: Path) -> Iterator[dict[str, object]]:
    require_qi()  # the virtual Pepper and the robot side's qi
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    qi_port, line_port = free_port(), free_port()
    started: list[Process] = []
    probe = None
    try:
        config = service_config(tmp_path / "service.toml")  # turn windows for a user played at SCALE
        started.append(serve("--config", str(config), "--listen", endpoint))
        probe = Probe(endpoint)
        pepper = virtual_pepper(qi_port, scenario=None)
        started.append(pepper)
        yield {
            "endpoint": endpoint,
            "qi_port": qi_port,
            "line_port": line_port,
            "pepper": pepper,
            "probe": probe,
            "started": started,
            "tree": robot_tree(tmp_path),
        }
    finally:
        for p in reversed(started):
            p.stop()
        if probe is not None:
            probe.close()


def test_the_robot_side_route_plays_the_papers_scenario(route: dict[str, object]) -> None:
    import qi

    robot, pc = readme_robot_commands()
    qi_port, line_port = int(route["qi_port"]), int(route["line_port"])  # type: ignore[call-overload]
    started: list[Process] = route["started"]  # type: ignore[assignment]
    pepper: Process = route["pepper"]  # type: ignore[assignment]
    probe: Probe = route["probe"]  # type: ignore[assignment]

    # on the robot, as written (its Python is this one: there is no qi for Python 2.7 here)
    robot_argv = [sys.executable, *with_ports(robot, qi_port, line_port)[1:]]
    robot_side = Process(robot_argv, ready='"type":"listening"', timeout=30, cwd=route["tree"])  # type: ignore[arg-type]
    started.append(robot_side)
    # the robot side's default vocabulary is empty: it is deaf until the PC side sends its own
    robot_side.wait_line(
        lambda line: "speech recognition is deaf: no vocabulary" in line, 15, what="the robot side saying it is deaf"
    )
    # on the PC, as written, on the test's bus
    bridge_bin = str(Path(sys.executable).with_name("pepper-bridge"))
    pc_argv = [bridge_bin, *with_ports(pc, qi_port, line_port)[1:], "--connect", str(route["endpoint"])]
    started.append(Process(pc_argv, ready="bridge ready", timeout=30))
    robot_side.wait_line(
        lambda line: "speech recognition on:" in line, 15, what="the PC side's vocabulary applied on the robot"
    )

    session = qi.Session()
    session.connect(f"tcp://127.0.0.1:{qi_port}")
    try:
        asr = session.service("VirtualPepperControl").state()["asr"]
        assert "hello" in asr["vocabulary"] and "thank you" in asr["vocabulary"], asr
        session.service("VirtualPepperControl").play("paper", SCALE)
    finally:
        session.close()
    pepper.wait_line(lambda line: '.say("Goodbye.")' in line, 60, what="the goodbye")
    deadline = time.monotonic() + 10
    while len(probe.actions("pepper")) < len(PAPER_ACTIONS) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert probe.actions("pepper") == PAPER_ACTIONS
    assert said(pepper) == PAPER_SAYS
    # Pepper showed that it heard "hello", "thank you" and the pat, at once
    assert len(robot_calls(pepper, "ALLeds.fadeRGB")) >= 1
