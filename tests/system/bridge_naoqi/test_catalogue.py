"""What Pepper hears and does is set in the service's configuration only, and a deaf robot says so.

The service, the bridge and the virtual Pepper run as their own processes,
each with its own configuration file: the bridge's says nothing of the
vocabulary or the actions.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest

from pepper_pomdp.bridge_naoqi.robot.link import NaoqiLink
from pepper_pomdp.schemas import keys
from tests.support.browser import chromium_page, chromium_path
from tests.support.naoqi_robot import require_qi
from tests.support.paths import REPO
from tests.support.processes import Process, robot_calls, serve, virtual_pepper
from tests.support.processes import bridge_config as write_bridge_config
from tests.support.processes import service_config as write_service_config
from tests.support.zenoh_probe import Probe, free_port

require_qi()  # the virtual Pepper runs on libqi

pytestmark = [
    pytest.mark.timeout(120),
    pytest.mark.skipif(
        not hasattr(NaoqiLink, "set_vocabulary"), reason="the robot link cannot be given a vocabulary after it is made"
    ),
]


def bridge(endpoint: str, config: Path) -> Process:
    return Process(
        [sys.executable, "-m", "pepper_pomdp.bridge_naoqi", "--config", str(config), "--connect", endpoint],
        ready="bridge ready",
    )


@pytest.mark.parametrize("route", ["qi", "robot-side"])
def test_a_phrase_and_a_line_set_only_in_the_services_configuration_reach_the_robot(tmp_path: Path, route: str) -> None:
    """In-process qi, and the robot side over the line protocol (to which the bridge sends the vocabulary)."""
    endpoint, qi_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    config = write_service_config(tmp_path / "service.toml")
    with config.open("a", encoding="utf-8") as out:
        out.write(
            '[observations.speech]\nvocabulary = { "howdy" = "greet" }\n'
            '[actions.Greet]\nsay = "Howdy, friend."\nanimation = "animations/Stand/Gestures/Hey_3"\n'
        )
    # The paper's user, who says "Howdy!" where the paper's says "Hello.": a phrase of no default vocabulary.
    paper = (REPO / "bridge_naoqi" / "virtual" / "scenarios" / "paper.toml").read_text(encoding="utf-8")
    assert 'value = ["Hello.", 0.5]' in paper
    scenario = tmp_path / "howdy.toml"
    scenario.write_text(paper.replace('value = ["Hello.", 0.5]', 'value = ["Howdy!", 0.5]'), encoding="utf-8")
    started: list[Process] = []
    try:
        started.append(serve("--config", str(config), "--listen", endpoint))
        pepper = virtual_pepper(qi_port, scenario=str(scenario))
        started.append(pepper)
        if route == "qi":
            bridge_toml = write_bridge_config(tmp_path / "bridge.toml", qi_port)
        else:
            line_port = free_port()
            started.append(
                Process(
                    [
                        sys.executable,
                        "-m",
                        "pepper_pomdp.bridge_naoqi.robot",
                        "--url",
                        f"tcp://127.0.0.1:{qi_port}",
                        "--listen",
                        f"127.0.0.1:{line_port}",
                    ],
                    ready='"type":"listening"',
                    timeout=30,
                )
            )
            bridge_toml = tmp_path / "bridge.toml"
            bridge_toml.write_text(
                f'robot = "r1"\nrobot_side = "127.0.0.1:{line_port}"\n[log]\nformat = "json"\n', encoding="utf-8"
            )
        the_bridge = bridge(endpoint, bridge_toml)
        started.append(the_bridge)
        the_bridge.wait_line(lambda line: "catalogue from the service in use" in line, 15, what="the catalogue taken")
        pepper.wait_line(
            lambda line: "ALSpeechRecognition.setVocabulary(" in line and '"howdy"' in line,
            15,
            what="the new phrase given to the recogniser",
        )
        pepper.wait_line(lambda line: '.say("Howdy, friend.")' in line, 30, what="the new line for Greet")
        pepper.wait_line(
            lambda line: 'ALAnimationPlayer.run("animations/Stand/Gestures/Hey_3")' in line,
            10,
            what="the new animation for Greet",
        )
        animations = [args[0] for _, args in robot_calls(pepper, "ALAnimationPlayer.run")]
        assert "animations/Stand/Gestures/Hey_1" not in animations  # Greet's default animation is gone
    finally:
        for process in reversed(started):
            process.stop()


def test_a_bridge_given_an_empty_vocabulary_says_so_on_its_health_key(tmp_path: Path) -> None:
    endpoint, qi_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    config = tmp_path / "service.toml"
    config.write_text(
        'robots = ["r1"]\n[observations.speech]\nreplace_vocabulary = true\nvocabulary = {}\n', encoding="utf-8"
    )
    started: list[Process] = []
    probe: Probe | None = None
    try:
        started.append(serve("--config", str(config), "--listen", endpoint))
        probe = Probe(endpoint)
        started.append(virtual_pepper(qi_port, scenario=None))
        the_bridge = bridge(endpoint, write_bridge_config(tmp_path / "bridge.toml", qi_port))
        started.append(the_bridge)
        line = the_bridge.wait_line(
            lambda line: "the speech recogniser is deaf" in line and '"service"' in line,
            15,
            what="the deaf recogniser said in one line",
        )
        assert "empty vocabulary" in line
        key = keys.bridge_state("r1")
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not any(
            h.get("words") == 0 and h.get("catalogue") for h in probe.messages[key]
        ):
            time.sleep(0.05)
        reports = [h for h in probe.messages[key] if h.get("catalogue")]
        assert reports, probe.messages[key]
        assert reports[-1]["asr"] == "deaf" and "empty vocabulary" in reports[-1]["reason"]
        assert reports[-1].get("words", 0) == 0
        assert reports[-1]["missing_intents"] == ["greet", "sad", "fun", "happy", "unhappy"]
    finally:
        for process in reversed(started):
            process.stop()
        if probe is not None:
            probe.close()


def test_the_live_view_shows_what_the_robot_hears_and_warns_when_it_is_deaf(tmp_path: Path) -> None:
    chromium_path()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    probe = Probe.listening(endpoint)
    port = free_port()
    view = Process(
        [sys.executable, "-m", "pepper_pomdp", "view", "--view-listen", f"127.0.0.1:{port}", "--connect", endpoint],
        ready="view on",
        stream="stdout",
    )
    try:
        token = probe.session.liveliness().declare_token(keys.alive("r1", "bridge"))
        with chromium_page(tmp_path / "chromium-profile") as page:
            page.goto(f"http://127.0.0.1:{port}/#r1")
            page.wait_for_selector("#connection.conn-up")
            listening = {"robot": "r1", "asr": "listening", "words": 24, "catalogue": "25b309d5f98f3e1c"}
            deadline = time.monotonic() + 15
            while page.query_selector('#hearing[data-asr="listening"]') is None and time.monotonic() < deadline:
                probe.session.put(keys.bridge_state("r1"), json.dumps(listening))
                time.sleep(0.3)
            line = page.text_content("#hearing") or ""
            assert "recogniser listening" in line and "24 phrases" in line and "catalogue 25b309d5f98f3e1c" in line
            assert page.get_attribute("#hearing", "class") == ""
            deaf = {
                "robot": "r1",
                "asr": "deaf",
                "reason": "empty vocabulary",
                "missing_intents": ["greet", "sad"],
                "catalogue": "0123456789abcdef",
            }
            probe.session.put(keys.bridge_state("r1"), json.dumps(deaf))
            page.wait_for_selector('#hearing.deaf[data-asr="deaf"]', timeout=10_000)
            line = page.text_content("#hearing") or ""
            assert "recogniser deaf (empty vocabulary)" in line and "no phrase for greet, sad" in line
            colour = page.eval_on_selector("#hearing", "e => getComputedStyle(e).backgroundColor")
            assert colour not in ("rgba(0, 0, 0, 0)", "transparent"), colour
        token.undeclare()
    finally:
        view.stop()
        probe.close()
