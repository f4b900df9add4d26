"""Long offline work says how far it is when nobody watches a terminal: a line every few seconds.

Run with stderr on a pipe (as in a log or CI) and ``PEPPER_PROGRESS_INTERVAL``
shortened so that a few seconds of work show several lines.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(120)

ENV = {**os.environ, "PEPPER_PROGRESS_INTERVAL": "0.2"}


def _run(*args: str, interval: str = "0.2") -> subprocess.CompletedProcess[str]:
    result = subprocess.run(
        [sys.executable, "-m", "pepper_pomdp", *args],
        capture_output=True,
        text=True,
        timeout=100,
        env={**ENV, "PEPPER_PROGRESS_INTERVAL": interval},
    )
    assert result.returncode == 0, result.stderr
    return result


def test_simulate_users_and_learn_on_a_large_input_print_progress_lines(tmp_path: Path) -> None:
    users = tmp_path / "users"
    made = _run("simulate-users", "--sessions", "250", "-o", str(users))
    assert re.search(r"^simulate-users: \d+/250 sessions \(\d+%\), \d+ s$", made.stderr, re.MULTILINE), made.stderr
    learned = _run("learn", str(users), "-o", str(tmp_path / "learned.toml"), "--restarts", "4")
    lines = re.findall(r"^learn: \d+/8 starts \(\d+%\).*EM iteration \d+, \d+ s$", learned.stderr, re.MULTILINE)
    assert lines, learned.stderr
    # Plain lines, no bar redrawn with carriage returns, and nothing of it on stdout.
    assert "\r" not in learned.stderr
    assert "learn:" not in learned.stdout and learned.stdout.startswith("wrote ")


def test_evaluate_prints_progress_lines(tmp_path: Path) -> None:
    """A line every interval, also while one batch of episodes runs (the paper's model is one batch)."""
    result = _run("evaluate", "paper", "random", "--episodes", "8000", "--horizon", "100", interval="0.05")
    assert "\r" not in result.stderr
    assert re.search(r"^evaluate \w+: \d+/8000 episodes \(\d+%\), \d+ s$", result.stderr, re.MULTILINE), result.stderr
    assert "mean discounted return" in result.stdout and "episodes (" not in result.stdout


def test_short_work_prints_no_progress_line(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "pepper_pomdp", "simulate-users", "--sessions", "3", "-o", str(tmp_path / "few")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "simulate-users:" not in result.stderr
