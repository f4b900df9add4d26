"""The reader for Cassandra's .pomdp format: the benchmark files, every syntax form, and errors."""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.io import cassandra_rewards
from pepper_pomdp.pomdp.io.cassandra import load_cassandra, parse_cassandra
from pepper_pomdp.pomdp.model import Model, Stratum
from pepper_pomdp.pomdp.transitions import dense
from tests.support.paths import shared_pomdp_dir

# |S|, |A|, |O| and discount of every file, as in ../shared/data/pomdp/README.md (its table for
# the files at the top, its notes on py-pomdp/ for the others).
EXPECTED = {
    "tiger.95.POMDP": (2, 3, 2, 0.95),
    "tiger.aaai.POMDP": (2, 3, 2, 0.75),
    "4x3.95.POMDP": (11, 4, 6, 0.95),
    "cheese.95.POMDP": (11, 4, 7, 0.95),
    "shuttle.95.POMDP": (8, 3, 5, 0.95),
    "4x4.95.POMDP": (16, 4, 2, 0.95),
    "network.POMDP": (7, 4, 2, 0.95),
    "tiger-grid.POMDP": (36, 5, 17, 0.95),
    "hallway.POMDP": (60, 5, 21, 0.95),
    "hallway2.POMDP": (92, 5, 17, 0.95),
    "mit.POMDP": (204, 4, 28, 0.99),
    "Tiger.pomdp": (2, 3, 2, 0.95),
    "TagAvoid.pomdp": (870, 5, 30, 0.95),
    "py-pomdp/voicemail.pomdp": (2, 3, 2, 0.95),
    "py-pomdp/env_parser_test.pomdp": (3, 4, 3, 0.95),
    "py-pomdp/tiger.95.pypomdp.pomdp": (2, 3, 2, 0.95),
}


@cache
def standard(name: str) -> Model:
    return load_cassandra(shared_pomdp_dir() / name)


def parse(text: str, *, normalise: bool = False) -> Stratum:
    return parse_cassandra(text, "test.pomdp", normalise=normalise).top


def error(text: str) -> str:
    with pytest.raises(ModelError) as info:
        parse(text)
    return str(info.value)


# -- the benchmark files -------------------------------------------------------


@pytest.mark.parametrize(("name", "expected"), EXPECTED.items(), ids=list(EXPECTED))
def test_standard_file_loads_and_validates(name: str, expected: tuple[int, int, int, float]) -> None:
    model = standard(name)
    s = model.top
    S, A, O, discount = expected
    assert (s.n_states, s.n_actions, len(s.modalities["obs"].values)) == (S, A, O)
    assert s.discount == discount
    assert s.name == Path(name).name.rsplit(".", 1)[0]
    assert model.source == str(shared_pomdp_dir() / name)
    assert dense(s.T).shape == (A, S, S) and s.R.shape == (S, A) and s.modalities["obs"].Z.shape == (A, S, O)
    np.testing.assert_allclose(dense(s.T).sum(axis=2), 1.0, atol=1e-5)
    np.testing.assert_allclose(s.modalities["obs"].Z.sum(axis=2), 1.0, atol=1e-5)
    assert s.b0.sum() == pytest.approx(1.0, abs=1e-5)
    assert np.isfinite(s.R).all()


def test_every_standard_file_is_in_the_table() -> None:
    root = shared_pomdp_dir()
    found = {
        p.relative_to(root).as_posix()
        for p in [*root.iterdir(), *(root / "py-pomdp").iterdir()]
        if p.suffix in (".pomdp", ".POMDP")
    }
    assert found == set(EXPECTED)


def test_table_agrees_with_the_readme() -> None:
    readme = (shared_pomdp_dir() / "README.md").read_text()
    rows = re.findall(r"^\| `([^`/]+\.(?:pomdp|POMDP))` \| (\d+) \| (\d+) \| (\d+) \| \**([\d.]+)\**", readme, re.M)
    assert len(rows) == 13
    for name, S, A, O, discount in rows:
        assert EXPECTED[name] == (int(S), int(A), int(O), float(discount)), name


