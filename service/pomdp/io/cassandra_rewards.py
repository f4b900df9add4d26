"""The expected immediate reward of a Cassandra ``.pomdp`` file, from its ``R:`` entries.

``R[s, a] = sum_s' T[a, s, s'] sum_o Z[a, s', o] r(a, s, s', o)``. The 4-D
``r`` is never built whole: rewards that depend on ``s`` alone go straight
into ``R``, and the rest is built for one action and a block of states at a
time. ``reward_work`` counts the numbers this takes, so that a file over the
read limits is refused before the work is done.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pepper_pomdp.pomdp.io.cassandra_syntax import ALL, Index
from pepper_pomdp.pomdp.model import FloatArray

__all__ = ["REWARD_BLOCK", "Reward", "expected_reward", "reward_work"]

# How many numbers of r(a, s, s', o) to hold at once when a reward depends on s' or o (32 MB).
REWARD_BLOCK = 1 << 22


@dataclass(frozen=True)
class Reward:
    """One ``R:`` entry; ``level`` is what it depends on beyond s: 0 nothing, 1 s', 2 o."""

    action: Index
    state: Index
    next_state: Index
    obs: Index
    value: float | FloatArray
    level: int


def reward_work(rewards: Sequence[Reward], A: int, S: int, O: int) -> int:
    """How many numbers ``expected_reward`` writes and combines for these entries (before doing it)."""
    level = np.zeros(A, dtype=np.int64) - 1  # per action: the highest level of its entries, -1 for none
    for e in rewards:
        level[e.action] = np.maximum(level[e.action], e.level)
    counts = [np.count_nonzero(level == k) for k in range(3)]
    # Per action above level 0, the reductions over s' (and o) for every state.
    numbers = counts[1] * S * S + counts[2] * S * S * O
    by_range: dict[tuple[int | None, int | None, int | None], tuple[int, int, int]] = {}
    for e in rewards:
        if isinstance(e.action, slice):  # in practice '*': counted once
            key = (e.action.start, e.action.stop, e.action.step)
            if key not in by_range:
                mine = level[e.action]
                by_range[key] = (
                    int(np.count_nonzero(mine == 0)),
                    int(np.count_nonzero(mine == 1)),
                    int(np.count_nonzero(mine == 2)),
                )
            n0, n1, n2 = by_range[key]
        else:
            n0, n1, n2 = (int(level[e.action] == k) for k in range(3))
        s = S if isinstance(e.state, slice) else 1
        s2 = S if isinstance(e.next_state, slice) else 1
        o = O if isinstance(e.obs, slice) else 1
        numbers += n0 * s + n1 * s * s2 + n2 * s * s2 * o
    return int(numbers)


def expected_reward(rewards: Sequence[Reward], T: FloatArray, Z: FloatArray) -> FloatArray:
    """``R[s, a]`` from the ``R:`` entries, applied in file order (later ones win)."""
    A, S, _ = T.shape
    O = Z.shape[2]
    R = np.zeros((S, A))
    per_action: list[list[Reward]] = [[] for _ in range(A)]
    for entry in rewards:
        for a in range(A)[entry.action] if isinstance(entry.action, slice) else (entry.action,):
            per_action[a].append(entry)
    for a, entries in enumerate(per_action):
        if not entries:
            continue
        level = max(e.level for e in entries)
        if level == 0:
            # r depends on s alone, so its expectation is r itself (rows of T and Z sum to 1).
            for e in entries:
                R[e.state, a] = e.value
            continue
        inner = (S, O) if level == 2 else (S,)
        rows = max(1, REWARD_BLOCK // int(np.prod(inner)))
        for lo in range(0, S, rows):
            hi = min(S, lo + rows)
            block = np.zeros((hi - lo, *inner))
            for e in entries:
                if isinstance(e.state, int):
                    if not lo <= e.state < hi:
                        continue
                    s: Index = e.state - lo
                else:
                    s = ALL
                block[(s, e.next_state, e.obs)[: level + 1]] = e.value
            # Reduce over o with Z, then over s' with T.
            over_next = np.einsum("ijk,jk->ij", block, Z[a]) if level == 2 else block * Z[a].sum(axis=1)
            R[lo:hi, a] = np.einsum("ij,ij->i", over_next, T[a, lo:hi])
    return R
