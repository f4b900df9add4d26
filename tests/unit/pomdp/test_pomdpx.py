"""The POMDPX reader: factored variables flattened, wildcards, fully observed variables."""

from __future__ import annotations

import numpy as np
import pytest

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.io.cassandra import parse_cassandra
from pepper_pomdp.pomdp.io.pomdpx import parse_pomdpx
from pepper_pomdp.pomdp.transitions import dense
from tests.unit.pomdp.test_pointbased import TIGER

TIGER_X = """<?xml version="1.0" encoding="ISO-8859-1"?>
<pomdpx version="0.1" id="tiger">
<Discount>0.95</Discount>
<Variable>
  <StateVar vnamePrev="tiger_0" vnameCurr="tiger_1" fullyObs="false"><ValueEnum>tiger-left tiger-right</ValueEnum></StateVar>
  <ObsVar vname="hearing"><ValueEnum>hear-left hear-right</ValueEnum></ObsVar>
  <ActionVar vname="act"><ValueEnum>listen open-left open-right</ValueEnum></ActionVar>
  <RewardVar vname="r"/>
</Variable>
<InitialStateBelief><CondProb><Var>tiger_0</Var><Parent>null</Parent>
  <Parameter type="TBL"><Entry><Instance>-</Instance><ProbTable>uniform</ProbTable></Entry></Parameter>
</CondProb></InitialStateBelief>
<StateTransitionFunction><CondProb><Var>tiger_1</Var><Parent>act tiger_0</Parent>
  <Parameter type="TBL">
    <Entry><Instance>listen - -</Instance><ProbTable>identity</ProbTable></Entry>
    <Entry><Instance>open-left * *</Instance><ProbTable>0.5</ProbTable></Entry>
    <Entry><Instance>open-right * -</Instance><ProbTable>0.5 0.5</ProbTable></Entry>
  </Parameter>
</CondProb></StateTransitionFunction>
<ObsFunction><CondProb><Var>hearing</Var><Parent>act tiger_1</Parent>
  <Parameter type="TBL">
    <Entry><Instance>listen - -</Instance><ProbTable>0.85 0.15 0.15 0.85</ProbTable></Entry>
    <Entry><Instance>open-left * *</Instance><ProbTable>0.5</ProbTable></Entry>
    <Entry><Instance>open-right * -</Instance><ProbTable>uniform</ProbTable></Entry>
  </Parameter>
</CondProb></ObsFunction>
<RewardFunction><Func><Var>r</Var><Parent>act tiger_0</Parent>
  <Parameter type="TBL">
    <Entry><Instance>listen *</Instance><ValueTable>-1</ValueTable></Entry>
    <Entry><Instance>open-left -</Instance><ValueTable>-100 10</ValueTable></Entry>
    <Entry><Instance>open-right tiger-left</Instance><ValueTable>10</ValueTable></Entry>
    <Entry><Instance>open-right tiger-right</Instance><ValueTable>-100</ValueTable></Entry>
  </Parameter>
</Func></RewardFunction>
</pomdpx>
"""


def test_pomdpx_and_cassandra_tiger_are_the_same_model() -> None:
    from_x = parse_pomdpx(TIGER_X, "tiger.pomdpx")
    from_c = parse_cassandra(TIGER, "tiger.pomdp")
    x, c = from_x.top, from_c.top
    assert (x.states, x.actions, x.modalities["obs"].values) == (c.states, c.actions, c.modalities["obs"].values)
    for a, b in ((dense(x.T), dense(c.T)), (x.R, c.R), (x.b0, c.b0), (x.modalities["obs"].Z, c.modalities["obs"].Z)):
        np.testing.assert_array_equal(a, b)
    assert from_x.content_hash() == from_c.content_hash()


# A robot at one of two places (fully observed) and a hidden coin it can flip.
FACTORED = """<pomdpx><Discount>0.9</Discount>
<Variable>
  <StateVar vnamePrev="at_0" vnameCurr="at_1" fullyObs="true"><ValueEnum>here there</ValueEnum></StateVar>
  <StateVar vnamePrev="coin_0" vnameCurr="coin_1"><NumValues>2</NumValues></StateVar>
  <ObsVar vname="glimpse"><ValueEnum>heads tails</ValueEnum></ObsVar>
  <ActionVar vname="do"><ValueEnum>go flip</ValueEnum></ActionVar>
  <RewardVar vname="r"/>
</Variable>
<InitialStateBelief>
  <CondProb><Var>at_0</Var><Parent>null</Parent><Parameter><Entry><Instance>-</Instance><ProbTable>1 0</ProbTable></Entry></Parameter></CondProb>
  <CondProb><Var>coin_0</Var><Parent>null</Parent><Parameter><Entry><Instance>-</Instance><ProbTable>0.3 0.7</ProbTable></Entry></Parameter></CondProb>
</InitialStateBelief>
<StateTransitionFunction>
  <CondProb><Var>at_1</Var><Parent>do at_0</Parent><Parameter>
    <Entry><Instance>go - -</Instance><ProbTable>0 1 1 0</ProbTable></Entry>
    <Entry><Instance>flip - -</Instance><ProbTable>identity</ProbTable></Entry></Parameter></CondProb>
  <CondProb><Var>coin_1</Var><Parent>do coin_0</Parent><Parameter>
    <Entry><Instance>* - -</Instance><ProbTable>identity</ProbTable></Entry>
    <Entry><Instance>flip * -</Instance><ProbTable>0.5 0.5</ProbTable></Entry></Parameter></CondProb>
</StateTransitionFunction>
<ObsFunction><CondProb><Var>glimpse</Var><Parent>do at_1 coin_1</Parent><Parameter>
  <Entry><Instance>* * - -</Instance><ProbTable>0.5 0.5 0.5 0.5</ProbTable></Entry>
  <Entry><Instance>* there - -</Instance><ProbTable>0.9 0.1 0.2 0.8</ProbTable></Entry></Parameter></CondProb>
</ObsFunction>
<RewardFunction><Func><Var>r</Var><Parent>do coin_0</Parent><Parameter>
  <Entry><Instance>* s1</Instance><ValueTable>1</ValueTable></Entry></Parameter></Func></RewardFunction>
</pomdpx>"""


