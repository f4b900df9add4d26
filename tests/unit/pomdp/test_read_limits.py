"""Model and policy files that declare more than the caps: refused in one line, before anything is allocated.

Each case is refused having allocated at most ``PEAK_MB`` (measured with
tracemalloc, which sees numpy's arrays too): a reader that built what the
file declares would take gigabytes first.
"""

from __future__ import annotations

import tracemalloc
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from pepper_pomdp.errors import ModelError, PolicyError
from pepper_pomdp.pomdp.io.cassandra import parse_cassandra
from pepper_pomdp.pomdp.io.limits import MAX_TABLE_NUMBERS, Limits
from pepper_pomdp.pomdp.io.model_file import load_model, parse_model
from pepper_pomdp.pomdp.io.policy_file import load_policy
from pepper_pomdp.pomdp.io.pomdpx import parse_pomdpx

HUGE = 10**8
#: What reading a refused file may allocate at its peak: its names, not its tables (the
#: largest case, 500,000 observation names, takes about 65 MB; its tables would take 4 GB).
PEAK_MB = 100


@contextmanager
def allocating_at_most(megabytes: float = PEAK_MB) -> Iterator[None]:
    """The block allocates at most ``megabytes`` at its peak (memory, not time: a shared machine's
    load changes the one, never the other)."""
    tracemalloc.start()
    try:
        yield
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= megabytes * 1e6, f"{peak / 1e6:.0f} MB allocated at the peak, over {megabytes} MB"


def _pomdpx(
    state: str = "<ValueEnum>a b</ValueEnum>",
    obs: str = "<ValueEnum>x y</ValueEnum>",
    action: str = "<ValueEnum>go stay</ValueEnum>",
    tables: str = "",
) -> str:
    return f"""<pomdpx version="1.0"><Discount>0.9</Discount><Variable>
<StateVar vnamePrev="s0" vnameCurr="s1" fullyObs="false">{state}</StateVar>
<ObsVar vname="o">{obs}</ObsVar><ActionVar vname="act">{action}</ActionVar><RewardVar vname="r"/>
</Variable>{tables}</pomdpx>"""


CASSANDRA = [
    pytest.param(
        "discount: 0.9\nstates: 2\nactions: 100000000\nobservations: 2\n",
        "100000000 actions, over the cap",
        id="actions",
    ),
    pytest.param(
        "discount: 0.9\nstates: 2\nactions: 2\nobservations: 100000000\n",
        "100000000 observations, over the cap",
        id="observations",
    ),
    pytest.param(
        "discount: 0.9\nstates: 100000000\nactions: 2\nobservations: 2\n", "100000000 states, over the cap", id="states"
    ),
    pytest.param(
        "discount: 0.9\nstates: 5000\nactions: 900\nobservations: 2\n", "--max-table-size lifts it", id="tables"
    ),
    pytest.param(
        "discount: 0.9\nobservations: 500000\nactions: 500\nstates: 2\n",
        "--max-table-size lifts it",
        id="tables-declared-first",
    ),
]


@pytest.mark.parametrize(("text", "message"), CASSANDRA)
def test_a_pomdp_file_declaring_too_much_is_refused_at_once(text: str, message: str) -> None:
    with allocating_at_most(), pytest.raises(ModelError, match=message) as caught:
        parse_cassandra(text, "big.pomdp")
    assert "\n" not in str(caught.value) and str(caught.value).startswith("big.pomdp:")


POMDPX = [
    pytest.param(_pomdpx(state=f"<NumValues>{HUGE}</NumValues>"), "--max-states lifts it", id="states"),
    pytest.param(_pomdpx(obs=f"<NumValues>{HUGE}</NumValues>"), "--max-values lifts it", id="observations"),
    pytest.param(_pomdpx(action=f"<NumValues>{HUGE}</NumValues>"), "--max-values lifts it", id="actions"),
    pytest.param(
        _pomdpx(obs="<ValueEnum>" + "v " * 1_000_001 + "</ValueEnum>"), "--max-values lifts it", id="listed-values"
    ),
    # 13 x 50,000 x 200 = 1.3e8 numbers in the observation table, each variable within its cap.
    pytest.param(
        _pomdpx(
            state="<NumValues>50000</NumValues>", obs="<NumValues>200</NumValues>", action="<NumValues>13</NumValues>"
        ),
        "--max-table-size lifts it",
        id="flat-table",
    ),
]


