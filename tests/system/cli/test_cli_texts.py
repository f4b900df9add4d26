"""What both commands say to a person: shell completion, --help as plain text, the model's notes once.

Completion is argcomplete's protocol, driven as bash's completion function
drives it (``COMP_LINE``, ``COMP_POINT``, ``_ARGCOMPLETE``), with the answer
written to a file instead of bash's file descriptor 8.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(60)

BIN = Path(sys.executable).parent
ENV = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}


def _complete(tmp_path: Path, line: str) -> list[str]:
    out = tmp_path / "completions"
    command = line.split()[0]
    env = {
        **ENV,
        "COMP_LINE": line,
        "COMP_POINT": str(len(line)),
        "_ARGCOMPLETE": "1",
        "_ARGCOMPLETE_IFS": "\n",
        "_ARGCOMPLETE_STDOUT_FILENAME": str(out),
    }
    result = subprocess.run([str(BIN / command)], env=env, capture_output=True, text=True, timeout=50, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    return [word.strip() for word in out.read_text().split("\n") if word.strip()]


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("pepper-pomdp rou", {"router"}),
        ("pepper-pomdp init ", {"service", "bridge", "robot", "secured"}),
        ("pepper-pomdp router --config ", {"plain", "acl", "mtls", "fleet-a", "fleet-b"}),
        ("pepper-pomdp serve --view-l", {"--view-listen"}),
        ("pepper-bridge --robot-", {"--robot-url", "--robot-user", "--robot-side"}),
    ],
)
def test_completion(tmp_path: Path, line: str, expected: set[str]) -> None:
    assert expected <= set(_complete(tmp_path, line))


@pytest.mark.skipif(shutil.which("bash") is None, reason="bash is not installed")
@pytest.mark.parametrize("command", ["pepper-pomdp", "pepper-bridge"])
def test_the_documented_registration_works_in_bash(command: str) -> None:
    """README's line, as written, in bash."""
    script = f'eval "$(register-python-argcomplete {command})" && complete -p {command}'
    result = subprocess.run(["bash", "-c", script], env=ENV, capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stderr
    assert f"_python_argcomplete {command}" in result.stdout


@pytest.mark.skipif(shutil.which("zsh") is None, reason="zsh is not installed")
def test_the_documented_registration_works_in_zsh() -> None:
    script = 'autoload -U compinit && compinit -u && eval "$(register-python-argcomplete pepper-pomdp)"'
    result = subprocess.run(["zsh", "-c", script], env=ENV, capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stderr


def _help(*command: str) -> str:
    result = subprocess.run(
        [sys.executable, "-m", "pepper_pomdp", *command, "--help"], capture_output=True, text=True, timeout=50
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_bench_help_is_plain_text() -> None:
    text = _help("bench")
    assert "``" not in text and "**" not in text
    assert "1. Latency:" in text and "the service (serve)" in text


@pytest.mark.parametrize("command", ["evaluate", "router", "init", "demo", "virtual-pepper"])
def test_help_has_no_markup(command: str) -> None:
    text = _help(command)
    assert "``" not in text and "%%" not in text


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    result = subprocess.run([sys.executable, "-m", "pepper_pomdp", *args], capture_output=True, text=True, timeout=50)
    assert result.returncode == 0, result.stderr
    return result


def test_model_notes_only_when_asked_and_then_once() -> None:
    quiet = _run("evaluate", "paper", "random", "--episodes", "10")
    assert "rescaled rows" not in quiet.stderr
    asked = _run("--log-level", "info", "evaluate", "paper", "random", "--episodes", "10")
    assert len([line for line in asked.stderr.splitlines() if "rescaled rows" in line]) == 1
