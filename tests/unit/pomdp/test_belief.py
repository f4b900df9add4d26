"""Belief updates, equation (1): hand computations, the voicemail example, properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pepper_pomdp.errors import EvidenceError
from pepper_pomdp.pomdp.belief import update
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.model import Modality, Stratum
from tests.support.paths import shared_pomdp_dir


@pytest.fixture(scope="module")
def paper():
    return load_model()


def test_one_update_by_hand(paper) -> None:
    distance = paper.top
    # b0 = (1/3, 1/3, 1/3); predicted = b0 @ T = (0.4095, 0.2952, 0.2952); Z(far | s') = (0.15, 0.7, 0.15).
    predicted = np.array([(0.4 + 0.4 + 3 / 7) / 3, (0.3 + 0.3 + 2 / 7) / 3, (0.3 + 0.3 + 2 / 7) / 3])
    posterior = predicted * [0.15, 0.7, 0.15]
    expected = posterior / posterior.sum()
    result = update(distance, distance.b0, "Call", {"distance": "far"})
    np.testing.assert_allclose(result.belief, expected)
    assert not result.impossible


def test_several_modalities_in_one_turn_multiply(paper) -> None:
    dialogue = paper.strata[1]
    both = update(dialogue, dialogue.b0, "None", {"speech": "happy", "touch": "head"}).belief
    predicted = dialogue.b0 @ dialogue.T[0]
    by_hand = predicted * dialogue.modalities["speech"].Z[0][:, 3] * dialogue.modalities["touch"].Z[0][:, 0]
    np.testing.assert_allclose(both, by_hand / by_hand.sum())
    speech_only = update(dialogue, dialogue.b0, "None", {"speech": "happy"}).belief
    assert both[3] > speech_only[3]  # the pat on the head adds to the evidence for Happy


def test_absent_modality_contributes_nothing(paper) -> None:
    dialogue = paper.strata[1]
    none = update(dialogue, dialogue.b0, "None", {}).belief
    np.testing.assert_allclose(none, dialogue.b0 @ dialogue.T[0])


def test_soft_evidence_is_the_expected_likelihood(paper) -> None:
    dialogue = paper.strata[1]
    scores = {"neutral": 0.05, "happy": 0.02, "surprised": 0.03, "angry": 0.05, "sad": 0.85}
    soft = update(dialogue, dialogue.b0, "None", {"emotion": scores}).belief
    Z = dialogue.modalities["emotion"].Z[0]
    q = np.array([scores[v] for v in dialogue.modalities["emotion"].values])
    by_hand = (dialogue.b0 @ dialogue.T[0]) * (Z @ q)
    np.testing.assert_allclose(soft, by_hand / by_hand.sum())
    hard = update(dialogue, dialogue.b0, "None", {"emotion": "sad"}).belief
    # A certain soft vector is the same as the hard value.
    certain = update(dialogue, dialogue.b0, "None", {"emotion": [0, 0, 0, 0, 1]}).belief
    np.testing.assert_allclose(certain, hard)
    assert hard[1] > soft[1] > dialogue.b0[1]


def _two_state(Z: list[list[float]]) -> Stratum:
    return Stratum(
        name="t",
        states=("a", "b"),
        actions=("x",),
        modalities={"m": Modality("m", ("u", "v"), np.array([Z], dtype=float))},
        T=np.array([np.eye(2)]),
        R=np.zeros((2, 1)),
        b0=np.array([0.5, 0.5]),
        discount=0.9,
    )


def test_impossible_evidence_keeps_the_predicted_belief_and_says_so() -> None:
    stratum = _two_state([[1.0, 0.0], [1.0, 0.0]])  # 'v' is never seen
    result = update(stratum, np.array([0.3, 0.7]), "x", {"m": "v"})
    assert result.impossible
    np.testing.assert_allclose(result.belief, [0.3, 0.7])
    assert np.isfinite(result.belief).all()


@pytest.mark.parametrize(
    ("evidence", "message"),
    [
        ({"smell": "x"}, "no modality 'smell'"),
        ({"speech": "bonjour"}, "unknown value 'bonjour'"),
        ({"emotion": [0.5, 0.5]}, "needs 5 numbers"),
        ({"emotion": {"joy": 1.0}}, "unknown value 'joy'"),
        ({"emotion": [0, 0, 0, 0, 0]}, "all zeros"),
        ({"emotion": [-1, 0, 0, 0, 2]}, "non-negative"),
        ({"speech": 9}, "out of range"),
    ],
)
def test_bad_evidence_is_an_evidence_error(paper, evidence, message) -> None:
    with pytest.raises(EvidenceError, match=message):
        update(paper.strata[1], paper.strata[1].b0, "None", evidence)


def test_unknown_action_is_an_evidence_error(paper) -> None:
    with pytest.raises(EvidenceError, match="no action 'Dance'"):
        update(paper.top, paper.top.b0, "Dance", {})


def test_voicemail_example_of_williams_and_young() -> None:
    path = shared_pomdp_dir() / "py-pomdp" / "voicemail.pomdp"
    stratum = load_model(path).top
    belief = np.array([0.65, 0.35])
    for observation, expected in (
        ("hearDelete", (0.347, 0.653)),
        ("hearSave", (0.586, 0.414)),
        ("hearSave", (0.790, 0.210)),
    ):
        belief = update(stratum, belief, "ask", {"obs": observation}).belief
        np.testing.assert_allclose(belief, expected, atol=5e-4)


@st.composite
def stratum_and_evidence(draw: st.DrawFn) -> tuple[Stratum, np.ndarray, dict[str, object]]:
    S = draw(st.integers(1, 6))
    O = draw(st.integers(1, 4))
    probs = st.floats(0.0, 1.0, allow_nan=False)

    def stochastic(rows: int, cols: int) -> np.ndarray:
        m = np.array(draw(st.lists(st.lists(probs, min_size=cols, max_size=cols), min_size=rows, max_size=rows)))
        m[m.sum(axis=1) == 0, 0] = 1.0
        return m / m.sum(axis=1, keepdims=True)

    T = stochastic(S, S)[None]
    Z1, Z2 = stochastic(S, O)[None], stochastic(S, O)[None]
    b = stochastic(1, S)[0]
    stratum = Stratum(
        name="h",
        states=tuple(f"s{i}" for i in range(S)),
        actions=("a",),
        modalities={
            "m1": Modality("m1", tuple(f"o{i}" for i in range(O)), Z1),
            "m2": Modality("m2", tuple(f"o{i}" for i in range(O)), Z2),
        },
        T=T,
        R=np.zeros((S, 1)),
        b0=b,
        discount=0.9,
    )
    evidence: dict[str, object] = {}
    if draw(st.booleans()):
        evidence["m1"] = f"o{draw(st.integers(0, O - 1))}"
    if draw(st.booleans()):
        q = np.array(draw(st.lists(probs, min_size=O, max_size=O)))
        if q.sum() > 0:
            evidence["m2"] = q
    return stratum, b, evidence


@settings(max_examples=300, deadline=None)
@given(stratum_and_evidence())
def test_beliefs_stay_a_distribution(case) -> None:
    stratum, belief, evidence = case
    result = update(stratum, belief, "a", evidence)
    assert np.isfinite(result.belief).all()
    assert (result.belief >= 0).all()
    assert result.belief.sum() == pytest.approx(1.0, abs=1e-9)
