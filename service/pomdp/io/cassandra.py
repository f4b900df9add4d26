"""A reader for Cassandra's POMDP file format (``.pomdp`` / ``.POMDP``).

This is the format of pomdp-solve and of the pomdp.org example collection,
also read by SARSOP and POMDPs.jl. A file is a preamble, an optional start
belief and then entries; ``#`` starts a comment that runs to the end of the
line. Tokens may be spread over lines in any way, and a ``:`` need not be
surrounded by spaces (``T:listen``, ``T: a:s:s' 0.5``).

Preamble (each at most once, in any order, before the first entry)::

    discount: 0.95
    values: reward            # or cost: every reward is negated
    states: 3                 # a count (names become "0", "1", "2") ...
    actions: listen open-left # ... or a list of names
    observations: 2

``values:`` may be left out (it means ``reward``); the other four are
required.

Start belief (optional, after ``states:``; without one it is uniform)::

    start: 0.5 0.25 0.25      # one probability per state
    start: uniform
    start: tiger-left         # all mass on one state (a name or index)
    start include: s1 s2      # uniform over these states
    start exclude: s0         # uniform over all other states

Entries, where each ``a``, ``s``, ``s'``, ``o`` is a name, a 0-based index
or ``*`` (every one)::

    T: a : s : s' p           O: a : s' : o p           R: a : s : s' : o v
    T: a : s   <row over s'>  O: a : s'  <row over o>   R: a : s : s' <row over o>
    T: a  <|S| x |S| matrix>  O: a  <|S| x |O| matrix>  R: a : s  <|S| x |O| matrix>
    T: a : s   uniform|reset  O: a : s'  uniform
    T: a  identity|uniform    O: a  uniform

``reset`` sets the row to the start belief. A later entry overrides what an
earlier one said about the same numbers, which is what makes wildcard
defaults (``T: * : * : * 0.0`` followed by specific entries) work. Entries
that are never given are 0. As in pomdp-solve, keywords (``T``, ``start``,
``uniform``, ...) cannot be used as names, and names cannot be numbers.

The model keeps the expected immediate reward
``R[s, a] = sum_s' T[a, s, s'] sum_o Z[a, s', o] r(a, s, s', o)``. The 4-D
``r`` is never built whole: rewards that depend on ``s`` alone go straight
into ``R``, and the rest is built for one action and a block of states at a
time.
"""

from __future__ import annotations

import os
import re
from collections.abc import Collection, Sequence
from dataclasses import dataclass, replace
from pathlib import PurePath

import numpy as np

from pepper_pomdp.errors import ModelError
from pepper_pomdp.files import read_file
from pepper_pomdp.pomdp.io.limits import TABLES_READ, Limits, over_table_cap, over_values_cap
from pepper_pomdp.pomdp.model import (
    FIRST_BY_POLICY,
    MAX_STATES,
    FloatArray,
    Modality,
    Model,
    Stratum,
)
from pepper_pomdp.pomdp.validate import FLAG_REMEDY, validate_stratum

__all__ = ["ROW_TOLERANCE", "load_cassandra", "parse_cassandra"]

# pomdp-solve accepts a probability row (and the start belief) whose sum is within 1e-5 of 1
# (EPSILON in its parser.y); benchmark files written with 6 decimals (4x4.95, TagAvoid) rely on it.
ROW_TOLERANCE = 1e-5

_KEYWORDS = ("discount", "values", "states", "actions", "observations", "start", "T", "O", "R")
_PREAMBLE = ("states", "actions", "observations", "start", "start include", "start exclude")
_SPECIALS = frozenset({"uniform", "identity", "reset"})
# pomdp-solve's scanner reserves these words, so they cannot be names.
_RESERVED = frozenset({*_KEYWORDS, *_SPECIALS, "reward", "cost", "include", "exclude"})
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_INTEGER = re.compile(r"\d+")
_ALL = slice(None)
# How many numbers of r(a, s, s', o) to hold at once when a reward depends on s' or o (32 MB).
_REWARD_BLOCK = 1 << 22

