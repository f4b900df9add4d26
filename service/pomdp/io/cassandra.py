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

The reading is in three parts: ``cassandra_syntax`` (tokens and statements),
``cassandra_parser`` (what they mean, within the read limits) and
``cassandra_rewards`` (the expected reward).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import PurePath

import numpy as np

from pepper_pomdp.errors import ModelError
from pepper_pomdp.files import read_file
from pepper_pomdp.pomdp.io.cassandra_parser import Parser
from pepper_pomdp.pomdp.io.cassandra_rewards import expected_reward, reward_work
from pepper_pomdp.pomdp.io.cassandra_syntax import tokenize
from pepper_pomdp.pomdp.io.limits import Limits
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.validate import FLAG_REMEDY, validate_stratum

__all__ = ["ROW_TOLERANCE", "load_cassandra", "parse_cassandra"]

# pomdp-solve accepts a probability row (and the start belief) whose sum is within 1e-5 of 1
# (EPSILON in its parser.y); benchmark files written with 6 decimals (4x4.95, TagAvoid) rely on it.
ROW_TOLERANCE = 1e-5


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
    if not text.strip() or not tokenize(text)[0]:
        raise ModelError(f"{source}: the POMDP file is empty (no declarations, only blanks or comments)")
    parser = Parser(text, source, max_states, limits or Limits())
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
    parser.work(reward_work(parser.rewards, A, S, O), parser.last_line, "the rewards")
    R = expected_reward(parser.rewards, stratum.T, stratum.modalities["obs"].Z)
    if parser.cost:
        R = -R
    if not np.isfinite(R).all():
        s, a = (int(i) for i in np.argwhere(~np.isfinite(R))[0])
        raise ModelError(
            f"{source}: the expected reward of action {stratum.actions[a]!r} in state "
            f"{stratum.states[s]!r} is {R[s, a]!r}; the rewards are too large"
        )
    return Model(strata=(replace(stratum, R=R),), source=source)