@pytest.mark.parametrize(("text", "message"), POMDPX)
def test_a_pomdpx_file_declaring_too_much_is_refused_at_once(text: str, message: str) -> None:
    with allocating_at_most(), pytest.raises(ModelError, match=message) as caught:
        parse_pomdpx(text, "big.pomdpx")
    assert "\n" not in str(caught.value) and str(caught.value).startswith("big.pomdpx:")


def _transition(states: int, parents: str) -> str:
    return f"""<pomdpx><Discount>0.9</Discount><Variable>
<StateVar vnamePrev="s0" vnameCurr="s1"><NumValues>{states}</NumValues></StateVar>
<ObsVar vname="o"><NumValues>1</NumValues></ObsVar><ActionVar vname="a"><NumValues>1</NumValues></ActionVar>
</Variable><InitialStateBelief><CondProb><Var>s0</Var><Parent>null</Parent><Parameter type="TBL">
<Entry><Instance>-</Instance><ProbTable>uniform</ProbTable></Entry></Parameter></CondProb></InitialStateBelief>
<StateTransitionFunction><CondProb><Var>s1</Var><Parent>{parents}</Parent>
<Parameter type="TBL"><Entry><Instance>{"- " * (len(parents.split()) + 1)}</Instance>
<ProbTable>uniform</ProbTable></Entry></Parameter></CondProb></StateTransitionFunction></pomdpx>"""


def test_a_pomdpx_table_over_the_cap_is_refused_before_it_is_made() -> None:
    # 10,300 states, within the cap of 50,000: their transition table has 1.06e8 entries.
    with (
        allocating_at_most(),
        pytest.raises(ModelError, match=r"transition table of 's1' would hold 106090000 numbers .* over the cap"),
    ):
        parse_pomdpx(_transition(10_300, "s0"), "cond.pomdpx")
    # A table naming a variable twice would be larger than any flat table.
    with pytest.raises(ModelError, match=r"transition of s1: variable 's0' is named twice"):
        parse_pomdpx(_transition(1000, "s0 s0"), "cond.pomdpx")


def test_a_toml_model_whose_tables_would_be_too_large_is_refused() -> None:
    actions = ", ".join(f'"a{i}"' for i in range(2000))
    states = ", ".join(f'"s{i}"' for i in range(200))
    identity = (
        "[" + ", ".join("[" + ", ".join("1.0" if i == j else "0.0" for j in range(200)) + "]" for i in range(200)) + "]"
    )
    text = f"[strata.top]\nstates = [{states}]\nactions = [{actions}]\nT = {identity}\nR = {{}}\n"
    with pytest.raises(ModelError, match=r"table T would hold 80000000 numbers .*--max-table-size"):
        parse_model(text, "wide.toml")


def test_the_caps_can_be_lifted(tmp_path: Path) -> None:
    text = "discount: 0.9\nstates: 2\nactions: 20\nobservations: 2\nT: * identity\nO: * uniform\nR: * : * : * : * 1\n"
    with pytest.raises(ModelError, match="20 actions, over the cap of 10 values"):
        parse_cassandra(text, "x.pomdp", limits=Limits(values=10))
    assert parse_cassandra(text, "x.pomdp", limits=Limits(values=20)).top.n_actions == 20
    assert MAX_TABLE_NUMBERS == 1 << 26


def test_a_policy_declaring_too_many_vectors_is_refused(tmp_path: Path) -> None:
    model = load_model("paper")
    top = model.top
    policy = tmp_path / "p.xml"
    policy.write_text(
        f'<Policy stratum="{top.name}"><AlphaVector vectorLength="{top.n_states}" numObsValue="1" '
        f'numVectors="{HUGE}"><Vector action="0" obsValue="0">1</Vector></AlphaVector></Policy>'
    )
    with pytest.raises(PolicyError, match=r"alpha vectors .* over the cap of .*--max-table-size lifts it"):
        load_policy(policy, model)
    # Vectors beyond the cap, whatever the file declares.
    row = " ".join(["0"] * top.n_states)
    policy.write_text(
        f'<Policy stratum="{top.name}"><AlphaVector vectorLength="{top.n_states}" numObsValue="1">'
        + f'<Vector action="0" obsValue="0">{row}</Vector>' * 20
        + "</AlphaVector></Policy>"
    )
    with pytest.raises(PolicyError, match="more than 4 alpha vectors"):
        load_policy(policy, model, max_numbers=5 * top.n_states - 1)