def test_tiger_numbers() -> None:
    s = standard("tiger.95.POMDP").top
    assert s.states == ("tiger-left", "tiger-right")
    assert s.actions == ("listen", "open-left", "open-right")
    assert s.modalities["obs"].values == ("tiger-left", "tiger-right")
    listen, open_left = s.action_index("listen"), s.action_index("open-left")
    np.testing.assert_array_equal(dense(s.T)[listen], np.eye(2))
    np.testing.assert_array_equal(dense(s.T)[open_left], np.full((2, 2), 0.5))
    np.testing.assert_allclose(s.modalities["obs"].Z[listen], [[0.85, 0.15], [0.15, 0.85]])
    np.testing.assert_array_equal(s.modalities["obs"].Z[open_left], np.full((2, 2), 0.5))
    np.testing.assert_allclose(s.R, [[-1, -100, 10], [-1, 10, -100]])
    assert s.R[s.state_index("tiger-left"), open_left] == -100
    np.testing.assert_array_equal(s.b0, [0.5, 0.5])


def test_sarsop_tiger_has_the_same_numbers_with_uniform_start() -> None:
    a, b = standard("tiger.95.POMDP").top, standard("Tiger.pomdp").top
    assert b.modalities["obs"].values == ("obs-left", "obs-right")
    for x, y in ((dense(a.T), dense(b.T)), (a.R, b.R), (a.b0, b.b0), (a.modalities["obs"].Z, b.modalities["obs"].Z)):
        np.testing.assert_array_equal(x, y)
    assert standard("tiger.aaai.POMDP").top.discount == 0.75


def test_voicemail() -> None:
    s = standard("py-pomdp/voicemail.pomdp").top
    # The file has no start: line, so the start belief is uniform; the (0.65, 0.35) of the
    # paper is the row the do* actions reset to.
    np.testing.assert_array_equal(s.b0, [0.5, 0.5])
    np.testing.assert_allclose(dense(s.T)[s.action_index("doSave")], [[0.65, 0.35], [0.65, 0.35]])
    np.testing.assert_allclose(s.modalities["obs"].Z[s.action_index("ask")], [[0.8, 0.2], [0.3, 0.7]])
    np.testing.assert_allclose(s.R, [[-1, 5, -20], [-1, -10, 5]])


def test_network_wildcard_rows_and_default_start() -> None:
    s = standard("network.POMDP").top
    reboot = s.action_index("reboot")
    expected = np.zeros((7, 7))
    expected[:, 0] = 1.0
    np.testing.assert_array_equal(dense(s.T)[reboot], expected)  # "T: reboot : * : s000 1.0"
    np.testing.assert_allclose(s.R[:, reboot], -40.0)
    assert s.R[s.state_index("s060"), s.action_index("steady")] == pytest.approx(40.000004)
    np.testing.assert_allclose(s.b0, np.full(7, 1 / 7))  # its start: is commented out


def test_rewards_on_the_next_state_are_expectations() -> None:
    shuttle = standard("shuttle.95.POMDP").top
    backup = shuttle.action_index("Backup")
    # "R: Backup : 3 : 0 : * 10" and T(Backup, 3, 0) = 0.7
    assert shuttle.R[3, backup] == pytest.approx(7.0)
    assert shuttle.R[1, shuttle.action_index("GoForward")] == pytest.approx(-3.0)
    assert shuttle.states == tuple(str(i) for i in range(8))
    cheese = standard("cheese.95.POMDP").top  # "R: * : * : 10 : * 1.0"
    np.testing.assert_allclose(cheese.R, dense(cheese.T)[:, :, 10].T)
    hallway = standard("hallway.POMDP").top  # rewards for entering states 56..59
    np.testing.assert_allclose(hallway.R, dense(hallway.T)[:, :, 56:60].sum(axis=2).T)


def test_big_files() -> None:
    tag = standard("TagAvoid.pomdp").top
    assert tag.modalities["obs"].values[-1] == "yes"
    catch = tag.action_index("Catch")
    assert tag.R[tag.state_index("s0"), catch] == 10.0
    assert tag.R[tag.state_index("s29"), catch] == 0.0
    assert tag.R[tag.state_index("s1"), catch] == -10.0
    np.testing.assert_array_equal(tag.R[:, tag.action_index("North")], -1.0)
    mit = standard("mit.POMDP").top
    assert mit.states[:3] == ("0", "1", "2")
    assert dense(mit.T)[0, 1, 5] == 0.88


