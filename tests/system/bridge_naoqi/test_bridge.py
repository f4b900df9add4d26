"""The bridge's bus side: what it refuses, and what it does when the service is lost.

The bridge and the virtual Pepper run as processes; the test stands where
the service would, on a real zenoh bus.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from pepper_pomdp.schemas import keys
from tests.support.naoqi_robot import require_qi
from tests.support.processes import Process, robot_calls, serve, virtual_pepper
from tests.support.zenoh_probe import Probe, free_port

require_qi()  # the virtual Pepper runs on libqi

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Probe, Process, Process]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    qi_port = free_port()
    config = tmp_path / "bridge.toml"
    config.write_text(
        f'robot = "r1"\nrobot_url = "tcp://127.0.0.1:{qi_port}"\nrate_limit = 1.0\nburst = 3\n[log]\nformat = "json"\n'
    )
    probe = Probe.listening(endpoint)
    pepper = bridge = None
    try:
        pepper = virtual_pepper(qi_port, scenario=None, time_scale=0.2)
        bridge = Process(
            [sys.executable, "-m", "pepper_pomdp.bridge_naoqi", "--config", str(config), "--connect", endpoint],
            ready="robot connected",
        )
        yield probe, pepper, bridge
    finally:
        for p in (bridge, pepper):
            if p is not None:
                p.stop()
        probe.close()


def command(n: int, action: str = "Greet", **extra: object) -> dict[str, object]:
    return {"id": f"c{n}", "robot": "r1", "turn": n, "stratum": "dialogue", "action": action, "say": "Hello.", **extra}


def send(probe: Probe, body: dict[str, object] | bytes) -> None:
    probe.session.put(keys.command("r1"), body if isinstance(body, bytes) else json.dumps(body))


def results_for(probe: Probe, command_id: str, timeout: float = 10) -> list[dict[str, object]]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = [r for r in probe.of("r1", "result") if r["id"] == command_id]
        if got and got[-1]["status"] in ("done", "failed", "rejected"):
            return got
        time.sleep(0.05)
    raise AssertionError(f"no final result for {command_id}: {probe.of('r1', 'result')}")


def test_commands_are_refused_without_a_service(rig: tuple[Probe, Process, Process]) -> None:
    probe, _, _ = rig
    send(probe, command(1))
    (result,) = results_for(probe, "c1")
    assert result["status"] == "rejected" and "no dialogue service" in str(result["reason"])


def test_unknown_malformed_and_too_many_commands_are_rejected(rig: tuple[Probe, Process, Process]) -> None:
    probe, pepper, bridge = rig
    probe.service_token("r1")
    bridge.wait_line(lambda line: "dialogue service is up" in line, 10, what="the service seen")
    send(probe, command(1, action="Backflip"))
    assert "unknown action 'Backflip'" in str(results_for(probe, "c1")[-1]["reason"])
    send(probe, {"id": "c2", "robot": "r1", "action": "Greet"})  # no turn, no stratum
    bad = results_for(probe, "c2")[-1]
    assert bad["status"] == "rejected" and "malformed command" in str(bad["reason"]) and "turn" in str(bad["reason"])
    send(probe, b"\xff not json")
    time.sleep(0.5)
    assert bridge.proc.poll() is None  # garbage is logged, nothing else

    for n in range(10, 16):  # six at once against a burst of three
        send(probe, command(n, say="Hi."))
    statuses = [results_for(probe, f"c{n}")[-1] for n in range(10, 16)]
    limited = [r for r in statuses if "rate limited" in str(r.get("reason", ""))]
    assert len(limited) >= 2
    assert len(robot_calls(pepper, "ALTextToSpeech.say")) <= 4


def test_losing_the_service_stops_the_robot_and_it_resumes(rig: tuple[Probe, Process, Process]) -> None:
    probe, pepper, bridge = rig
    token = probe.service_token("r1")
    bridge.wait_line(lambda line: "dialogue service is up" in line, 10, what="the service seen")
    send(probe, command(1, say="This is a very long sentence that takes Pepper a good while to say, " * 3))
    pepper.wait_line(lambda line: "ALTextToSpeech.say(" in line, 10, what="the long say")
    token.undeclare()  # the service is gone
    pepper.wait_line(lambda line: "ALTextToSpeech.stopAll" in line, 5, what="the stop")
    pepper.wait_line(lambda line: 'ALRobotPosture.goToPosture("Stand"' in line, 5, what="the idle posture")
    assert results_for(probe, "c1")[-1]["status"] == "failed"
    send(probe, command(2))
    assert results_for(probe, "c2")[-1]["status"] == "rejected"  # nobody to take commands from
    seen = len(bridge.lines)  # the first "service is up" may be among the last few lines
    probe.service_token("r1")  # the service is back
    bridge.wait_line(lambda line: "dialogue service is up" in line, 10, what="the service back", start=seen)
    send(probe, command(3))
    assert results_for(probe, "c3")[-1]["status"] == "done"


def test_a_sad_face_stored_by_insert_data_reaches_the_bus_within_the_polling_period(
    rig: tuple[Probe, Process, Process],
) -> None:
    """NAOqi's ALFaceCharacteristics stores expressions (insertData): nobody is notified, the bridge reads."""
    import qi

    probe, pepper, _bridge = rig
    url = next(line.split()[1] for line in pepper.lines if line.startswith("ready "))
    session = qi.Session()
    session.connect(url)
    try:
        control = session.service("VirtualPepperControl")
        control.raiseEvent("PeoplePerception/PeopleDetected", [[1, 0], [[17, 0.9, -0.1, 0.0]], [], [], 0])
        emotion = keys.observation("r1", "emotion")
        deadline = time.monotonic() + 5
        while not probe.messages[keys.observation("r1", "distance")] and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)  # the person is tracked; their key is read every expression_poll_s (0.2 s)
        stored = time.monotonic()
        control.insertData("PeoplePerception/Person/17/ExpressionProperties", [0.05, 0.02, 0.03, 0.05, 0.85])
        while not probe.messages[emotion] and time.monotonic() < stored + 5:
            time.sleep(0.01)
        arrived = time.monotonic() - stored
        (face,) = probe.messages[emotion]
        assert face["person"] == 17 and face["scores"]["sad"] == 0.85
        assert arrived < 0.2 + 0.5, arrived  # one polling period, and the way over the bus
    finally:
        session.close()


