"""Equation (1) and the policy's choice for small strata, in plain floats.

For a stratum of a few states, a numpy call costs more than the arithmetic
it does: the paper's distance stratum (3 states, 4 actions) takes about a
dozen calls per turn, each near a microsecond, for some thirty products.
``SmallKernel`` holds the stratum's tables as Python lists (T by column, Z
by observed value, Q by action) and does the same sums with ``map`` and
``sum``, in the same order as the numpy functions of ``pomdp.belief`` (so
the results agree to the last few bits, not always to the last bit).

A kernel is made once per stratum and policy (``kernel_for``) and shared by
every robot's controller; ``None`` when the stratum is too big, or its
transitions are sparse, or its policy is not a Q table: numpy then.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from operator import mul

import numpy as np

from pepper_pomdp.pomdp.model import Stratum
from pepper_pomdp.pomdp.policy import QTablePolicy, StratumPolicy

__all__ = ["MAX_ACTIONS", "MAX_STATES", "SmallKernel", "first_max", "kernel_for"]

#: Strata up to this size take the plain-float path.
MAX_STATES = 8
MAX_ACTIONS = 16


class SmallKernel:
    """One small stratum's tables and its Q-table policy, as lists of floats."""

    __slots__ = ("_columns", "_q", "_z", "_z_rows", "n")

    def __init__(self, stratum: Stratum, policy: QTablePolicy) -> None:
        T = np.asarray(stratum.T, dtype=np.float64)
        self.n = stratum.n_states
        #: _columns[a][s'] = [T[a, s, s'] for s]: the prediction of s' is one dot product.
        self._columns = [[T[a, :, j].tolist() for j in range(self.n)] for a in range(stratum.n_actions)]
        #: _z[m][a][o] = [Z[a, s', o] for s']: a hard observation's likelihood, ready.
        self._z = {m: [[mod.Z[a, :, o].tolist() for o in range(len(mod.values))] for a in range(stratum.n_actions)]
                   for m, mod in stratum.modalities.items()}
        #: _z_rows[m][a][s'] = [Z[a, s', o] for o]: soft evidence is one dot product per state.
        self._z_rows = {m: [mod.Z[a].tolist() for a in range(stratum.n_actions)] for m, mod in stratum.modalities.items()}
        #: _q[a] = [Q[s, a] for s]
        self._q = [policy.Q[:, a].tolist() for a in range(policy.Q.shape[1])]

    def predict(self, belief: list[float], action: int) -> list[float]:
        """Σ_s P(s'|s, a) · b(s) for every s'."""
        return [sum(map(mul, belief, column)) for column in self._columns[action]]

    def likelihood(self, action: int, evidence: Sequence[tuple[str, int | np.ndarray]]) -> list[float] | None:
        """P(evidence | s', a) for every s', or None with no evidence (as ``belief.likelihood``)."""
        result: list[float] | None = None
        for name, value in evidence:
            if isinstance(value, int):
                term = self._z[name][action][value]
            else:
                q = value.tolist()
                term = [sum(map(mul, row, q)) for row in self._z_rows[name][action]]
            result = term if result is None else list(map(mul, result, term))
        return result

    def weigh(self, predicted: list[float], lik: list[float] | None) -> tuple[list[float], bool]:
        """The normalised posterior and False, or the prediction and True when the evidence is impossible."""
        if lik is None:
            return predicted, False
        posterior = list(map(mul, predicted, lik))
        total = sum(posterior)
        if not total > 0.0:  # also catches NaN
            return predicted, True
        return [p / total for p in posterior], False

    def values(self, belief: list[float]) -> list[float]:
        """Σ_s b(s) · Q(s, a) for every action a."""
        return [sum(map(mul, belief, column)) for column in self._q]


def first_max(values: list[float]) -> int:
    """The index of the largest value, the first on ties (as ``numpy.argmax``)."""
    return values.index(max(values))


@functools.lru_cache(maxsize=64)
def kernel_for(stratum: Stratum, policy: StratumPolicy) -> SmallKernel | None:
    """The shared kernel of a small stratum with a Q-table policy; None where numpy is the way."""
    if not isinstance(policy, QTablePolicy) or not isinstance(stratum.T, np.ndarray):
        return None
    if stratum.n_states > MAX_STATES or stratum.n_actions > MAX_ACTIONS:
        return None
    return SmallKernel(stratum, policy)