def test_rows_within_pomdp_solve_tolerance_are_accepted_as_they_are() -> None:
    s = standard("4x4.95.POMDP").top  # rows written with 6 decimals sum to 1 within 5e-6
    assert dense(s.T)[0, 15, 0] == 0.066667
    assert abs(s.b0.sum() - 1) > 1e-6


def test_normalise_leaves_rows_within_the_tolerance_alone() -> None:
    plain = standard("4x4.95.POMDP").top
    s = load_cassandra(shared_pomdp_dir() / "4x4.95.POMDP", normalise=True).top
    np.testing.assert_array_equal(dense(s.T), dense(plain.T))
    np.testing.assert_array_equal(s.b0, plain.b0)


def test_normalise_rescales_rows_that_are_off() -> None:
    text = "discount: 0.9\nstates: 2\nactions: 1\nobservations: 1\nstart: 2 6\nT: 0\n1 1\n0 3\nO: 0\n0.5\n0.5\nR: 0 : * : 1 : * 8\n"
    assert "table T, row ['0', '0']: sums to 2" in error(text)
    s = parse(text, normalise=True)
    np.testing.assert_array_equal(dense(s.T)[0], [[0.5, 0.5], [0, 1]])
    np.testing.assert_array_equal(s.b0, [0.25, 0.75])
    np.testing.assert_array_equal(s.modalities["obs"].Z[0], [[1], [1]])
    np.testing.assert_array_equal(s.R[:, 0], [4, 8])  # the expectation uses the rescaled rows


# -- the syntax ---------------------------------------------------------------

PREAMBLE = "discount: 0.9\nvalues: reward\nstates: 3\nactions: 2\nobservations: 2\n"
FILLER = "T: * uniform\nO: * uniform\n"


def test_counts_name_by_index() -> None:
    s = parse(PREAMBLE + FILLER + "R: 1 : 2 : * : * 4\n")
    assert s.states == ("0", "1", "2") and s.actions == ("0", "1")
    assert s.modalities["obs"].values == ("0", "1")
    assert s.R[2, 1] == 4 and s.R.sum() == 4
    np.testing.assert_allclose(s.b0, np.full(3, 1 / 3))
    assert s.name == "test"


def test_wildcards_later_entries_override() -> None:
    s = parse(PREAMBLE + "T: * : * : * 0\nT: * : * : 0 1\nT: 1 : 2 : 0 0.0\nT: 1 : 2 : 2 1.0\nO: * uniform\n")
    expected = np.zeros((2, 3, 3))
    expected[:, :, 0] = 1
    expected[1, 2] = [0, 0, 1]
    np.testing.assert_array_equal(dense(s.T), expected)
    # The other order: the wildcard comes last and wins.
    s = parse(PREAMBLE + "T: 1 : 2 : 2 1.0\nT: * : * : 0 1\nT: * : * : 1 0\nT: * : * : 2 0\nO: * uniform\n")
    assert dense(s.T)[1, 2].tolist() == [1, 0, 0]


def test_wildcard_rows_and_matrices() -> None:
    s = parse(PREAMBLE + "T: * : *\n0.5 0.25 0.25\nT: 0 : 1 reset\nO: *\n1 0\n0 1\n0.5 0.5\nO: 1 : * uniform\n")
    np.testing.assert_array_equal(dense(s.T)[1], np.tile([0.5, 0.25, 0.25], (3, 1)))
    np.testing.assert_allclose(dense(s.T)[0, 1], s.b0)  # reset: the start belief (uniform here)
    np.testing.assert_array_equal(s.modalities["obs"].Z[0], [[1, 0], [0, 1], [0.5, 0.5]])
    np.testing.assert_array_equal(s.modalities["obs"].Z[1], np.full((3, 2), 0.5))


def test_identity_uniform_and_reset_to_a_given_start() -> None:
    s = parse(
        PREAMBLE
        + "start: 0.2 0.3 0.5\nT: 0 identity\nT: 1 uniform\nT: 1 : 2 reset\nO: 0 uniform\nO: 1 : 0 uniform\nO: 1 : 1 1 0\nO: 1 : 2 0 1\n"
    )
    np.testing.assert_array_equal(dense(s.T)[0], np.eye(3))
    np.testing.assert_allclose(dense(s.T)[1, :2], np.full((2, 3), 1 / 3))
    np.testing.assert_array_equal(dense(s.T)[1, 2], [0.2, 0.3, 0.5])
    np.testing.assert_array_equal(s.modalities["obs"].Z[1], [[0.5, 0.5], [1, 0], [0, 1]])


