"""Hostile files given to the commands: one line on stderr, a non-zero exit, bounded time and memory.

Every file is made here. Bounds, generous for a loaded machine: under 20 s
of wall time and under 400 MiB of peak RSS for the command (an idle
``pepper-pomdp`` with numpy is about 60 MiB); read as declared, these files
took minutes and gigabytes.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zstandard

from tests.support.processes import ENV

MAX_SECONDS = 20.0
MAX_RSS_MIB = 400

#: Runs the command as its only child and prints that child's peak RSS (KiB) as its last stderr line.
_MEASURE = """
import resource, subprocess, sys
done = subprocess.run(sys.argv[1:])
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr)
sys.exit(done.returncode)
"""


def refused(*args: str, timeout: float = 60) -> tuple[str, int, float, float]:
    """(stderr, exit status, seconds, peak RSS in MiB) of ``pepper-pomdp ARGS``."""
    start = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-c", _MEASURE, sys.executable, "-m", "pepper_pomdp", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=ENV,
    )
    seconds = time.monotonic() - start
    *lines, rss = done.stderr.strip().splitlines()
    return "\n".join(lines), done.returncode, seconds, int(rss) / 1024


def assert_refused(stderr: str, status: int, seconds: float, rss: float, *expected: str) -> None:
    assert status != 0, stderr
    assert len(stderr.splitlines()) == 1, stderr
    assert "Traceback" not in stderr
    for text in expected:
        assert text in stderr, stderr
    assert seconds < MAX_SECONDS, f"{seconds:.1f} s"
    assert rss < MAX_RSS_MIB, f"{rss:.0f} MiB"


# --- model files --------------------------------------------------------------------------------

HUGE = 10**8


def _pomdpx(state: str, obs: str, action: str) -> str:
    return f"""<?xml version="1.0"?>
<pomdpx version="1.0"><Discount>0.95</Discount><Variable>
<StateVar vnamePrev="s0" vnameCurr="s1" fullyObs="false">{state}</StateVar>
<ObsVar vname="o">{obs}</ObsVar><ActionVar vname="a">{action}</ActionVar><RewardVar vname="r"/>
</Variable></pomdpx>"""


TWO = "<ValueEnum>x y</ValueEnum>"
MODELS = [
    pytest.param(
        "states.pomdpx", _pomdpx(f"<NumValues>{HUGE}</NumValues>", TWO, TWO), "--max-states", id="pomdpx-states"
    ),
    pytest.param(
        "actions.pomdpx", _pomdpx(TWO, TWO, f"<NumValues>{HUGE}</NumValues>"), "--max-values", id="pomdpx-actions"
    ),
    pytest.param("obs.pomdpx", _pomdpx(TWO, f"<NumValues>{HUGE}</NumValues>", TWO), "--max-values", id="pomdpx-obs"),
    pytest.param(
        "actions.pomdp",
        f"discount: 0.95\nstates: 2\nactions: {HUGE}\nobservations: 2\n",
        "--max-values",
        id="pomdp-actions",
    ),
    pytest.param(
        "obs.pomdp", f"discount: 0.95\nstates: 2\nactions: 2\nobservations: {HUGE}\n", "--max-values", id="pomdp-obs"
    ),
    pytest.param(
        "states.pomdp",
        f"discount: 0.95\nstates: {HUGE}\nactions: 2\nobservations: 2\n",
        "--max-states",
        id="pomdp-states",
    ),
]


@pytest.mark.parametrize(("name", "text", "flag"), MODELS)
def test_a_model_declaring_a_count_of_10_to_the_8_is_refused(tmp_path: Path, name: str, text: str, flag: str) -> None:
    model = tmp_path / name
    model.write_text(text)
    assert_refused(*refused("evaluate", str(model), "random"), str(model), "over the cap", flag)


def test_a_pomdpx_table_of_1_06e8_entries_is_refused(tmp_path: Path) -> None:
    # 10,300 states (within the cap of 50,000): the transition table over them has 1.06e8 entries.
    model = tmp_path / "cond.pomdpx"
    model.write_text("""<pomdpx><Discount>0.95</Discount><Variable>
