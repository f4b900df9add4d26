"""The declarative model file (TOML), read with msgspec.

A file holds one or more strata under ``[strata.NAME]``, the top stratum
first. Each stratum declares:

- ``states``, ``actions`` (names), ``discount``, ``b0`` (a vector in state
  order, a table ``{state = p}``, or ``"uniform"``);
- ``T``: one matrix (rows s, columns s') for every action, or a table of
  matrices by action name, where ``"*"`` is the matrix for actions not named;
- ``R``: a matrix (rows states, columns actions) or a table ``{state = row}``;
- ``modalities.NAME``: ``values`` and either ``Z`` (a matrix, rows s',
  columns values, or a table by action like ``T``) or the compact form
  ``accuracy = p``: the value that indicates the true state is seen with
  probability p and the rest spread evenly over the other values. By
  default a value indicates the state of the same name (ignoring case);
  ``indicates = {value = "State"}`` says otherwise. A state that no value
  indicates sees every value equally often;
- nesting: ``parent``, ``enter`` (the parent's action that passes control to
  this stratum) and ``exit`` (the parent's action that ends it);
- ``normalise``: tables to rescale to stochastic rows on loading (``"T"``,
  ``"b0"``, ``"Z"`` or ``"Z.<modality>"``). Without it, a row that does not
  sum to 1 is an error.
"""

from __future__ import annotations

import dataclasses
import os
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

from pepper_pomdp.errors import ModelError
from pepper_pomdp.files import decode_toml, read_file
from pepper_pomdp.pomdp.io.limits import Limits, over_table_cap, over_values_cap
from pepper_pomdp.pomdp.model import (
    FIRST_BY_POLICY,
    FIRST_OBSERVE,
    FloatArray,
    Modality,
    Model,
    Stratum,
)
from pepper_pomdp.pomdp.validate import validate_model, validate_stratum

__all__ = ["PAPER_MODEL", "SHIPPED_MODELS", "load_model", "load_model_file", "parse_model"]

PAPER_MODEL = "paper"
#: Models shipped with the package, loaded by name: the paper's, and its extension
#: where Pepper can ask how the user feels.
SHIPPED_MODELS = (PAPER_MODEL, "asking")

Matrix = list[list[float]]
Probability = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