NAMED = "discount: 0.95\nstates: a b c d\nactions: go\nobservations: x y\n"


@pytest.mark.parametrize(
    ("start", "b0"),
    [
        ("", [0.25] * 4),
        ("start: uniform", [0.25] * 4),
        ("start: 0.1 0.2 0.3 0.4", [0.1, 0.2, 0.3, 0.4]),
        ("start: c", [0, 0, 1, 0]),
        ("start: 3", [0, 0, 0, 1]),
        ("start include: a c", [0.5, 0, 0.5, 0]),
        ("start include: 1", [0, 1, 0, 0]),
        ("start exclude: b", [1 / 3, 0, 1 / 3, 1 / 3]),
        ("start exclude: a 3 b", [0, 0, 1, 0]),
        ("start:\n0.1 0.2\n# a comment\n0.3 0.4", [0.1, 0.2, 0.3, 0.4]),
    ],
    ids=[
        "default",
        "uniform",
        "vector",
        "name",
        "index",
        "include",
        "include-index",
        "exclude",
        "exclude-mixed",
        "spread",
    ],
)
def test_start_forms(start: str, b0: list[float]) -> None:
    s = parse(NAMED + start + "\nT: go identity\nO: go uniform\n")
    np.testing.assert_allclose(s.b0, b0)


def test_cost_negates_rewards() -> None:
    text = "discount: 0.9\nvalues: cost\nstates: a b\nactions: x\nobservations: o\nT: x identity\nO: x uniform\nR: x : a : * : * 3\nR: x : b : b : * 2\n"
    np.testing.assert_array_equal(parse(text).R, [[-3], [-2]])


REWARD_MODEL = """discount: 0.9
states: 2
actions: a b
observations: o0 o1
T: * : 0
0.25 0.75
T: * : 1
1 0
O: * : 0
0.5 0.5
O: * : 1
0.2 0.8
R: * : * : * : * 1
R: a : 0 : 1 : * 4
R: a : 0 : 1 : o1 10
R: a : 1 : 0
2 3
R: b : 0
1 2
3 4
"""


def test_rewards_depending_on_next_state_and_observation() -> None:
    s = parse(REWARD_MODEL)
    # a in 0: T(0)=0.25 -> r=1; T(1)=0.75 -> Z(1) = 0.2 on o0 (r=4), 0.8 on o1 (r=10)
    assert s.R[0, 0] == pytest.approx(0.25 * 1 + 0.75 * (0.2 * 4 + 0.8 * 10))
    # a in 1: to 0 surely, Z(0) = 0.5/0.5 over the row (2, 3)
    assert s.R[1, 0] == pytest.approx(0.5 * 2 + 0.5 * 3)
    # b in 0: the matrix rows are s' = 0, 1 and columns o
    assert s.R[0, 1] == pytest.approx(0.25 * (0.5 * 1 + 0.5 * 2) + 0.75 * (0.2 * 3 + 0.8 * 4))
    assert s.R[1, 1] == 1.0
    with mock.patch.object(cassandra_rewards, "REWARD_BLOCK", 1):  # one state per block
        np.testing.assert_allclose(parse(REWARD_MODEL).R, s.R)


def test_entries_spread_over_lines_and_colons_without_spaces() -> None:
    text = """discount:0.5 values:reward states:l r actions:
    stay observations : hear-l hear-r
    T:stay:l:l 1.0
    T : stay
    : r
    # comment between the head and the numbers
    0 1
    O:stay:*:hear-l 0.7 O:stay:*:hear-r 0.3
    R:
    stay
    :
    *
    :*:*
    -2.5
    """
    s = parse(text)
    assert s.discount == 0.5 and s.states == ("l", "r")
    np.testing.assert_array_equal(dense(s.T)[0], np.eye(2))
    np.testing.assert_allclose(s.modalities["obs"].Z[0], [[0.7, 0.3], [0.7, 0.3]])
    np.testing.assert_array_equal(s.R, [[-2.5], [-2.5]])


def test_windows_line_ends_and_signs() -> None:
    text = (NAMED + "T: go identity\nO: go uniform\nR: go : a : * : * +1.5e1\nR: go : b : * : * -.5\n").replace(
        "\n", "\r\n"
    )
    np.testing.assert_array_equal(parse(text).R[:, 0], [15, -0.5, 0, 0])


