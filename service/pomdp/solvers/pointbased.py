"""A point-based solver in the manner of HSVI2 and SARSOP: two bounds, and search where they differ.

The value function is bracketed by

- a **lower bound**: a set of alpha vectors Γ (one matrix, one action per
  row); V(b) ≥ max_k Γ[k]·b. It starts from the blind policies ("always do
  a") and grows by point-based backups. Its vectors are the policy.
- an **upper bound**: corner values c[s] (from the fast informed bound)
  and belief points (b_i, v_i) combined by the sawtooth interpolation
  V(b) ≤ c·b + min_i φ_i(b) (v_i − c·b_i), φ_i(b) = min_{s ∈ supp b_i} b(s)/b_i(s).

Each trial walks down from b0, choosing the action of highest upper value
and the observation whose child has the largest weighted excess gap
(HSVI's rule), until the gap is under the target for that depth; then it
backs up both bounds along the path, deepest first. The trial's target is
a fraction of the current gap at b0, so the first trials are shallow and
later ones go deeper as the bounds close (as SARSOP does in spirit with its
target level); a trial that changed nothing halves that fraction, so the
search never repeats itself.

Everything per belief is one set of numpy operations over all actions and
observations at once: the children τ(b, a, o) are an (A·O × S) matrix,
restricted to the states the predicted beliefs can reach, which keeps
sparse models (Tag, RockSample) cheap. A new vector removes the vectors it
dominates everywhere. (Pruning the vectors that are best at none of the
beliefs searched so far, as SARSOP does, was tried and dropped: the bounds
stay valid but the policy that acts on what is left can fall far below
them, 15.9 against a lower bound of 20.5 on RockSample 7,8.)

The search has no randomness: for the same model, settings and number of
trials it gives the same bounds and vectors. A time limit stops it between
backups: its own ``time_limit``, or the caller's if that is shorter.

The two bounds themselves are in ``bounds``; this module searches with them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.model import FloatArray, Stratum
from pepper_pomdp.pomdp.policy import AlphaVectorPolicy
from pepper_pomdp.pomdp.solvers.arrays import FlatPomdp, flatten, settings_of
from pepper_pomdp.pomdp.solvers.bounds import IntArray, LowerBound, UpperBound, blind_lower_bound, fib_corners
from pepper_pomdp.pomdp.solvers.interface import Progress, ProgressCallback, Stop
from pepper_pomdp.pomdp.transitions import next_values_each, predict_each

__all__ = ["Bounds", "PointBased", "SearchState"]


@dataclass(frozen=True, slots=True)
class Bounds:
    """The bounds at b0 when the search stopped, and why it stopped."""

    lower: float
    upper: float
    elapsed: float
    trials: int
    backups: int
    reason: str


@dataclass
class SearchState:
    """Both bounds and the search counts, for a solver to continue from."""

    pomdp: FlatPomdp
    lower: LowerBound
    upper: UpperBound
    trials: int = 0
    backups: int = 0


@dataclass(frozen=True)
class PointBased:
    """Settings of the point-based solver (recorded in the policy file)."""

    name = "point-based"

    #: Stop when this many seconds have passed ...
    time_limit: float = 60.0
    #: ... or when the gap at b0 is at most this.
    precision: float = 1e-3
    #: Each trial goes down until the gap is under this fraction of the gap at b0 (scaled by γ^-depth).
    target_fraction: float = 0.5
    #: No trial goes deeper than this.
    max_depth: int = 250
    #: Stop after this many trials (0: no limit), for runs that must repeat exactly.
    max_trials: int = 0
    #: The share of the time limit (at most) for iterating the fast informed bound before the search.
    fib_share: float = 0.05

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
    ) -> AlphaVectorPolicy:
        """The lower bound's alpha vectors; ``stop()`` true ends the search early (with what it has).
        A report every half second or so, with both bounds at b0."""
        state, bounds = self.search(stratum, progress, stop=stop, time_limit=time_limit)
        return AlphaVectorPolicy(
            stratum=stratum.name,
            states=stratum.states,
            actions=stratum.actions,
            vectors=state.lower.G.copy(),
            vector_actions=state.lower.actions.copy(),
            lower=bounds.lower,
            upper=bounds.upper,
        )

    # -- the search ----------------------------------------------------------

    def search(
        self,
        stratum: Stratum,
        progress: ProgressCallback | None = None,
        *,
        stop: Stop | None = None,
        time_limit: float | None = None,
    ) -> tuple[SearchState, Bounds]:
        """Both bounds as the search left them, and why it stopped (``solve``'s options)."""
        if not 0.0 <= stratum.discount < 1.0:
            # Both bounds start from sums over an infinite horizon: R / (1 - γ) has no value at γ = 1.
            raise ModelError(
                f"stratum {stratum.name!r}: the point-based solver needs a discount in [0, 1), "
                f"not {stratum.discount:g} (Q-learning and QMDP take any)"
            )
        start = time.monotonic()
        limit = self.time_limit if time_limit is None else min(self.time_limit, time_limit)
        deadline = start + limit
        pomdp = flatten(stratum)
        state = SearchState(
            pomdp, blind_lower_bound(pomdp), UpperBound(fib_corners(pomdp, self.fib_share * limit, stop))
        )

        def report(now: float, lower: float, upper: float, final: bool = False) -> None:
            assert progress is not None
            progress(
                Progress(
                    stratum.name,
                    now - start,
                    limit,
                    state.trials,
                    self.max_trials,
                    final,
                    lower,
                    upper,
                    state.lower.size,
                    state.upper.size,
                    state.backups,
                )
            )

        b0 = pomdp.b0
        last_report = -1.0
        last_upper_prune = 64
        fraction = self.target_fraction
        reason = "time limit"
        while True:
            lower, upper = state.lower.value(b0), float(state.upper.values(b0[None])[0])
            now = time.monotonic()
            if progress is not None and now - last_report >= 0.5:
                last_report = now
                report(now, lower, upper)
            if upper - lower <= self.precision:
                reason = "precision reached"
                break
            if now >= deadline:
                break
            if self.max_trials and state.trials >= self.max_trials:
                reason = "trial limit"
                break
            if stop is not None and stop():
                reason = "stopped"
                break
            before = (lower, upper, state.lower.size, state.upper.size)
            self._trial(state, max(self.precision, fraction * (upper - lower)), deadline)
            state.trials += 1
            after = (state.lower.value(b0), float(state.upper.values(b0[None])[0]), state.lower.size, state.upper.size)
            # A trial that changed nothing would be repeated as it was: go deeper next time.
            fraction = fraction / 2 if after == before else min(self.target_fraction, fraction * 1.5)
            if state.upper.size >= 2 * last_upper_prune:
                state.upper.prune()
                last_upper_prune = max(64, state.upper.size)
        lower, upper = state.lower.value(b0), float(state.upper.values(b0[None])[0])
        now = time.monotonic()
        if progress is not None:
            report(now, lower, upper, final=True)
        return state, Bounds(lower, upper, now - start, state.trials, state.backups, reason)

    def _trial(self, state: SearchState, epsilon: float, deadline: float) -> None:
        gamma = state.pomdp.discount
        b = state.pomdp.b0
        path: list[FloatArray] = []
        threshold = epsilon
        for _depth in range(self.max_depth):
            look = _look_ahead(state, b)
            # The node's own bounds, as SARSOP stops: a gap that only a backup here would
            # close is closed by backing it up, or every later trial stops here unchanged.
            if look.upper_here - look.lower_here <= threshold:
                break
            path.append(b)
            a = int(np.argmax(look.q_upper))
            threshold = threshold / gamma if gamma > 0.0 else float("inf")  # γ = 0: nothing below counts
            rows = look.children.rows_of(a)
            if len(rows) == 0:
                break
            p = look.children.p[rows]
            excess = p * look.upper[rows] - look.lower[rows] - p * threshold
            if excess.max() <= 0:
                break
            b = look.children.X[rows[int(np.argmax(excess))]]
            if time.monotonic() >= deadline:
                break
        for belief in reversed(path):
            _backup(state, belief)
            if time.monotonic() >= deadline:
                break


@dataclass(frozen=True, slots=True)
class _Children:
    """τ(b, a, o) for every (a, o) with P(o | b, a) > 0, restricted to the reachable states."""

    X: FloatArray  # normalised children, rows (a, o) with p > 0, full width S
    p: FloatArray  # P(o | b, a) for each row
    action: IntArray  # the a of each row
    obs: IntArray  # the o of each row
    reward: FloatArray  # b·R[:, a] for every a
    n_actions: int

    def rows_of(self, a: int) -> IntArray:
        return np.flatnonzero(self.action == a)


def _expand(pomdp: FlatPomdp, b: FloatArray) -> _Children:
    predicted = predict_each(pomdp.T, b)  # A × S
    reach = np.flatnonzero(predicted.any(axis=0))
    joint = predicted[:, reach, None] * pomdp.Z[:, reach, :]  # A × reach × O, unnormalised children
    p = joint.sum(axis=1)  # A × O
    a_idx, o_idx = np.nonzero(p > 1e-12)
    X = np.zeros((len(a_idx), pomdp.n_states))
    X[:, reach] = joint[a_idx, :, o_idx] / p[a_idx, o_idx][:, None]
    return _Children(X, p[a_idx, o_idx], a_idx, o_idx, b @ pomdp.R, pomdp.n_actions)


def _by_action(children: _Children, weighted: FloatArray) -> FloatArray:
    return np.bincount(children.action, weights=weighted, minlength=children.n_actions).astype(np.float64)


@dataclass(frozen=True, slots=True)
class _LookAhead:
    """Both bounds at b and at each of its children, and the upper Q of each action."""

    children: _Children
    lower: FloatArray  # p · L(child)
    upper: FloatArray  # U(child)
    best: IntArray  # the lower bound's best vector at each child
    lower_here: float
    upper_here: float
    q_upper: FloatArray


def _look_ahead(state: SearchState, b: FloatArray) -> _LookAhead:
    children = _expand(state.pomdp, b)
    reach = np.flatnonzero(children.X.any(axis=0))
    G = state.lower.G
    values = children.X[:, reach] @ G[:, reach].T
    best = values.argmax(axis=1)
    lower = children.p * values[np.arange(len(best)), best]
    upper_all = state.upper.values(np.vstack([b, children.X]))
    upper = upper_all[1:]
    q_upper = children.reward + state.pomdp.discount * _by_action(children, children.p * upper)
    return _LookAhead(children, lower, upper, best, state.lower.value(b), float(upper_all[0]), q_upper)


def _backup(state: SearchState, b: FloatArray) -> None:
    """Point-based backup of both bounds at b."""
    pomdp = state.pomdp
    look = _look_ahead(state, b)
    children = look.children
    G = state.lower.G
    # g[a, s'] = Σ_o Z[a, s', o] Γ[k(a, o), s']. An observation b cannot produce under a
    # still needs a vector (any one keeps α a lower bound): it gets the best vector at b,
    # and the observations b can produce are corrections to that.
    A, S = pomdp.n_actions, pomdp.n_states
    fallback = G[int((G @ b).argmax())]
    g = np.broadcast_to(fallback, (A, S)).copy()
    np.add.at(g, children.action, pomdp.Z[children.action, :, children.obs] * (G[look.best] - fallback))
    alphas = pomdp.R.T + pomdp.discount * next_values_each(pomdp.T, g)
    values = alphas @ b
    a = int(np.argmax(values))
    if values[a] > look.lower_here + 1e-12:
        state.lower.add(alphas[a], a)
    u = float(look.q_upper.max())
    if u < look.upper_here - 1e-9 * (1.0 + abs(u)):
        state.upper.add(b, u)
    state.backups += 1