# --- the robot defends itself ------------------------------------------------------------------


def test_only_what_the_configuration_allows_is_carried_out(rig: tuple[Probe, Process, Process]) -> None:
    """Whoever can publish commands gets the catalogue, short plain text, allowed postures and animations."""
    probe, pepper, bridge = rig
    probe.service_token("r1")
    bridge.wait_line(lambda line: "dialogue service is up" in line, 10, what="the service seen")
    refused = {
        "c1": (command(1, say="La " * 400), "text to say is 1200 characters, more than max_say (300)"),
        "c2": (command(2, posture="LyingBack"), "posture 'LyingBack' is not allowed"),
        "c3": (command(3, animation="animations/Sit/Emotions/Negative/Angry_1"), "not in the allowed animations"),
        "c4": (command(4, action="rest"), "unknown action 'rest'"),
    }
    for body, _ in refused.values():
        send(probe, body)
    for command_id, (_, reason) in refused.items():
        (result,) = results_for(probe, command_id)
        assert result["status"] == "rejected" and reason in str(result["reason"]), result
    send(
        probe,
        b'{"id": "big", "robot": "r1", "turn": 1, "stratum": "dialogue", "action": "Greet", "say": "'
        + b"x" * 1_000_000
        + b'"}',
    )
    bridge.wait_line(lambda line: "too big" in line, 10, what="the refusal of a 1 MB command")

    send(
        probe, command(5, say="Hello ^start(animations/Stand/Gestures/Hey_1) there \\pau=500\\ ^call(ALMotion.rest())")
    )
    assert results_for(probe, "c5")[-1]["status"] == "done"
    assert ("ALTextToSpeech.say", ["Hello there"]) in [(name, args[:1]) for name, args in robot_calls(pepper)]
    names = {name for name, _ in robot_calls(pepper)}
    assert not names & {"ALAnimatedSpeech.say", "ALMotion.rest", "ALAnimationPlayer.run"}, names
    assert bridge.proc.poll() is None


def test_a_wildcard_service_token_speaks_for_no_robot(rig: tuple[Probe, Process, Process]) -> None:
    """pepper/*/alive/service intersects pepper/r1/alive/service, but is no service of r1's."""
    probe, _, bridge = rig
    probe.service_token("*")
    bridge.wait_line(lambda line: "not this robot's" in line, 10, what="the wildcard token seen and ignored")
    send(probe, command(1))
    (result,) = results_for(probe, "c1")
    assert result["status"] == "rejected" and "no dialogue service" in str(result["reason"])


