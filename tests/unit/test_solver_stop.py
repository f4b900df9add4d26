"""Solvers asked to stop end at their next step with a usable policy."""

from __future__ import annotations

import time

import numpy as np
import pytest

from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.solvers import QMDP, PointBased, Progress, QLearning, solve_model


def test_a_stopped_point_based_search_returns_the_bound_it_has() -> None:
    stratum = load_model("paper").top
    start = time.monotonic()
    policy = PointBased(time_limit=600).solve(stratum, stop=lambda: True)
    assert time.monotonic() - start < 5
    assert len(policy.vectors) >= 1 and policy.lower <= policy.upper


def test_stopped_q_learning_keeps_what_it_learnt() -> None:
    model = load_model("paper")
    done: dict[str, int] = {}

    def count(p: Progress) -> None:
        done[p.stratum] = p.done

    policy = solve_model(model, QLearning(episodes=1_000_000), progress=count, stop=lambda: sum(done.values()) >= 100)
    assert done == {"distance": 100, "dialogue": 0}  # the first stratum stopped after 100, the next at once
    assert policy.settings["stopped_by"] == "stop"
    assert set(policy.strata) == {s.name for s in model.strata}
    assert np.isfinite(policy[model.strata[0].name].Q).all()  # type: ignore[union-attr]


def test_every_solver_takes_the_same_options_and_reports_its_end() -> None:
    stratum = load_model("paper").top
    for solver in (QMDP(), QLearning(episodes=50), PointBased(time_limit=600, max_trials=5)):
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
