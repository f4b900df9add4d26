"""Policies: Q-learning converges to QMDP, acting on beliefs, policy files tied to their model."""

from __future__ import annotations

import numpy as np
import pytest

from pepper_pomdp.errors import PolicyError
from pepper_pomdp.pomdp.io.model_file import load_model, parse_model
from pepper_pomdp.pomdp.io.policy_file import load_policy, save_policy
from pepper_pomdp.pomdp.policy import QTablePolicy
from pepper_pomdp.pomdp.solvers import train
from pepper_pomdp.pomdp.solvers.qlearning import q_learning
from pepper_pomdp.pomdp.solvers.qmdp import qmdp

# Two states that differ in value: in "good", "work" pays and keeps you there
# with 0.8; in "bad" only "rest" helps you out. Value iteration gives
# state-dependent values, so matching them tests the learner for real.
CHAIN = """
[strata.chain]
states = ["good", "bad"]
actions = ["work", "rest"]
discount = 0.9
b0 = "uniform"
R = [[2, 0], [-1, 0]]
[strata.chain.T]
work = [[0.8, 0.2], [0.0, 1.0]]
rest = [[0.5, 0.5], [0.7, 0.3]]
"""


@pytest.fixture(scope="module")
def paper():
    return load_model()


def test_qmdp_solves_the_bellman_equation() -> None:
    stratum = parse_model(CHAIN, "chain.toml").top
    Q = qmdp(stratum)
    V = Q.max(axis=1)
    for a in range(2):
        np.testing.assert_allclose(Q[:, a], stratum.R[:, a] + 0.9 * stratum.T[a] @ V, atol=1e-8)


def test_q_learning_on_the_paper_strata_is_within_one_percent_of_qmdp(paper) -> None:
    for stratum in paper.strata:
        learned = q_learning(stratum, seed=0)
        oracle = qmdp(stratum)
        assert np.abs(learned - oracle).max() <= 0.01 * np.abs(oracle).max(), stratum.name


def test_q_learning_matches_qmdp_where_values_differ_by_state() -> None:
    stratum = parse_model(CHAIN, "chain.toml").top
    learned = q_learning(stratum, episodes=3000, epsilon=0.3, seed=1)
    oracle = qmdp(stratum)
    assert oracle[0].max() - oracle[1].max() > 1  # the states really differ
    np.testing.assert_allclose(learned, oracle, rtol=0.05, atol=0.1)
    assert (learned.argmax(axis=1) == oracle.argmax(axis=1)).all()


def test_q_learning_is_reproducible_and_seeded(paper) -> None:
    stratum = parse_model(CHAIN, "chain.toml").top
    a = q_learning(stratum, episodes=50, seed=7)
    b = q_learning(stratum, episodes=50, seed=7)
    c = q_learning(stratum, episodes=50, seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_acting_on_the_belief_is_equation_3(paper) -> None:
    policy = train(paper, "qmdp")
    distance = policy["distance"]
    assert isinstance(distance, QTablePolicy)
    b = np.array([0.1, 0.8, 0.1])
    action, value = distance.choose(b)
    assert distance.actions[action] == "Call"
    assert value == pytest.approx(float(b @ distance.Q[:, action]))
    assert value == pytest.approx(distance.action_values(b).max())


def test_policy_files_round_trip_and_refuse_another_model(paper, tmp_path) -> None:
    policy = train(paper, "qlearning", episodes=100, seed=3)
    path = tmp_path / "p.json"
    save_policy(policy, path)
    loaded = load_policy(path, paper)
    for name in ("distance", "dialogue"):
        saved, read = policy[name], loaded[name]
        assert isinstance(saved, QTablePolicy) and isinstance(read, QTablePolicy)
        np.testing.assert_array_equal(read.Q, saved.Q)
    assert loaded.settings["seed"] == 3

    other = parse_model(CHAIN, "chain.toml")
    with pytest.raises(PolicyError, match="trained for another model"):
        load_policy(path, other)


def test_unreadable_policy_files(tmp_path, paper) -> None:
    with pytest.raises(PolicyError, match="cannot read"):
        load_policy(tmp_path / "missing.json", paper)
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": 3}')
    with pytest.raises(PolicyError, match="not a policy file"):
        load_policy(bad, paper)
