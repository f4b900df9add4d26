"""One robot's dialogue on an alpha-vector policy: the service acts on a solver's policy file as on a Q table."""

from __future__ import annotations

import json
from pathlib import Path

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.robot import Publish, RobotDialogue
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.io.policy_file import save_policy
from pepper_pomdp.pomdp.solvers import PointBased, solve_model
from pepper_pomdp.schemas import keys
from tests.unit.dialogue.test_robot_dialogue import Clock, put


def test_a_robot_asks_when_unsure_under_the_solvers_policy(tmp_path: Path) -> None:
    policy_path = tmp_path / "asking.policy"
    save_policy(solve_model(load_model("asking"), PointBased(time_limit=30, max_trials=40)), policy_path)
    config = parse_config(
        f'model = "asking"\npolicy = "{policy_path}"\n[turns]\nwindow = 0.5\ncommand_timeout = 2.0\n'
        '[actions.Ask]\nsay = "How are you feeling?"\n'.encode(),
        "test.toml",
    )
    dialogue = RobotDialogue(
        "r1", config, *load_brain(config), clock=lambda: 1_700_000_000.0, new_id=CommandIds("test")
    )
    clock = Clock()

    def said(out: list[Publish]) -> list[tuple[object, object]]:
        return [(c["action"], c["say"]) for c in (json.loads(p.payload) for p in out if p.key == keys.command("r1"))]

    assert said(put(dialogue, clock, "distance", {"band": "near"}))[0][0] == "Speak to"
    put(dialogue, clock, "emotion", {"label": "sad"})
    assert said(dialogue.poll(clock.tick(0.6))) == [("Ask", "How are you feeling?")]
