"""The line protocol's bounded reader and its refusals of hostile lines (pure code)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest

from pepper_pomdp.bridge_naoqi.robot.config import RobotConfig, check_vocabulary
from pepper_pomdp.bridge_naoqi.robot.wire import (
    MAX_DEPTH,
    LineReader,
    LineTooLong,
    check_structure,
    decode_line,
)


def source(chunks: Iterator[bytes], counter: list[int]) -> Callable[[int], bytes]:
    def recv(size: int) -> bytes:
        data = next(chunks, b"")[:size]
        counter[0] += len(data)
        return data

    return recv


def endless(chunk: bytes) -> Iterator[bytes]:
    while True:
        yield chunk


def test_lines_split_across_reads_come_whole():
    read = [0]
    chunks = iter([b'{"type": "pi', b'ng"}\n{"type"', b': "pong"}\n\n{"a"', b": 1}"])
    reader = LineReader(source(chunks, read))
    assert reader.readline() == b'{"type": "ping"}\n'
    assert reader.readline() == b'{"type": "pong"}\n'
    assert reader.readline() == b"\n"
    assert reader.readline() == b'{"a": 1}'  # the last bytes, without a newline
    assert reader.readline() == b""


def test_an_endless_line_is_refused_having_read_the_cap_and_one_chunk():
    read = [0]
    reader = LineReader(source(endless(b"x" * 4096), read), max_line=100_000, chunk=4096)
    with pytest.raises(LineTooLong, match=r"line longer than 100000 bytes \(the line_max_bytes setting\)"):
        reader.readline()
    assert 100_000 < read[0] <= 100_000 + 4096


@pytest.mark.parametrize(("length", "refused"), [(1000, False), (1001, True)])
def test_the_cap_counts_the_line_without_its_newline(length, refused):
    reader = LineReader(source(iter([b"y" * length + b"\n", b"z\n"]), [0]), max_line=1000)
    if refused:
        with pytest.raises(LineTooLong):
            reader.readline()
    else:
        assert len(reader.readline()) == length + 1
        assert reader.readline() == b"z\n"


def test_a_read_that_times_out_leaves_the_reader_as_it_was():
    calls = iter([b'{"type"', TimeoutError(), b': "ping"}\n'])

    def recv(size: int) -> bytes:
        item = next(calls)
        if isinstance(item, Exception):
            raise item
        return item

    reader = LineReader(recv)
    with pytest.raises(TimeoutError):
        reader.readline()
    assert reader.readline() == b'{"type": "ping"}\n'


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        pytest.param(b"[" * 100_000, "nested deeper than 32", id="deep-arrays"),
        pytest.param(b'{"a":' * 100_000, "nested deeper than 32", id="deep-objects"),
        pytest.param(b"[" * (MAX_DEPTH + 1) + b"]" * (MAX_DEPTH + 1), "nested deeper than 32", id="depth-33"),
        pytest.param(b"[" + b"{}," * 10_001 + b"{}]", "more than 10000 arrays and objects", id="many-objects"),
        pytest.param(b"[" + b"0," * 20_000 + b"0]", "more than 20000 values", id="many-values"),
        pytest.param(
            b'{"type": "ping", ' + b",".join(b'"k%d": 0' % i for i in range(20_001)) + b"}",
            "more than 20000 values",
            id="many-members",
        ),
        pytest.param(b'{"type": "ping", "t": "\xc3"}', "not UTF-8", id="truncated-utf-8"),
        pytest.param(
            b'{"type": "ping", "n": ' + b"1" * 101 + b"}", "a number of more than 100 characters", id="101-digits"
        ),
        pytest.param(b'{"type": "ping", "n": -1e400}', "a number out of range: -1e400", id="-1e400"),
        pytest.param(b'{"type": "ping", "n": Infinity}', "Infinity is not a JSON number", id="infinity"),
        pytest.param(b"null", "a line must hold a JSON object, got NoneType", id="null"),
        pytest.param(b'{"type": "' + b"q" * 10_000 + b'"}', "... (10002 characters)", id="long-type"),
        pytest.param(b"x" * 2000, "line longer than 1000 bytes", id="over-the-cap"),
    ],
)
def test_hostile_lines_are_refused_with_a_short_reason(line, reason):
    t0 = time.monotonic()
    with pytest.raises(ValueError) as caught:
        decode_line(line + b"\n", max_line=1000 if len(line) == 2000 else 1 << 20)
    assert reason in str(caught.value)
    assert len(str(caught.value)) < 300
    assert time.monotonic() - t0 < 1.0


def test_brackets_inside_strings_do_not_count():
    deep_text = '"' + "[" * 1000 + '\\"' + "{" * 1000 + '"'
    message = decode_line('{"type": "obs", "payload": {"text": ' + deep_text + "}}\n")
    assert message["payload"]["text"].startswith("[[[")
    check_structure("[" * MAX_DEPTH + "]" * MAX_DEPTH)  # as deep as allowed
    check_structure('["\\\\", ' + "[]," * 100 + "[]]")  # an escaped backslash ends before the quote
    check_structure('["' + "," * 50_000 + '"]')  # commas inside a string are no values


def test_an_unterminated_string_ends_the_scan():
    with pytest.raises(ValueError, match="not JSON"):
        decode_line(b'{"type": "ping", "x": "' + b'\\"[' * 100_000 + b"\n")


def test_vocabularies_are_bounded_and_deduplicated_in_linear_time():
    t0 = time.monotonic()
    assert check_vocabulary(["hello"] * 200_000 + ["bye"]) == ["hello", "bye"]
    assert time.monotonic() - t0 < 1.0
    with pytest.raises(ValueError, match="more than 1000 phrases"):
        check_vocabulary([f"w{i}" for i in range(1001)])
    with pytest.raises(ValueError, match="more than 200 characters"):
        check_vocabulary(["a" * 201])
    with pytest.raises(ValueError) as caught:
        check_vocabulary([[1] * 100_000])
    assert len(str(caught.value)) < 200


def test_the_line_settings_are_checked():
    config = RobotConfig(line_max_bytes=4096, line_watchers=0, line_idle_s=0)
    assert (config.line_max_bytes, config.line_watchers, config.line_idle_s) == (4096, 0, 0)
    for bad in (
        {"line_max_bytes": 10},
        {"line_watchers": -1},
        {"line_watchers": 1.5},
        {"line_idle_s": -1},
        {"line_max_bytes": True},
    ):
        with pytest.raises(ValueError, match="line_"):
            RobotConfig(**bad)
