"""Belief updaters: equation (1) for one stratum, each in a representation of the belief of its own.

As POMDPs.jl's ``update(up, b, a, o)`` (``update`` here): an ``Updater``
predicts a belief forward, weighs a turn's evidence in (alone, for evidence
that comes after the turn was decided, or against b0 on a first step), and
gives its stratum policy's choice at the belief, computed in the same
representation (``choose``, which is where a representation pays or costs
most). Its beliefs are opaque to the caller, who keeps them and asks
``array`` for the read-only numpy view it reports.

- ``NumpyUpdater``: the functions of ``pomdp.belief`` on read-only arrays;
  any stratum, any policy.
- ``PlainUpdater``: the same sums in plain Python floats, for small dense
  strata with a Q-table policy. For a few states a numpy call costs more
  than the arithmetic it does: the paper's distance stratum (3 states,
  4 actions) takes about a dozen calls per turn, each near a microsecond, for
  some thirty products. It holds the tables as lists (T by column, Z by
  observed value, Q by action) and adds up with ``map`` and ``sum`` in the
  order numpy does (the results agree to the last few bits, not always the last).

``updater_for`` chooses one per stratum and policy, once, and every robot's
controller shares it.
"""

from __future__ import annotations

import functools
from operator import mul
from typing import Protocol, TypeVar

import numpy as np

from pepper_pomdp.pomdp.belief import Resolved, likelihood, predict
from pepper_pomdp.pomdp.model import FloatArray, Stratum
from pepper_pomdp.pomdp.policy import QTablePolicy, StratumPolicy

__all__ = ["MAX_ACTIONS", "MAX_STATES", "NumpyUpdater", "PlainUpdater", "Updater", "update", "updater_for"]

#: Strata up to this size with a Q table and dense transitions take the plain-float updater.
MAX_STATES = 8
MAX_ACTIONS = 16

B = TypeVar("B")


class Updater(Protocol[B]):
    """The belief update of one stratum and its policy's choice, on beliefs of type ``B``."""

    def initial(self) -> B:
        """The stratum's initial belief b0."""
        ...

    def predict(self, belief: B, action: int) -> B:
        """Σ_s P(s'|s, a) · b(s) for every s': the belief after ``action``, before any evidence."""
        ...

    def weigh(self, belief: B, action: int, evidence: Resolved) -> tuple[B, bool]:
        """``belief`` weighed by P(evidence | s', a), normalised, and False; ``belief`` as it was and
        True when the evidence is impossible under it (``belief`` itself with no evidence)."""
        ...

    def choose(self, belief: B) -> tuple[int, float, list[float]]:
        """The policy's action at ``belief`` (the first on ties), its value, and every action's value."""
        ...

    def array(self, belief: B) -> FloatArray:
        """``belief`` as a read-only array, in state order."""
        ...


def update(updater: Updater[B], belief: B, action: int, evidence: Resolved) -> tuple[B, bool]:
    """Equation (1), POMDPs.jl's ``update(up, b, a, o)``: ``belief`` predicted with ``action``, then
    ``evidence`` weighed in; True when it was impossible (the prediction is kept)."""
    return updater.weigh(updater.predict(belief, action), action, evidence)


def _frozen(array: FloatArray) -> FloatArray:
    array.flags.writeable = False
    return array


class NumpyUpdater:
    """Equation (1) through ``pomdp.belief``, on read-only arrays (shared, never written in place)."""

    __slots__ = ("_b0", "_policy", "_stratum")

    def __init__(self, stratum: Stratum, policy: StratumPolicy) -> None:
        self._stratum = stratum
        self._policy = policy
        self._b0 = _frozen(np.array(stratum.b0, dtype=np.float64))

    def initial(self) -> FloatArray:
        return self._b0

    def predict(self, belief: FloatArray, action: int) -> FloatArray:
        return _frozen(predict(self._stratum, belief, action))

    def weigh(self, belief: FloatArray, action: int, evidence: Resolved) -> tuple[FloatArray, bool]:
        lik = likelihood(self._stratum, action, evidence)
        if lik is None:
            return belief, False
        posterior = belief * lik
        total = posterior.sum()
        if not total > 0.0:  # also catches NaN
            return belief, True
        posterior /= total
        return _frozen(posterior), False

    def choose(self, belief: FloatArray) -> tuple[int, float, list[float]]:
        best, value, values = self._policy.choose_with_values(belief)
        return best, value, values.tolist()

    def array(self, belief: FloatArray) -> FloatArray:
        return belief


