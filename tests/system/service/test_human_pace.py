"""The paper's dialogue played by people who do not wait, through ``benchmarks/human_pace.py``.

Four sessions at once, each its own robot id with its own virtual Pepper
and bridge against one service: people who act 0.8-1.2 s after their
previous act, without waiting for Pepper's reply, and who pat the robot's
head 0.9 s after "Thank you." (late in the range of pats that go with the
words). The benchmark's own run, with its whole range of timing, is
``make bench``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.support.naoqi_robot import require_qi
from tests.support.paper import PAPER_ACTIONS

require_qi()  # the virtual Pepper runs on libqi

SCRIPT = Path(__file__).resolve().parents[3] / "benchmarks" / "human_pace.py"
ACTS = ("far", "near", "hello", "face", "thanks", "pat", "leave")


@pytest.fixture(scope="module")
def quick_people() -> list[dict[str, Any]]:
    proc = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "--json",
            "--sessions",
            "4",
            "--paper-sessions",
            "0",
            "--concurrency",
            "4",
            "--people",
            "impatient",
            "--gap",
            "0.8",
            "1.2",
            "--pat",
            "0.9",
            "0.9",
            "--seed",
            "19",
        ],
        capture_output=True,
        text=True,
        timeout=140,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    sessions: list[dict[str, Any]] = json.loads(proc.stdout)["human_pace"]["sessions_detail"]
    return sessions


@pytest.mark.timeout(150)
def test_every_act_reaches_the_robot_and_every_session_ends(quick_people: list[dict[str, Any]]) -> None:
    assert len(quick_people) == 4
    for session in quick_people:
        draw = session["draw"]
        assert not draw["patient"] and all(0.8 <= gap <= 1.2 for gap in draw["gaps"]) and draw["pat"] == 0.9
        # The robot perceived every act (so what follows measures the service, not lost input) ...
        assert [act for act in ACTS if session["events"][act] is None] == [], session
        assert session["undelivered"] == [], session
        # ... and Pepper said goodbye when the user left.
        assert session["finished"] and session["actions"][-1] == "End", session


@pytest.mark.timeout(150)
def test_people_who_do_not_wait_get_the_papers_six_actions(quick_people: list[dict[str, Any]]) -> None:
    wrong = {s["robot"]: (s["actions"], s["draw"]["gaps"]) for s in quick_people if s["actions"] != PAPER_ACTIONS}
    assert wrong == {}
