"""Every solver takes the same options, and a model's strata share one time budget (``solve_model``)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.solvers import QMDP, PointBased, Progress, QLearning, Solver, solve_model

SOLVERS: list[Solver] = [QMDP(), QLearning(episodes=50), PointBased(time_limit=600, max_trials=5)]


def test_every_solver_takes_the_same_options_and_reports_its_end() -> None:
    stratum = load_model("paper").top
    for solver in SOLVERS:
        reports: list[Progress] = []
        solver.solve(stratum, time_limit=5.0, progress=reports.append, stop=lambda: False, index=1)
        assert reports and reports[-1].final and reports[-1].stratum == stratum.name, solver.name
        assert not any(r.final for r in reports[:-1]) and reports[-1].time_limit == 5.0


def test_a_model_shares_one_time_budget_among_its_strata() -> None:
    model = load_model("paper")
    limits: dict[str, float] = {}

    def record(p: Progress) -> None:
        limits.setdefault(p.stratum, p.time_limit)

    start = time.monotonic()
    policy = solve_model(model, QLearning(episodes=10_000_000), time_limit=1.0, progress=record)
    assert time.monotonic() - start < 3
    assert set(policy.strata) == set(limits) and limits["distance"] == pytest.approx(0.5, abs=0.05)
    assert limits["dialogue"] <= 0.55


def test_a_stratum_solved_alone_gets_the_policy_it_gets_in_its_model() -> None:
    model = load_model("paper")
    solver = QLearning(episodes=200, seed=4)
    alone = solve_model(model, solver, strata=[model.stratum("dialogue")])
    assert set(alone.strata) == {"dialogue"}
    np.testing.assert_array_equal(alone["dialogue"].Q, solve_model(model, solver)["dialogue"].Q)  # type: ignore[union-attr]


def test_a_time_limit_ends_a_solver_that_has_no_limit_of_its_own() -> None:
    stratum = load_model("paper").top
    start = time.monotonic()
    policy = QLearning(episodes=10_000_000).solve(stratum, time_limit=0.3)
    assert time.monotonic() - start < 2 and np.isfinite(policy.Q).all()