def test_a_forged_service_token_does_not_keep_the_robot_acting(tmp_path: Path) -> None:
    """The embedded default bus (peer, loopback): the service dies while another process holds its token."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    qi_port = free_port()
    config = tmp_path / "bridge.toml"
    config.write_text(f'robot = "r1"\nrobot_url = "tcp://127.0.0.1:{qi_port}"\n[log]\nformat = "json"\n')
    started: list[Process] = []
    try:
        service = serve("--listen", endpoint)
        started.append(service)
        pepper = virtual_pepper(qi_port, time_scale=0.5)
        started.append(pepper)
        bridge = Process(
            [sys.executable, "-m", "pepper_pomdp.bridge_naoqi", "--config", str(config), "--connect", endpoint],
            ready="bridge ready",
        )
        started.append(bridge)
        pepper.wait_line(lambda line: '.say("Come on, here!")' in line, 30, what="turn 1")
        forger = Process(
            [sys.executable, "-m", "tests.support.forger", "r1", "2", "--delay", "2", "--connect", endpoint],
            ready="forging",
        )
        started.append(forger)
        time.sleep(0.5)  # the forged token is seen by the bridge
        mark, calls = len(bridge.lines), len(pepper.lines)
        service.proc.kill()
        bridge.wait_line(lambda line: "dialogue service lost" in line, 5, what="the loss", start=mark)
        pepper.wait_line(
            lambda line: 'ALRobotPosture.goToPosture("Stand"' in line, 5, what="the idle posture", start=calls
        )
        forger.wait_line(lambda line: line.startswith("sent "), 15, what="the forged commands")
        time.sleep(0.5)
        assert not [line for line in pepper.lines if "FORGED" in line]
        refusals = [json.loads(line) for line in bridge.lines if "forged-" in line and line.startswith("{")]
        assert refusals and all("no dialogue service" in r.get("reason", "") for r in refusals), refusals[:3]
    finally:
        for process in reversed(started):
            process.stop()


def test_a_robot_id_nobody_serves_is_said_with_what_is_served(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service_config = tmp_path / "service.toml"
    service_config.write_text('robots = ["r2", "r3"]\n')
    bridge_config = tmp_path / "bridge.toml"
    bridge_config.write_text(
        f'robot = "r1"\nrobot_url = "tcp://127.0.0.1:{free_port()}"\nservice_wait = 1.0\n[log]\nformat = "json"\n'
    )
    started: list[Process] = []
    try:
        started.append(serve("--config", str(service_config), "--listen", endpoint))
        bridge = Process(
            [sys.executable, "-m", "pepper_pomdp.bridge_naoqi", "--config", str(bridge_config), "--connect", endpoint],
            ready="bridge ready",
        )
        started.append(bridge)
        line = bridge.wait_line(
            lambda line: "no dialogue service is alive for this robot" in line, 10, what="the warning"
        )
        warning = json.loads(line)
        assert warning["robot"] == "r1" and warning["services_alive_for"] == ["r2", "r3"], warning
    finally:
        for process in reversed(started):
            process.stop()


def test_with_services_sharing_the_robots_only_the_one_serving_it_is_obeyed(
    rig: tuple[Probe, Process, Process],
) -> None:
    from pepper_pomdp.schemas.ownership import HANDOVER_WAIT, owner

    probe, _pepper, bridge = rig
    services = ["a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0", "b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1"]
    tokens = {s: probe.session.liveliness().declare_token(keys.service_member(s)) for s in services}
    serving = owner("r1", services)
    assert serving is not None
    other = next(s for s in services if s != serving)
    probe.service_token("r1")
    bridge.wait_line(lambda line: "dialogue service is up" in line, 10, what="the service seen")
    # The services came after the bridge started: a change of hands, which it follows as they do
    # (the robot stays with the one before the change until its hand-over). Once that is over,
    # only the service the rule gives the robot is obeyed.
    time.sleep(HANDOVER_WAIT + 0.3)
    send(probe, command(1, service=other))
    bridge.wait_line(lambda line: "does not serve this robot" in line, 5, what="the command dropped")
    send(probe, command(2, service=serving))
    assert results_for(probe, "c2")[-1]["status"] == "done"
    send(probe, command(2, service=serving))  # the same command again: not carried out twice
    bridge.wait_line(lambda line: "already carried out" in line, 5, what="the duplicate dropped")
    assert not [r for r in probe.of("r1", "result") if r["id"] == "c1"]
    assert [r["status"] for r in probe.of("r1", "result") if r["id"] == "c2"] == ["started", "done"]
    tokens[serving].undeclare()  # it is gone: the other serves the robot now
    time.sleep(0.3)
    send(probe, command(3, service=other))
    assert results_for(probe, "c3")[-1]["status"] == "done"
