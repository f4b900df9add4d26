"""A reader for APPL's POMDPX format (``.pomdpx``): factored POMDPs in XML, flattened to one stratum.

A POMDPX file declares state variables (each with a previous and a current
name, ``vnamePrev``/``vnameCurr``, and ``fullyObs``), observation variables,
one action variable and reward variables, then conditional probability
tables::

    <InitialStateBelief>      P(x_i)                      (Parent null)
    <StateTransitionFunction> P(x_i' | action, x_prev...)
    <ObsFunction>             P(o_j | action, x_curr...)
    <RewardFunction>          r(action, x_prev...)        (Funcs are summed)

Each table is a list of ``<Entry>``: an ``<Instance>`` naming one value per
parent and then per variable, where ``*`` means every value and ``-``
means every value *listed in the entry's table* (in order, the last ``-``
varying fastest), and a ``<ProbTable>``/``<ValueTable>`` of numbers or the
keywords ``identity`` (two ``-`` of the same size) and ``uniform``. Later
entries override earlier ones. Values are named by ``<ValueEnum>``, or
counted by ``<NumValues>`` (then named s0, s1, ... for states, a0... for
actions, o0... for observations). Only ``TBL`` parameters are read (not
decision diagrams, ``DD``).

The flat model's states are the combinations of the state variables (the
first declared varies slowest), named by their values joined with ``,``;
each observation variable is a modality, and so is each fully observed
state variable (the agent sees its new value); a model with one
observation variable and nothing fully observed calls its modality
``obs``, as a Cassandra file does, so the same problem in both formats is
the same model. Rewards may depend on the action and the previous state.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import PurePath

import numpy as np

from pepper_pomdp.errors import ModelError
from pepper_pomdp.files import read_file
from pepper_pomdp.pomdp.io.limits import TABLES_READ, Limits, over_table_cap, over_values_cap
from pepper_pomdp.pomdp.model import FIRST_BY_POLICY, FloatArray, Modality, Model, Stratum
from pepper_pomdp.pomdp.transitions import SparseTransitions, TransitionTable, scipy_sparse
from pepper_pomdp.pomdp.validate import FLAG_REMEDY, validate_stratum

__all__ = ["load_pomdpx", "parse_pomdpx"]

# The tolerance of Cassandra files applies here too (benchmark files are written with 6 decimals).
ROW_TOLERANCE = 1e-5
#: A factored model's transitions are stored sparse, so the cap on states is higher than for
#: dense formats; --max-states lifts it.
MAX_FACTORED_STATES = 50_000
#: Above this many numbers (A · S · S) the transition table is built sparse (64 MB dense).
DENSE_LIMIT = 8_000_000
#: A sparse transition table with more non-zeros than this is refused (about 1 GB).
MAX_NONZEROS = 64_000_000


@dataclass(frozen=True)
class _Var:
    name: str  # the name tables use (vnamePrev / vnameCurr / vname)
    values: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.values)


@dataclass(frozen=True)
class _StateVar:
    prev: _Var
    curr: _Var
    fully_observed: bool


def load_pomdpx(
    path: str | os.PathLike[str],
    *,
    normalise: bool = False,
    max_states: int | None = None,
    limits: Limits | None = None,
) -> Model:
    """Read a POMDPX file into a one-stratum model (refusing more than ``max_states`` flat states,
    and counts and tables over ``limits``, before allocating them)."""
    return parse_pomdpx(
        read_file(path, "POMDPX file", ModelError), str(path), normalise=normalise, max_states=max_states, limits=limits
    )


def parse_pomdpx(
    data: bytes | str,
    source: str,
    *,
    normalise: bool = False,
    max_states: int | None = None,
    limits: Limits | None = None,
) -> Model:
    if not (data.strip() if isinstance(data, str) else data.strip()):
        raise ModelError(f"{source}: the POMDPX file is empty")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise ModelError(f"{source}: not valid XML: {exc}") from None
    limits = limits or Limits()
    cap = max_states if max_states is not None else limits.states
    return _Reader(root, source, MAX_FACTORED_STATES if cap is None else cap, limits).model(normalise)


def _text(element: ET.Element | None) -> str:
    return (element.text or "").strip() if element is not None else ""


class _Reader:
    def __init__(self, root: ET.Element, source: str, max_states: int, limits: Limits | None = None) -> None:
        self.source = source
        self.max_states = max_states
        self.limits = limits or Limits()
        self.numbers_read = 0
        if root.tag != "pomdpx":
            raise self.fail(f"root element <{root.tag}>, expected <pomdpx>")
        self.root = root
        variables = root.find("Variable")
        if variables is None:
            raise self.fail("no <Variable> section")
        self.states: list[_StateVar] = []
        for element in variables.findall("StateVar"):
            prev, curr = element.get("vnamePrev"), element.get("vnameCurr")
            if not prev or not curr:
                raise self.fail("a <StateVar> needs vnamePrev and vnameCurr")
            values = self.values(element, "s", curr)
            fully = element.get("fullyObs", "false").strip().lower() == "true"
            self.states.append(_StateVar(_Var(prev, values), _Var(curr, values), fully))
        self.observations = [
            _Var(e.get("vname", ""), self.values(e, "o", e.get("vname", ""))) for e in variables.findall("ObsVar")
        ]
        actions = [
            _Var(e.get("vname", ""), self.values(e, "a", e.get("vname", ""))) for e in variables.findall("ActionVar")
        ]
        if not self.states:
            raise self.fail("no <StateVar>")
        if len(actions) != 1:
            raise self.fail(f"{len(actions)} <ActionVar> elements; exactly one is supported")
        self.action = actions[0]
        self.rewards = {e.get("vname", "") for e in variables.findall("RewardVar")}
        self.shape = tuple(v.curr.size for v in self.states)
        self.n_states = math.prod(self.shape)  # Python ints: no overflow
        if self.n_states > max_states:
            raise self.fail(
                f"{self.n_states} states ({' x '.join(map(str, self.shape))}), over the cap of "
                f"{max_states} (--max-states lifts it, if the machine has the memory)"
            )
        self.by_name: dict[str, _Var] = {self.action.name: self.action}
        for v in self.states:
            self.by_name[v.prev.name] = v.prev
            self.by_name[v.curr.name] = v.curr
        for o in self.observations:
            self.by_name[o.name] = o
        # The flat tables the model is made of, each checked before it is built.
        A, S = self.action.size, self.n_states
        flat = [("the reward table", A * S)]
        flat += [(f"the transition table of {v.curr.name!r}", A * S * v.curr.size) for v in self.states]
        flat += [(f"the observation table of {o.name!r}", A * S * o.size) for o in self.observations]
        for what, numbers in flat:
            message = over_table_cap(numbers, what, self.limits)
            if message:
                raise self.fail(message)

    def fail(self, message: str) -> ModelError:
        return ModelError(f"{self.source}: {message}")

    def values(self, element: ET.Element, prefix: str, name: str) -> tuple[str, ...]:
        enum, count = element.find("ValueEnum"), element.find("NumValues")
        # A state variable has at most as many values as the flat states; another at most the values cap.
        cap = self.max_states if prefix == "s" else self.limits.values
        if enum is not None:
            names = _text(enum).split(maxsplit=cap)  # at most cap + 1 pieces: enough to see it is over
            self.check_values(len(names), prefix, name)
            values = tuple(names)
        elif count is not None:
            try:
                n = int(_text(count))
            except ValueError:
                raise self.fail(f"variable {name!r}: <NumValues> must be an integer") from None
            self.check_values(n, prefix, name)
            values = tuple(f"{prefix}{i}" for i in range(n))
        else:
            raise self.fail(f"variable {name!r} has neither <ValueEnum> nor <NumValues>")
        if not values or len(set(values)) != len(values):
            raise self.fail(f"variable {name!r}: its values must be at least one, each named once")
        return values

    def check_values(self, n: int, prefix: str, name: str) -> None:
        """``n`` values of the variable within its cap, before their names are made."""
        if prefix == "s":
            if n > self.max_states:
                raise self.fail(
                    f"state variable {name!r}: {n} values, over the cap of {self.max_states} states "
                    "(--max-states lifts it, if the machine has the memory)"
                )
            return
        message = over_values_cap(
            n, f"values of {'action' if prefix == 'a' else 'observation'} variable {name!r}", self.limits
        )
        if message:
            raise self.fail(message)

    # -- one table ------------------------------------------------------------

    def table(self, element: ET.Element, kind: str) -> tuple[list[_Var], FloatArray, str]:
        """The dense table of a <CondProb> or <Func>: its dimensions (parents, then variables) and numbers."""
        var_names = _text(element.find("Var")).split()
        parent_text = _text(element.find("Parent"))
        parent_names = [] if parent_text in ("", "null") else parent_text.split()
        where = f"{kind} of {' '.join(var_names) or '?'}"
        dims: list[_Var] = []
        for name in parent_names + var_names:
            if name in self.rewards and kind == "reward":
                continue
            var = self.by_name.get(name)
            if var is None:
                raise self.fail(f"{where}: unknown variable {name!r}")
            if var in dims:  # meaningless, and it would square the table's size
                raise self.fail(f"{where}: variable {name!r} is named twice")
            dims.append(var)
        shape = tuple(d.size for d in dims)
        size = math.prod(shape)
        message = over_table_cap(size, f"{where} ({' x '.join(map(str, shape))})", self.limits)
        # Every table is filled and combined once: all of them together are bounded too (a file of
        # a thousand tables each within the cap would take minutes).
        self.numbers_read += size
        if message is None and self.numbers_read > TABLES_READ * self.limits.table:
            message = over_table_cap(
                self.numbers_read, f"the tables up to {where}, together,", Limits(table=TABLES_READ * self.limits.table)
            )
        if message:
            raise self.fail(message)
        numbers = np.zeros(shape)
        parameter = element.find("Parameter")
        if parameter is None:
            raise self.fail(f"{where}: no <Parameter>")
        if parameter.get("type", "TBL").strip() != "TBL":
            raise self.fail(f"{where}: parameter type {parameter.get('type')!r}; only TBL tables are supported")
        for k, entry in enumerate(parameter.findall("Entry"), start=1):
            self.entry(entry, dims, numbers, f"{where}, entry {k}", kind == "reward", len(var_names))
        return dims, numbers, where

    def entry(
        self, entry: ET.Element, dims: list[_Var], numbers: FloatArray, where: str, reward: bool, n_vars: int
    ) -> None:
        tokens = _text(entry.find("Instance")).split()
        if len(tokens) != len(dims):
            raise self.fail(
                f"{where}: the instance has {len(tokens)} values, expected {len(dims)} "
                f"({' '.join(d.name for d in dims)})"
            )
        index: list[int | slice] = []
        listed: list[int] = []  # dims marked '-'
        for i, (token, dim) in enumerate(zip(tokens, dims, strict=True)):
            if token in ("*", "-"):
                index.append(slice(None))
                if token == "-":
                    listed.append(i)
            elif token in dim.values:
                index.append(dim.values.index(token))
            else:
                raise self.fail(
                    f"{where}: {token!r} is not a value of {dim.name!r} ({', '.join(dim.values[:8])}"
                    f"{', ...' if dim.size > 8 else ''})"
                )
        body = entry.find("ValueTable" if reward else "ProbTable")
        if body is None:
            raise self.fail(f"{where}: no <{'ValueTable' if reward else 'ProbTable'}>")
        text = _text(body).split()
        sliced = [i for i, x in enumerate(index) if isinstance(x, slice)]
        listed_shape = [dims[i].size for i in listed]
        if text == ["identity"]:
            if len(listed) != 2 or listed_shape[0] != listed_shape[1]:
                raise self.fail(f"{where}: 'identity' needs two '-' of the same size")
            values = np.eye(listed_shape[0])
        elif text == ["uniform"]:
            tail = int(np.prod([d.size for d in dims[len(dims) - n_vars :]]))
            values = np.full(listed_shape, 1.0 / tail)
        else:
            try:
                flat = np.array([float(t) for t in text])
            except ValueError:
                raise self.fail(f"{where}: expected numbers, 'identity' or 'uniform'") from None
            expected = int(np.prod(listed_shape))
            if flat.size != expected or not np.isfinite(flat).all():
                raise self.fail(f"{where}: {flat.size} numbers, expected {expected} finite ones")
            if not reward and (flat < 0).any():
                raise self.fail(f"{where}: negative probability {flat[flat < 0][0]}")
            values = flat.reshape(listed_shape)
        # Lay the listed dimensions out among the sliced ones: '*' dimensions broadcast.
        view_shape = [dims[i].size if i in listed else 1 for i in sliced]
        numbers[tuple(index)] = values.reshape(view_shape)

    # -- the flat model ---------------------------------------------------------

    def expand(self, dims: list[_Var], numbers: FloatArray, order: list[_Var], where: str) -> FloatArray:
        """The table laid out over ``order`` (broadcasting over dimensions it does not use)."""
        positions = []
        for d in dims:
            if d not in order:
                allowed = ", ".join(repr(v.name) for v in order)
                raise self.fail(f"{where}: depends on {d.name!r}, which is not allowed there (only {allowed})")
            positions.append(order.index(d))
        arranged = np.transpose(numbers, np.argsort(positions))
        shape = [1] * len(order)
        for p in sorted(positions):
            shape[p] = order[p].size
        return arranged.reshape(shape)

    def transitions(self, prev: list[_Var], curr: list[_Var]) -> TransitionTable:
        """T[a, s, s'] = Π_i P(x_i' | parents): dense when small, else built sparse factor by factor."""
        A, S = self.action.size, self.n_states
        factors: dict[str, FloatArray] = {}
        for cond in self.section("StateTransitionFunction").findall("CondProb"):
            dims, numbers, where = self.table(cond, "transition")
            children = [d for d in dims if d in curr]
            if len(children) != 1 or dims[-1] is not children[0]:
                raise self.fail("each transition table must give one current state variable, after its parents")
            if children[0].name in factors:
                raise self.fail(f"<StateTransitionFunction> has two tables for {children[0].name!r}")
            order = [self.action, *prev, children[0]]
            full = np.broadcast_to(self.expand(dims, numbers, order, where), [d.size for d in order])
            factors[children[0].name] = full.reshape(A * S, children[0].size)
        missing = [v.name for v in curr if v.name not in factors]
        if missing:
            raise self.fail(f"<StateTransitionFunction> gives no distribution for {missing[0]!r}")
        if A * S * S <= DENSE_LIMIT:
            T = np.ones((A * S, 1))
            for v in curr:  # the first variable varies slowest
                T = (T[:, :, None] * factors[v.name][:, None, :]).reshape(A * S, -1)
            return np.ascontiguousarray(T.reshape(A, S, S))
        rows = np.arange(A * S)
        cols = np.zeros(A * S, dtype=np.int64)
        probs = np.ones(A * S)
        counts = np.ones(A * S, dtype=np.int64)
        for v in curr:
            F = factors[v.name]
            nz_row, nz_value = np.nonzero(F)
            repeat = counts[nz_row]
            total = int(repeat.sum())
            if total > MAX_NONZEROS:
                raise self.fail(f"the transition table has over {MAX_NONZEROS} non-zero numbers; too large to hold")
            starts = np.cumsum(counts) - counts
            offsets = np.arange(total) - np.repeat(np.cumsum(repeat) - repeat, repeat)
            source = np.repeat(starts[nz_row], repeat) + offsets
            cols = cols[source] * v.size + np.repeat(nz_value, repeat)
            probs = probs[source] * np.repeat(F[nz_row, nz_value], repeat)
            rows = rows[source]
            counts = np.bincount(rows, minlength=A * S)
        sp = scipy_sparse()
        indptr = np.concatenate([[0], np.cumsum(counts)])
        return SparseTransitions(sp.csr_array((probs, cols, indptr), shape=(A * S, S)), A)

    def section(self, tag: str) -> ET.Element:
        element = self.root.find(tag)
        if element is None:
            raise self.fail(f"no <{tag}> section")
        return element

    def model(self, normalise: bool) -> Model:
        prev = [v.prev for v in self.states]
        curr = [v.curr for v in self.states]
        A, S = self.action.size, self.n_states

        b0 = np.ones(self.shape)
        covered: set[str] = set()
        for cond in self.section("InitialStateBelief").findall("CondProb"):
            dims, numbers, where = self.table(cond, "initial belief")
            covered |= {d.name for d in dims}
            b0 = b0 * self.expand(dims, numbers, prev, where)
        missing = [v.name for v in prev if v.name not in covered]
        if missing:
            raise self.fail(f"<InitialStateBelief> gives no distribution for {missing[0]!r}")

        T = self.transitions(prev, curr)

        modalities: dict[str, Modality] = {}
        obs_section = self.section("ObsFunction") if self.observations else None
        for o in self.observations:
            conds = (
                [c for c in obs_section.findall("CondProb") if _text(c.find("Var")) == o.name] if obs_section else []
            )
            if len(conds) != 1:
                raise self.fail(f"<ObsFunction> needs one table for {o.name!r}, found {len(conds)}")
            dims, numbers, where = self.table(conds[0], "observation")
            zorder = [self.action, *curr, o]
            Z = np.broadcast_to(self.expand(dims, numbers, zorder, where), [d.size for d in zorder]).reshape(
                A, S, o.size
            )
            modalities[o.name] = Modality(o.name, o.values, Z)
        for i, v in enumerate(self.states):
            if v.fully_observed:
                seen = np.zeros((S, v.curr.size))
                seen[np.arange(S), np.unravel_index(np.arange(S), self.shape)[i]] = 1.0
                # The same for every action: a read-only view, not A copies.
                modalities[v.curr.name] = Modality(
                    v.curr.name, v.curr.values, np.broadcast_to(seen, (A, S, v.curr.size))
                )
        if not modalities:
            raise self.fail("no observation variable and nothing fully observed")
        if len(modalities) == 1 and len(self.observations) == 1:
            only = next(iter(modalities.values()))
            modalities = {"obs": Modality("obs", only.values, only.Z)}

        R = np.zeros((A, S))
        for func in self.section("RewardFunction").findall("Func"):
            dims, numbers, where = self.table(func, "reward")
            R = R + np.broadcast_to(self.expand(dims, numbers, [self.action, *prev], where), [A, *self.shape]).reshape(
                A, S
            )

        if len(self.states) == 1:
            names = self.states[0].curr.values
        else:
            names = tuple(",".join(combo) for combo in _product([v.curr.values for v in self.states]))
        discount = _text(self.root.find("Discount"))
        try:
            gamma = float(discount)
        except ValueError:
            raise self.fail(f"<Discount> {discount!r} is not a number") from None
        stratum = Stratum(
            name=PurePath(self.source).stem or self.source,
            states=names,
            actions=self.action.values,
            modalities=modalities,
            T=T,
            R=np.ascontiguousarray(R.T),
            b0=b0.reshape(S),
            discount=gamma,
            first_step=FIRST_BY_POLICY,
        )
        stratum = validate_stratum(
            stratum,
            self.source,
            normalise={"T", "Z", "b0"} if normalise else (),
            tolerance=ROW_TOLERANCE,
            remedy=FLAG_REMEDY,
        )
        return Model(strata=(stratum,), source=self.source)


def _product(lists: list[tuple[str, ...]]) -> list[tuple[str, ...]]:
    out: list[tuple[str, ...]] = [()]
    for values in lists:
        out = [(*combo, v) for combo in out for v in values]
    return out
