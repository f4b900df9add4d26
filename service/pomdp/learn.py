"""Learning a model's T and Z tables from recorded turns.

The data of one stratum is a set of episodes; an episode is the stratum's
steps from its initial belief b0 (the start of a session for the top
stratum, entering it for a child), and each step carries the action the
belief update predicted with (the stratum's last executed action) and the
turn's evidence for the stratum's modalities. The hidden chain is the one
the belief update assumes:

    s_0 ~ b0,  s_t ~ T[a_t, s_{t-1}, ·],  o_t ~ Z[a_t, s_t, ·]  (per modality)

The episodes are ``pomdp.episodes``' (re-exported here). Two estimators, both anchored to the hand-set model:

- **labelled** (the user's true state of each step is known, e.g. annotated
  from video): counts, with a Dirichlet prior whose mean is the hand-set
  row and whose weight (pseudo-counts per row) is ``strength``;
- **unlabelled**: expectation–maximisation over the hidden states with the
  actions known (Baum–Welch for an input–output HMM), the same prior
  (MAP-EM), started from the hand-set model and from ``restarts - 1``
  perturbations of it, each stopped when the held-out log-likelihood stops
  improving; the best restart on held-out episodes wins.

A table the hand-set model gives as one matrix for every action (the
paper's do) is learned as one matrix, pooled over the actions: the learner
keeps the model's structure and does not invent per-action differences the
data would have to pay for. b0 and R are kept.

Soft evidence q (a recogniser's probability vector) enters the likelihood
as Σ_o Z[a, s, o]·q(o), as in the belief update, and its expected counts as
Z[a, s, o]·q(o) normalised per state.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.episodes import Episode, Step, TurnRecord, episodes_from_turns
from pepper_pomdp.pomdp.model import FloatArray, Modality, Model, Stratum
from pepper_pomdp.pomdp.transitions import dense

__all__ = [
    "Change",
    "Episode",
    "Learned",
    "Step",
    "TurnRecord",
    "episodes_from_turns",
    "learn",
    "log_likelihood",
    "mean_absolute_error",
    "split_held_out",
]

Method = Literal["labelled", "unlabelled"]
IntArray = npt.NDArray[np.int64]


# --- the data of one stratum as arrays -------------------------------------


@dataclass(frozen=True, eq=False)
class _Data:
    """One stratum's episodes, padded to a common length for batched forward–backward.

    ``actions[e, t]`` (0 past an episode's end), ``mask[e, t]`` (a real step),
    ``evidence[m][e, t, o]``: a one-hot row for hard evidence, q for soft,
    zeros when the modality is absent; ``present[m][e, t]``.
    """

    actions: IntArray
    mask: FloatArray
    evidence: dict[str, FloatArray]
    present: dict[str, FloatArray]
    states: IntArray  # -1 when unknown

    @property
    def n_steps(self) -> int:
        return int(self.mask.sum())


def _arrays(stratum: Stratum, episodes: Sequence[Episode]) -> _Data:
    E = len(episodes)
    L = max((len(e.steps) for e in episodes), default=0)
    actions = np.zeros((E, L), dtype=np.int64)
    states = np.full((E, L), -1, dtype=np.int64)
    mask = np.zeros((E, L))
    evidence = {m: np.zeros((E, L, len(mod.values))) for m, mod in stratum.modalities.items()}
    present = {m: np.zeros((E, L)) for m in stratum.modalities}
    for e, episode in enumerate(episodes):
        for t, step in enumerate(episode.steps):
            actions[e, t] = step.action
            mask[e, t] = 1.0
            if step.state is not None:
                states[e, t] = step.state
            for m, value in step.evidence:
                if isinstance(value, int):
                    evidence[m][e, t, value] = 1.0
                else:
                    evidence[m][e, t] = value
                present[m][e, t] = 1.0
    return _Data(actions, mask, evidence, present, states)


def _likelihoods(stratum: Stratum, data: _Data) -> tuple[FloatArray, dict[str, FloatArray]]:
    """P(o_t | s_t, a_t) per step (E, L, S), and each modality's part (1 where absent)."""
    total = np.ones((*data.mask.shape, stratum.n_states))
    parts: dict[str, FloatArray] = {}
    for m, modality in stratum.modalities.items():
        Zg = modality.Z[data.actions]  # (E, L, S, O)
        part = np.einsum("elso,elo->els", Zg, data.evidence[m])
        part = np.where(data.present[m][..., None] > 0, part, 1.0)
        parts[m] = part
        total = total * part
    return total, parts


def _forward_backward(stratum: Stratum, data: _Data) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Posteriors: gamma (E, L, S), xi summed per action (A, S, S), and log P(o) per episode."""
    lik, _ = _likelihoods(stratum, data)
    E, L = data.mask.shape
    S = stratum.n_states
    Tg = dense(stratum.T)[data.actions]  # (E, L, S, S)
    eye = np.eye(S)
    Tg = np.where(data.mask[..., None, None] > 0, Tg, eye)
    lik = np.where(data.mask[..., None] > 0, lik, 1.0)
    alpha = np.empty((E, L, S))
    scale = np.ones((E, L))
    previous = np.broadcast_to(stratum.b0, (E, S))
    for t in range(L):
        a = np.einsum("es,esr->er", previous, Tg[:, t]) * lik[:, t]
        c = a.sum(axis=1)
        c = np.where(c > 0, c, 1e-300)
        alpha[:, t] = a / c[:, None]
        scale[:, t] = c
        previous = alpha[:, t]
    beta = np.ones((E, L, S))
    for t in range(L - 1, 0, -1):
        beta[:, t - 1] = np.einsum("esr,er->es", Tg[:, t], lik[:, t] * beta[:, t]) / scale[:, t, None]
    gamma = alpha * beta * data.mask[..., None]
    # xi_t(s, s') = alpha_{t-1}(s) T[a_t](s, s') lik_t(s') beta_t(s') / c_t, with alpha_{-1} = b0
    before = np.concatenate([np.broadcast_to(stratum.b0, (E, 1, S)), alpha[:, :-1]], axis=1)
    xi = before[..., :, None] * Tg * (lik * beta / scale[..., None])[..., None, :] * data.mask[..., None, None]
    xi_by_action = np.zeros((stratum.n_actions, S, S))
    np.add.at(xi_by_action, data.actions, xi)
    loglik = (np.log(scale) * data.mask).sum(axis=1)
    return gamma, xi_by_action, loglik, lik


def log_likelihood(stratum: Stratum, episodes: Sequence[Episode]) -> float:
    """log P(evidence | model, actions), summed over episodes (the forward algorithm)."""
    if not episodes:
        return 0.0
    _, _, loglik, _ = _forward_backward(stratum, _arrays(stratum, episodes))
    return float(loglik.sum())


# --- estimation ---------------------------------------------------------------


def _tied(table: FloatArray) -> bool:
    """Whether a per-action table is one matrix for every action."""
    return bool(np.all(table == table[:1]))


def _estimate(counts: FloatArray, prior: FloatArray, strength: float, tied: bool) -> FloatArray:
    """Posterior mean of Dirichlet rows: (counts + strength·prior) / (row total + strength)."""
    if tied:
        counts = np.broadcast_to(counts.sum(axis=0, keepdims=True), counts.shape)
    pseudo = counts + strength * prior
    totals = pseudo.sum(axis=-1, keepdims=True)
    # A row that neither data nor prior can say anything about stays as it was.
    return np.where(totals > 0, pseudo / np.where(totals > 0, totals, 1.0), prior)


@dataclass(frozen=True, slots=True)
class _Counts:
    T: FloatArray  # (A, S, S)
    Z: dict[str, FloatArray]  # (A, S, O)


def _labelled_counts(stratum: Stratum, data: _Data) -> _Counts:
    A, S = stratum.n_actions, stratum.n_states
    T = np.zeros((A, S, S))
    prev, cur = data.states[:, :-1], data.states[:, 1:]
    ok = (prev >= 0) & (cur >= 0) & (data.mask[:, 1:] > 0)
    np.add.at(T, (data.actions[:, 1:][ok], prev[ok], cur[ok]), 1.0)
    Z: dict[str, FloatArray] = {}
    known = (data.states >= 0) & (data.mask > 0)
    for m, modality in stratum.modalities.items():
        counts = np.zeros_like(modality.Z)
        ev = data.evidence[m]
        a, s = data.actions[known], data.states[known]
        # Hard evidence is a one-hot row; soft evidence is weighed by the hand-set Z given the true state.
        weights = modality.Z[a, s] * ev[known]
        totals = weights.sum(axis=-1, keepdims=True)
        weights = np.where(totals > 0, weights / np.where(totals > 0, totals, 1.0), 0.0)
        np.add.at(counts, (a, s), weights)
        Z[m] = counts
    return _Counts(T, Z)


def _expected_counts(stratum: Stratum, data: _Data) -> tuple[_Counts, float]:
    gamma, xi, loglik, _ = _forward_backward(stratum, data)
    Z: dict[str, FloatArray] = {}
    for m, modality in stratum.modalities.items():
        Zg = modality.Z[data.actions]  # (E, L, S, O)
        joint = Zg * data.evidence[m][:, :, None, :]
        totals = joint.sum(axis=-1, keepdims=True)
        weights = np.where(totals > 0, joint / np.where(totals > 0, totals, 1.0), 0.0)
        weights = weights * (gamma * data.present[m][..., None])[..., None]
        counts = np.zeros_like(modality.Z)
        np.add.at(counts, data.actions, weights)
        Z[m] = counts
    return _Counts(xi, Z), float(loglik.sum())


def _apply(stratum: Stratum, prior: Stratum, counts: _Counts, strength: float) -> Stratum:
    T = _estimate(counts.T, dense(prior.T), strength, _tied(dense(prior.T)))
    modalities = {
        m: Modality(m, mod.values, _estimate(counts.Z[m], mod.Z, strength, _tied(mod.Z)))
        for m, mod in prior.modalities.items()
    }
    return replace(stratum, T=T, modalities=modalities, notes=())


def _perturbed(stratum: Stratum, rng: np.random.Generator, concentration: float) -> Stratum:
    """A start for EM near the hand-set model: each row drawn from a Dirichlet around it."""

    def draw(table: FloatArray) -> FloatArray:
        tied = _tied(table)
        rows = table[:1] if tied else table
        out = np.empty_like(rows)
        for index in np.ndindex(rows.shape[:-1]):
            row = rows[index]
            support = row > 0
            out[index] = 0.0
            out[index][support] = rng.dirichlet(concentration * row[support] + 1e-3)
        return np.broadcast_to(out, table.shape).copy() if tied else out

    return replace(
        stratum,
        T=draw(dense(stratum.T)),
        modalities={m: Modality(m, mod.values, draw(mod.Z)) for m, mod in stratum.modalities.items()},
        notes=(),
    )


@dataclass(frozen=True, slots=True)
class Change:
    """One entry of a table that learning moved."""

    table: str  # "T" or "Z.<modality>"
    action: str | None  # None for a table pooled over the actions
    row: str
    column: str
    before: float
    after: float
    count: float  # how much data the row rests on (transitions or observations, expected if unlabelled)


@dataclass(frozen=True, slots=True)
class StratumResult:
    stratum: str
    steps: int
    episodes: int
    held_out_episodes: int
    held_out_before: float
    held_out_after: float
    iterations: int
    restart: int
    changes: tuple[Change, ...]


@dataclass(frozen=True, slots=True)
class Learned:
    model: Model
    method: Method
    strength: float
    strata: tuple[StratumResult, ...]


def split_held_out(
    episodes: Sequence[Episode], fraction: float, rng: np.random.Generator
) -> tuple[list[Episode], list[Episode]]:
    """A random ``fraction`` of the episodes held out (at least one when there are two or more)."""
    n = len(episodes)
    k = int(round(n * fraction))
    if fraction > 0 and n >= 2:
        k = min(max(k, 1), n - 1)
    chosen = set(rng.permutation(n)[:k].tolist())
    train = [e for i, e in enumerate(episodes) if i not in chosen]
    held = [e for i, e in enumerate(episodes) if i in chosen]
    return train, held


def _changes(before: Stratum, after: Stratum, counts: _Counts) -> tuple[Change, ...]:
    out: list[Change] = []

    def table(
        name: str, old: FloatArray, new: FloatArray, n: FloatArray, rows: tuple[str, ...], cols: tuple[str, ...]
    ) -> None:
        tied = _tied(old) and _tied(new)
        actions: list[tuple[str | None, int]] = (
            [(None, 0)] if tied else list(zip(before.actions, range(len(before.actions)), strict=True))
        )
        pooled = n.sum(axis=0)
        for action, a in actions:
            row_counts = pooled if action is None else n[a]
            for r, row in enumerate(rows):
                for c, col in enumerate(cols):
                    out.append(
                        Change(
                            name, action, row, col, float(old[a, r, c]), float(new[a, r, c]), float(row_counts[r].sum())
                        )
                    )

    table("T", dense(before.T), dense(after.T), counts.T, before.states, before.states)
    for m, mod in before.modalities.items():
        table(f"Z.{m}", mod.Z, after.modalities[m].Z, counts.Z[m], before.states, mod.values)
    return tuple(sorted(out, key=lambda c: -abs(c.after - c.before)))


def learn(
    model: Model,
    episodes: Sequence[Episode],
    *,
    method: Method,
    strength: float = 10.0,
    held_out: float = 0.2,
    restarts: int = 3,
    max_iterations: int = 200,
    tolerance: float = 1e-6,
    patience: int = 3,
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
) -> Learned:
    """Learn every stratum's T and Z from ``episodes`` (see the module's description).

    ``held_out``: the fraction of each stratum's episodes kept aside to stop
    EM and to compare the learned model with the hand-set one. With labels,
    the comparison is made with counts from the other episodes, and the model
    returned uses them all. ``progress(stratum, start, iteration)`` is called
    after each EM iteration (and with iteration 0 when a start is done), and
    once per stratum with labels.
    """
    if strength < 0:
        raise ModelError(f"prior strength must be 0 or more, got {strength}")
    if not 0.0 <= held_out < 1.0:
        raise ModelError(f"the held-out fraction must be in [0, 1), got {held_out}")
    if restarts < 1:
        raise ModelError(f"restarts must be 1 or more, got {restarts}")
    rng = np.random.default_rng(seed)
    by_stratum: dict[str, list[Episode]] = {s.name: [] for s in model.strata}
    for e in episodes:
        if e.stratum not in by_stratum:
            raise ModelError(f"{e.source or 'data'}: the model has no stratum {e.stratum!r}")
        by_stratum[e.stratum].append(e)
    strata: list[Stratum] = []
    results: list[StratumResult] = []
    for prior in model.strata:
        mine = by_stratum[prior.name]
        train, held = split_held_out(mine, held_out, rng)
        if not train:
            strata.append(prior)
            results.append(StratumResult(prior.name, 0, 0, 0, 0.0, 0.0, 0, 0, ()))
            continue
        if method == "labelled":
            learned, counts = _fit_labelled(prior, mine, strength)
            compared = _fit_labelled(prior, train, strength)[0] if held else learned
            iterations = restart = 0
            if progress is not None:
                progress(prior.name, 0, 0)
        else:
            learned, counts, iterations, restart = _learn_em(
                prior, train, held, strength, restarts, max_iterations, tolerance, patience, rng, progress
            )
            compared = learned
        results.append(
            StratumResult(
                prior.name,
                sum(len(e.steps) for e in mine),
                len(mine),
                len(held),
                log_likelihood(prior, held),
                log_likelihood(compared, held),
                iterations,
                restart,
                _changes(prior, learned, counts),
            )
        )
        strata.append(learned)
    out = Model(strata=tuple(strata), source=model.source)
    return Learned(out, method, strength, tuple(results))


def _fit_labelled(prior: Stratum, episodes: Sequence[Episode], strength: float) -> tuple[Stratum, _Counts]:
    data = _arrays(prior, episodes)
    if not (data.states[data.mask > 0] >= 0).any():
        raise ModelError(f"stratum {prior.name!r}: no labelled step (give the true states, or learn without labels)")
    counts = _labelled_counts(prior, data)
    return _apply(prior, prior, counts, strength), counts


def _learn_em(
    prior: Stratum,
    train: Sequence[Episode],
    held: Sequence[Episode],
    strength: float,
    restarts: int,
    max_iterations: int,
    tolerance: float,
    patience: int,
    rng: np.random.Generator,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[Stratum, _Counts, int, int]:
    data = _arrays(prior, train)
    held_data = _arrays(prior, held) if held else None
    best: tuple[float, Stratum, _Counts, int, int] | None = None
    for restart in range(restarts):
        current = prior if restart == 0 else _perturbed(prior, rng, concentration=5.0)
        run_best: tuple[float, Stratum, _Counts, int] | None = None
        worse = 0
        previous_train = -np.inf
        for iteration in range(1, max_iterations + 1):
            counts, train_ll = _expected_counts(current, data)
            current = _apply(current, prior, counts, strength)
            score = float(_forward_backward(current, held_data)[2].sum()) if held_data is not None else train_ll
            if progress is not None:
                progress(prior.name, restart, iteration)
            if run_best is None or score > run_best[0] + 1e-9:
                run_best, worse = (score, current, counts, iteration), 0
            else:
                worse += 1
            if worse >= patience:
                break
            if abs(train_ll - previous_train) <= tolerance * max(1.0, abs(train_ll)):
                break
            previous_train = train_ll
        assert run_best is not None
        if progress is not None:
            progress(prior.name, restart, 0)
        if best is None or run_best[0] > best[0]:
            best = (*run_best, restart)
    assert best is not None
    _, learned, counts, iterations, restart = best
    return learned, counts, iterations, restart


def mean_absolute_error(a: Model, b: Model, tables: Sequence[str] = ("T", "Z")) -> float:
    """Mean |a − b| over the entries of every stratum's T and/or Z (a table shared by all actions counted once)."""
    errors: list[FloatArray] = []
    for sa in a.strata:
        sb = b.stratum(sa.name)
        pairs: list[tuple[FloatArray, FloatArray]] = []
        if "T" in tables:
            pairs.append((dense(sa.T), dense(sb.T)))
        if "Z" in tables:
            pairs += [(m.Z, sb.modalities[name].Z) for name, m in sa.modalities.items()]
        for x, y in pairs:
            if _tied(x) and _tied(y):
                x, y = x[:1], y[:1]
            errors.append(np.abs(x - y).ravel())
    return float(np.concatenate(errors).mean()) if errors else 0.0
