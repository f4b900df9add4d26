"""Seeded simulation of a policy on a stratum: the mean discounted return and its confidence interval.

The convention is that of SARSOP's ``pomdpsim``: each episode starts in a
state drawn from b0 with the belief b0; at every step the policy acts on
the belief, the reward R(s, a) is counted with weight γ^t, the state moves
and an observation is drawn from the new state, and the belief is updated
with that action and observation. All episodes run in lockstep, so a step
is a few matrix products whatever the number of episodes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pepper_pomdp.pomdp.model import FloatArray, Stratum
from pepper_pomdp.pomdp.policy import StratumPolicy
from pepper_pomdp.pomdp.solvers.arrays import FlatPomdp, flatten
from pepper_pomdp.pomdp.transitions import sample_next

__all__ = ["Evaluation", "evaluate", "trace_episode"]


@dataclass(frozen=True, slots=True)
class Evaluation:
    mean: float
    #: Half-width of the 95% confidence interval of the mean (normal approximation).
    ci95: float
    episodes: int
    horizon: int
    seed: int

    def as_dict(self) -> dict[str, float | int]:
        return {
            "mean": self.mean,
            "ci95": self.ci95,
            "episodes": self.episodes,
            "horizon": self.horizon,
            "seed": self.seed,
        }


def _draw(rows: FloatArray, u: FloatArray) -> npt.NDArray[np.intp]:
    """One index per row of probabilities, by inverse CDF with uniforms ``u``."""
    cdf = np.cumsum(rows, axis=1)
    index = (cdf < (u * cdf[:, -1])[:, None]).sum(axis=1)
    return np.minimum(index, rows.shape[1] - 1)


#: Episodes run in lockstep in batches of at most this many belief numbers (16 MB).
BATCH_NUMBERS = 2_000_000


def evaluate(
    stratum: Stratum,
    policy: StratumPolicy | None,
    *,
    episodes: int = 2000,
    horizon: int = 100,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
) -> Evaluation:
    """Simulate ``policy`` (None: a uniformly random action each step) on ``stratum``.

    ``progress(n)`` is called with the number of episodes of each batch once it has run.
    """
    pomdp = flatten(stratum)
    rng = np.random.default_rng(seed)
    batch = max(1, BATCH_NUMBERS // pomdp.n_states)
    runs = []
    for lo in range(0, episodes, batch):
        runs.append(_episodes(pomdp, policy, min(batch, episodes - lo), horizon, rng))
        if progress is not None:
            progress(len(runs[-1]))
    returns = np.concatenate(runs)
    sd = float(returns.std(ddof=1)) if episodes > 1 else 0.0
    return Evaluation(float(returns.mean()), 1.96 * sd / math.sqrt(episodes), episodes, horizon, seed)


def _episodes(
    pomdp: FlatPomdp, policy: StratumPolicy | None, episodes: int, horizon: int, rng: np.random.Generator
) -> FloatArray:
    A = pomdp.n_actions
    Zt = np.ascontiguousarray(pomdp.Z.transpose(0, 2, 1))  # A × O × S': an observation's likelihood is a row
    states = _draw(np.broadcast_to(pomdp.b0, (episodes, pomdp.n_states)), rng.random(episodes))
    beliefs = np.repeat(pomdp.b0[None], episodes, axis=0)
    returns = np.zeros(episodes)
    weight = 1.0
    for _ in range(horizon):
        if policy is None:
            actions = rng.integers(0, A, episodes)
        else:
            # Beliefs of large models live on few states: act on those columns only.
            used = np.flatnonzero(beliefs.any(axis=0))
            actions = (
                policy.choose_many(beliefs[:, used], used)
                if len(used) < pomdp.n_states // 2
                else policy.choose_many(beliefs)
            )
        returns += weight * pomdp.R[states, actions]
        weight *= pomdp.discount
        states = sample_next(pomdp.T, actions, states, rng.random(episodes))
        observations = _draw(pomdp.Z[actions, states], rng.random(episodes))
        for a in range(A):
            rows = np.flatnonzero(actions == a)
            if len(rows) == 0:
                continue
            predicted = beliefs[rows] @ pomdp.T[a]
            posterior = predicted * Zt[a][observations[rows]]
            total = posterior.sum(axis=1, keepdims=True)
            ok = total[:, 0] > 0
            posterior[ok] /= total[ok]
            posterior[~ok] = predicted[~ok]  # impossible evidence: keep the prediction, as the controller does
            beliefs[rows] = posterior
    return returns


def trace_episode(
    stratum: Stratum, policy: StratumPolicy | None, *, horizon: int = 30, seed: int = 0
) -> list[dict[str, object]]:
    """One simulated episode, step by step: the belief acted on and the action taken.

    Each step is a dict of the shape of a belief snapshot (``turn``, ``strata``,
    ``action``, ``acting_stratum``), so that the plots draw it as a dialogue.
    """
    pomdp = flatten(stratum)
    rng = np.random.default_rng(seed)
    state = int(_draw(pomdp.b0[None], rng.random(1))[0])
    belief = pomdp.b0.copy()
    steps: list[dict[str, object]] = []
    for turn in range(1, horizon + 1):
        if policy is None:
            action, value = int(rng.integers(0, pomdp.n_actions)), None
        else:
            action, value = policy.choose(belief)
        steps.append(
            {
                "turn": turn,
                "strata": [
                    {"name": stratum.name, "belief": dict(zip(stratum.states, map(float, belief), strict=True))}
                ],
                "action": stratum.actions[action],
                "acting_stratum": stratum.name,
                "value": value,
            }
        )
        state = int(sample_next(pomdp.T, np.array([action]), np.array([state]), rng.random(1))[0])
        observation = int(_draw(pomdp.Z[action, state][None], rng.random(1))[0])
        predicted = belief @ (pomdp.T[action] if isinstance(pomdp.T, np.ndarray) else pomdp.T[action].toarray())
        posterior = predicted * pomdp.Z[action, :, observation]
        total = posterior.sum()
        belief = posterior / total if total > 0 else predicted  # impossible evidence: keep the prediction
    return steps
