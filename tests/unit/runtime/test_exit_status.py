"""What every command does at its edge: expected failures in one line, also from inside task groups.

And the text the bridge lets Pepper say: NAOqi's markup taken out.
"""

from __future__ import annotations

import anyio
import pytest

from pepper_pomdp.bridge_naoqi.speech import plain_speech
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.exit_status import report_errors
from pepper_pomdp.runtime.zenoh_config import zenoh_reason


def _fails_in_a_task_group() -> int:
    async def open_bus() -> None:
        raise ConfigError("cannot open the zenoh session (client) to tcp/127.0.0.1:1: nothing listens there")

    async def main() -> None:
        async with anyio.create_task_group() as tg:
            tg.start_soon(anyio.sleep_forever)
            await open_bus()

    anyio.run(main)
    return 0


def test_an_expected_failure_inside_a_task_group_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert report_errors("prog", _fails_in_a_task_group) == 1
    err = capsys.readouterr().err
    assert err == "prog: error: cannot open the zenoh session (client) to tcp/127.0.0.1:1: nothing listens there\n"


def test_a_bug_inside_a_task_group_keeps_its_traceback() -> None:
    async def main() -> None:
        async with anyio.create_task_group() as tg:
            tg.start_soon(anyio.sleep_forever)
            raise KeyError("a bug")

    def run() -> int:
        anyio.run(main)
        return 0

    with pytest.raises(BaseException) as info:
        report_errors("prog", run)
    leaves = getattr(info.value, "exceptions", (info.value,))
    assert [type(e) for e in leaves] == [KeyError]


def test_zenoh_errors_lose_their_rust_source_locations_and_diagrams() -> None:
    located = RuntimeError(
        "Unable to connect to any of [Single(tcp/127.0.0.1:1)]!  at /root/.cargo/git/x/zenoh/src/net/runtime/orchestrator.rs:447."
    )
    assert zenoh_reason(located) == "Unable to connect to any of [Single(tcp/127.0.0.1:1)]!"
    json5 = RuntimeError(
        'Json5Err(Message { msg: "unknown variant `clint`, expected one of `router`, `peer`, `client`", '
        "location: Some(Location { line: 1, column: 1 }) }) at /x/zenoh/src/api/config.rs:86."
    )
    assert zenoh_reason(json5) == "unknown variant `clint`, expected one of `router`, `peer`, `client`"
    diagram = RuntimeError(
        " --> 1:39\n  |\n1 | { mode: [\n  |        ^---\n  |\n  = expected array, or string at /x/lib.rs:1486."
    )
    assert zenoh_reason(diagram) == "expected array, or string (line 1, column 39)"


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("Come on, here!", "Come on, here!"),
        ("Hello ^start(animations/Stand/Gestures/Hey_1) there ^wait(animations/Stand/Gestures/Hey_1)", "Hello there"),
        ("^call(ALMotion.rest()) Bye", "Bye"),
        ('^pCall(ALTextToSpeech.say("a)b")) ok', "ok"),
        ("x ^mode(disabled) y ^run(animations/never/closed", "x y"),
        ("Hi \\pau=500\\ you \\rspd=50\\slow\\rst\\", "Hi you slow"),
        ("a^b and back\\slash", "a b and back slash"),
        ("two\nlines\x07 and a bell", "two lines and a bell"),
    ],
)
def test_naoqi_markup_is_taken_out_of_what_pepper_says(text: str, said: str) -> None:
    plain, removed = plain_speech(text)
    assert plain == said
    assert (removed == 0) == (text in ("Come on, here!", "two\nlines\x07 and a bell"))