Index = int | slice


@dataclass(frozen=True)
class _Statement:
    """A keyword and its body: the tokens up to the next keyword."""

    keyword: str
    line: int
    start: int
    end: int


@dataclass(frozen=True)
class _Reward:
    """One ``R:`` entry; ``level`` is what it depends on beyond s: 0 nothing, 1 s', 2 o."""

    action: Index
    state: Index
    next_state: Index
    obs: Index
    value: float | FloatArray
    level: int


def load_cassandra(
    path: str | os.PathLike[str],
    *,
    normalise: bool = False,
    max_states: int | None = None,
    limits: Limits | None = None,
) -> Model:
    """Read a Cassandra ``.pomdp`` file into a one-stratum model.

    With ``normalise``, probability rows (T, Z and the start belief) that do
    not sum to 1 are rescaled instead of rejected. A file declaring more
    than ``max_states`` states (default ``MAX_STATES``), more values than
    ``limits.values`` or tables larger than ``limits.table`` is refused
    before anything is allocated.
    """
    data = read_file(path, "POMDP file", ModelError)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None
    return parse_cassandra(text, str(path), normalise=normalise, max_states=max_states, limits=limits)


def parse_cassandra(
    text: str, source: str, *, normalise: bool = False, max_states: int | None = None, limits: Limits | None = None
) -> Model:
    """Parse the text of a Cassandra ``.pomdp`` file; ``source`` names it in messages."""
    if not text.strip() or not _tokenize(text)[0]:
        raise ModelError(f"{source}: the POMDP file is empty (no declarations, only blanks or comments)")
    parser = _Parser(text, source, max_states, limits or Limits())
    parser.parse()
    stratum = parser.stratum(PurePath(source).stem or source)
    stratum = validate_stratum(
        stratum,
        source,
        normalise={"T", "Z", "b0"} if normalise else (),
        tolerance=ROW_TOLERANCE,
        remedy=FLAG_REMEDY,
    )
    assert isinstance(stratum.T, np.ndarray)  # this reader builds dense tables
    A, S, O = stratum.modalities["obs"].Z.shape
    parser.work(_reward_work(parser.rewards, A, S, O), parser.last_line, "the rewards")
    R = _expected_reward(parser.rewards, stratum.T, stratum.modalities["obs"].Z)
    if parser.cost:
        R = -R
    if not np.isfinite(R).all():
        s, a = (int(i) for i in np.argwhere(~np.isfinite(R))[0])
        raise ModelError(
            f"{source}: the expected reward of action {stratum.actions[a]!r} in state "
            f"{stratum.states[s]!r} is {R[s, a]!r}; the rewards are too large"
        )
    return Model(strata=(replace(stratum, R=R),), source=source)


def _tokenize(text: str) -> tuple[list[str], list[int]]:
    """Split into tokens (``:`` is always one) and the line number of each."""
    tokens: list[str] = []
    lines: list[int] = []
    for number, line in enumerate(text.split("\n"), start=1):
        if "#" in line:
            line = line[: line.index("#")]
        words = line.replace(":", " : ").split()
        if words:
            tokens.extend(words)
            lines.extend([number] * len(words))
    return tokens, lines


def _a(word: str) -> str:
    return ("an " if word[0] in "aeiou" else "a ") + word


def _names_hint(names: Sequence[str], kind: str) -> str:
    if len(names) <= 10:
        return f"{kind}s: {', '.join(names)}"
    return f"{len(names)} {kind}s: {', '.join(names[:5])}, ..., {names[-1]}"


