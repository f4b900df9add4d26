"""What the statements of a Cassandra ``.pomdp`` file mean: the preamble, the start belief, the entries.

One pass over the statements fills dense T and Z tables and collects the
``R:`` entries, checking each declared count and table against the read
limits before anything is allocated. The format itself is described in
``cassandra``.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np

from pepper_pomdp.pomdp.io.cassandra_rewards import Reward
from pepper_pomdp.pomdp.io.cassandra_syntax import (
    ALL,
    INTEGER,
    NUMBER,
    RESERVED,
    SPECIALS,
    Index,
    Statement,
    Tokens,
)
from pepper_pomdp.pomdp.io.limits import TABLES_READ, Limits, over_table_cap, over_values_cap
from pepper_pomdp.pomdp.model import FIRST_BY_POLICY, MAX_STATES, FloatArray, Modality, Stratum

__all__ = ["Parser"]

_PREAMBLE = ("states", "actions", "observations", "start", "start include", "start exclude")


def _a(word: str) -> str:
    return ("an " if word[0] in "aeiou" else "a ") + word


def _names_hint(names: Sequence[str], kind: str) -> str:
    if len(names) <= 10:
        return f"{kind}s: {', '.join(names)}"
    return f"{len(names)} {kind}s: {', '.join(names[:5])}, ..., {names[-1]}"


class Parser(Tokens):
    """One pass over the statements of a file, filling dense arrays as it goes."""

    def __init__(self, text: str, source: str, max_states: int | None = None, limits: Limits | None = None) -> None:
        super().__init__(text, source)
        self.limits = limits or Limits()
        given = max_states if max_states is not None else self.limits.states
        self.max_states = MAX_STATES if given is None else given
        self.discount: float | None = None
        self.cost = False
        self.names: dict[str, tuple[str, ...]] = {}
        self.index: dict[str, dict[str, int]] = {}
        self.seen: dict[str, int] = {}  # keyword -> line of its first use
        self.b0: FloatArray | None = None
        self.T: FloatArray | None = None
        self.Z: FloatArray | None = None
        self.rewards: list[Reward] = []
        self.first_entry: int | None = None
        self.numbers_written = 0  # by the entries, wildcards counted in full

    # -- statements -----------------------------------------------------------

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

    def once(self, st: Statement) -> None:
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

    def allocate(self, st: Statement | None) -> None:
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
    def read_discount(self, st: Statement) -> None:
        self.no_colon(st)
        values = self.numbers(st.start, st.end, "the discount")
        if values.size != 1:
            raise self.fail(st.line, f"expected 1 number after 'discount:', found {values.size}")
        self.discount = float(values[0])

    def read_values(self, st: Statement) -> None:
        self.no_colon(st)
        body = self.tokens[st.start : st.end]
        if body not in (["reward"], ["cost"]):
            found = " ".join(body) or "nothing"
            raise self.fail(st.line, f"expected 'reward' or 'cost' after 'values:', found '{found}'")
        self.cost = body == ["cost"]

    def read_declaration(self, st: Statement) -> None:
        self.no_colon(st)
        kind = st.keyword[:-1]  # "states" -> "state"
        body = self.tokens[st.start : st.end]
        if not body:
            raise self.fail(st.line, f"expected a count or a list of names after '{st.keyword}:'")
        if len(body) == 1 and INTEGER.fullmatch(body[0]):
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
                if NUMBER.fullmatch(name) or name == "*" or name in RESERVED:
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

    def check_count(self, count: int, st: Statement) -> None:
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

    def read_start(self, st: Statement) -> None:
        self.no_colon(st)
        S = len(self.names["states"])
        body = self.tokens[st.start : st.end]
        if not body:
            raise self.fail(st.line, "expected a start belief after 'start:'")
        if body == ["uniform"]:
            self.b0 = np.full(S, 1.0 / S)
            return
        if len(body) == 1 and (body[0] in self.index["states"] or not NUMBER.fullmatch(body[0])):
            self.b0 = self.one_hot(st.start, "the start state")
            return
        values = self.numbers(st.start, st.end, "the start belief")
        if values.size == S:
            self.check_probabilities(values, st.start, "the start belief")
            self.b0 = values
        elif values.size == 1 and INTEGER.fullmatch(body[0]):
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

    def read_start_list(self, st: Statement) -> None:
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

    # -- names ----------------------------------------------------------------

    def ref(self, i: int, kinds: str, where: str) -> Index:
        """Token ``i`` as an index into ``kinds`` ("states", ...): a name, a number or ``*``."""
        if i >= len(self.tokens) or self.tokens[i] == ":":
            raise self.unexpected(i, f"{_a(kinds[:-1])} in {where}")
        token = self.tokens[i]
        found = self.index[kinds].get(token)
        if found is not None:
            return found
        if token == "*":
            return ALL
        names, kind = self.names[kinds], kinds[:-1]
        if INTEGER.fullmatch(token):
            if int(token) < len(names):
                return int(token)
            raise self.fail(
                self.lines[i],
                f"{kind} index {token} out of range in {where} "
                f"(there are {len(names)} {kinds}, numbered 0..{len(names) - 1})",
            )
        if NUMBER.fullmatch(token):
            raise self.fail(self.lines[i], f"expected {_a(kind)} name, index or '*' in {where}, found '{token}'")
        raise self.fail(self.lines[i], f"unknown {kind} '{token}' in {where} ({_names_hint(names, kind)})")

    # -- entries --------------------------------------------------------------

    def refs(self, st: Statement, kinds: Sequence[str]) -> tuple[list[Index], int]:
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
        self, st: Statement, start: int, shape: tuple[int, ...], what: str, specials: Collection[str] = ()
    ) -> FloatArray | str:
        """The values after an entry's head: ``shape`` numbers, or one of ``specials``."""
        tokens = self.tokens[start : st.end]
        if tokens and tokens[0] in SPECIALS:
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

    def read_transition(self, st: Statement) -> None:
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

    def read_observation(self, st: Statement) -> None:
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

    def read_reward(self, st: Statement) -> None:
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
            next_state, obs, level = rest[1], ALL, 2
        else:
            value = self.body(st, i, (S, O), "an R matrix (rows s', columns o)")
            next_state, obs, level = ALL, ALL, 2
        assert not isinstance(value, str)
        self.rewards.append(Reward(action, state, next_state, obs, value, level))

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
