"""The strata controller: the paper's scenario and the nesting rules, on any names."""

from __future__ import annotations

import numpy as np
import pytest

from pepper_pomdp.errors import EvidenceError, ModelError
from pepper_pomdp.pomdp.io.model_file import load_model, parse_model
from pepper_pomdp.pomdp.solvers import train
from pepper_pomdp.pomdp.strata import StrataController
from pepper_pomdp.pomdp.updaters import NumpyUpdater

SCENARIO = [
    ({"distance": "far"}, "Call"),
    ({"distance": "near"}, "Speak to"),
    ({"speech": "greet"}, "Greet"),
    ({"emotion": "sad"}, "Cheer"),
    ({"speech": "happy", "touch": "head"}, "Shy"),
    ({"distance": "none"}, "End"),
]


@pytest.fixture(scope="module")
def paper():
    model = load_model()
    return model, train(model, seed=0)


def test_the_papers_scenario_chooses_table_1s_actions(paper) -> None:
    controller = StrataController(*paper)
    got = [controller.step(evidence) for evidence, _ in SCENARIO]
    assert [o.action for o in got] == [a for _, a in SCENARIO]
    assert [o.stratum for o in got] == ["distance", "distance", "dialogue", "dialogue", "dialogue", "distance"]
    # Turns 3-5 run the dialogue stratum; after End only the distance stratum is active.
    assert [r.stratum for r in got[3].reports] == ["distance", "dialogue"]
    assert [s.name for s in controller.active_strata()] == ["distance"]


def test_an_outcome_says_when_a_stratum_was_left_and_beliefs_are_not_writable(paper) -> None:
    controller = StrataController(*paper)
    got = [controller.step(evidence) for evidence, _ in SCENARIO]
    # Only End (the distance stratum's exit of the dialogue) leaves a stratum.
    assert [o.left for o in got] == [False, False, False, False, False, True]
    assert not any(o.impossible for o in got)
    report = got[3].reports[1]
    with pytest.raises(ValueError):  # read-only
        report.belief[0] = 1.0
    with pytest.raises(TypeError):  # the floats the controller updated with: a tuple, not its own list
        report.values[0] = 1.0  # type: ignore[index]
    belief = controller.belief("distance")  # the caller's own copy
    belief[0] = 42.0
    assert controller.belief("distance")[0] != 42.0
    before = controller.step({"distance": "far"}).reports[0]
    np.testing.assert_array_equal(before.belief, controller.belief("distance"))


def test_each_decision_names_the_next_best_action_and_its_value(paper) -> None:
    model, policy = paper
    controller = StrataController(model, policy)
    for evidence, _ in SCENARIO:
        outcome = controller.step(evidence)
        for report in outcome.reports:
            if not report.updated:
                assert report.runner_up is None
                continue
            stratum = model.stratum(report.stratum)
            values = policy[report.stratum].action_values(report.belief)
            order = sorted(range(len(values)), key=lambda i: (-values[i], i))
            assert report.action == stratum.actions[order[0]]
            assert report.runner_up == stratum.actions[order[1]]
            assert report.runner_up_value is not None and report.value is not None
            assert report.runner_up_value == pytest.approx(values[order[1]])
            assert report.runner_up_value <= report.value


def test_the_same_scenario_with_soft_evidence(paper) -> None:
    controller = StrataController(*paper)
    actions = [
        controller.step(e).action
        for e in (
            {"distance": "far"},
            {"distance": "near"},
            {"speech": {"greet": 0.7, "happy": 0.3}},
            {"emotion": [0.05, 0.02, 0.03, 0.05, 0.85]},
        )
    ]
    assert actions == ["Call", "Speak to", "Greet", "Cheer"]


def test_dialogue_modalities_are_ignored_until_the_dialogue_is_entered(paper) -> None:
    controller = StrataController(*paper)
    outcome = controller.step({"speech": "greet"})
    assert outcome.action is None and outcome.ignored == ("speech",)
    assert controller.listening_modalities() == {"distance"}


def test_bad_evidence_changes_nothing(paper) -> None:
    controller = StrataController(*paper)
    controller.step({"distance": "far"})
    before = controller.belief("distance")
    with pytest.raises(EvidenceError):
        controller.step({"distance": "very far"})
    np.testing.assert_array_equal(controller.belief("distance"), before)
    assert controller.turn == 1


def test_reentering_starts_from_the_initial_belief(paper) -> None:
    model, policy = paper
    controller = StrataController(model, policy)
    for evidence, _ in SCENARIO:
        controller.step(evidence)
    controller.step({"distance": "near"})
    np.testing.assert_array_equal(controller.belief("dialogue"), model.stratum("dialogue").b0)