class _Parser:
    """One pass over the statements of a file, filling dense arrays as it goes."""

    def __init__(self, text: str, source: str, max_states: int | None = None, limits: Limits | None = None) -> None:
        self.source = source
        self.limits = limits or Limits()
        given = max_states if max_states is not None else self.limits.states
        self.max_states = MAX_STATES if given is None else given
        self.tokens, self.lines = _tokenize(text)
        self.last_line = self.lines[-1] if self.lines else 1
        self.discount: float | None = None
        self.cost = False
        self.names: dict[str, tuple[str, ...]] = {}
        self.index: dict[str, dict[str, int]] = {}
        self.seen: dict[str, int] = {}  # keyword -> line of its first use
        self.b0: FloatArray | None = None
        self.T: FloatArray | None = None
        self.Z: FloatArray | None = None
        self.rewards: list[_Reward] = []
        self.first_entry: int | None = None
        self.numbers_written = 0  # by the entries, wildcards counted in full

    # -- errors ---------------------------------------------------------------

    def fail(self, line: int, message: str) -> ModelError:
        return ModelError(f"{self.source}:{line}: {message}")

    def unexpected(self, i: int, expected: str) -> ModelError:
        """The error for token ``i`` where ``expected`` should be (or for the end of the body)."""
        if i >= len(self.tokens):
            return self.fail(self.last_line, f"expected {expected}, found the end of the file")
        token = self.tokens[i]
        if token != ":" and i + 1 < len(self.tokens) and self.tokens[i + 1] == ":":
            if token in _KEYWORDS or token in ("include", "exclude"):
                return self.fail(self.lines[i], f"expected {expected}, found the next keyword '{token}:'")
            return self.fail(
                self.lines[i],
                f"unknown keyword '{token}:' (known: {', '.join(k + ':' for k in _KEYWORDS)}, "
                "start include:, start exclude:)",
            )
        return self.fail(self.lines[i], f"expected {expected}, found '{token}'")

    # -- statements -----------------------------------------------------------

    def statements(self) -> list[_Statement]:
        tokens, n = self.tokens, len(self.tokens)
        heads: list[tuple[int, str, int]] = []  # (keyword index, keyword, body start)
        for i in (j for j in range(1, n) if tokens[j] == ":"):
            word = tokens[i - 1]
            if word in _KEYWORDS:
                heads.append((i - 1, word, i + 1))
            elif word in ("include", "exclude") and i >= 2 and tokens[i - 2] == "start":
                heads.append((i - 2, f"start {word}", i + 1))
        if (heads[0][0] if heads else n) > 0 and n > 0:
            raise self.unexpected(0, "a keyword such as 'discount:' or 'states:'")
        ends = [k for k, _, _ in heads[1:]] + [n]
        return [_Statement(word, self.lines[k], start, end) for (k, word, start), end in zip(heads, ends, strict=True)]

    def parse(self) -> None:
        handlers = {
            "discount": self.read_discount,
            "values": self.read_values,
            "states": self.read_declaration,
            "actions": self.read_declaration,
            "observations": self.read_declaration,
            "start": self.read_start,
            "start include": self.read_start_list,
            "start exclude": self.read_start_list,
            "T": self.read_transition,
            "O": self.read_observation,
            "R": self.read_reward,
        }
        for st in self.statements():
            if st.keyword in ("T", "O", "R"):
                self.allocate(st)
            else:
                self.once(st)
            handlers[st.keyword](st)
        self.allocate(None)
        if self.discount is None:
            raise self.fail(self.last_line, "missing 'discount:' declaration")

    def once(self, st: _Statement) -> None:
        """Preamble keywords: each once, and the ones entries depend on before any entry."""
        group = "start" if st.keyword.startswith("start") else st.keyword
        if group in self.seen:
            raise self.fail(st.line, f"'{st.keyword}:' given twice (first at line {self.seen[group]})")
        self.seen[group] = st.line
        if st.keyword in _PREAMBLE and self.first_entry is not None:
            raise self.fail(
                st.line,
                f"'{st.keyword}:' after the first T/O/R entry (line {self.first_entry}); "
                "the preamble and the start belief must come first",
            )
        if group == "start" and "states" not in self.names:
            raise self.fail(st.line, f"'{st.keyword}:' before the 'states:' declaration")

    def allocate(self, st: _Statement | None) -> None:
        """Create the tables at the first entry (or at the end of a file without entries)."""
        if self.T is not None:
            return
        for kind in ("states", "actions", "observations"):
            if kind not in self.names:
                if st is None:
                    raise self.fail(self.last_line, f"missing '{kind}:' declaration")
                raise self.fail(
                    st.line,
                    f"missing '{kind}:' declaration before this {st.keyword} entry "
                    "(states, actions and observations must be declared first)",
                )
        S, A, O = (len(self.names[k]) for k in ("states", "actions", "observations"))
        self.check_tables(st.line if st is not None else self.last_line)
        if self.b0 is None:
            self.b0 = np.full(S, 1.0 / S)
        self.T = np.zeros((A, S, S))
        self.Z = np.zeros((A, S, O))
        self.first_entry = st.line if st is not None else None

    def check_tables(self, line: int) -> None:
        """T (A x S x S) and Z (A x S x O) within the table cap, counting what is not declared yet as 1."""
        S, A, O = (len(self.names.get(k, ())) or 1 for k in ("states", "actions", "observations"))
        for table, numbers in (("T", A * S * S), ("O", A * S * O)):
            message = over_table_cap(
                numbers, f"the {table} table of {S} states, {A} actions and {O} observations", self.limits
            )
            if message:
                raise self.fail(line, message)

    def work(self, numbers: int, line: int, what: str) -> None:
        """Count ``numbers`` written or combined; over ``TABLES_READ`` table caps for the file, refused."""
        self.numbers_written += numbers
        budget = TABLES_READ * self.limits.table
        if self.numbers_written > budget:
            message = over_table_cap(self.numbers_written, f"the entries up to {what}, together,", Limits(table=budget))
            raise self.fail(line, str(message))

    def cells(self, index: Sequence[Index], shape: tuple[int, ...]) -> int:
        """How many numbers an assignment to ``table[index]`` writes (missing indices are whole dimensions)."""
        n = 1
        for k, size in enumerate(shape):
            if k >= len(index) or isinstance(index[k], slice):
                n *= size
        return n

    # -- preamble -------------------------------------------------------------

    def no_colon(self, st: _Statement) -> None:
        for i in range(st.start, st.end):
            if self.tokens[i] == ":":
                raise self.unexpected(i - 1, f"the end of the '{st.keyword}:' line")

    def read_discount(self, st: _Statement) -> None:
        self.no_colon(st)
        values = self.numbers(st.start, st.end, "the discount")
        if values.size != 1:
            raise self.fail(st.line, f"expected 1 number after 'discount:', found {values.size}")
        self.discount = float(values[0])

    def read_values(self, st: _Statement) -> None:
        self.no_colon(st)
        body = self.tokens[st.start : st.end]
        if body not in (["reward"], ["cost"]):
            found = " ".join(body) or "nothing"
            raise self.fail(st.line, f"expected 'reward' or 'cost' after 'values:', found '{found}'")
        self.cost = body == ["cost"]

    def read_declaration(self, st: _Statement) -> None:
        self.no_colon(st)
        kind = st.keyword[:-1]  # "states" -> "state"
        body = self.tokens[st.start : st.end]
        if not body:
            raise self.fail(st.line, f"expected a count or a list of names after '{st.keyword}:'")
        if len(body) == 1 and _INTEGER.fullmatch(body[0]):
            count = int(body[0])
            if count < 1:
                raise self.fail(st.line, f"'{st.keyword}:' needs at least 1 {kind}, found {count}")
            self.check_count(count, st)
            names = tuple(str(i) for i in range(count))
        else:
            self.check_count(len(body), st)
            names = tuple(body)
            index: dict[str, int] = {}  # only to find duplicates, with their line
            for i, name in enumerate(names):
                where = self.lines[st.start + i]
                if _NUMBER.fullmatch(name) or name == "*" or name in _RESERVED:
                    raise self.fail(
                        where,
                        f"expected {_a(kind)} name, found '{name}' (a single number declares a "
                        "count; names cannot be numbers, '*' or a keyword)",
                    )
                if name in index:
                    raise self.fail(where, f"{kind} '{name}' is declared twice")
                index[name] = i
        self.names[st.keyword] = names
        self.index[st.keyword] = {name: i for i, name in enumerate(names)}
        self.check_tables(st.line)

    def check_count(self, count: int, st: _Statement) -> None:
        """A declared count within its cap, before its names are made."""
        if st.keyword == "states" and count > self.max_states:
            raise self.fail(
                st.line,
                f"{count} states, over the cap of {self.max_states} "
                "(--max-states lifts it, if the machine has the memory)",
            )
        message = None if st.keyword == "states" else over_values_cap(count, st.keyword, self.limits)
        if message is None:
            # The tables it implies, with what is declared so far, before the names are made.
            known = {k: len(v) for k, v in self.names.items()}
            known[st.keyword] = count
            S, A, O = (known.get(k, 1) for k in ("states", "actions", "observations"))
            numbers = max(A * S * S, A * S * O)
            message = over_table_cap(
                numbers, f"the tables of {S} states, {A} actions and {O} observations", self.limits
            )
        if message:
            raise self.fail(st.line, message)

    def read_start(self, st: _Statement) -> None:
        self.no_colon(st)
        S = len(self.names["states"])
        body = self.tokens[st.start : st.end]
        if not body:
            raise self.fail(st.line, "expected a start belief after 'start:'")
        if body == ["uniform"]:
            self.b0 = np.full(S, 1.0 / S)
            return
        if len(body) == 1 and (body[0] in self.index["states"] or not _NUMBER.fullmatch(body[0])):
            self.b0 = self.one_hot(st.start, "the start state")
            return
        values = self.numbers(st.start, st.end, "the start belief")
        if values.size == S:
            self.check_probabilities(values, st.start, "the start belief")
            self.b0 = values
        elif values.size == 1 and _INTEGER.fullmatch(body[0]):
            self.b0 = self.one_hot(st.start, "the start state")
        else:
            raise self.fail(st.line, f"expected {S} numbers for the start belief, found {values.size}")

    def one_hot(self, i: int, what: str) -> FloatArray:
        state = self.ref(i, "states", what)
        if isinstance(state, slice):
            raise self.fail(self.lines[i], "'start: *' is not a start belief (use 'start: uniform')")
        b0 = np.zeros(len(self.names["states"]))
        b0[state] = 1.0
        return b0

    def read_start_list(self, st: _Statement) -> None:
        self.no_colon(st)
        if st.start == st.end:
            raise self.fail(st.line, f"expected state names after '{st.keyword}:'")
        include = st.keyword == "start include"
        chosen = np.zeros(len(self.names["states"]), dtype=bool)
        for i in range(st.start, st.end):
            chosen[self.ref(i, "states", st.keyword)] = True
        mask = chosen if include else ~chosen
        if not mask.any():
            raise self.fail(st.line, f"'{st.keyword}:' leaves no state to start in")
        self.b0 = mask / mask.sum()

    # -- names and numbers ----------------------------------------------------

    def ref(self, i: int, kinds: str, where: str) -> Index:
        """Token ``i`` as an index into ``kinds`` ("states", ...): a name, a number or ``*``."""
        if i >= len(self.tokens) or self.tokens[i] == ":":
            raise self.unexpected(i, f"{_a(kinds[:-1])} in {where}")
        token = self.tokens[i]
        found = self.index[kinds].get(token)
        if found is not None:
            return found
        if token == "*":
            return _ALL
        names, kind = self.names[kinds], kinds[:-1]
        if _INTEGER.fullmatch(token):
            if int(token) < len(names):
                return int(token)
            raise self.fail(
                self.lines[i],
                f"{kind} index {token} out of range in {where} "
                f"(there are {len(names)} {kinds}, numbered 0..{len(names) - 1})",
            )
        if _NUMBER.fullmatch(token):
            raise self.fail(self.lines[i], f"expected {_a(kind)} name, index or '*' in {where}, found '{token}'")
        raise self.fail(self.lines[i], f"unknown {kind} '{token}' in {where} ({_names_hint(names, kind)})")

    def numbers(self, start: int, end: int, what: str) -> FloatArray:
        tokens = self.tokens[start:end]
        for k, token in enumerate(tokens):
            if not _NUMBER.fullmatch(token):
                raise self.unexpected(start + k, f"a number in {what}")
        values = np.array([float(t) for t in tokens], dtype=np.float64)
        if not np.isfinite(values).all():
            k = int(np.flatnonzero(~np.isfinite(values))[0])
            raise self.fail(self.lines[start + k], f"number {tokens[k]} in {what} is too large")
        return values

    def check_probabilities(self, values: FloatArray, start: int, what: str) -> None:
        # Row sums are left to validate_stratum; a negative number is caught here, where
        # its line is still known.
        negative = np.flatnonzero(values < 0)
        if negative.size:
            k = int(negative[0])
            raise self.fail(
                self.lines[start + k],
                f"negative probability {self.tokens[start + k]} in {what}; probabilities must be >= 0",
            )

    # -- entries --------------------------------------------------------------

    def refs(self, st: _Statement, kinds: Sequence[str]) -> tuple[list[Index], int]:
        """The ``a : s : ...`` head of an entry: up to ``len(kinds)`` references."""
        where = f"{st.keyword} entry"
        if st.start == st.end:
            raise self.unexpected(st.start, f"an action after '{st.keyword}:'")
        found = [self.ref(st.start, kinds[0], where)]
        i = st.start + 1
        while i < st.end and self.tokens[i] == ":":
            if len(found) == len(kinds):
                raise self.fail(
                    self.lines[i],
                    f"too many ':' fields in {where} (at most {len(kinds)}: {' : '.join(k[:-1] for k in kinds)})",
                )
            if i + 1 >= st.end:
                raise self.unexpected(i + 1, f"{_a(kinds[len(found)][:-1])} after ':' in {where}")
            found.append(self.ref(i + 1, kinds[len(found)], where))
            i += 2
        return found, i

    def body(
        self, st: _Statement, start: int, shape: tuple[int, ...], what: str, specials: Collection[str] = ()
    ) -> FloatArray | str:
        """The values after an entry's head: ``shape`` numbers, or one of ``specials``."""
        tokens = self.tokens[start : st.end]
        if tokens and tokens[0] in _SPECIALS:
            if tokens[0] not in specials:
                allowed = f"here only {' or '.join(specials)}" if specials else "no keyword here"
                raise self.fail(self.lines[start], f"'{tokens[0]}' is not allowed in {what} ({allowed}; or numbers)")
            if len(tokens) > 1:
                raise self.unexpected(start + 1, f"the end of {what} after '{tokens[0]}'")
            return tokens[0]
        values = self.numbers(start, st.end, what)
        expected = int(np.prod(shape))
        if values.size != expected:
            dims = " x ".join(str(n) for n in shape)
            size = f"{expected} numbers" if expected != 1 else "1 number"
            detail = f" ({dims})" if len(shape) > 1 else ""
            raise self.fail(st.line, f"expected {size} for {what}{detail}, found {values.size}")
        return values.reshape(shape)

    def read_transition(self, st: _Statement) -> None:
        assert self.T is not None and self.b0 is not None
        S = self.T.shape[1]
        (action, *rest), i = self.refs(st, ("actions", "states", "states"))
        if len(rest) == 2:
            value = self.body(st, i, (), "a single T entry")
        elif len(rest) == 1:
            value = self.body(st, i, (S,), "a T row", ("uniform", "reset"))
        else:
            value = self.body(st, i, (S, S), "a T matrix", ("uniform", "identity"))
        if isinstance(value, str):
            value = {"uniform": np.full(S, 1.0 / S), "reset": self.b0, "identity": np.eye(S)}[value]
        else:
            self.check_probabilities(value.ravel(), i, "a T entry")
        self.work(self.cells((action, *rest), self.T.shape), st.line, "this T entry")
        self.T[(action, *rest)] = value

    def read_observation(self, st: _Statement) -> None:
        assert self.Z is not None
        S, O = self.Z.shape[1:]
        (action, *rest), i = self.refs(st, ("actions", "states", "observations"))
        if len(rest) == 2:
            value = self.body(st, i, (), "a single O entry")
        elif len(rest) == 1:
            value = self.body(st, i, (O,), "an O row", ("uniform",))
        else:
            value = self.body(st, i, (S, O), "an O matrix", ("uniform",))
        if isinstance(value, str):
            value = np.full(O, 1.0 / O)
        else:
            self.check_probabilities(value.ravel(), i, "an O entry")
        self.work(self.cells((action, *rest), self.Z.shape), st.line, "this O entry")
        self.Z[(action, *rest)] = value

    def read_reward(self, st: _Statement) -> None:
        assert self.Z is not None
        S, O = self.Z.shape[1:]
        (action, *rest), i = self.refs(st, ("actions", "states", "states", "observations"))
        if not rest:
            raise self.fail(
                st.line,
                "an R entry needs at least 'R: a : s' (the 'R: a' matrix form is for MDPs only)",
            )
        state = rest[0]
        value: FloatArray | str | float
        if len(rest) == 3:
            single = self.body(st, i, (), "a single R entry")
            assert not isinstance(single, str)
            next_state, obs = rest[1], rest[2]
            level = 2 if isinstance(obs, int) else 1 if isinstance(next_state, int) else 0
            value = float(single)
        elif len(rest) == 2:
            value = self.body(st, i, (O,), "an R row (one number per observation)")
            next_state, obs, level = rest[1], _ALL, 2
        else:
            value = self.body(st, i, (S, O), "an R matrix (rows s', columns o)")
            next_state, obs, level = _ALL, _ALL, 2
        assert not isinstance(value, str)
        self.rewards.append(_Reward(action, state, next_state, obs, value, level))

    # -- result ---------------------------------------------------------------

    def stratum(self, name: str) -> Stratum:
        assert self.T is not None and self.Z is not None and self.b0 is not None
        assert self.discount is not None
        S, A = self.T.shape[1], self.T.shape[0]
        observations = Modality(name="obs", values=self.names["observations"], Z=self.Z)
        return Stratum(
            name=name,
            states=self.names["states"],
            actions=self.names["actions"],
            modalities={"obs": observations},
            T=self.T,
            R=np.zeros((S, A)),  # filled in once T and Z are validated
            b0=self.b0,
            discount=self.discount,
            first_step=FIRST_BY_POLICY,  # as SARSOP's pomdpsim: act on b0, then observe
        )


