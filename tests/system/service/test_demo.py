"""`make demo` as a new user sees it: the whole loop, the paper's scenario, exit 0."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tests.support.naoqi_robot import require_qi
from tests.support.zenoh_probe import free_port

require_qi()  # the virtual Pepper runs on libqi


@pytest.mark.timeout(150)
def test_the_demo_plays_the_papers_scenario_and_exits_0() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "pepper_pomdp", "demo", "--time-scale", "0.5", "--zenoh-port", str(free_port())],
        capture_output=True,
        text=True,
        timeout=140,
        env={k: v for k, v in os.environ.items() if k != "QI_LOG_LEVEL"},  # as a new user runs it
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert "Pepper did: Call, Speak to, Greet, Cheer, Shy, End (as in the paper's Table 1)" in out
    # Turn by turn: what the user did, what Pepper observed, the beliefs, what Pepper said and did.
    # Cause comes before effect; a decision and the robot carrying it out arrive by two
    # paths, so only their place between the observation and the next turn is fixed.
    chain = [
        "user      turn 1: a user stands far away",
        "observed  distance 3.0 m",
        "pepper    says 'Come on, here!'",
        "user      turn 2",
        'pepper    says "Let\'s talk with me."',
        "user      turn 3",
        "observed  speech: 'hello'",
        "pepper    says 'Hello.'",
        "user      turn 4",
        "observed  face: sad",
        "pepper    plays animations/Stand/Waiting/FunnyDancer_1",
        "user      turn 5",
        "observed  speech: 'thank you'",
        "pepper    says 'I am shy'",
        "user      turn 6: the user walks away",
        "pepper    says 'Goodbye.'",
    ]
    positions = [out.find(text) for text in chain]
    assert -1 not in positions, [t for t, p in zip(chain, positions, strict=True) if p == -1]
    assert positions == sorted(positions), out
    decisions = [
        ("-> Call", "observed  distance 3.0 m", "user      turn 2"),
        ("-> Speak to", "user      turn 2", "user      turn 3"),
        ("-> Greet", "observed  speech: 'hello'", "user      turn 4"),
        ("-> Cheer", "observed  face: sad", "user      turn 5"),
        ("-> Shy", "observed  touch: head", "user      turn 6"),
        ("-> End", "user      turn 6", "Pepper did:"),
    ]
    for decision, after, before in decisions:
        assert out.find(after) < out.find(decision) < out.find(before), decision
    # Pepper answers "Thank you." at once; the pat that comes a second later is still part of
    # that turn (its belief), not a turn of its own.
    assert out.find("user      turn 5") < out.find("observed  touch: head") < out.find("user      turn 6")
    assert out.count("says 'I am shy'") == 1
    assert "Traceback" not in proc.stderr
    assert "qimessaging" not in proc.stdout + proc.stderr  # libqi's chatter stays out of the story
