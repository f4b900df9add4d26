"""The whole loop, for real: virtual Pepper → bridge → zenoh → service → zenoh → bridge → virtual Pepper.

Each part runs as its own process, as in production: the virtual Pepper
(`python -m pepper_pomdp.bridge_naoqi.virtual`), the bridge (`pepper-bridge`) and the
service (`pepper-pomdp serve`). What the robot was asked to do is read from
the virtual Pepper's journal lines; the bus is watched with a zenoh probe.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from pepper_pomdp.schemas import keys
from tests.support.naoqi_robot import require_qi
from tests.support.paper import PAPER_SAYS
from tests.support.processes import (
    SCALE,
    Process,
    robot_calls,
    said,
    serve,
    service_config,
    virtual_pepper,
)
from tests.support.processes import bridge_config as write_bridge_config
from tests.support.zenoh_probe import Probe, free_port

require_qi()  # the virtual Pepper runs on libqi

pytestmark = pytest.mark.timeout(180)


@pytest.fixture
def loop(tmp_path: Path) -> Iterator[dict[str, object]]:
    """Service and bridge up; the virtual Pepper is started by each test."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    qi_port = free_port()
    bridge_config = write_bridge_config(tmp_path / "bridge.toml", qi_port)
    started: list[Process] = []
    try:
        config = service_config(tmp_path / "service.toml")  # turn windows for a user played at SCALE
        service = serve("--config", str(config), "--listen", endpoint)
        started.append(service)
        probe = Probe(endpoint)
        parts: dict[str, object] = {
            "service": service,
            "probe": probe,
            "qi_port": qi_port,
            "started": started,
            "endpoint": endpoint,
            "bridge_config": bridge_config,
            "config": config,
        }
        yield parts
    finally:
        for p in reversed(started):
            p.stop()
        if "probe" in locals():
            probe.close()


def start_bridge(loop: dict[str, object]) -> Process:
    bridge = Process(
        [
            sys.executable,
            "-m",
            "pepper_pomdp.bridge_naoqi",
            "--config",
            str(loop["bridge_config"]),
            "--connect",
            str(loop["endpoint"]),
        ],
        ready="bridge ready",
    )
    loop["started"].append(bridge)  # type: ignore[attr-defined]
    return bridge


@pytest.mark.parametrize("subscriber_fails", [False, True], ids=["subscriber", "subscriber-fails"])
def test_the_papers_scenario_end_to_end(loop: dict[str, object], subscriber_fails: bool) -> None:
    """Human timing, word-spotting confidences, expressions stored not raised, a user who leaves quietly."""
    pepper = virtual_pepper(loop["qi_port"], subscriber_fails=subscriber_fails)  # type: ignore[arg-type]
    loop["started"].append(pepper)  # type: ignore[attr-defined]
    bridge = start_bridge(loop)
    pepper.wait_line(lambda line: "User/Leaves" in line, 60, what="the user leaving")
    left = time.monotonic()
    pepper.wait_line(lambda line: '.say("Goodbye.")' in line, 30, what="the goodbye")
    # Nobody raises an empty PeopleDetected: JustLeft, 2 s (scaled) later, ends the dialogue.
    assert time.monotonic() - left < 2.0 * SCALE + 2.0
    assert not any("PeopleDetected" in line and "[]" in line for line in pepper.lines)
    assert said(pepper) == PAPER_SAYS
    animations = [args[0] for _, args in robot_calls(pepper, "ALAnimationPlayer.run")]
    assert "animations/Stand/Waiting/FunnyDancer_1" in animations  # Cheer dances
    assert [name for name, _ in robot_calls(pepper) if name.startswith("ALSpeechRecognition")][:4] == [
        "ALSpeechRecognition.pause",
        "ALSpeechRecognition.setVocabulary",
        "ALSpeechRecognition.pause",
        "ALSpeechRecognition.subscribe",
    ]
    probe: Probe = loop["probe"]  # type: ignore[assignment]
    assert probe.actions("r1") == ["Call", "Speak to", "Greet", "Cheer", "Shy", "End"]
    # The sad face, stored by insertData and never raised, reached the bus once; the words with
    # word spotting's confidences.
    (face,) = probe.messages[keys.observation("r1", "emotion")]
    assert face["scores"]["sad"] == 0.85
    assert [s["confidence"] for s in probe.messages[keys.observation("r1", "speech")]] == [0.5, 0.55]
    # Every command ran; one may be cut short only by the next, when the user's words or
    # leaving came while it played ("Thank you." a second into the dance interrupts it).
    ids = [c["id"] for c in probe.of("r1", "cmd")]
    results = probe.of("r1", "result")
    for r in results:
        if r["status"] not in ("started", "done"):
            assert r["id"] in ids[:-1] and r["reason"] == f"preempted by {ids[ids.index(r['id']) + 1]}", r
    polled = "ALMemory.subscriber failed" in "\n".join(bridge.lines)
    assert polled is subscriber_fails