def _write(T: np.ndarray, Z: np.ndarray, rewards: list[tuple[str, str, str, str, list[float]]]) -> str:
    A, S, O = Z.shape
    lines = ["discount: 0.9", f"states: {S}", f"actions: {A}", f"observations: {O}"]
    for a in range(A):
        lines += [f"T: {a}", *(" ".join(map(repr, row)) for row in T[a].tolist())]
        lines += [f"O: {a}", *(" ".join(map(repr, row)) for row in Z[a].tolist())]
    for head in rewards:
        *refs, values = head
        fields = list(refs)
        while fields and fields[-1] == "":
            fields.pop()
        lines.append(f"R: {' : '.join(fields)} " + " ".join(map(repr, values)))
    return "\n".join(lines) + "\n"


def _reference_reward(
    T: np.ndarray, Z: np.ndarray, rewards: list[tuple[str, str, str, str, list[float]]]
) -> np.ndarray:
    """pomdp-solve's semantics, by brute force: scan the entries for every (a, s, s', o)."""
    A, S, O = Z.shape

    def matches(ref: str, i: int) -> bool:
        return ref in ("*", "") or int(ref) == i

    R = np.zeros((S, A))
    for a in range(A):
        for s in range(S):
            for s2 in range(S):
                for o in range(O):
                    r = 0.0
                    for ra, rs, rs2, ro, values in rewards:
                        if matches(ra, a) and matches(rs, s) and matches(rs2, s2) and matches(ro, o):
                            if ro != "":
                                r = values[0]
                            elif rs2 != "":
                                r = values[o]
                            else:
                                r = values[s2 * O + o]
                    R[s, a] += T[a, s, s2] * Z[a, s2, o] * r
    return R


@st.composite
def reward_models(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, list[tuple[str, str, str, str, list[float]]]]:
    S, A, O = draw(st.integers(1, 4)), draw(st.integers(1, 3)), draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    T = rng.random((A, S, S)) + 0.01
    Z = rng.random((A, S, O)) + 0.01
    T /= T.sum(axis=2, keepdims=True)
    Z /= Z.sum(axis=2, keepdims=True)

    def ref(n: int) -> st.SearchStrategy[str]:
        return st.one_of(st.just("*"), st.integers(0, n - 1).map(str))

    value = st.integers(-20, 20).map(float)
    entry = st.one_of(
        st.tuples(ref(A), ref(S), ref(S), ref(O), st.lists(value, min_size=1, max_size=1)),
        st.tuples(ref(A), ref(S), ref(S), st.just(""), st.lists(value, min_size=O, max_size=O)),
        st.tuples(ref(A), ref(S), st.just(""), st.just(""), st.lists(value, min_size=S * O, max_size=S * O)),
    )
    return T, Z, draw(st.lists(entry, max_size=8))


@settings(max_examples=60, deadline=None)
@given(reward_models(), st.sampled_from([1, 5, 1 << 22]))
def test_expected_reward_matches_brute_force(model: tuple, block: int) -> None:
    T, Z, rewards = model
    with mock.patch.object(cassandra_rewards, "REWARD_BLOCK", block):
        s = parse(_write(T, Z, rewards))
    np.testing.assert_allclose(dense(s.T), T, rtol=0, atol=0)
    np.testing.assert_allclose(s.modalities["obs"].Z, Z, rtol=0, atol=0)
    np.testing.assert_allclose(s.R, _reference_reward(T, Z, rewards), atol=1e-9)


# -- errors -------------------------------------------------------------------

