"""QMDP: value iteration on the underlying MDP, acting on the belief through Q.

Q(s, a) = R(s, a) + γ Σ_s' T(s'|s, a) max_a' Q(s', a'), iterated to a fixed
point. It assumes the state is known after one step, so it never acts to
find out; it is the baseline, the oracle Q-learning is tested against, and
the upper bound the point-based solver starts from.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from pepper_pomdp.pomdp.model import FloatArray, Stratum
from pepper_pomdp.pomdp.policy import QTablePolicy
from pepper_pomdp.pomdp.solvers.arrays import settings_of
from pepper_pomdp.pomdp.solvers.interface import Progress, ProgressCallback, Stop, halting
from pepper_pomdp.pomdp.transitions import TransitionTable, next_values

__all__ = ["QMDP", "qmdp", "value_iteration"]


def value_iteration(
    T: TransitionTable,
    R: FloatArray,
    discount: float,
    *,
    tolerance: float = 1e-10,
    max_iterations: int = 100_000,
    stop: Stop | None = None,
) -> FloatArray:
    """Q[s, a] of the MDP with T[a, s, s'] and R[s, a]; ``stop()`` true (asked every sweep) ends it early."""
    Q = R.copy()
    for _ in range(max_iterations):
        if stop is not None and stop():
            break
        V = Q.max(axis=1)
        new = R + discount * next_values(T, V).T  # (A × S) -> S × A
        delta = float(np.abs(new - Q).max())
        Q = new
        if delta <= tolerance:
            break
    return Q


def qmdp(
    stratum: Stratum, *, tolerance: float = 1e-10, max_iterations: int = 100_000, stop: Stop | None = None
) -> FloatArray:
    """Q[s, a] of value iteration on the stratum's underlying MDP."""
    return value_iteration(
        stratum.T, stratum.R, stratum.discount, tolerance=tolerance, max_iterations=max_iterations, stop=stop
    )


@dataclass(frozen=True)
class QMDP:
    """Settings of QMDP (recorded in the policy file)."""

    name = "qmdp"

    tolerance: float = 1e-10
    max_iterations: int = 100_000

    def settings(self) -> dict[str, float | int | str]:
        return settings_of(self)

    def solve(
        self,
        stratum: Stratum,
        *,
        time_limit: float | None = None,
        progress: ProgressCallback | None = None,
        stop: Stop | None = None,
        index: int = 0,
    ) -> QTablePolicy:
        """Value iteration to the tolerance (in seconds, usually), or until stopped; one final report."""
        start = time.monotonic()
        Q = qmdp(
            stratum, tolerance=self.tolerance, max_iterations=self.max_iterations, stop=halting(stop, time_limit, start)
        )
        if progress is not None:
            progress(
                Progress(
                    stratum.name,
                    time.monotonic() - start,
                    math.inf if time_limit is None else time_limit,
                    done=1,
                    total=1,
                    final=True,
                )
            )
        return QTablePolicy(stratum.name, stratum.states, stratum.actions, Q)
