"""Solvers: each one a dataclass of its settings with ``solve(stratum, ...)`` returning a stratum policy.

As POMDPs.jl separates solver, policy, updater and simulator: a solver only
makes policies (``pomdp.policy``), the belief update is ``pomdp.updaters``
(on ``pomdp.belief``), simulation is ``pomdp.simulate`` and files are
``pomdp.io``. Every solver's ``solve`` takes the same options
(``solvers.interface``). A model's policy is one stratum policy per stratum,
made by ``solve_model``, which also shares a time budget among the strata;
the policy records the solver's name and its settings, read from its fields.

- ``QMDP``: value iteration on the underlying MDP;
- ``QLearning``: the paper's tabular Q-learning;
- ``PointBased``: lower and upper bounds with heuristic search (HSVI2/SARSOP style).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Literal

from pepper_pomdp.errors import PolicyError
from pepper_pomdp.pomdp.model import Model, Stratum
from pepper_pomdp.pomdp.policy import Policy, StratumPolicy
from pepper_pomdp.pomdp.solvers.interface import Progress, ProgressCallback, Solver, Stop
from pepper_pomdp.pomdp.solvers.pointbased import PointBased
from pepper_pomdp.pomdp.solvers.qlearning import QLearning
from pepper_pomdp.pomdp.solvers.qmdp import QMDP

__all__ = [
    "QMDP",
    "Method",
    "PointBased",
    "Progress",
    "ProgressCallback",
    "QLearning",
    "Solver",
    "Stop",
    "default_policy",
    "solve_model",
    "train",
]

Method = Literal["qlearning", "qmdp"]


def solve_model(
    model: Model,
    solver: Solver,
    *,
    strata: Sequence[Stratum] | None = None,
    time_limit: float | None = None,
    progress: ProgressCallback | None = None,
    stop: Stop | None = None,
) -> Policy:
    """A policy for every stratum of ``model`` (or for ``strata`` only), each made by ``solver.solve``.

    ``time_limit`` is for the whole model: each stratum in turn gets an even share
    of what is left, so fast ones leave time to the others (None: each solve takes
    the solver's own limit, if any). ``progress`` and ``stop`` go to every solve;
    once stopped, the strata left return at once with the policy their solver
    starts from, and the settings record ``stopped_by``: the stop's ``name`` (a
    signal's, from the command line) or "stop".
    """
    chosen = tuple(model.strata if strata is None else strata)
    position = {s.name: i for i, s in enumerate(model.strata)}
    start = time.monotonic()
    solved: dict[str, StratumPolicy] = {}
    for i, stratum in enumerate(chosen):
        share = None
        if time_limit is not None:
            share = max(0.0, time_limit - (time.monotonic() - start)) / (len(chosen) - i)
        solved[stratum.name] = solver.solve(
            stratum, time_limit=share, progress=progress, stop=stop, index=position[stratum.name]
        )
    settings = solver.settings()
    if stop is not None and stop():
        settings = settings | {"stopped_by": getattr(stop, "name", "") or "stop"}
    return Policy(
        model_hash=model.content_hash(), method=solver.name, strata=solved, settings=settings, model_source=model.source
    )


def default_policy(model: Model) -> Policy:
    """The policy used when none is given: Q-learning with the paper's settings and seed 0."""
    return solve_model(model, QLearning())


def train(
    model: Model,
    method: Method = "qlearning",
    *,
    episodes: int = 2000,
    steps: int = 50,
    alpha: float = 0.2,
    epsilon: float = 0.1,
    seed: int = 0,
    progress: ProgressCallback | None = None,
) -> Policy:
    """QMDP or Q-learning by name (what ``pepper-pomdp train`` offers)."""
    if method == "qmdp":
        return solve_model(model, QMDP(), progress=progress)
    if method == "qlearning":
        return solve_model(model, QLearning(episodes, steps, alpha, epsilon, seed), progress=progress)
    raise PolicyError(f"unknown training method {method!r} (qlearning or qmdp)")
