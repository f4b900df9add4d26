"""Belief updates, equation (1) of the paper, as pure functions on numpy arrays.

    b'(s') = k · P(o'|s', a) · Σ_s P(s'|s, a) · b(s)

One turn's evidence may carry several modalities at once; their likelihoods
multiply (they are taken as conditionally independent given the state) and
a modality absent from the turn contributes nothing. Each modality's
evidence is hard (one observed value) or soft (a probability vector over the
modality's values from a recogniser, e.g. Pepper's five expression scores);
soft evidence q contributes the likelihood Σ_o Z[a, s', o] · q(o).

When the evidence is impossible under the model (every state has zero
likelihood, so k would divide by zero), the update keeps the predicted
belief and flags the result instead of producing NaN.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import msgspec
import numpy as np
import numpy.typing as npt

from pepper_pomdp.errors import EvidenceError
from pepper_pomdp.pomdp.model import FloatArray, Stratum

__all__ = [
    "BeliefUpdate",
    "EvidenceValue",
    "Resolved",
    "likelihood",
    "observe_resolved",
    "predict",
    "resolve_evidence",
    "soft_list",
    "update",
    "update_resolved",
]

#: One modality's evidence: a value name or index (hard), or a probability
#: vector in value order or a ``{value: p}`` table (soft).
EvidenceValue = str | int | Mapping[str, float] | Sequence[float] | npt.NDArray[np.float64]

#: Evidence checked against a stratum: (modality name, value index or soft vector) pairs; a
#: soft vector is an array, or a list of floats for a stratum kept in plain floats.
Resolved = Sequence[tuple[str, int | FloatArray | list[float]]]


class BeliefUpdate(msgspec.Struct, frozen=True):
    """The outcome of one update: the new belief, and whether the evidence was impossible."""

    belief: FloatArray
    impossible: bool = False


def _soft_vector(values: tuple[str, ...], evidence: EvidenceValue, where: str) -> FloatArray:
    if isinstance(evidence, Mapping):
        unknown = [v for v in evidence if v not in values]
        if unknown:
            raise EvidenceError(f"{where}: unknown value {unknown[0]!r} (values: {', '.join(values)})")
        q = np.array([float(evidence.get(v, 0.0)) for v in values])
    else:
        q = np.asarray(evidence, dtype=np.float64)
        if q.shape != (len(values),):
            raise EvidenceError(
                f"{where}: soft evidence needs {len(values)} numbers ({', '.join(values)}), got shape {q.shape}"
            )
    if not np.isfinite(q).all() or (q < 0).any():
        raise EvidenceError(f"{where}: soft evidence must be finite and non-negative, got {q.tolist()}")
    if q.sum() <= 0:
        raise EvidenceError(f"{where}: soft evidence is all zeros")
    return q / q.sum()


def soft_list(values: tuple[str, ...], evidence: Mapping[str, float]) -> list[float] | None:
    """A ``{value: p}`` table as ``_soft_vector`` makes it, in plain floats (equal to rounding: the
    sums need not be added in numpy's order); None when it does not check out, for
    ``resolve_evidence`` to say why."""
    if not evidence.keys() <= set(values):
        return None
    q = [float(evidence.get(v, 0.0)) for v in values]
    total = sum(q)
    if not all(0.0 <= p < math.inf for p in q) or not total > 0.0:
        return None
    return [p / total for p in q]


def resolve_evidence(
    stratum: Stratum, evidence: Mapping[str, EvidenceValue]
) -> tuple[tuple[str, int | FloatArray], ...]:
    """Check a turn's evidence against a stratum's modalities and turn names into indices.

    Raises ``EvidenceError`` naming the modality and the value when either is unknown.
    """
    out: list[tuple[str, int | FloatArray]] = []
    for name, value in evidence.items():
        modality = stratum.modalities.get(name)
        where = f"stratum {stratum.name!r}, modality {name!r}"
        if modality is None:
            raise EvidenceError(
                f"stratum {stratum.name!r} has no modality {name!r} (modalities: {', '.join(stratum.modalities) or 'none'})"
            )
        if isinstance(value, str):
            try:
                out.append((name, modality.value_index(value)))
            except KeyError:
                raise EvidenceError(
                    f"{where}: unknown value {value!r} (values: {', '.join(modality.values)})"
                ) from None
        elif isinstance(value, int | np.integer) and not isinstance(value, bool):
            if not 0 <= int(value) < len(modality.values):
                raise EvidenceError(f"{where}: value index {value} out of range 0..{len(modality.values) - 1}")
            out.append((name, int(value)))
        else:
            out.append((name, _soft_vector(modality.values, value, where)))
    return tuple(out)


def predict(stratum: Stratum, belief: FloatArray, action: int) -> FloatArray:
    """Σ_s P(s'|s, a) · b(s): the belief over the next state before any evidence."""
    return belief @ stratum.T[action]


def likelihood(stratum: Stratum, action: int, evidence: Resolved) -> FloatArray | None:
    """P(evidence | s', a) for every s', or None when the turn carries no evidence."""
    result: FloatArray | None = None
    for name, value in evidence:
        Z = stratum.modalities[name].Z[action]
        term = Z[:, value] if isinstance(value, int) else Z @ value
        result = term if result is None else result * term
    return result


def update_resolved(stratum: Stratum, belief: FloatArray, action: int, evidence: Resolved) -> BeliefUpdate:
    """Equation (1) for evidence already checked by ``resolve_evidence`` (the fast path)."""
    predicted = predict(stratum, belief, action)
    lik = likelihood(stratum, action, evidence)
    if lik is None:
        return BeliefUpdate(predicted)
    posterior = predicted * lik
    total = posterior.sum()
    if not total > 0.0:  # also catches NaN
        return BeliefUpdate(predicted, impossible=True)
    return BeliefUpdate(posterior / total)


def observe_resolved(stratum: Stratum, belief: FloatArray, evidence: Resolved) -> BeliefUpdate:
    """Weigh evidence against ``belief`` with no transition (a stratum whose first evidence
    is about its start belief; its Z does not depend on the action, so action 0's is used)."""
    lik = likelihood(stratum, 0, evidence)
    if lik is None:
        return BeliefUpdate(belief.copy())
    posterior = belief * lik
    total = posterior.sum()
    if not total > 0.0:
        return BeliefUpdate(belief.copy(), impossible=True)
    return BeliefUpdate(posterior / total)


def update(
    stratum: Stratum, belief: FloatArray, action: int | str, evidence: Mapping[str, EvidenceValue]
) -> BeliefUpdate:
    """One belief update of ``stratum`` for ``action`` and one turn's ``evidence``.

    ``evidence`` maps modality names to hard or soft evidence; it may be empty
    (the belief is then only predicted forward).
    """
    if isinstance(action, str):
        try:
            index = stratum.action_index(action)
        except ValueError:
            raise EvidenceError(
                f"stratum {stratum.name!r} has no action {action!r} (actions: {', '.join(stratum.actions)})"
            ) from None
    else:
        index = action
    return update_resolved(stratum, np.asarray(belief, dtype=np.float64), index, resolve_evidence(stratum, evidence))