TIGER = """discount: 0.95
values: reward
states: tiger-left tiger-right
actions: listen open-left open-right
observations: tiger-left tiger-right
T: listen identity
T: open-left uniform
T: open-right uniform
O: listen
0.85 0.15
0.15 0.85
O: open-left uniform
O: open-right uniform
R: listen : * : * : * -1
"""


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (
            "T: listen : tiger-middle : tiger-left 1.0",
            "test.pomdp:15: unknown state 'tiger-middle' in T entry (states: tiger-left, tiger-right)",
        ),
        ("O: listen : tiger-left : roar 1.0", "test.pomdp:15: unknown observation 'roar' in O entry"),
        (
            "R: jump : * : * : * 1",
            "test.pomdp:15: unknown action 'jump' in R entry (actions: listen, open-left, open-right)",
        ),
        (
            "T: listen : 2 : 0 1.0",
            "test.pomdp:15: state index 2 out of range in T entry (there are 2 states, numbered 0..1)",
        ),
        ("T: 3 uniform", "test.pomdp:15: action index 3 out of range"),
        ("T: listen : tiger-left\n1 0 0", "test.pomdp:15: expected 2 numbers for a T row, found 3"),
        ("O: listen\n1 0\n0", "test.pomdp:15: expected 4 numbers for an O matrix (2 x 2), found 3"),
        ("T: listen : 0 : 0 1 1", "test.pomdp:15: expected 1 number for a single T entry, found 2"),
        (
            "R: listen : 0 : 0\n1",
            "test.pomdp:15: expected 2 numbers for an R row (one number per observation), found 1",
        ),
        ("T: listen : 0 : 0\n\n-0.5", "test.pomdp:17: negative probability -0.5 in a T entry"),
        ("O: listen : 0\n0.5 abc", "test.pomdp:16: expected a number in an O row, found 'abc'"),
        ("T: listen : 0 : 0 1\nE: 1 2", "test.pomdp:16: unknown keyword 'E:'"),
        (
            "T: listen : 0 : 0 : 1 1",
            "test.pomdp:15: too many ':' fields in T entry (at most 3: action : state : state)",
        ),
        ("T: listen : 0 : 0 1 : 1", "test.pomdp:15: expected a number in a single T entry, found ':'"),
        ("T: listen : 0 : : 1", "test.pomdp:15: expected a state in T entry, found ':'"),
        ("T: listen : 0 : -1 1", "test.pomdp:15: expected a state name, index or '*' in T entry, found '-1'"),
        ("O: listen identity", "test.pomdp:15: 'identity' is not allowed in an O matrix (here only uniform"),
        ("T: listen : 0 identity", "test.pomdp:15: 'identity' is not allowed in a T row (here only uniform or reset"),
        ("R: listen\n1 2 3 4", "test.pomdp:15: an R entry needs at least 'R: a : s'"),
        ("R: listen : 0 : 0 : 0", "test.pomdp:15: expected 1 number for a single R entry, found 0"),
        ("T:", "test.pomdp:15: expected an action after 'T:', found the end of the file"),
        ("states: 4", "test.pomdp:15: 'states:' given twice (first at line 3)"),
        ("start: uniform", "test.pomdp:15: 'start:' after the first T/O/R entry (line 6)"),
    ],
    ids=lambda v: v if len(v) < 30 else None,
)
def test_bad_entries(extra: str, message: str) -> None:
    assert message in error(TIGER + extra + "\n")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "discount: 0.9\nactions: 2\nobservations: 2\nT: * uniform\n",
            "test.pomdp:4: missing 'states:' declaration before this T entry",
        ),
        ("discount: 0.9\nactions: 2\nobservations: 2\n", "test.pomdp:3: missing 'states:' declaration"),
        (
            "states: 2\nactions: 2\nobservations: 2\nT: * identity\nO: * uniform\n",
            "test.pomdp:5: missing 'discount:' declaration",
        ),
        ("discount: 0.9\ndiscunt: 0.8\n", "test.pomdp:2: unknown keyword 'discunt:'"),
        ("discunt: 0.8\n", "test.pomdp:1: unknown keyword 'discunt:'"),
        ("discount: 0.9\nstates: 2\nactions: 2 3", "test.pomdp:3: expected an action name, found '2'"),
        ("discount: 0.9\nstates: a b a", "test.pomdp:2: state 'a' is declared twice"),
        ("discount: 0.9\nstates: a\nactions: L R", "test.pomdp:3: expected an action name, found 'R' (a single number"),
        ("discount: 0.9\nstates: a b\nstart: *", "test.pomdp:3: 'start: *' is not a start belief"),
        ("discount: 0.9\nstates: 0", "test.pomdp:2: 'states:' needs at least 1 state, found 0"),
        ("discount: 0.9 0.8\n", "test.pomdp:1: expected 1 number after 'discount:', found 2"),
        ("discount: high\n", "test.pomdp:1: expected a number in the discount, found 'high'"),
        (
            "discount: 0.9\nvalues: points\n",
            "test.pomdp:2: expected 'reward' or 'cost' after 'values:', found 'points'",
        ),
        ("discount: 0.9\nstart: uniform\nstates: 2\n", "test.pomdp:2: 'start:' before the 'states:' declaration"),
        (
            "discount: 0.9\nstates: 2\nstart: 0.5 0.25 0.25\n",
            "test.pomdp:3: expected 2 numbers for the start belief, found 3",
        ),
        ("discount: 0.9\nstates: a b\nstart: c\n", "test.pomdp:3: unknown state 'c' in the start state (states: a, b)"),
        (
            "discount: 0.9\nstates: a b\nstart exclude: a b\n",
            "test.pomdp:3: 'start exclude:' leaves no state to start in",
        ),
        (
            "discount: 0.9\nstates: a b\nstart: 1.5 -0.5\n",
            "test.pomdp:3: negative probability -0.5 in the start belief",
        ),
        (
            "discount: 0.9\nstates: a b\nstart: 0.5 0.5\nstart: uniform\n",
            "test.pomdp:4: 'start:' given twice (first at line 3)",
        ),
        ("0.9\n", "test.pomdp:1: expected a keyword such as 'discount:' or 'states:', found '0.9'"),
        ("discount: 1e999\n", "test.pomdp:1: number 1e999 in the discount is too large"),
    ],
    ids=lambda v: v if len(v) < 30 else None,
)
def test_bad_preamble(text: str, message: str) -> None:
    assert message in error(text)