def test_a_user_who_leaves_without_any_leaving_event_ends_the_dialogue_after_people_timeout(
    loop: dict[str, object],
) -> None:
    """No JustLeft, no empty PeopleList or PeopleDetected: the time without detection decides."""
    import qi

    bridge_config: Path = loop["bridge_config"]  # type: ignore[assignment]
    bridge_config.write_text(
        bridge_config.read_text().replace("[robot_settings]\n", "[robot_settings]\npeople_timeout_s = 1.0\n")
    )
    pepper = virtual_pepper(loop["qi_port"])  # type: ignore[arg-type]
    loop["started"].append(pepper)  # type: ignore[attr-defined]
    session = qi.Session()
    session.connect(f"tcp://127.0.0.1:{loop['qi_port']}")
    try:  # NAOqi's own setting: the population forgets the user only after 60 s
        session.service("ALPeoplePerception").setTimeBeforeVisiblePersonDisappears(60.0)
    finally:
        session.close()
    start_bridge(loop)
    pepper.wait_line(lambda line: "User/Leaves" in line, 60, what="the user leaving")
    left = time.monotonic()
    pepper.wait_line(lambda line: '.say("Goodbye.")' in line, 30, what="the goodbye")
    waited = time.monotonic() - left
    assert 0.9 <= waited < 1.0 + 2.0, waited
    session = qi.Session()
    session.connect(f"tcp://127.0.0.1:{loop['qi_port']}")
    try:  # the robot still counts the user in its population: no JustLeft was raised
        assert len(session.service("ALMemory").getData("PeoplePerception/PeopleList")) == 1
    finally:
        session.close()
    probe: Probe = loop["probe"]  # type: ignore[assignment]
    assert probe.actions("r1") == ["Call", "Speak to", "Greet", "Cheer", "Shy", "End"]


def test_a_killed_robot_is_reported_and_the_dialogue_goes_on_after_restart(loop: dict[str, object]) -> None:
    port: int = loop["qi_port"]  # type: ignore[assignment]
    probe: Probe = loop["probe"]  # type: ignore[assignment]
    pepper = virtual_pepper(port)
    bridge = start_bridge(loop)
    pepper.wait_line(lambda line: '.say("Let\'s talk with me.")' in line, 60, what="turn 2")
    time.sleep(0.5)
    mark = len(bridge.lines)
    pepper.proc.kill()  # the robot dies mid-scenario
    pepper.stop()
    bridge.wait_line(lambda line: "robot disconnected" in line, 10, what="the outage report", start=mark)

    # A command meanwhile is rejected, not lost.
    probe.session.put(
        "pepper/r1/cmd/action",
        json.dumps(
            {"id": "while-down", "robot": "r1", "turn": 99, "stratum": "dialogue", "action": "Greet", "say": "Hello."}
        ),
    )
    deadline = time.monotonic() + 10
    while not any(r["id"] == "while-down" for r in probe.of("r1", "result")) and time.monotonic() < deadline:
        time.sleep(0.05)
    (down,) = [r for r in probe.of("r1", "result") if r["id"] == "while-down"]
    assert down["status"] == "rejected"

    # The robot comes back on the same address; the user goes on from turn 3, once the bridge has
    # subscribed again: the scenario plays from the first subscription, and turn 3 (at 6.0) comes
    # 0.5 s after (at this scale). From 5.9 it came 50 ms after, while the bridge was still setting
    # the vocabulary, and NAOqi hears nothing while the recogniser is paused.
    again = virtual_pepper(port, start_from=5.0)
    loop["started"].append(again)  # type: ignore[attr-defined]
    bridge.wait_line(lambda line: "robot connected" in line, 20, what="the reconnection", start=mark)
    again.wait_line(lambda line: '.say("Goodbye.")' in line, 60, what="the rest of the dialogue")
    assert said(again) == PAPER_SAYS[2:]
    service_commands = [c["action"] for c in probe.of("r1", "cmd") if c["id"] != "while-down"]
    assert service_commands == ["Call", "Speak to", "Greet", "Cheer", "Shy", "End"]


def test_a_hung_robot_is_caught_by_the_watchdog(loop: dict[str, object]) -> None:
    pepper = virtual_pepper(loop["qi_port"])  # type: ignore[arg-type]
    loop["started"].append(pepper)  # type: ignore[attr-defined]
    bridge = start_bridge(loop)
    bridge.wait_line(lambda line: "robot connected" in line, 20, what="the connection")
    mark = len(bridge.lines)
    pepper.proc.send_signal(signal.SIGSTOP)  # hangs without closing its socket
    stopped = time.monotonic()
    line = bridge.wait_line(lambda line: "robot disconnected" in line, 10, what="the watchdog", start=mark)
    assert time.monotonic() - stopped < 3.0
    assert "watchdog" in line
    pepper.proc.send_signal(signal.SIGCONT)
    bridge.wait_line(lambda line: "robot connected" in line, 20, what="the reconnection", start=mark)


def test_losing_the_service_stops_the_robot_in_its_idle_posture_until_it_is_back(loop: dict[str, object]) -> None:
    pepper = virtual_pepper(loop["qi_port"])  # type: ignore[arg-type]
    loop["started"].append(pepper)  # type: ignore[attr-defined]
    bridge = start_bridge(loop)
    pepper.wait_line(lambda line: '.say("Come on, here!")' in line, 30, what="turn 1")
    mark, calls = len(bridge.lines), len(pepper.lines)
    service: Process = loop["service"]  # type: ignore[assignment]
    service.proc.kill()  # the service crashes while Pepper is calling the user over
    bridge.wait_line(lambda line: "dialogue service lost" in line, 5, what="the loss", start=mark)
    pepper.wait_line(lambda line: "ALTextToSpeech.stopAll" in line, 5, what="the stop", start=calls)
    pepper.wait_line(lambda line: 'ALRobotPosture.goToPosture("Stand"' in line, 5, what="the idle posture", start=calls)

    # The service comes back (systemd would restart it): the dialogue resumes with it.
    again = Process(
        [sys.executable, "-m", "pepper_pomdp", "--log-format", "json", "serve", "--listen", str(loop["endpoint"])],
        ready="service ready",
    )
    loop["started"].append(again)  # type: ignore[attr-defined]
    bridge.wait_line(lambda line: "dialogue service is up" in line, 10, what="the service back", start=mark)
    pepper.wait_line(lambda line: '.say("Goodbye.")' in line, 30, what="a command of the new service", start=calls)
