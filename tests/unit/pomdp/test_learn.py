"""Learning T and Z from synthetic sessions of a known model, with and without labels."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest
import structlog

from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.sessions import episodes_of
from pepper_pomdp.dialogue.users import simulate
from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.io.model_file import load_model, parse_model
from pepper_pomdp.pomdp.io.model_writer import dump_model
from pepper_pomdp.pomdp.learn import (
    Episode,
    Step,
    TurnRecord,
    episodes_from_turns,
    learn,
    log_likelihood,
    mean_absolute_error,
)
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.solvers import train
from tests.support.models import known_model

SESSIONS = 500


@pytest.fixture(scope="module")
def world() -> tuple[Model, Model, list[Episode]]:
    before = structlog.get_config()
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))  # 10 000 turns
    try:
        config = parse_config(b"", "test.toml")
        paper = load_model("paper")
        truth = known_model(paper)
        sessions = list(simulate(config, truth, train(truth, "qlearning", seed=0), sessions=SESSIONS, seed=3))
    finally:
        structlog.configure(**before)
    assert sum(s.mismatches for s in sessions) == 0
    labels: dict[tuple[str, int], dict[str, str]] = {}
    for s in sessions:
        for turn, stratum, state in s.labels:
            labels.setdefault((s.robot, turn), {})[stratum] = state
    episodes = [e for s in sessions for e in episodes_of(paper, s.messages, s.robot, labels)]
    return paper, truth, episodes


def test_the_known_model_is_far_from_the_papers(world: tuple[Model, Model, list[Episode]]) -> None:
    paper, truth, _ = world
    assert mean_absolute_error(paper, truth) > 0.1


def test_labels_recover_t_and_z_within_0_03_and_beat_the_paper_on_held_out_sessions(
    world: tuple[Model, Model, list[Episode]],
) -> None:
    paper, truth, episodes = world
    learned = learn(paper, episodes, method="labelled", strength=2.0)
    assert mean_absolute_error(learned.model, truth, ("T",)) < 0.03
    assert mean_absolute_error(learned.model, truth, ("Z",)) < 0.03
    for r in learned.strata:
        assert r.held_out_episodes > 0 and r.held_out_after > r.held_out_before, r


def test_em_without_labels_recovers_t_and_z_within_0_08_and_beats_the_paper(
    world: tuple[Model, Model, list[Episode]],
) -> None:
    paper, truth, episodes = world
    unlabelled = [Episode(e.stratum, tuple(replace(s, state=None) for s in e.steps), e.source) for e in episodes]
    learned = learn(paper, unlabelled, method="unlabelled", strength=2.0, restarts=2)
    assert mean_absolute_error(learned.model, truth) < 0.08
    assert mean_absolute_error(learned.model, truth) < mean_absolute_error(paper, truth)
    for r in learned.strata:
        assert r.held_out_after > r.held_out_before, r
        assert r.iterations >= 1 and r.changes


def test_a_learned_model_is_a_model_file_of_the_same_format(world: tuple[Model, Model, list[Episode]]) -> None:
    paper, _, episodes = world
    learned = learn(paper, episodes, method="labelled").model
    again = parse_model(dump_model(learned, description="learned", comment="a\nb"), "learned.toml")
    assert mean_absolute_error(again, learned) < 1e-6
    for a, b in zip(again.strata, paper.strata, strict=True):
        assert np.array_equal(a.R, b.R) and (a.parent, a.enter, a.exit) == (b.parent, b.enter, b.exit)
        assert np.allclose(a.b0, b.b0, atol=1e-6)


def test_a_strong_prior_keeps_the_hand_set_numbers(world: tuple[Model, Model, list[Episode]]) -> None:
    paper, _, episodes = world
    few = [e for e in episodes if e.stratum == "dialogue"][:5]
    learned = learn(paper, few, method="labelled", strength=1e6, held_out=0.0)
    assert mean_absolute_error(learned.model, paper) < 1e-3


def test_episodes_follow_the_strata_rules() -> None:
    paper = load_model("paper")
    turns = [
        TurnRecord(1, {"distance": "far"}, frozenset({"distance"}), "distance", "Call"),
        TurnRecord(2, {"distance": "near"}, frozenset({"distance"}), "distance", "Speak to"),
        TurnRecord(
            3,
            {"distance": "near", "speech": "greet"},
            frozenset({"distance", "dialogue"}),
            "dialogue",
            "Greet",
            {"dialogue": "Greet"},
        ),
        TurnRecord(
            4, {"distance": "none", "emotion": {"sad": 0.8, "neutral": 0.2}}, frozenset({"distance"}), "distance", "End"
        ),
        TurnRecord(5, {"distance": "near"}, frozenset({"distance"}), "distance", "Speak to"),
        TurnRecord(6, {"distance": "near", "touch": "head"}, frozenset({"distance", "dialogue"}), "dialogue", "Shy"),
        TurnRecord(1, {"distance": "far"}, frozenset({"distance"}), "distance", "Call"),  # a restarted service
    ]
    episodes = episodes_from_turns(paper, turns, "t")
    top, top2 = [e for e in episodes if e.stratum == "distance"]
    dialogues = [e for e in episodes if e.stratum == "dialogue"]
    distance = paper.stratum("distance")
    # The top stratum predicts with its last executed action, which a turn acted by the child leaves alone.
    assert [distance.actions[s.action] for s in top.steps] == [
        "None",
        "Call",
        "Speak to",
        "Speak to",
        "End",
        "Speak to",
    ]
    assert [len(e.steps) for e in dialogues] == [1, 1] and len(top2.steps) == 1
    assert dialogues[0].steps[0].state == paper.stratum("dialogue").state_index("Greet")
    assert all(s.action == 0 for e in dialogues for s in e.steps)  # a child starts afresh each time it is entered


def test_a_state_the_model_lacks_is_an_error_that_says_where() -> None:
    paper = load_model("paper")
    turns = [TurnRecord(7, {"distance": "far"}, frozenset({"distance"}), "distance", "Call", {"distance": "Away"})]
    with pytest.raises(ModelError, match=r"turn 7: stratum 'distance' has no state 'Away'"):
        episodes_from_turns(paper, turns, "rec.mcap")


def test_log_likelihood_is_that_of_the_forward_algorithm() -> None:
    paper = load_model("paper")
    s = paper.stratum("distance")
    far = s.modalities["distance"].value_index("far")
    episode = Episode("distance", (Step(0, (("distance", far),)), Step(2, (("distance", far),))))
    p1 = s.b0 @ s.T[0]
    l1 = p1 @ s.modalities["distance"].Z[0][:, far]
    b1 = p1 * s.modalities["distance"].Z[0][:, far] / l1
    l2 = (b1 @ s.T[2]) @ s.modalities["distance"].Z[2][:, far]
    assert log_likelihood(s, [episode]) == pytest.approx(np.log(l1) + np.log(l2))
