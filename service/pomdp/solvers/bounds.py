"""The two bounds of the point-based solver, and where each starts.

- ``LowerBound``: alpha vectors Γ (one matrix, one action per row);
  V(b) ≥ max_k Γ[k]·b. It starts from the blind policies ("always do a",
  ``blind_lower_bound``) and grows by point-based backups.
- ``UpperBound``: corner values c[s] (from the fast informed bound,
  ``fib_corners``) and belief points (b_i, v_i) combined by the sawtooth
  interpolation V(b) ≤ c·b + min_i φ_i(b) (v_i − c·b_i),
  φ_i(b) = min_{s ∈ supp b_i} b(s)/b_i(s).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from pepper_pomdp.pomdp.model import FloatArray
from pepper_pomdp.pomdp.solvers.arrays import FlatPomdp
from pepper_pomdp.pomdp.solvers.qmdp import value_iteration
from pepper_pomdp.pomdp.transitions import next_values_each, weighted_rows

__all__ = ["IntArray", "LowerBound", "UpperBound", "blind_lower_bound", "fib_corners"]

IntArray = np.ndarray


class LowerBound:
    """Alpha vectors in one growing matrix, with the action of each."""

    def __init__(self, vectors: FloatArray, actions: IntArray) -> None:
        self.size = len(vectors)
        self._G = np.zeros((max(64, 2 * self.size), vectors.shape[1]))
        self._G[: self.size] = vectors
        self._act = np.zeros(len(self._G), dtype=np.int64)
        self._act[: self.size] = actions

    @property
    def G(self) -> FloatArray:
        return self._G[: self.size]

    @property
    def actions(self) -> IntArray:
        return self._act[: self.size]

    def add(self, vector: FloatArray, action: int) -> None:
        """Add a vector, dropping those it dominates everywhere (V is unchanged without them)."""
        dominated: np.ndarray = np.all(self.G <= vector + 1e-12, axis=1)
        if dominated.any():
            self.keep(~dominated)
        if self.size == len(self._G):
            grown = np.zeros((2 * len(self._G), self._G.shape[1]))
            grown[: self.size] = self._G[: self.size]
            self._G = grown
            self._act = np.concatenate([self._act, np.zeros(len(self._act), dtype=np.int64)])
        self._G[self.size] = vector
        self._act[self.size] = action
        self.size += 1

    def value(self, belief: FloatArray) -> float:
        return float((self.G @ belief).max())

    def keep(self, mask: np.ndarray) -> None:
        kept = int(mask.sum())
        self._G[:kept] = self.G[mask]
        self._act[:kept] = self.actions[mask]
        self.size = kept


class UpperBound:
    """Sawtooth interpolation over corner values and belief points.

    Points are kept by their support (CSR-like: ``idx``, ``val``, ``starts``,
    and padded to one width). A point only lowers the bound at b when its
    support lies inside b's (else φ = 0), so one matrix product of support
    masks first finds the (belief, point) pairs that matter, and φ is
    computed for those pairs only.
    """

    #: Above this many mask numbers (points × states), skip the pair filter.
    MASK_LIMIT = 30_000_000

    def __init__(self, corners: FloatArray) -> None:
        self.c = corners.copy()
        self._idx: list[IntArray] = []
        self._val: list[FloatArray] = []
        self._v: list[float] = []
        self._dirty = True
        self.idx = np.zeros(0, dtype=np.int64)
        self.val = np.zeros(0)
        self.starts = np.zeros(0, dtype=np.int64)
        self.points_value = np.zeros(0)
        self.points_corner = np.zeros(0)
        self.inverse = np.zeros(0)
        self.mask = np.zeros((0, len(corners)), dtype=np.float32)
        self.padded_idx = np.zeros((0, 1), dtype=np.int64)
        self.padded_inv = np.zeros((0, 1))

    @property
    def size(self) -> int:
        return len(self._v)

    def _pack(self) -> None:
        if not self._dirty:
            return
        if self._v:
            lengths = np.array([len(i) for i in self._idx])
            self.idx = np.concatenate(self._idx)
            self.val = np.concatenate(self._val)
            self.starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
            self.points_value = np.array(self._v)
            self.inverse = 1.0 / self.val
            # c·b_i for each point, recomputed as corners fall.
            self.points_corner = np.add.reduceat(self.c[self.idx] * self.val, self.starts)
            n, S = len(self._v), len(self.c)
            if n * S <= self.MASK_LIMIT:
                rows = np.repeat(np.arange(n), lengths)
                self.mask = np.zeros((n, S), dtype=np.float32)
                self.mask[rows, self.idx] = 1.0
                # Padding points at column S, a dummy column of ones, with an infinite ratio.
                width = int(lengths.max())
                cols = np.arange(len(self.idx)) - np.repeat(self.starts, lengths)
                self.padded_idx = np.full((n, width), S, dtype=np.int64)
                self.padded_idx[rows, cols] = self.idx
                self.padded_inv = np.full((n, width), np.inf)
                self.padded_inv[rows, cols] = self.inverse
        self._dirty = False

    def values(self, X: FloatArray) -> FloatArray:
        """The upper bound at each row of X (beliefs, each summing to 1)."""
        base = X @ self.c
        if not self._v:
            return base
        self._pack()
        delta = self.points_value - self.points_corner  # ≤ 0 for a useful point
        if len(self._v) * len(self.c) <= self.MASK_LIMIT:
            outside = (X <= 0).astype(np.float32) @ self.mask.T  # support states of point i that b lacks
            inside = outside < 0.5
            if not inside.any():
                return base
            if inside.mean() < 0.25:  # few pairs matter (sparse beliefs): compute those only
                return base + self._pairs(X, inside, delta)
        phi = np.minimum.reduceat(X[:, self.idx] * self.inverse, self.starts, axis=1)
        return base + np.minimum(0.0, (phi * delta).min(axis=1))

    def _pairs(self, X: FloatArray, inside: np.ndarray, delta: FloatArray) -> FloatArray:
        b_rows, points = np.nonzero(inside)
        padded = np.hstack([X, np.ones((len(X), 1))])
        phi = (padded[b_rows[:, None], self.padded_idx[points]] * self.padded_inv[points]).min(axis=1)
        lowest = np.zeros(len(X))
        np.minimum.at(lowest, b_rows, phi * delta[points])
        return lowest

    def prune(self) -> None:
        """Drop points that the newer points' interpolation already bounds as tightly.

        Any subset of the points is still an upper bound, so this only trades tightness
        (none, for a dominated point) for speed."""
        n = self.size
        if n < 2:
            return
        self._pack()
        dense = np.zeros((n, len(self.c)))
        dense[np.repeat(np.arange(n), np.diff(np.append(self.starts, len(self.idx)))), self.idx] = self.val
        keep = np.ones(n, dtype=bool)
        delta = self.points_value - self.points_corner
        for lo in range(0, n, 256):
            block = dense[lo : lo + 256]
            phi = np.minimum.reduceat(block[:, self.idx] * self.inverse, self.starts, axis=1)
            rows = np.arange(lo, lo + len(block))
            older = np.arange(n)[None, :] <= rows[:, None]
            interpolated = np.where(older, np.inf, phi * delta).min(axis=1)
            keep[rows] = np.minimum(0.0, interpolated) > delta[rows] + 1e-12
        self._idx = [i for i, k in zip(self._idx, keep, strict=True) if k]
        self._val = [v for v, k in zip(self._val, keep, strict=True) if k]
        self._v = [v for v, k in zip(self._v, keep, strict=True) if k]
        self._dirty = True

    def add(self, belief: FloatArray, value: float) -> None:
        support = np.flatnonzero(belief > 0)
        if len(support) == 1:
            s = int(support[0])
            if value < self.c[s]:
                self.c[s] = value
                self._dirty = True
            return
        self._idx.append(support)
        self._val.append(belief[support])
        self._v.append(value)
        self._dirty = True


def blind_lower_bound(pomdp: FlatPomdp, iterations: int = 2000, tolerance: float = 1e-6) -> LowerBound:
    """The value of each fixed-action policy, iterated up from a safe constant (each iterate is a lower bound)."""
    gamma = pomdp.discount
    R = pomdp.R.T  # A × S
    alpha = np.repeat((R.min(axis=1) / (1 - gamma))[:, None], pomdp.n_states, axis=1)
    for _ in range(iterations):
        new = R + gamma * next_values_each(pomdp.T, alpha)
        done = float(np.abs(new - alpha).max()) <= tolerance
        alpha = new
        if done:
            break
    return LowerBound(alpha, np.arange(pomdp.n_actions))


def fib_corners(pomdp: FlatPomdp, seconds: float, stop: Callable[[], bool] | None = None) -> FloatArray:
    """Corner values of the fast informed bound, iterated down from QMDP for at most ``seconds``
    (or until ``stop()``).

    FIB: Q(s, a) = R(s, a) + γ Σ_o max_a' Σ_s' T(s'|s, a) Z(o|s', a) Q(s', a'). Each
    iterate from an upper bound is an upper bound, so stopping early is safe.
    """
    Q = value_iteration(pomdp.T, pomdp.R, pomdp.discount)
    gamma = pomdp.discount
    deadline = time.monotonic() + seconds
    A, O = pomdp.n_actions, pomdp.n_obs
    for _ in range(1000):
        if time.monotonic() >= deadline or (stop is not None and stop()):
            break
        new = np.empty_like(Q)
        for a in range(A):
            total = np.zeros(pomdp.n_states)
            for o in range(O):
                total += (weighted_rows(pomdp.T, a, pomdp.Z[a, :, o]) @ Q).max(axis=1)
            new[:, a] = pomdp.R[:, a] + gamma * total
        new = np.minimum(new, Q)
        done = float(np.abs(new - Q).max()) <= 1e-9
        Q = new
        if done:
            break
    return Q.max(axis=1)