class _Spec(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Strict: an unknown key in a model file is a typo to report, not to ignore."""


class ModalitySpec(_Spec):
    values: list[str]
    Z: Matrix | dict[str, Matrix] | None = None
    accuracy: Probability | None = None
    indicates: dict[str, str] | None = None


class StratumSpec(_Spec):
    states: list[str]
    actions: list[str]
    T: Matrix | dict[str, Matrix]
    R: Matrix | dict[str, list[float]]
    b0: list[float] | dict[str, float] | Literal["uniform"] = "uniform"
    discount: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.95
    modalities: dict[str, ModalitySpec] = msgspec.field(default_factory=dict)
    parent: str | None = None
    enter: str | None = None
    exit: str | None = None
    normalise: list[str] = msgspec.field(default_factory=list)
    note: str = ""
    first_step: str = FIRST_OBSERVE


class ModelSpec(_Spec):
    strata: dict[str, StratumSpec]
    format: Literal[1] = 1
    description: str = ""


def _matrix(
    rows: Matrix, n_rows: int, n_cols: int, where: str, row_names: list[str], col_names: list[str]
) -> FloatArray:
    if len(rows) != n_rows:
        raise ModelError(f"{where}: {len(rows)} rows, expected {n_rows} (one per {', '.join(row_names)})")
    for name, row in zip(row_names, rows, strict=True):
        if len(row) != n_cols:
            raise ModelError(f"{where}, row {name!r}: {len(row)} numbers, expected {n_cols} ({', '.join(col_names)})")
    return np.array(rows, dtype=np.float64).reshape(n_rows, n_cols)


def _per_action(
    spec: Matrix | dict[str, Matrix],
    actions: list[str],
    where: str,
    row_names: list[str],
    col_names: list[str],
) -> FloatArray:
    """A (A, rows, cols) array from one matrix for all actions or a table by action."""
    shape = (len(row_names), len(col_names))
    if isinstance(spec, list):
        one = _matrix(spec, *shape, where, row_names, col_names)
        return np.repeat(one[None], len(actions), axis=0)
    unknown = [a for a in spec if a != "*" and a not in actions]
    if unknown:
        raise ModelError(f"{where}: unknown action {unknown[0]!r} (actions: {', '.join(actions)}; '*' for the rest)")
    out = np.empty((len(actions), *shape))
    for i, action in enumerate(actions):
        table = spec.get(action, spec.get("*"))
        if table is None:
            raise ModelError(f"{where}: no table for action {action!r} and no '*' default")
        out[i] = _matrix(table, *shape, f"{where} (action {action!r})", row_names, col_names)
    return out


def _compact_z(spec: ModalitySpec, states: list[str], where: str) -> FloatArray:
    """Z[s', o] of the compact form: the indicated value with p, the rest evenly."""
    assert spec.accuracy is not None
    values = spec.values
    if spec.indicates is None:
        lower = {s.lower(): s for s in states}
        indicates = {v: lower[v.lower()] for v in values if v.lower() in lower}
        if not indicates:
            raise ModelError(
                f"{where}: no value is named like a state, so 'accuracy' needs "
                f"'indicates = {{value = \"State\"}}' (values: {values}; states: {states})"
            )
    else:
        indicates = spec.indicates
        for value, state in indicates.items():
            if value not in values:
                raise ModelError(f"{where}, indicates: unknown value {value!r} (values: {', '.join(values)})")
            if state not in states:
                raise ModelError(f"{where}, indicates: unknown state {state!r} (states: {', '.join(states)})")
    by_state: dict[str, str] = {}
    for value, state in indicates.items():
        if state in by_state:
            raise ModelError(
                f"{where}, indicates: values {by_state[state]!r} and {value!r} both indicate state {state!r}"
            )
        by_state[state] = value
    n = len(values)
    if n == 1:
        raise ModelError(f"{where}: the compact form needs at least two values")
    Z = np.full((len(states), n), 1.0 / n)
    for s, state in enumerate(states):
        if state in by_state:
            Z[s, :] = (1.0 - spec.accuracy) / (n - 1)
            Z[s, values.index(by_state[state])] = spec.accuracy
    return Z


def _names(names: list[str], kind: str, where: str) -> tuple[str, ...]:
    if not names:
        raise ModelError(f"{where}: no {kind} declared")
    for name in names:
        if names.count(name) > 1:
            raise ModelError(f"{where}: {kind[:-1]} {name!r} is declared twice")
    return tuple(names)


def _check_sizes(spec: StratumSpec, where: str, limits: Limits) -> None:
    """Names and tables within the caps, before any table is built (one matrix can stand for every action)."""
    S, A = len(spec.states), len(spec.actions)
    if limits.states is not None and S > limits.states:
        raise ModelError(f"{where}: {S} states, over the cap of {limits.states} (--max-states lifts it)")
    checks = [over_values_cap(A, "actions", limits), over_table_cap(A * S * S, "table T", limits)]
    for mname, mspec in spec.modalities.items():
        checks += [
            over_values_cap(len(mspec.values), f"values of Z.{mname}", limits),
            over_table_cap(A * S * len(mspec.values), f"table Z.{mname}", limits),
        ]
    for message in checks:
        if message:
            raise ModelError(f"{where}: {message}")


def _stratum(name: str, spec: StratumSpec, source: str, limits: Limits | None = None) -> Stratum:
    where = f"{source}: stratum {name!r}"
    _check_sizes(spec, where, limits or Limits())
    states = list(_names(spec.states, "states", where))
    actions = list(_names(spec.actions, "actions", where))
    S, A = len(states), len(actions)

    T = _per_action(spec.T, actions, f"{where}, table T", states, states)

    if isinstance(spec.R, list):
        R = _matrix(spec.R, S, A, f"{where}, table R", states, actions)
    else:
        unknown = [s for s in spec.R if s not in states]
        if unknown:
            raise ModelError(f"{where}, table R: unknown state {unknown[0]!r} (states: {', '.join(states)})")
        missing = [s for s in states if s not in spec.R]
        if missing:
            raise ModelError(f"{where}, table R: no row for state {missing[0]!r}")
        R = _matrix([spec.R[s] for s in states], S, A, f"{where}, table R", states, actions)

    if spec.b0 == "uniform":
        b0 = np.full(S, 1.0 / S)
    elif isinstance(spec.b0, dict):
        unknown = [s for s in spec.b0 if s not in states]
        if unknown:
            raise ModelError(f"{where}, table b0: unknown state {unknown[0]!r} (states: {', '.join(states)})")
        b0 = np.array([spec.b0.get(s, 0.0) for s in states], dtype=np.float64)
    else:
        if len(spec.b0) != S:
            raise ModelError(f"{where}, table b0: {len(spec.b0)} numbers, expected {S} ({', '.join(states)})")
        b0 = np.array(spec.b0, dtype=np.float64)

    modalities: dict[str, Modality] = {}
    for mname, mspec in spec.modalities.items():
        mwhere = f"{where}, table Z.{mname}"
        values = list(_names(mspec.values, "values", mwhere))
        if (mspec.Z is None) == (mspec.accuracy is None):
            raise ModelError(f"{mwhere}: give either 'Z' or the compact 'accuracy' (with optional 'indicates')")
        if mspec.indicates is not None and mspec.accuracy is None:
            raise ModelError(f"{mwhere}: 'indicates' belongs to the compact form and needs 'accuracy'")
        if mspec.Z is not None:
            Z = _per_action(mspec.Z, actions, mwhere, states, values)
        else:
            Z = np.repeat(_compact_z(mspec, states, mwhere)[None], A, axis=0)
        modalities[mname] = Modality(name=mname, values=tuple(values), Z=Z)

    allowed = {"T", "b0", "Z", *(f"Z.{m}" for m in modalities)}
    for table in spec.normalise:
        if table not in allowed:
            raise ModelError(f"{where}, normalise: unknown table {table!r} (one of: {', '.join(sorted(allowed))})")

    if spec.first_step not in (FIRST_OBSERVE, FIRST_BY_POLICY, *actions):
        raise ModelError(
            f"{where}, first_step: {spec.first_step!r} is not {FIRST_OBSERVE!r}, "
            f"{FIRST_BY_POLICY!r} or an action ({', '.join(actions)})"
        )
    if spec.first_step == FIRST_OBSERVE:
        for m in modalities.values():
            if not (m.Z == m.Z[:1]).all():
                raise ModelError(
                    f"{where}, first_step: 'observe' takes the first evidence without an action, "
                    f"but Z.{m.name} depends on the action; name the action to start with instead"
                )
    stratum = Stratum(
        name=name,
        states=tuple(states),
        actions=tuple(actions),
        modalities=modalities,
        T=T,
        R=R,
        b0=b0,
        discount=spec.discount,
        parent=spec.parent,
        enter=spec.enter,
        exit=spec.exit,
        first_step=spec.first_step,
    )
    return validate_stratum(stratum, source, normalise=set(spec.normalise))


def parse_model(text: str | bytes, source: str, *, limits: Limits | None = None) -> Model:
    """Parse and validate a model file's text; ``source`` names it in errors."""
    spec = decode_toml(text, ModelSpec, source, ModelError)
    strata = tuple(_stratum(name, s, source, limits) for name, s in spec.strata.items())
    model = Model(strata=strata, source=source)
    validate_model(model)
    return model


def load_model_file(path: str | os.PathLike[str], *, limits: Limits | None = None) -> Model:
    """Read a TOML model file."""
    return parse_model(read_file(path, "model file", ModelError), str(path), limits=limits)


def load_model(
    path: str | os.PathLike[str] | None = None,
    *,
    normalise: bool = False,
    max_states: int | None = None,
    limits: Limits | None = None,
) -> Model:
    """Load a model: a shipped model by name (``"paper"``, the default, or ``"asking"``),
    a Cassandra ``.pomdp`` or APPL ``.pomdpx`` file by its suffix, else a TOML model file.

    ``normalise`` applies to Cassandra files (TOML files say it themselves). ``limits`` caps
    what a file may declare (``max_states``, when given, its states).
    """
    if path is None or str(path) in SHIPPED_MODELS:
        name = PAPER_MODEL if path is None else str(path)
        text = resources.files("pepper_pomdp").joinpath(f"models/{name}.toml").read_bytes()
        return parse_model(text, f"{name}.toml")
    if Path(path).suffix.lower() == ".pomdp":
        from pepper_pomdp.pomdp.io.cassandra import load_cassandra

        return load_cassandra(path, normalise=normalise, max_states=max_states, limits=limits)
    if Path(path).suffix.lower() == ".pomdpx":
        from pepper_pomdp.pomdp.io.pomdpx import load_pomdpx

        return load_pomdpx(path, normalise=normalise, max_states=max_states, limits=limits)
    if max_states is not None:
        limits = dataclasses.replace(limits or Limits(), states=max_states)
    return load_model_file(path, limits=limits)