class PlainUpdater:
    """One small stratum's tables and its Q-table policy as lists of floats; beliefs are lists."""

    __slots__ = ("_b0", "_columns", "_q", "_z", "_z_rows")

    def __init__(self, stratum: Stratum, policy: QTablePolicy) -> None:
        T = np.asarray(stratum.T, dtype=np.float64)
        n = stratum.n_states
        self._b0: list[float] = stratum.b0.tolist()
        #: _columns[a][s'] = [T[a, s, s'] for s]: the prediction of s' is one dot product.
        self._columns = [[T[a, :, j].tolist() for j in range(n)] for a in range(stratum.n_actions)]
        #: _z[m][a][o] = [Z[a, s', o] for s']: a hard observation's likelihood, ready.
        self._z = {
            m: [[mod.Z[a, :, o].tolist() for o in range(len(mod.values))] for a in range(stratum.n_actions)]
            for m, mod in stratum.modalities.items()
        }
        #: _z_rows[m][a][s'] = [Z[a, s', o] for o]: soft evidence is one dot product per state.
        self._z_rows = {
            m: [mod.Z[a].tolist() for a in range(stratum.n_actions)] for m, mod in stratum.modalities.items()
        }
        #: _q[a] = [Q[s, a] for s]
        self._q = [policy.Q[:, a].tolist() for a in range(policy.Q.shape[1])]

    def initial(self) -> list[float]:
        return list(self._b0)

    def predict(self, belief: list[float], action: int) -> list[float]:
        return [sum(map(mul, belief, column)) for column in self._columns[action]]

    def _likelihood(self, action: int, evidence: Resolved) -> list[float] | None:
        """P(evidence | s', a) for every s', or None with no evidence (as ``belief.likelihood``)."""
        result: list[float] | None = None
        for name, value in evidence:
            if isinstance(value, int):
                term = self._z[name][action][value]
            else:
                q = value if isinstance(value, list) else value.tolist()
                term = [sum(map(mul, row, q)) for row in self._z_rows[name][action]]
            result = term if result is None else list(map(mul, result, term))
        return result

    def weigh(self, belief: list[float], action: int, evidence: Resolved) -> tuple[list[float], bool]:
        lik = self._likelihood(action, evidence)
        if lik is None:
            return belief, False
        posterior = list(map(mul, belief, lik))
        total = sum(posterior)
        if not total > 0.0:  # also catches NaN
            return belief, True
        return [p / total for p in posterior], False

    def choose(self, belief: list[float]) -> tuple[int, float, list[float]]:
        values = [sum(map(mul, belief, column)) for column in self._q]
        best = values.index(max(values))  # the first on ties, as numpy.argmax
        return best, values[best], values

    def array(self, belief: list[float]) -> FloatArray:
        return _frozen(np.array(belief, dtype=np.float64))


@functools.lru_cache(maxsize=64)
def updater_for(stratum: Stratum, policy: StratumPolicy) -> NumpyUpdater | PlainUpdater:
    """The shared updater of ``stratum`` under ``policy``: plain floats where they are faster, numpy otherwise."""
    if (
        isinstance(policy, QTablePolicy)
        and isinstance(stratum.T, np.ndarray)
        and stratum.n_states <= MAX_STATES
        and stratum.n_actions <= MAX_ACTIONS
    ):
        return PlainUpdater(stratum, policy)
    return NumpyUpdater(stratum, policy)
