"""The tokens of a Cassandra ``.pomdp`` file: words, statements, numbers, and errors that name a line.

A file is split into tokens (``:`` always one), and the tokens into
statements: a keyword and its body, up to the next keyword. What the
statements mean is ``cassandra_parser``'s business.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.model import FloatArray

__all__ = ["ALL", "INTEGER", "KEYWORDS", "NUMBER", "RESERVED", "SPECIALS", "Index", "Statement", "Tokens", "tokenize"]

KEYWORDS = ("discount", "values", "states", "actions", "observations", "start", "T", "O", "R")
SPECIALS = frozenset({"uniform", "identity", "reset"})
# pomdp-solve's scanner reserves these words, so they cannot be names.
RESERVED = frozenset({*KEYWORDS, *SPECIALS, "reward", "cost", "include", "exclude"})
NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
INTEGER = re.compile(r"\d+")
ALL = slice(None)  # what a "*" refers to: every one

#: A reference to states, actions or observations: one of them, or all (ALL).
Index = int | slice


@dataclass(frozen=True)
class Statement:
    """A keyword and its body: the tokens up to the next keyword."""

    keyword: str
    line: int
    start: int
    end: int


def tokenize(text: str) -> tuple[list[str], list[int]]:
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


class Tokens:
    """A file's tokens, with the line of each, and the errors that point at one of them."""

    def __init__(self, text: str, source: str) -> None:
        self.source = source
        self.tokens, self.lines = tokenize(text)
        self.last_line = self.lines[-1] if self.lines else 1

    def fail(self, line: int, message: str) -> ModelError:
        return ModelError(f"{self.source}:{line}: {message}")

    def unexpected(self, i: int, expected: str) -> ModelError:
        """The error for token ``i`` where ``expected`` should be (or for the end of the body)."""
        if i >= len(self.tokens):
            return self.fail(self.last_line, f"expected {expected}, found the end of the file")
        token = self.tokens[i]
        if token != ":" and i + 1 < len(self.tokens) and self.tokens[i + 1] == ":":
            if token in KEYWORDS or token in ("include", "exclude"):
                return self.fail(self.lines[i], f"expected {expected}, found the next keyword '{token}:'")
            return self.fail(
                self.lines[i],
                f"unknown keyword '{token}:' (known: {', '.join(k + ':' for k in KEYWORDS)}, "
                "start include:, start exclude:)",
            )
        return self.fail(self.lines[i], f"expected {expected}, found '{token}'")

    def statements(self) -> list[Statement]:
        """The file as statements, in order; an error if it does not start with a keyword."""
        tokens, n = self.tokens, len(self.tokens)
        heads: list[tuple[int, str, int]] = []  # (keyword index, keyword, body start)
        for i in (j for j in range(1, n) if tokens[j] == ":"):
            word = tokens[i - 1]
            if word in KEYWORDS:
                heads.append((i - 1, word, i + 1))
            elif word in ("include", "exclude") and i >= 2 and tokens[i - 2] == "start":
                heads.append((i - 2, f"start {word}", i + 1))
        if (heads[0][0] if heads else n) > 0 and n > 0:
            raise self.unexpected(0, "a keyword such as 'discount:' or 'states:'")
        ends = [k for k, _, _ in heads[1:]] + [n]
        return [Statement(word, self.lines[k], start, end) for (k, word, start), end in zip(heads, ends, strict=True)]

    def no_colon(self, st: Statement) -> None:
        """Refuse a ``:`` in the body of a preamble line (only entries have fields)."""
        for i in range(st.start, st.end):
            if self.tokens[i] == ":":
                raise self.unexpected(i - 1, f"the end of the '{st.keyword}:' line")

    def numbers(self, start: int, end: int, what: str) -> FloatArray:
        """Tokens ``start:end`` as finite numbers; ``what`` names them in an error."""
        tokens = self.tokens[start:end]
        for k, token in enumerate(tokens):
            if not NUMBER.fullmatch(token):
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