def test_factored_variables_flatten_with_the_first_varying_slowest() -> None:
    stratum = parse_pomdpx(FACTORED, "robot.pomdpx").top
    assert stratum.states == ("here,s0", "here,s1", "there,s0", "there,s1")
    np.testing.assert_allclose(stratum.b0, [0.3, 0.7, 0, 0])
    go, flip = stratum.action_index("go"), stratum.action_index("flip")
    np.testing.assert_allclose(dense(stratum.T)[go, 1], [0, 0, 0, 1])  # moves, keeps the coin
    np.testing.assert_allclose(dense(stratum.T)[flip, 2], [0, 0, 0.5, 0.5])  # stays, the coin is new
    glimpse = stratum.modalities["glimpse"].Z
    np.testing.assert_allclose(glimpse[go, 0], [0.5, 0.5])
    np.testing.assert_allclose(glimpse[go, 3], [0.2, 0.8])
    where = stratum.modalities["at_1"].Z  # the fully observed variable is seen
    np.testing.assert_allclose(where[flip], [[1, 0], [1, 0], [0, 1], [0, 1]])
    np.testing.assert_allclose(stratum.R[:, go], [0, 1, 0, 1])


def test_bad_pomdpx_files_are_refused_with_where() -> None:
    with pytest.raises(ModelError, match="empty"):
        parse_pomdpx("", "x.pomdpx")
    with pytest.raises(ModelError, match="not valid XML"):
        parse_pomdpx("<pomdpx>", "x.pomdpx")
    with pytest.raises(ModelError, match="'sideways' is not a value of 'do'"):
        parse_pomdpx(FACTORED.replace("<Instance>go - -", "<Instance>sideways - -"), "x.pomdpx")
    with pytest.raises(ModelError, match="3 numbers, expected 4"):
        parse_pomdpx(FACTORED.replace("0 1 1 0", "0 1 1"), "x.pomdpx")
    with pytest.raises(ModelError, match="over the cap of 3"):
        parse_pomdpx(FACTORED, "x.pomdpx", max_states=3)
    # A reward may depend on the action and the state before, not after: the table is named.
    with pytest.raises(
        ModelError,
        match=r"x.pomdpx: reward of r: depends on 'coin_1', which is not allowed there "
        r"\(only 'do', 'at_0', 'coin_0'\)",
    ):
        parse_pomdpx(
            FACTORED.replace("<Var>r</Var><Parent>do coin_0</Parent>", "<Var>r</Var><Parent>do coin_1</Parent>"),
            "x.pomdpx",
        )


def test_large_factored_models_get_the_same_transitions_stored_sparse(monkeypatch) -> None:
    from pepper_pomdp.pomdp import belief
    from pepper_pomdp.pomdp.io import pomdpx
    from pepper_pomdp.pomdp.solvers import QMDP
    from pepper_pomdp.pomdp.transitions import SparseTransitions

    plain = parse_pomdpx(FACTORED, "robot.pomdpx").top
    monkeypatch.setattr(pomdpx, "DENSE_LIMIT", 0)
    sparse = parse_pomdpx(FACTORED, "robot.pomdpx").top
    assert isinstance(sparse.T, SparseTransitions) and not isinstance(plain.T, SparseTransitions)
    np.testing.assert_array_equal(sparse.T.dense(), plain.T)
    # Everything downstream works on either: the belief update and the solvers.
    b = np.array([0.1, 0.2, 0.3, 0.4])
    for a in range(2):
        np.testing.assert_allclose(belief.predict(sparse, b, a), belief.predict(plain, b, a))
    np.testing.assert_allclose(QMDP().solve(sparse).Q, QMDP().solve(plain).Q)


def test_the_solver_and_the_simulator_give_the_same_on_sparse_and_dense_tables(monkeypatch) -> None:
    from pepper_pomdp.pomdp.io import pomdpx
    from pepper_pomdp.pomdp.simulate import evaluate
    from pepper_pomdp.pomdp.solvers import PointBased

    dense = parse_pomdpx(FACTORED, "robot.pomdpx").top
    monkeypatch.setattr(pomdpx, "DENSE_LIMIT", 0)
    sparse = parse_pomdpx(FACTORED, "robot.pomdpx").top
    solver = PointBased(time_limit=30, precision=1e-9, max_trials=15)
    on_dense, on_sparse = solver.solve(dense), solver.solve(sparse)
    assert on_sparse.lower == pytest.approx(on_dense.lower) and on_sparse.upper == pytest.approx(on_dense.upper)
    np.testing.assert_allclose(on_sparse.vectors, on_dense.vectors)
    a = evaluate(dense, on_dense, episodes=300, horizon=40, seed=9)
    b = evaluate(sparse, on_sparse, episodes=300, horizon=40, seed=9)
    assert a.mean == pytest.approx(b.mean)