# Three strata with names of their own: nothing in the controller knows the paper's.
THREE = """
[strata.door]
states = ["closed", "open"]
actions = ["wait", "enter", "leave"]
T = [[0.5, 0.5], [0.5, 0.5]]
R = [[1, -5, 5], [-1, 5, -5]]
[strata.door.modalities.door_sensor]
values = ["closed", "open"]
accuracy = 0.9

[strata.room]
parent = "door"
enter = "enter"
exit = "leave"
states = ["dark", "lit"]
actions = ["idle", "lamp", "sit"]
T = [[0.5, 0.5], [0.5, 0.5]]
R = [[-1, 5, -5], [-1, -5, 5]]
[strata.room.modalities.light]
values = ["dark", "lit"]
accuracy = 0.9

[strata.chair]
parent = "room"
enter = "sit"
exit = "lamp"
states = ["comfy", "hard"]
actions = ["stay", "cushion"]
T = [[0.5, 0.5], [0.5, 0.5]]
R = [[5, -5], [-5, 5]]
[strata.chair.modalities.feel]
values = ["comfy", "hard"]
accuracy = 0.9
"""


def test_any_tree_of_strata_with_its_own_names() -> None:
    model = parse_model(THREE, "three.toml")
    controller = StrataController(model, train(model, "qmdp"))
    steps = [
        ({"door_sensor": "open"}, "door", "enter"),
        ({"light": "lit"}, "room", "sit"),
        ({"feel": "hard"}, "chair", "cushion"),
        ({"light": "dark"}, "room", "lamp"),  # the room's exit for the chair
        ({"light": "lit"}, "room", "sit"),
        ({"door_sensor": "closed"}, "door", "leave"),
    ]
    for evidence, stratum, action in steps:
        outcome = controller.step(evidence)
        assert (outcome.stratum, outcome.action) == (stratum, action), evidence
    assert [s.name for s in controller.active_strata()] == ["door"]


def test_a_cassandra_stratum_first_acts_on_b0_as_sarsops_simulator_does() -> None:
    from pepper_pomdp.pomdp.io.cassandra import parse_cassandra
    from pepper_pomdp.pomdp.solvers import QMDP, solve_model
    from tests.unit.pomdp.test_pointbased import TIGER

    # Action 0 is now open-left: a silent action 0 before the first step would reset the
    # belief to uniform; the policy's choice at b0 is to listen, which the hearing sharpens.
    reordered = TIGER.replace("actions: listen open-left open-right", "actions: open-left listen open-right")
    model = parse_cassandra(reordered, "tiger.pomdp")
    policy = solve_model(model, QMDP())
    assert model.top.actions[policy[model.top.name].choose(model.top.b0)[0]] == "listen"
    outcome = StrataController(model, policy).step({"obs": "hear-left"})
    assert outcome.reports[0].belief[0] == pytest.approx(0.85)


def test_a_stratum_may_take_its_first_evidence_against_b0_itself() -> None:
    from pepper_pomdp.pomdp.solvers import QMDP, solve_model

    text = """
[strata.s]
states = ["a", "b"]
actions = ["stay", "swap"]
first_step = "observe"
b0 = [0.5, 0.5]
R = [[1, 0], [0, 1]]
[strata.s.T]
stay = [[1, 0], [0, 1]]
swap = [[0, 1], [1, 0]]
[strata.s.modalities.sense]
values = ["a", "b"]
accuracy = 0.8
"""
    model = parse_model(text, "s.toml")
    outcome = StrataController(model, solve_model(model, QMDP())).step({"sense": "a"})
    assert outcome.reports[0].belief[0] == pytest.approx(0.8)
    with pytest.raises(ModelError, match="first_step: 'jump' is not"):
        parse_model(text.replace('first_step = "observe"', 'first_step = "jump"'), "s.toml")


@pytest.mark.parametrize("path", ["plain floats", "numpy"])
def test_evidence_weighed_after_the_decision_gives_the_belief_of_the_whole_act(paper, path: str) -> None:
    def controller() -> StrataController:
        # The numpy updater: the path of strata without a small Q table.
        c = StrataController(*paper, updater=NumpyUpdater) if path == "numpy" else StrataController(*paper)
        for evidence, _ in SCENARIO[:4]:
            c.step(evidence)
        return c

    whole, split = controller(), controller()
    together = whole.step({"speech": {"happy": 0.8, "greet": 0.2}, "touch": "head"})
    decided = split.step({"speech": {"happy": 0.8, "greet": 0.2}})
    assert split.weighed_modalities() == {"speech", "emotion", "touch"}
    amended = split.amend(decided, {"touch": "head"})
    assert amended.action == decided.action and amended.turn == decided.turn  # what the robot did stands
    np.testing.assert_allclose(amended.reports[1].belief, together.reports[1].belief)
    np.testing.assert_allclose(split.belief("dialogue"), whole.belief("dialogue"))
    # The next turn starts from the same belief either way.
    assert split.step({"distance": "none"}).action == whole.step({"distance": "none"}).action == "End"


def test_late_evidence_for_a_stratum_that_did_not_weigh_the_turn_is_ignored(paper) -> None:
    controller = StrataController(*paper)
    controller.step({"distance": "far"})
    outcome = controller.step({"distance": "near"})  # Speak to: the dialogue is entered, not stepped
    before = controller.belief("dialogue")
    amended = controller.amend(outcome, {"speech": "greet"})
    assert amended.ignored == ("speech",)
    np.testing.assert_array_equal(controller.belief("dialogue"), before)
    controller.step({"distance": "near"})
    with pytest.raises(EvidenceError, match="not the last turn"):  # a turn later is too late
        controller.amend(outcome, {"distance": "far"})
