"""The point-based solver: bounds that bracket the value, a lower bound that only rises, policies that act."""

from __future__ import annotations

import numpy as np
import pytest

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.io.cassandra import parse_cassandra
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.simulate import evaluate
from pepper_pomdp.pomdp.solvers import QMDP, PointBased

# The classic Tiger problem (Kaelbling, Littman and Cassandra 1998), discount 0.95.
TIGER = """
discount: 0.95
values: reward
states: tiger-left tiger-right
actions: listen open-left open-right
observations: hear-left hear-right
start: uniform
T: listen identity
T: open-left uniform
T: open-right uniform
O: listen
0.85 0.15
0.15 0.85
O: open-left uniform
O: open-right uniform
R: listen : * : * : * -1
R: open-left : tiger-left : * : * -100
R: open-left : tiger-right : * : * 10
R: open-right : tiger-left : * : * 10
R: open-right : tiger-right : * : * -100
"""
# V*(b0) of Tiger at discount 0.95: SARSOP's bounds are 19.3711 to 19.3721 at precision 1e-3
# (AdaCompNUS/sarsop examples/POMDPX/Tiger.log); a dense-grid value iteration gives 19.37137.
TIGER_VALUE = 19.3714


@pytest.fixture(scope="module")
def tiger():
    return parse_cassandra(TIGER, "tiger.pomdp").top


def test_bounds_bracket_the_value_of_tiger_and_close_to_the_precision(tiger) -> None:
    state, bounds = PointBased(time_limit=30, precision=1e-3).search(tiger)
    assert bounds.reason == "precision reached"
    assert bounds.lower <= TIGER_VALUE + 2e-4
    assert bounds.upper >= TIGER_VALUE - 2e-4
    assert bounds.upper - bounds.lower <= 1e-3


@pytest.mark.parametrize("discount", [0.0, 0.75])
def test_the_search_closes_the_gap_rather_than_stall_until_the_time_limit(discount: float) -> None:
    """A trial that stopped where only a backup would close the gap repeated itself until the time limit."""
    stratum = parse_cassandra(TIGER.replace("discount: 0.95", f"discount: {discount}"), "tiger.pomdp").top
    _, bounds = PointBased(time_limit=20).search(stratum)
    assert bounds.reason == "precision reached", bounds
    if discount == 0.0:  # one step: listening's -1 is the value
        assert bounds.lower == pytest.approx(-1.0) and bounds.upper == pytest.approx(-1.0)


def test_a_discount_of_1_is_refused_with_the_stratum_named() -> None:
    stratum = parse_cassandra(TIGER.replace("discount: 0.95", "discount: 1"), "tiger.pomdp").top
    with pytest.raises(ModelError, match=r"stratum 'tiger'.*discount in \[0, 1\), not 1"):
        PointBased(time_limit=5).search(stratum)


def test_the_lower_bound_never_falls_and_the_upper_never_rises(tiger) -> None:
    lowers, uppers = [], []
    for trials in range(1, 12):
        _, bounds = PointBased(time_limit=30, precision=1e-9, max_trials=trials).search(tiger)
        lowers.append(bounds.lower)
        uppers.append(bounds.upper)
    assert all(b >= a - 1e-12 for a, b in zip(lowers, lowers[1:], strict=False)), lowers
    assert all(b <= a + 1e-12 for a, b in zip(uppers, uppers[1:], strict=False)), uppers
    assert lowers[-1] > lowers[0] and uppers[-1] < uppers[0]


def test_the_search_repeats_exactly_for_the_same_trials(tiger) -> None:
    a = PointBased(precision=1e-9, max_trials=8).solve(tiger)
    b = PointBased(precision=1e-9, max_trials=8).solve(tiger)
    np.testing.assert_array_equal(a.vectors, b.vectors)
    np.testing.assert_array_equal(a.vector_actions, b.vector_actions)


def test_the_policy_listens_until_sure_and_its_return_lies_between_the_bounds(tiger) -> None:
    policy = PointBased(time_limit=30, precision=1e-3).solve(tiger)
    assert tiger.actions[policy.choose(tiger.b0)[0]] == "listen"
    assert tiger.actions[policy.choose(np.array([0.02, 0.98]))[0]] == "open-left"
    assert tiger.actions[policy.choose(np.array([0.98, 0.02]))[0]] == "open-right"
    values = policy.action_values(np.array([0.3, 0.7]))
    assert values.max() == pytest.approx(policy.choose(np.array([0.3, 0.7]))[1])
    result = evaluate(tiger, policy, episodes=3000, horizon=200, seed=4)
    assert policy.lower - 2 * result.ci95 <= result.mean <= policy.upper + 2 * result.ci95


def test_on_the_paper_strata_the_simulated_return_lies_between_the_bounds() -> None:
    paper = load_model()
    for stratum in paper.strata:
        policy = PointBased(time_limit=1.5, precision=1e-2).solve(stratum)
        assert policy.lower <= policy.upper
        result = evaluate(stratum, policy, episodes=3000, horizon=120, seed=1)
        assert policy.lower - 2 * result.ci95 <= result.mean <= policy.upper + 2 * result.ci95, stratum.name
        # QMDP's Q is an upper bound on the value too, never below the solver's lower bound.
        assert float(stratum.b0 @ QMDP().solve(stratum).Q.max(axis=1)) >= policy.lower - 1e-9


def test_evaluate_is_seeded_and_random_is_a_baseline(tiger) -> None:
    qmdp = QMDP().solve(tiger)
    a = evaluate(tiger, qmdp, episodes=200, seed=3)
    b = evaluate(tiger, qmdp, episodes=200, seed=3)
    assert a == b
    random = evaluate(tiger, None, episodes=500, seed=3)
    assert random.mean + random.ci95 < a.mean - a.ci95