def test_a_q_table_over_the_cap_is_refused(tmp_path: Path) -> None:
    model = load_model("paper")
    names = ", ".join(f'"s{i}"' for i in range(3000))
    policy = tmp_path / "q.json"
    policy.write_text(
        '{"format": "pepper-pomdp-policy/1", "model_hash": "x", "method": "m", "strata": '
        f'[{{"stratum": "top", "states": [{names}], "actions": [{names}], "Q": []}}]}}'
    )
    with pytest.raises(PolicyError, match="Q table would hold 9000000 numbers, over the cap of 1000000"):
        load_policy(policy, model, max_numbers=10**6)


def test_many_tables_each_within_the_cap_are_refused_together() -> None:
    funcs = (
        '<Func><Var>r</Var><Parent>a s0</Parent><Parameter type="TBL"><Entry><Instance>* *</Instance>'
        "<ValueTable>1</ValueTable></Entry></Parameter></Func>"
    ) * 100
    text = f"""<pomdpx><Discount>0.9</Discount><Variable>
<StateVar vnamePrev="s0" vnameCurr="s1"><NumValues>10</NumValues></StateVar>
<ObsVar vname="o"><NumValues>2</NumValues></ObsVar><ActionVar vname="a"><NumValues>10</NumValues></ActionVar>
<RewardVar vname="r"/></Variable>
<InitialStateBelief><CondProb><Var>s0</Var><Parent>null</Parent><Parameter type="TBL">
<Entry><Instance>-</Instance><ProbTable>uniform</ProbTable></Entry></Parameter></CondProb></InitialStateBelief>
<StateTransitionFunction><CondProb><Var>s1</Var><Parent>s0</Parent><Parameter type="TBL">
<Entry><Instance>- -</Instance><ProbTable>identity</ProbTable></Entry></Parameter></CondProb></StateTransitionFunction>
<ObsFunction><CondProb><Var>o</Var><Parent>s1</Parent><Parameter type="TBL">
<Entry><Instance>* -</Instance><ProbTable>uniform</ProbTable></Entry></Parameter></CondProb></ObsFunction>
<RewardFunction>{funcs}</RewardFunction></pomdpx>"""
    assert parse_pomdpx(text, "r.pomdpx").top.n_states == 10
    # Every table within a cap of 1,000: 10 + 100 + 20 numbers, then 100 per reward table, over 8 x 1,000
    # together at the 79th.
    with pytest.raises(ModelError, match=r"the tables up to reward of r, together, would hold 8030 numbers"):
        parse_pomdpx(text, "r.pomdpx", limits=Limits(table=1000))


def test_many_wildcard_entries_each_within_the_cap_are_refused_together() -> None:
    head = "discount: 0.9\nstates: 500\nactions: 2\nobservations: 2\nO: * uniform\n"
    # Each 'T: * identity' writes 2 x 500 x 500 numbers: 500,000, within a cap of 10^6; 8 x 10^6 together
    # are reached at the 16th.
    text = head + "T: * identity\n" * 1000 + "R: * : * : * : * 1\n"
    with (
        allocating_at_most(),
        pytest.raises(ModelError, match=r"big.pomdp:21: the entries up to this T entry, together, would hold"),
    ):
        parse_cassandra(text, "big.pomdp", limits=Limits(table=10**6))
    rewards = head + "T: * identity\n" + "R: * : * : * : 0 1\n" * 1000
    with pytest.raises(ModelError, match=r"the entries up to the rewards, together, would hold"):
        parse_cassandra(rewards, "big.pomdp", limits=Limits(table=10**6))
    assert parse_cassandra(head + "T: * identity\nR: * : * : * : 0 1\n", "ok.pomdp").top.n_states == 500
