"""Tabular ε-greedy Q-learning on simulated episodes of a stratum, equation (2) of the paper.

States are treated as definite, as in the paper; acting uses the belief
through the learnt Q. In the limit it converges to QMDP's Q.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pepper_pomdp.errors import PolicyError
from pepper_pomdp.pomdp.model import FloatArray, Stratum
from pepper_pomdp.pomdp.policy import QTablePolicy
from pepper_pomdp.pomdp.solvers.arrays import settings_of
from pepper_pomdp.pomdp.solvers.interface import Progress, ProgressCallback, Stop, halting
from pepper_pomdp.pomdp.transitions import SparseTransitions, sample_next

__all__ = ["QLearning", "q_learning"]


def q_learning(
    stratum: Stratum,
    *,
    episodes: int = 2000,
    steps: int = 50,
    alpha: float = 0.2,
    gamma: float | None = None,
    epsilon: float = 0.1,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> FloatArray:
    """Q[s, a] learnt from ``episodes`` episodes of ``steps`` steps, each starting in a state drawn from b0.

    ``gamma`` defaults to the stratum's discount. The result depends only on the arguments;
    ``stop()`` true ends the learning early, with the Q learnt so far.
    """
    gamma = stratum.discount if gamma is None else gamma
    rng = np.random.default_rng(seed)
    S, A = stratum.n_states, stratum.n_actions
    Q = np.zeros((S, A))
    T = stratum.T
    sparse = isinstance(T, SparseTransitions)
    if not isinstance(T, SparseTransitions):
        cdf_T = np.cumsum(T, axis=2)
        cdf_T[..., -1] = 1.0  # guard against rounding: a draw of 0.99999999 always lands
    cdf_b0 = np.cumsum(stratum.b0)
    cdf_b0[-1] = 1.0
    R = stratum.R
    for episode in range(episodes):
        if stop is not None and stop():
            break
        # Draw the episode's randomness in bulk: the per-step loop is pure Python.
        explore = rng.random(steps) < epsilon
        random_actions = rng.integers(0, A, steps)
        draws = rng.random(steps)
        s = int(np.searchsorted(cdf_b0, rng.random(), side="right"))
        for t in range(steps):
            a = int(random_actions[t]) if explore[t] else int(np.argmax(Q[s]))
            if sparse:
                s_next = int(sample_next(T, np.array([a]), np.array([s]), draws[t : t + 1])[0])
            else:
                s_next = int(np.searchsorted(cdf_T[a, s], draws[t], side="right"))
            Q[s, a] += alpha * (R[s, a] + gamma * Q[s_next].max() - Q[s, a])
            s = s_next
        if progress is not None:
            progress(episode)
    return Q


@dataclass(frozen=True)
class QLearning:
    """Settings of Q-learning (recorded in the policy file); checked when made."""

    name = "qlearning"

    episodes: int = 2000
    steps: int = 50
    alpha: float = 0.2
    epsilon: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.steps < 1:
            raise PolicyError(
                f"Q-learning needs at least 1 episode of 1 step (episodes {self.episodes}, steps {self.steps})"
            )
        if not 0 < self.alpha <= 1:
            raise PolicyError(f"the learning rate alpha must be in (0, 1], got {self.alpha}")
        if not 0 <= self.epsilon <= 1:
            raise PolicyError(f"the exploration rate epsilon must be in [0, 1], got {self.epsilon}")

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
        """Q-learning on ``stratum`` with seed ``seed + index``; a report after each episode.

        Stopped or out of time, it ends between episodes with the Q learnt so far."""
        start = time.monotonic()
        limit = math.inf if time_limit is None else time_limit
        done = 0

        def each(episode: int) -> None:
            nonlocal done
            done = episode + 1
            if progress is not None and done < self.episodes:  # the last one is the final report
                progress(Progress(stratum.name, time.monotonic() - start, limit, done, self.episodes))

        Q = q_learning(
            stratum,
            episodes=self.episodes,
            steps=self.steps,
            alpha=self.alpha,
            epsilon=self.epsilon,
            seed=self.seed + index,
            progress=each,
            stop=halting(stop, time_limit, start),
        )
        if progress is not None:
            progress(Progress(stratum.name, time.monotonic() - start, limit, done, self.episodes, final=True))
        return QTablePolicy(stratum.name, stratum.states, stratum.actions, Q)
