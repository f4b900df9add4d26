"""Solvers asked to stop end at their next step with a usable policy."""

from __future__ import annotations

import time

import numpy as np

from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.solvers import PointBased, Progress, QLearning, solve_model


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