def test_row_that_does_not_sum_to_one_names_the_row() -> None:
    text = TIGER.replace("0.15 0.85", "0.15 0.75")
    message = error(text)
    assert "test.pomdp: stratum 'test', table Z.obs, row ['listen', 'tiger-right']: sums to 0.9" in message
    assert message.endswith("or pass --normalise to have them rescaled")  # the remedy for this kind of file
    s = parse(text, normalise=True)
    np.testing.assert_allclose(s.modalities["obs"].Z[0, 1], [0.15 / 0.9, 0.75 / 0.9])
    bad_t = TIGER + "T: open-left : tiger-left\n0.5 0.4\n"
    assert "table T, row ['open-left', 'tiger-left']: sums to 0.9" in error(bad_t)


def test_discount_outside_the_unit_interval() -> None:
    assert "discount 1.5 is outside [0, 1]" in error(TIGER.replace("0.95", "1.5"))


def test_missing_table_entries_are_zero_rows() -> None:
    assert "table Z.obs, row ['open-right', 'tiger-left']: all zeros" in error(
        TIGER.replace("O: open-right uniform\n", "")
    )


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match=r"nope\.pomdp: cannot read the POMDP file"):
        load_cassandra(tmp_path / "nope.pomdp")
    binary = tmp_path / "bin.pomdp"
    binary.write_bytes(b"\xff\xfe\x00discount")
    with pytest.raises(ModelError, match="not a text file"):
        load_cassandra(binary)


def test_load_from_a_path(tmp_path: Path) -> None:
    path = tmp_path / "tiger.small.pomdp"
    path.write_text(TIGER)
    model = load_cassandra(path)
    assert model.source == str(path) and model.top.name == "tiger.small"
    assert model.top.R[0, 0] == -1


VOCABULARY = [
    ":",
    "*",
    "T",
    "O",
    "R",
    "start",
    "include",
    "exclude",
    "uniform",
    "identity",
    "reset",
    "x",
    "listen",
    "tiger-left",
    "0",
    "1",
    "2",
    "7",
    "0.5",
    "-1",
    "1e999",
    "states",
    "\n",
]


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_mangled_files_raise_only_model_errors(data: st.DataObject) -> None:
    tokens = TIGER.replace(":", " : ").split()
    for _ in range(data.draw(st.integers(1, 4))):
        where = data.draw(st.integers(0, len(tokens)))
        action = data.draw(st.sampled_from(["insert", "delete", "replace"]))
        if action == "insert" or not tokens[where:]:
            tokens.insert(where, data.draw(st.sampled_from(VOCABULARY)))
        elif action == "delete":
            del tokens[where]
        else:
            tokens[where] = data.draw(st.sampled_from(VOCABULARY))
    try:
        parse(" ".join(tokens))
    except ModelError as exc:
        assert re.match(r"test\.pomdp(:\d+)?: ", str(exc)), str(exc)
