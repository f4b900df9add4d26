"""What the demo watches on a real zenoh bus: a result and its command come on two keys, in either order."""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from pepper_pomdp.bridge_naoqi import demo
from pepper_pomdp.schemas import ActionCommand, ActionResult, encode, keys
from tests.support.zenoh_probe import free_port, peer_config


@pytest.mark.parametrize("result_first", [True, False], ids=["the result first", "the command first"])
def test_the_end_is_seen_whichever_of_its_command_and_its_result_comes_first(result_first: bool) -> None:
    watcher = zenoh.open(peer_config(listen=f"tcp/127.0.0.1:{free_port()}"))
    said: list[tuple[str, str]] = []

    def say(who: str, text: str, stamp: float | None = None) -> None:
        said.append((who, text))

    commands: list[str] = []
    end_seen = threading.Event()
    try:
        subscribers = demo._watch(watcher, say, commands, end_seen)  # type: ignore[arg-type]  # a _Printer's call
        time.sleep(0.2)
        end = ActionCommand(id="c6", robot=demo.ROBOT, turn=6, stratum="distance", action="End", say="Goodbye.")
        done = ActionResult(id="c6", status="done")  # a link's result: it does not name its action
        puts = [(keys.command(demo.ROBOT), encode(end)), (keys.result(demo.ROBOT), encode(done))]
        for key, payload in reversed(puts) if result_first else puts:
            watcher.put(key, payload)
            time.sleep(0.1)
        assert end_seen.wait(5), said
        assert commands == ["End"]
        for subscriber in subscribers:
            subscriber.undeclare()
    finally:
        watcher.close()
