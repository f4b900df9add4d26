"""A dialogue continued from a turn's snapshot: the same turns as if it had never stopped."""

from __future__ import annotations

import numpy as np
import pytest

from pepper_pomdp.errors import EvidenceError
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.solvers import train
from pepper_pomdp.pomdp.strata import StrataController, TurnOutcome
from pepper_pomdp.schemas import BeliefSnapshot, StratumBelief, decoder_for, encode

SCENARIO = [
    {"distance": "far"},
    {"distance": "near"},
    {"speech": "greet"},
    {"emotion": "sad"},
    {"speech": "happy", "touch": "head"},
    {"distance": "none"},
]


@pytest.fixture(scope="module")
def paper():
    model = load_model()
    return model, train(model, seed=0)


def snapshot_of(outcome: TurnOutcome) -> BeliefSnapshot:
    """The snapshot as the service publishes it, through its JSON."""
    snapshot = BeliefSnapshot(
        robot="r1",
        turn=outcome.turn,
        action=outcome.action,
        acting_stratum=outcome.stratum,
        strata=[StratumBelief(name=r.stratum, belief=r.belief_dict()) for r in outcome.reports],
    )
    return decoder_for(BeliefSnapshot).decode(encode(snapshot))


@pytest.mark.parametrize("stopped_after", range(1, len(SCENARIO)), ids=lambda n: f"after-turn-{n}")
def test_a_restored_dialogue_goes_on_as_the_one_that_stopped(paper, stopped_after: int) -> None:
    first = StrataController(*paper)
    outcomes = [first.step(e) for e in SCENARIO[:stopped_after]]
    second = StrataController(*paper)
    second.restore(snapshot_of(outcomes[-1]))
    assert second.turn == stopped_after
    assert [s.name for s in second.active_strata()] == [s.name for s in first.active_strata()]
    for evidence in SCENARIO[stopped_after:]:
        want, got = first.step(evidence), second.step(evidence)
        assert (got.turn, got.action, got.stratum) == (want.turn, want.action, want.stratum)
        for a, b in zip(want.reports, got.reports, strict=True):
            assert a.stratum == b.stratum
            np.testing.assert_allclose(b.belief, a.belief, atol=1e-9)


def test_a_stratum_that_did_not_act_on_the_last_turn_goes_on_from_its_own_last_action(paper) -> None:
    """A band read again while the dialogue runs: only the distance stratum weighs it, and the
    dialogue's last action (Greet) is in the snapshot, as the service writes it, not lost."""
    scenario = [{"distance": "far"}, {"distance": "near"}, {"speech": "greet"}, {"distance": "near"}]
    first = StrataController(*paper)
    outcomes = [first.step(e) for e in scenario]
    assert outcomes[-1].stratum != "dialogue"
    last = outcomes[-1]
    snapshot = BeliefSnapshot(
        robot="r1",
        turn=last.turn,
        action=last.action,
        acting_stratum=last.stratum,
        strata=[
            StratumBelief(
                name=r.stratum,
                belief=r.belief_dict(),
                action=r.action,
                last_action=la if (la := first.last_action(r.stratum)) != r.action else None,
            )
            for r in last.reports
        ],
    )
    snapshot = decoder_for(BeliefSnapshot).decode(encode(snapshot))
    assert {s.name: s.last_action for s in snapshot.strata}["dialogue"] == "Greet"
    second = StrataController(*paper)
    second.restore(snapshot)
    # every stratum predicts from the action it last took (the paper's tables happen not to depend
    # on it, a model's may)
    assert {s.name: second.last_action(s.name) for s in second.active_strata()} == {
        s.name: first.last_action(s.name) for s in first.active_strata()
    }
    for evidence in [{"emotion": "sad"}, {"speech": "happy", "touch": "head"}]:
        want, got = first.step(evidence), second.step(evidence)
        assert (got.action, got.stratum) == (want.action, want.stratum)
        for a, b in zip(want.reports, got.reports, strict=True):
            np.testing.assert_allclose(b.belief, a.belief, atol=1e-9)


def test_a_snapshot_that_does_not_fit_the_model_changes_nothing(paper) -> None:
    controller = StrataController(*paper)
    controller.step(SCENARIO[0])
    before = controller.belief("distance")
    bad = [
        BeliefSnapshot(robot="r1", turn=3, strata=[StratumBelief(name="dialogue", belief={"x": 1.0})]),
        BeliefSnapshot(robot="r1", turn=3, strata=[StratumBelief(name="distance", belief={"x": 1.0})]),
        BeliefSnapshot(
            robot="r1", turn=3, strata=[StratumBelief(name="distance", belief=dict.fromkeys(paper[0].top.states, 0.0))]
        ),
    ]
    for snapshot in bad:
        with pytest.raises(EvidenceError):
            controller.restore(snapshot)
        assert controller.turn == 1
        np.testing.assert_array_equal(controller.belief("distance"), before)
