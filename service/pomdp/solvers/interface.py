"""What every solver is: settings, a name, and ``solve(stratum, ...)`` with the same options.

As POMDPs.jl draws it, a solver is a type plus one verb: ``solve`` turns a
stratum into a stratum policy. The options every solver takes are keyword
arguments with the same names and meaning everywhere:

- ``time_limit``: seconds this call may take at most (on top of any limit in
  the solver's own settings: the shorter wins); None, the solver's own;
- ``progress``: called with a ``Progress`` now and then while the solver
  works, and once more (``final``) when it returns;
- ``stop``: a predicate the solver asks between steps; true ends the solve
  early, with the policy found so far;
- ``index``: the stratum's position in its model, for solvers that draw at
  random (Q-learning seeds stratum i with ``seed + i``), so a stratum's
  policy depends on the settings and its position only.

Sharing one time budget among a model's strata is ``solve_model``'s work
(``pomdp.solvers``), not the caller's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from pepper_pomdp.pomdp.model import Stratum
from pepper_pomdp.pomdp.policy import StratumPolicy

__all__ = ["Progress", "ProgressCallback", "Solver", "Stop", "halting"]


@dataclass(frozen=True, slots=True)
class Progress:
    """A snapshot of one solve, as the progress callback receives it."""

    stratum: str
    elapsed: float
    #: The seconds this solve may take (inf: no limit).
    time_limit: float
    #: Units of work done: episodes (Q-learning), search trials (point-based), strata (QMDP, 1 at the end) ...
    done: int
    #: ... and the most there will be (0: no fixed number; time or precision ends the solve).
    total: int = 0
    #: The last report of this solve, sent as it returns.
    final: bool = False
    #: Bounds on the value at b0 (NaN where the solver keeps none).
    lower: float = math.nan
    upper: float = math.nan
    #: The point-based search's sizes: alpha vectors, upper-bound points, backups.
    vectors: int = 0
    points: int = 0
    backups: int = 0

    @property
    def gap(self) -> float:
        return self.upper - self.lower


ProgressCallback = Callable[[Progress], None]
Stop = Callable[[], bool]


class Solver(Protocol):
    """What every solver offers: a name, its settings, and a policy for a stratum."""

    @property
    def name(self) -> str: ...

    def settings(self) -> dict[str, float | int | str]: ...

    def solve(
        self,
        stratum: Stratum,
        *,
        time_limit: float | None = None,
        progress: ProgressCallback | None = None,
        stop: Stop | None = None,
        index: int = 0,
    ) -> StratumPolicy: ...


def halting(stop: Stop | None, time_limit: float | None, start: float) -> Stop | None:
    """One predicate for a solver's loop: ``stop()``, or ``time_limit`` seconds passed since ``start``
    (a ``time.monotonic()``); None when neither can happen."""
    if time_limit is None:
        return stop
    deadline = start + time_limit
    if stop is None:
        return lambda: time.monotonic() >= deadline
    return lambda: stop() or time.monotonic() >= deadline
