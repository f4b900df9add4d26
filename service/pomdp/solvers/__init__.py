"""Solvers: each one a dataclass of its settings with ``solve(stratum)`` returning a stratum policy.

As POMDPs.jl separates solver, policy, updater and simulator: a solver only
makes policies (``pomdp.policy``), the belief update is ``pomdp.belief``,
and simulation is ``pomdp.simulate``. A model's policy is one stratum
policy per stratum, made by ``solve_model``; the file records the solver's
name and its settings, read from its fields.

- ``QMDP``: value iteration on the underlying MDP;
- ``QLearning``: the paper's tabular Q-learning;
- ``PointBased``: lower and upper bounds with heuristic search (HSVI2/SARSOP style).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal, Protocol

from pepper_pomdp.errors import PolicyError
from pepper_pomdp.pomdp.model import Model, Stratum
from pepper_pomdp.pomdp.policy import Policy, StratumPolicy
from pepper_pomdp.pomdp.solvers.pointbased import PointBased, Progress
from pepper_pomdp.pomdp.solvers.qlearning import QLearning
from pepper_pomdp.pomdp.solvers.qmdp import QMDP

__all__ = ["QMDP", "Method", "PointBased", "Progress", "QLearning", "Solver", "default_policy", "solve_model", "train"]

Method = Literal["qlearning", "qmdp"]


class Solver(Protocol):
    """What every solver offers: a name, its settings, and a policy for a stratum."""

    @property
    def name(self) -> str: ...

    def settings(self) -> dict[str, float | int | str]: ...

    def solve(self, stratum: Stratum) -> StratumPolicy: ...


def solve_model(model: Model, solver: Solver, *, each: Callable[[Stratum, int], StratumPolicy] | None = None) -> Policy:
    """A policy for every stratum of ``model``; ``each(stratum, i)`` replaces ``solver.solve`` where given
    (a caller that wants progress or per-stratum seeds)."""
    strata = {
        stratum.name: (each(stratum, i) if each is not None else solver.solve(stratum))
        for i, stratum in enumerate(model.strata)
    }
    return Policy(model_hash=model.content_hash(), method=solver.name, strata=strata, settings=solver.settings(),
                  model_source=model.source)


def q_learning_policy(model: Model, solver: QLearning, progress: Callable[[int], None] | None = None, *,
                      stop: Callable[[], bool] | None = None) -> Policy:
    """Q-learning on every stratum, stratum i with seed ``seed + i``; ``stop()`` true ends it early."""
    return solve_model(model, solver, each=lambda stratum, i: solver.solve(stratum, progress, offset=i, stop=stop))


def default_policy(model: Model) -> Policy:
    """The policy used when none is given: Q-learning with the paper's settings and seed 0."""
    return q_learning_policy(model, QLearning())


def train(
    model: Model,
    method: Method = "qlearning",
    *,
    episodes: int = 2000,
    steps: int = 50,
    alpha: float = 0.2,
    epsilon: float = 0.1,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
) -> Policy:
    """QMDP or Q-learning by name (what ``pepper-pomdp train`` offers)."""
    if method == "qmdp":
        return solve_model(model, QMDP())
    if method == "qlearning":
        return q_learning_policy(model, QLearning(episodes, steps, alpha, epsilon, seed), progress)
    raise PolicyError(f"unknown training method {method!r} (qlearning or qmdp)")