def _reward_work(rewards: Sequence[_Reward], A: int, S: int, O: int) -> int:
    """How many numbers ``_expected_reward`` writes and combines for these entries (before doing it)."""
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


def _expected_reward(rewards: Sequence[_Reward], T: FloatArray, Z: FloatArray) -> FloatArray:
    """``R[s, a]`` from the ``R:`` entries, applied in file order (later ones win)."""
    A, S, _ = T.shape
    O = Z.shape[2]
    R = np.zeros((S, A))
    per_action: list[list[_Reward]] = [[] for _ in range(A)]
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
        rows = max(1, _REWARD_BLOCK // int(np.prod(inner)))
        for lo in range(0, S, rows):
            hi = min(S, lo + rows)
            block = np.zeros((hi - lo, *inner))
            for e in entries:
                if isinstance(e.state, int):
                    if not lo <= e.state < hi:
                        continue
                    s: Index = e.state - lo
                else:
                    s = _ALL
                block[(s, e.next_state, e.obs)[: level + 1]] = e.value
            # Reduce over o with Z, then over s' with T.
            over_next = np.einsum("ijk,jk->ij", block, Z[a]) if level == 2 else block * Z[a].sum(axis=1)
            R[lo:hi, a] = np.einsum("ij,ij->i", over_next, T[a, lo:hi])
    return R