<StateVar vnamePrev="s0" vnameCurr="s1"><NumValues>10300</NumValues></StateVar>
<ObsVar vname="o"><NumValues>2</NumValues></ObsVar><ActionVar vname="a"><NumValues>1</NumValues></ActionVar>
</Variable><StateTransitionFunction><CondProb><Var>s1</Var><Parent>s0</Parent><Parameter type="TBL">
<Entry><Instance>- -</Instance><ProbTable>uniform</ProbTable></Entry></Parameter></CondProb>
</StateTransitionFunction></pomdpx>""")
    assert_refused(
        *refused("solve", str(model), "-o", str(tmp_path / "p.xml")), "106090000 numbers", "--max-table-size lifts it"
    )


# --- recordings ---------------------------------------------------------------------------------

MAGIC = b"\x89MCAP0\r\n"


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _bomb(path: Path, unpacked: int, chunks: int = 1) -> None:
    """An MCAP file whose chunks unpack to ``unpacked`` bytes each of messages full of zeros."""
    channel = _record(
        0x04, struct.pack("<HH", 1, 0) + _string("pepper/r1/obs/speech") + _string("json") + struct.pack("<I", 0)
    )
    message = _record(0x05, struct.pack("<HIQQ", 1, 0, 1, 1) + b"\0" * 1000)
    inner = channel + message * (unpacked // len(message))
    data = zstandard.ZstdCompressor(level=19).compress(inner)
    chunk = _record(
        0x06, struct.pack("<QQQI", 0, 0, len(inner), 0) + _string("zstd") + struct.pack("<Q", len(data)) + data
    )
    header = _record(0x01, _string("") + _string("bomb"))
    data_end = _record(0x0F, struct.pack("<I", 0))
    footer = _record(0x02, struct.pack("<QQI", 0, 0, 0))
    path.write_bytes(MAGIC + header + chunk * chunks + data_end + footer + MAGIC)


@pytest.mark.parametrize("command", [["replay", "--check"], ["learn", "-o", "learned.toml"]], ids=["check", "learn"])
def test_a_compressed_bomb_is_refused_before_it_is_unpacked(tmp_path: Path, command: list[str]) -> None:
    bomb = tmp_path / "bomb.mcap"
    _bomb(bomb, 1 << 30)  # 1 GiB of messages in under 100 KB
    assert bomb.stat().st_size < 200_000
    args = [*command[:-1], str(tmp_path / command[-1])] if command[0] == "learn" else command
    assert_refused(*refused(*args, str(bomb)), str(bomb), "unpacks to more than", "PEPPER_POMDP_MAX_FILE_BYTES")


def test_chunks_that_each_fit_but_add_up_to_a_bomb_are_refused(tmp_path: Path) -> None:
    bomb = tmp_path / "many.mcap"
    _bomb(bomb, 30 << 20, chunks=20)  # 600 MiB in chunks of 30 MiB
    assert_refused(*refused("replay", "--check", str(bomb)), "unpacks to more than")


def test_a_recording_of_50000_robots_is_refused(tmp_path: Path) -> None:
    from mcap.writer import CompressionType, Writer

    path = tmp_path / "robots.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="test")
        payload = json.dumps({"text": "hello", "confidence": 0.9, "stamp": 1.0}).encode()
        for i in range(50_000):
            channel = writer.register_channel(f"pepper/r{i}/obs/speech", "json", 0)
            writer.add_message(channel, log_time=i, data=payload, publish_time=i)
        writer.finish()
    assert_refused(*refused("replay", "--check", str(path)), "more than 1000 robots", "--max-robots lifts it")


def _garbage(path: Path) -> None:
    path.write_bytes(b"this is not a recording at all\n" * 20)


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _hundred_bytes(path: Path) -> None:
    path.write_bytes(MAGIC + bytes(range(92)))


@pytest.mark.parametrize("make", [_garbage, _empty, _hundred_bytes], ids=["garbage", "empty", "100-bytes"])
def test_replay_check_of_a_file_without_turns_fails(tmp_path: Path, make: Callable[[Path], None]) -> None:
    path = tmp_path / "x.mcap"
    make(path)
    stderr, status, seconds, rss = refused("replay", "--check", str(path))
    assert_refused(stderr, status, seconds, rss, str(path))
    assert "not an MCAP file" in stderr or "checked no turn" in stderr


def test_a_policy_declaring_10_to_the_8_alpha_vectors_is_refused(tmp_path: Path) -> None:
    policy = tmp_path / "huge.policy"
    policy.write_text(
        f'<?xml version="1.0"?>\n<Policy stratum="distance"><AlphaVector vectorLength="3" '
        f'numObsValue="1" numVectors="{HUGE}">'
        + '<Vector action="0" obsValue="0">0 0 0</Vector>' * 10
        + "</AlphaVector></Policy>"
    )
    # (the paper model logs the rows it rescales: --log-level warning keeps stderr to the refusal)
    assert_refused(
        *refused("evaluate", "paper", str(policy), "--log-level", "warning"),
        str(policy),
        "300000000 numbers, over the cap",
        "--max-table-size lifts it",
    )
