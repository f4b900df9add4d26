"""Checks shared by every model loader, with messages that say where and what.

A message names the file, the stratum, the table, the row and the value
found, so a person can go straight to the line to fix.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import replace

import numpy as np

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.model import FloatArray, Modality, Model, Stratum
from pepper_pomdp.pomdp.transitions import SparseTransitions

__all__ = ["ROW_TOLERANCE", "validate_model", "validate_stratum"]

ROW_TOLERANCE = 1e-6


def _where(source: str, stratum: str, table: str) -> str:
    return f"{source}: stratum {stratum!r}, table {table}"


def _check_finite_nonnegative(array: FloatArray, where: str, labels: Sequence[Sequence[str]]) -> None:
    bad = ~np.isfinite(array) | (array < 0)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        named = ", ".join(f"{labels[k][i]!r}" for k, i in enumerate(index))
        value = float(array[index])
        kind = "not a finite number" if not np.isfinite(value) else "negative"
        raise ModelError(f"{where}, entry [{named}]: {value!r} is {kind}; probabilities must be finite and >= 0")


#: How a TOML model file asks for a table to be rescaled; other readers say their own way.
TOML_REMEDY = "list {table!r} under 'normalise'"
#: The same for files that cannot say it (Cassandra's, POMDPX): the commands' flag.
FLAG_REMEDY = "pass --normalise"


def _stochastic(
    array: FloatArray,
    where: str,
    labels: Sequence[Sequence[str]],
    normalise: bool,
    table: str,
    stratum: str,
    tolerance: float,
    notes: list[str],
    remedy: str = TOML_REMEDY,
) -> FloatArray:
    """Check (or, when asked, rescale) the last axis of ``array`` to sum to 1."""
    _check_finite_nonnegative(array, where, labels)
    sums = array.sum(axis=-1)
    off = np.abs(sums - 1.0) > tolerance
    if not off.any():
        return array
    index = tuple(int(i) for i in np.argwhere(off)[0])
    row = ", ".join(f"{labels[k][i]!r}" for k, i in enumerate(index)) if index else ""
    row_text = f", row [{row}]" if row else ""
    if np.any(sums == 0):
        zero = tuple(int(i) for i in np.argwhere(sums == 0)[0])
        zrow = ", ".join(f"{labels[k][i]!r}" for k, i in enumerate(zero))
        raise ModelError(f"{where}, row [{zrow}]: all zeros; a probability row needs some mass")
    if not normalise:
        raise ModelError(
            f"{where}{row_text}: sums to {float(sums[index]):.6g}, expected 1 (within {tolerance:g}); "
            f"fix the numbers, or {remedy.format(table=table)} to have them rescaled"
        )
    notes.append(
        f"{where}: rescaled {int(off.sum())} probability row(s) to sum to 1 "
        f"(the first{row_text.removeprefix(',')} summed to {float(sums[index]):.6g})"
    )
    return array / sums[..., None]


def _sparse_stochastic(
    T: SparseTransitions,
    where: str,
    expected: tuple[int, int, int],
    labels: Sequence[Sequence[str]],
    normalise: bool,
    tolerance: float,
    notes: list[str],
    remedy: str = TOML_REMEDY,
) -> SparseTransitions:
    """``_stochastic`` for sparse transitions: the stored numbers and the row sums."""
    if T.shape != expected:
        raise ModelError(f"{where}: shape {T.shape}, expected {expected}")
    data = T.stacked.data
    if not np.isfinite(data).all() or (data < 0).any():
        raise ModelError(f"{where}: a probability is negative or not a finite number")
    sums = T.row_sums()
    if (sums == 0).any():
        a, s = (int(i) for i in np.argwhere(sums == 0)[0])
        raise ModelError(
            f"{where}, row [{labels[0][a]!r}, {labels[1][s]!r}]: all zeros; a probability row needs some mass"
        )
    off = np.abs(sums - 1.0) > tolerance
    if not off.any():
        return T
    a, s = (int(i) for i in np.argwhere(off)[0])
    if not normalise:
        raise ModelError(
            f"{where}, row [{labels[0][a]!r}, {labels[1][s]!r}]: sums to {float(sums[a, s]):.6g}, "
            f"expected 1 (within {tolerance:g}); fix the numbers, or {remedy.format(table='T')} "
            "to have them rescaled"
        )
    notes.append(f"{where}: rescaled {int(off.sum())} probability row(s) to sum to 1")
    return T.scaled_rows(1.0 / sums)


def validate_stratum(
    stratum: Stratum,
    source: str,
    normalise: Collection[str] = (),
    tolerance: float = ROW_TOLERANCE,
    remedy: str = TOML_REMEDY,
) -> Stratum:
    """Validate a stratum's arrays; return it, rescaled where ``normalise`` asks.

    ``normalise`` may hold ``"T"``, ``"b0"`` and ``"Z"`` (every modality) or
    ``"Z.<modality>"`` (one of them). ``tolerance`` is how far a probability
    row may stray from 1 and still be accepted as it is. What was rescaled is
    returned in the stratum's ``notes``, for the caller to report. ``remedy``
    says how the file's reader asks for a rescaling (``{table}``: the table).
    """
    notes: list[str] = []
    S, A = stratum.n_states, stratum.n_actions
    name = stratum.name
    states, actions = stratum.states, stratum.actions
    for kind, names in (("state", states), ("action", actions)):
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise ModelError(f"{source}: stratum {name!r}: {kind} {dup!r} is declared twice")
        if not names:
            raise ModelError(f"{source}: stratum {name!r}: no {kind}s declared")

    def shape(array: FloatArray, expected: tuple[int, ...], table: str) -> None:
        if array.shape != expected:
            raise ModelError(f"{_where(source, name, table)}: shape {array.shape}, expected {expected}")

    if isinstance(stratum.T, SparseTransitions):
        T: FloatArray | SparseTransitions = _sparse_stochastic(
            stratum.T,
            _where(source, name, "T"),
            (A, S, S),
            (actions, states),
            "T" in normalise,
            tolerance,
            notes,
            remedy,
        )
    else:
        shape(stratum.T, (A, S, S), "T")
        T = _stochastic(
            stratum.T,
            _where(source, name, "T"),
            (actions, states, states),
            "T" in normalise,
            "T",
            name,
            tolerance,
            notes,
            remedy,
        )
    shape(stratum.R, (S, A), "R")
    if not np.isfinite(stratum.R).all():
        s, a = (int(i) for i in np.argwhere(~np.isfinite(stratum.R))[0])
        raise ModelError(
            f"{_where(source, name, 'R')}, entry [{states[s]!r}, {actions[a]!r}]: {float(stratum.R[s, a])!r} is not a finite number"
        )
    shape(stratum.b0, (S,), "b0")
    _check_finite_nonnegative(stratum.b0, _where(source, name, "b0"), (states,))
    if stratum.b0.sum() == 0:
        raise ModelError(f"{_where(source, name, 'b0')}: all zeros; the initial belief needs some mass")
    b0 = _stochastic(
        stratum.b0, _where(source, name, "b0"), (states,), "b0" in normalise, "b0", name, tolerance, notes, remedy
    )
    if not 0.0 <= stratum.discount <= 1.0:
        raise ModelError(f"{source}: stratum {name!r}: discount {stratum.discount!r} is outside [0, 1]")

    modalities: dict[str, Modality] = {}
    for m in stratum.modalities.values():
        table = f"Z.{m.name}"
        if len(set(m.values)) != len(m.values) or not m.values:
            raise ModelError(
                f"{_where(source, name, table)}: values must be non-empty and distinct, got {list(m.values)}"
            )
        shape(m.Z, (A, S, len(m.values)), table)
        Z = _stochastic(
            m.Z,
            _where(source, name, table),
            (actions, states, m.values),
            "Z" in normalise or table in normalise,
            table,
            name,
            tolerance,
            notes,
            remedy,
        )
        modalities[m.name] = replace(m, Z=Z) if Z is not m.Z else m
    return replace(stratum, T=T, b0=b0, modalities=modalities, notes=(*stratum.notes, *notes))


def validate_model(model: Model) -> None:
    """Check the nesting of a model's strata (names that exist, parents first)."""
    seen: dict[str, Stratum] = {}
    if not model.strata:
        raise ModelError(f"{model.source}: the model declares no strata")
    if model.strata[0].parent is not None:
        raise ModelError(f"{model.source}: the first stratum {model.strata[0].name!r} must be the top one (no parent)")
    for s in model.strata:
        if s.name in seen:
            raise ModelError(f"{model.source}: stratum {s.name!r} is declared twice")
        if s.parent is None:
            if seen:
                raise ModelError(
                    f"{model.source}: stratum {s.name!r} has no parent; only the first stratum may be the top"
                )
            if s.enter is not None or s.exit is not None:
                raise ModelError(f"{model.source}: stratum {s.name!r}: 'enter'/'exit' need a 'parent'")
        else:
            parent = seen.get(s.parent)
            if parent is None:
                known = [n for n in (*seen, *(x.name for x in model.strata)) if n != s.name]
                raise ModelError(
                    f"{model.source}: stratum {s.name!r}: parent {s.parent!r} is not a stratum declared before it "
                    f"(known: {sorted(set(known))})"
                )
            for role in ("enter", "exit"):
                action = getattr(s, role)
                if action is None:
                    raise ModelError(
                        f"{model.source}: stratum {s.name!r}: nesting needs '{role}', an action of {parent.name!r}"
                    )
                if action not in parent.actions:
                    raise ModelError(
                        f"{model.source}: stratum {s.name!r}: '{role}' names action {action!r}, "
                        f"which stratum {parent.name!r} does not have (its actions: {list(parent.actions)})"
                    )
            if s.enter == s.exit:
                raise ModelError(f"{model.source}: stratum {s.name!r}: 'enter' and 'exit' are both {s.enter!r}")
            siblings = [c for c in seen.values() if c.parent == s.parent and c.enter == s.enter]
            if siblings:
                raise ModelError(
                    f"{model.source}: strata {siblings[0].name!r} and {s.name!r} are both entered by "
                    f"{s.parent!r} choosing {s.enter!r}"
                )
        seen[s.name] = s
