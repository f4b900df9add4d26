"""Policies: what acts on a belief. Q tables and alpha vectors, one interface.

Two kinds of stratum policy, used the same way by the controller and the service:

- ``QTablePolicy``: Q[s, a] of the underlying MDP (QMDP, Q-learning), acting
  by equation (3) of the paper, π(b) = argmax_a Σ_s b(s) · Q(s, a);
- ``AlphaVectorPolicy``: alpha vectors with an action each (a point-based
  solver, SARSOP), acting by π(b) = action of argmax_k α_k · b.

Both answer ``choose(belief) -> (action index, value)`` and
``action_values(belief)``. A policy is tied to the stratum's state and
action *names*: ``matched`` reorders it to a stratum's order and refuses a
policy whose names differ, so a file with its columns permuted acts right
or not at all.

How policies are made is in ``pomdp.solvers``; how they are written and
read is in ``pomdp.io.policy_file`` (``save_policy``, ``load_policy``): this
module knows no files, so the policy and its file format do not import each
other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pepper_pomdp.errors import PolicyError
from pepper_pomdp.pomdp.model import FloatArray, Stratum

__all__ = ["AlphaVectorPolicy", "Policy", "QTablePolicy", "StratumPolicy"]


def _reorder(names: tuple[str, ...], wanted: tuple[str, ...], kind: str, where: str) -> npt.NDArray[np.intp] | None:
    """Indices that put ``names`` in the order of ``wanted``; None when already in order."""
    if names == wanted:
        return None
    if sorted(names) != sorted(wanted) or len(set(names)) != len(names):
        missing = [n for n in wanted if n not in names]
        extra = [n for n in names if n not in wanted]
        detail = f"missing {missing[0]!r}" if missing else f"unknown {extra[0]!r}" if extra else "names repeated"
        raise PolicyError(f"{where}: the policy's {kind} do not match the model's ({detail})")
    position = {n: i for i, n in enumerate(names)}
    return np.array([position[n] for n in wanted], dtype=np.intp)


@dataclass(frozen=True, eq=False)
class QTablePolicy:
    """Q[s, a] for one stratum, and the belief policy it induces."""

    stratum: str
    states: tuple[str, ...]
    actions: tuple[str, ...]
    Q: FloatArray

    def action_values(self, belief: FloatArray) -> FloatArray:
        """Σ_s b(s) · Q(s, a) for every action a."""
        return belief @ self.Q

    def choose(self, belief: FloatArray) -> tuple[int, float]:
        """The action of highest value under ``belief`` (the first on ties), and that value."""
        values = belief @ self.Q
        best = int(np.argmax(values))
        return best, float(values[best])

    def choose_with_values(self, belief: FloatArray) -> tuple[int, float, FloatArray]:
        """``choose`` and ``action_values`` at once, from one product."""
        values = belief @ self.Q
        best = int(np.argmax(values))
        return best, float(values[best]), values

    def choose_many(self, beliefs: FloatArray, states: npt.NDArray[np.intp] | None = None) -> npt.NDArray[np.intp]:
        """``choose`` for each row of ``beliefs``: the action indices only. With ``states``, the
        beliefs' columns are those states (the others have probability 0)."""
        Q = self.Q if states is None else self.Q[states]
        return np.argmax(beliefs @ Q, axis=1)

    def matched(self, stratum: Stratum, where: str) -> QTablePolicy:
        s = _reorder(self.states, stratum.states, "states", where)
        a = _reorder(self.actions, stratum.actions, "actions", where)
        if s is None and a is None:
            return self
        Q = self.Q if s is None else self.Q[s]
        Q = Q if a is None else Q[:, a]
        return QTablePolicy(self.stratum, stratum.states, stratum.actions, np.ascontiguousarray(Q))


@dataclass(frozen=True, eq=False)
class AlphaVectorPolicy:
    """Alpha vectors (rows of ``vectors``) with the action each one starts with.

    ``lower``/``upper`` are the solver's bounds on the value at b0 when it
    stopped (NaN when unknown, e.g. a file written by another tool).
    """

    stratum: str
    states: tuple[str, ...]
    actions: tuple[str, ...]
    vectors: FloatArray
    vector_actions: npt.NDArray[np.int64]
    lower: float = float("nan")
    upper: float = float("nan")

    def action_values(self, belief: FloatArray) -> FloatArray:
        """For each action, the best value of its vectors under ``belief`` (−inf if it has none)."""
        return self._by_action(self.vectors @ belief)

    def _by_action(self, values: FloatArray) -> FloatArray:
        """For each action, the best of ``values`` (one per vector) among its vectors (−inf if none)."""
        out = np.full(len(self.actions), -np.inf)
        np.maximum.at(out, self.vector_actions, values)
        return out

    def choose(self, belief: FloatArray) -> tuple[int, float]:
        """The action of the best vector under ``belief`` (the first on ties), and its value."""
        values = self.vectors @ belief
        best = int(np.argmax(values))
        return int(self.vector_actions[best]), float(values[best])

    def choose_with_values(self, belief: FloatArray) -> tuple[int, float, FloatArray]:
        """``choose`` and ``action_values`` at once, from one product."""
        values = self.vectors @ belief
        best = int(np.argmax(values))
        return int(self.vector_actions[best]), float(values[best]), self._by_action(values)

    def choose_many(self, beliefs: FloatArray, states: npt.NDArray[np.intp] | None = None) -> npt.NDArray[np.intp]:
        """``choose`` for each row of ``beliefs``: the action indices only. With ``states``, the
        beliefs' columns are those states (the others have probability 0)."""
        vectors = self.vectors if states is None else self.vectors[:, states]
        return self.vector_actions[np.argmax(beliefs @ vectors.T, axis=1)]

    def matched(self, stratum: Stratum, where: str) -> AlphaVectorPolicy:
        s = _reorder(self.states, stratum.states, "states", where)
        a = _reorder(self.actions, stratum.actions, "actions", where)
        if s is None and a is None:
            return self
        vectors = self.vectors if s is None else self.vectors[:, s]
        acts = self.vector_actions
        if a is not None:
            new_index = np.empty(len(a), dtype=np.int64)
            new_index[a] = np.arange(len(a))  # old action index -> the model's
            acts = new_index[acts]
        return AlphaVectorPolicy(
            self.stratum, stratum.states, stratum.actions, np.ascontiguousarray(vectors), acts, self.lower, self.upper
        )


StratumPolicy = QTablePolicy | AlphaVectorPolicy


@dataclass(frozen=True, eq=False)
class Policy:
    """A policy for every stratum of one model, identified by the model's content hash.

    ``method`` names the solver and ``settings`` its settings (its fields), so
    a policy file says how it was made.
    """

    model_hash: str
    method: str
    strata: dict[str, StratumPolicy]
    settings: dict[str, float | int | str] = field(default_factory=dict)
    #: The model file it was made from, for people reading the file (the hash is what is checked).
    model_source: str = ""

    def __getitem__(self, stratum: str) -> StratumPolicy:
        return self.strata[stratum]
