"""Small strata decide in plain floats (pomdp/updaters.py, ``PlainUpdater``): the same beliefs and choices as numpy."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pepper_pomdp.errors import EvidenceError
from pepper_pomdp.pomdp.belief import observe_resolved, update_resolved
from pepper_pomdp.pomdp.model import FIRST_BY_POLICY, FIRST_OBSERVE, Modality, Model, Stratum
from pepper_pomdp.pomdp.policy import AlphaVectorPolicy, Policy, QTablePolicy
from pepper_pomdp.pomdp.strata import StrataController
from pepper_pomdp.pomdp.updaters import MAX_STATES, NumpyUpdater, PlainUpdater, Updater, updater_for


def random_stratum(rng: np.random.Generator, n: int, actions: int, first_step: str = FIRST_OBSERVE) -> Stratum:
    T = rng.dirichlet(np.ones(n), size=(actions, n))
    Z = rng.dirichlet(np.ones(3), size=(actions, n))
    Z[:, 0, 2] = 0.0  # a value state 0 never shows: evidence can be impossible
    Z[:, 0] /= Z[:, 0].sum(axis=-1, keepdims=True)
    touch = rng.dirichlet(np.ones(2), size=(actions, n))
    return Stratum(
        name="s",
        states=tuple(f"x{i}" for i in range(n)),
        actions=tuple(f"a{i}" for i in range(actions)),
        modalities={"sense": Modality("sense", ("o0", "o1", "o2"), Z), "touch": Modality("touch", ("t0", "t1"), touch)},
        T=T,
        R=rng.normal(size=(n, actions)),
        b0=rng.dirichlet(np.ones(n)),
        discount=0.9,
        first_step=first_step,
    )


def random_evidence(rng: np.random.Generator) -> list[tuple[str, int | np.ndarray]]:
    choice = rng.integers(4)
    if choice == 0:
        return [("sense", int(rng.integers(3)))]
    if choice == 1:
        return [("touch", int(rng.integers(2))), ("sense", int(rng.integers(3)))]
    if choice == 2:
        return [("sense", rng.dirichlet(np.ones(3)))]
    return [("sense", 2)] if rng.random() < 0.5 else []


@pytest.mark.parametrize("seed", range(20))
def test_the_plain_float_update_and_choice_agree_with_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, actions = int(rng.integers(1, MAX_STATES + 1)), int(rng.integers(1, 6))
    stratum = random_stratum(rng, n, actions)
    policy = QTablePolicy("s", stratum.states, stratum.actions, rng.normal(size=(n, actions)))
    plain, numpy = updater_for(stratum, policy), NumpyUpdater(stratum, policy)
    assert isinstance(plain, PlainUpdater)
    belief = stratum.b0.copy()
    for _ in range(30):
        action, evidence = int(rng.integers(actions)), random_evidence(rng)
        expected = update_resolved(stratum, belief, action, evidence)
        observed = observe_resolved(stratum, belief, evidence)
        updaters: list[tuple[Updater[Any], Any]] = [(plain, belief.tolist()), (numpy, belief)]
        for updater, start in updaters:
            got, impossible = updater.weigh(updater.predict(start, action), action, evidence)
            assert impossible == expected.impossible
            np.testing.assert_allclose(updater.array(got), expected.belief, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(updater.choose(got)[2], expected.belief @ policy.Q, rtol=1e-12, atol=1e-12)
            got, impossible = updater.weigh(start, 0, evidence)
            assert impossible == observed.impossible
            np.testing.assert_allclose(updater.array(got), observed.belief, rtol=1e-12, atol=1e-15)
        belief = expected.belief


@pytest.mark.parametrize("first_step", [FIRST_OBSERVE, FIRST_BY_POLICY, "a1"])
def test_a_controller_decides_as_it_would_through_numpy(first_step: str) -> None:
    rng = np.random.default_rng(3)
    stratum = random_stratum(rng, 4, 3, first_step)
    policy = Policy("h", "test", {"s": QTablePolicy("s", stratum.states, stratum.actions, rng.normal(size=(4, 3)))})
    model = Model((stratum,), source="random")
    small, plain = StrataController(model, policy), StrataController(model, policy, updater=NumpyUpdater)
    for _ in range(200):
        draw = rng.random()
        evidence: dict[str, Any]
        if draw < 0.6:
            evidence = {"sense": f"o{rng.integers(3)}"}
        elif draw < 0.8:
            evidence = {"sense": rng.dirichlet(np.ones(3)).tolist()}
        else:  # a recogniser's table, as speech gives it: plain floats in the small kernel, some values left out
            evidence = {"sense": {f"o{i}": float(p) for i, p in enumerate(rng.dirichlet(np.ones(3))) if p > 0.1}}
        a, b = small.step(evidence), plain.step(evidence)
        assert (a.action, a.turn, a.impossible) == (b.action, b.turn, b.impossible)
        assert a.value == pytest.approx(b.value, rel=1e-12)
        np.testing.assert_allclose(a.reports[0].belief, b.reports[0].belief, rtol=1e-12, atol=1e-15)
        assert a.reports[0].runner_up == b.reports[0].runner_up
        assert a.reports[0].runner_up_value == pytest.approx(b.reports[0].runner_up_value, rel=1e-12)


def test_big_or_sparse_strata_and_alpha_vector_policies_go_through_numpy() -> None:
    rng = np.random.default_rng(1)
    big = random_stratum(rng, MAX_STATES + 1, 2)
    big_q = QTablePolicy("s", big.states, big.actions, np.zeros((MAX_STATES + 1, 2)))
    assert isinstance(updater_for(big, big_q), NumpyUpdater)
    small = random_stratum(rng, 3, 2)
    alpha = AlphaVectorPolicy("s", small.states, small.actions, np.zeros((2, 3)), np.array([0, 1]))
    assert isinstance(updater_for(small, alpha), NumpyUpdater)
    assert isinstance(
        updater_for(small, QTablePolicy("s", small.states, small.actions, np.zeros((3, 2)))), PlainUpdater
    )


@pytest.mark.parametrize(
    "table", [{"o0": 0.5, "o9": 0.5}, {"o0": -0.1, "o1": 1.1}, {"o0": 0.0}, {"o0": float("nan"), "o1": 1.0}]
)
def test_a_bad_soft_table_is_refused_as_through_numpy(table: dict[str, float]) -> None:
    rng = np.random.default_rng(4)
    stratum = random_stratum(rng, 4, 3, FIRST_OBSERVE)
    policy = Policy("h", "test", {"s": QTablePolicy("s", stratum.states, stratum.actions, rng.normal(size=(4, 3)))})
    model = Model((stratum,), source="random")
    errors = []
    for controller in (StrataController(model, policy), StrataController(model, policy, updater=NumpyUpdater)):
        with pytest.raises(EvidenceError) as raised:
            controller.step({"sense": table})
        assert controller.turn == 0
        errors.append(str(raised.value))
    assert errors[0] == errors[1]
