"""The virtual Pepper, driven by real qi clients (no mocks): services, timing, journal, scenarios, process."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("QI_LOG_LEVEL", "error")  # read when libqi loads
from tests.support.naoqi_robot import require_qi  # noqa: E402

qi = require_qi()

from pepper_pomdp.bridge_naoqi.virtual.pepper import VirtualPepper, VirtualPepperError  # noqa: E402
from pepper_pomdp.bridge_naoqi.virtual.scenario import ScenarioError, load_scenario, parse_scenario  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
SCALE = 0.05  # a 14 s play in 0.7 s
PAPER_SCALE = 0.1  # the paper's scenario (17 s) in 1.7 s, a perception frame every 0.05 s
PERSON = 17361
SONAR = "Device/SubDeviceList/Platform/Front/Sonar/Sensor/Value"
EXPRESSION = f"PeoplePerception/Person/{PERSON}/ExpressionProperties"
DISTANCE = f"PeoplePerception/Person/{PERSON}/Distance"
KEYS = [
    "PeoplePerception/PeopleDetected",
    "PeoplePerception/JustArrived",
    "PeoplePerception/JustLeft",
    "PeoplePerception/PeopleList",
    EXPRESSION,
    "WordRecognized",
    "FrontTactilTouched",
    "TouchChanged",
]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def pepper() -> Iterator[VirtualPepper]:
    with VirtualPepper(time_scale=SCALE, speech_rate=0.06) as robot:
        yield robot


@pytest.fixture
def client(pepper: VirtualPepper) -> Iterator[Any]:
    session = qi.Session()
    session.connect(pepper.url)
    try:
        yield session
    finally:
        session.close()


class Recorder:
    """Subscribes to ALMemory keys the way the bridge does; keeps the subscriber objects alive."""

    def __init__(self, memory: Any, keys: list[str]) -> None:
        self.events: list[tuple[float, str, Any]] = []
        self.lock = threading.Lock()
        self.subscribers = []
        for key in keys:
            subscriber = memory.subscriber(key)
            subscriber.signal.connect(self._callback(key))
            self.subscribers.append(subscriber)

    def _callback(self, key: str) -> Any:
        def on_value(value: Any) -> None:
            with self.lock:
                self.events.append((time.monotonic(), key, value))

        return on_value

    def values(self, key: str) -> list[Any]:
        with self.lock:
            return [v for _t, k, v in sorted(self.events, key=lambda e: e[0]) if k == key]

    def first(self, key: str, value: Any) -> float:
        with self.lock:
            return min(t for t, k, v in self.events if k == key and v == value)

    def wait(self, count: int, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.events) >= count:
                    return
            time.sleep(0.01)
        raise AssertionError(f"{len(self.events)} events of {count} after {timeout} s: {self.events}")


# --- the paper's scenario, as NAOqi 2.5 raises and stores it -----------------------------


def listen_as_the_bridge_does(client: Any) -> None:
    """What the bridge does at connection: extractors subscribed, the recogniser set up."""
    client.service("ALFaceCharacteristics").subscribe("Bridge")
    client.service("ALPeoplePerception").subscribe("Bridge")
    asr = client.service("ALSpeechRecognition")
    asr.pause(True)
    asr.setVocabulary(["hello", "thank you"], True)
    asr.pause(False)
    asr.subscribe("Bridge")


def test_paper_scenario_arrives_as_naoqi_raises_and_stores_it(client: Any) -> None:
    with VirtualPepper(time_scale=PAPER_SCALE, first_person_id=PERSON) as pepper:
        session = qi.Session()
        session.connect(pepper.url)
        try:
            memory = session.service("ALMemory")
            listen_as_the_bridge_does(session)
            recorder = Recorder(memory, KEYS)
            expressions = []  # what a reader polling the key sees
            started = time.monotonic()
            pepper.play(load_scenario("paper"))
            while not pepper.wait_scenario(timeout=0.02):
                try:
                    expressions.append((time.monotonic(), memory.getData(EXPRESSION)))
                except RuntimeError:
                    pass  # not stored yet
            elapsed = time.monotonic() - started
            assert 14.5 * PAPER_SCALE <= elapsed < 14.5 * PAPER_SCALE + 1.0
            wait_until(lambda: recorder.values("PeoplePerception/JustLeft"), 3.0)
        finally:
            session.close()

    people = recorder.values("PeoplePerception/PeopleDetected")
    # Raised again and again while the user is seen (a frame every 0.2 scenario s), never empty.
    assert len(people) >= 10 and all(value[1] for value in people)
    assert {p[0] for value in people for p in value[1]} == {PERSON}
    distances = [value[1][0][1] for value in people]
    assert distances[0] == 3.0 and distances[-1] == 0.8 and sorted(set(distances)) == [0.8, 3.0]
    for value in people:  # [[ts_s, ts_us], people, camera pose torso, camera pose robot, camera id]
        assert len(value) == 5 and abs(value[0][0] - time.time()) < 60 and 0 <= value[0][1] < 1_000_000
    assert recorder.values("PeoplePerception/JustArrived") == [PERSON]
    assert recorder.values("PeoplePerception/JustLeft") == [PERSON]
    assert recorder.values("PeoplePerception/PeopleList") == [[PERSON], [PERSON], []]
    # ALFaceCharacteristics stores the expression with insertData: no event, but a reader sees it.
    assert recorder.values(EXPRESSION) == []
    assert expressions and {tuple(v) for _t, v in expressions} == {(0.05, 0.02, 0.03, 0.05, 0.85)}
    assert recorder.values("WordRecognized") == [["<...> hello <...>", 0.5], ["<...> thank you <...>", 0.55]]
    assert recorder.values("FrontTactilTouched") == [1.0, 0.0]
    assert recorder.values("TouchChanged") == [[["Head/Touch/Front", True]], [["Head/Touch/Front", False]]]
    # The pat comes about a second after the words.
    pat = recorder.first("FrontTactilTouched", 1.0) - recorder.first("WordRecognized", ["<...> thank you <...>", 0.55])
    assert 0.5 * PAPER_SCALE < pat < 1.5 * PAPER_SCALE + 0.05
    # The user walked away: PeopleDetected stopped, JustLeft came about 2 s later.
    last_seen = max(t for t, k, _v in recorder.events if k == "PeoplePerception/PeopleDetected")
    left = recorder.first("PeoplePerception/JustLeft", PERSON)
    assert 1.5 * PAPER_SCALE < left - last_seen < 2.5 * PAPER_SCALE + 0.1
    log = pepper.user_log
    assert [a.step for a in log] == list(range(1, 11)) and all(a.delivered for a in log)
    assert log[2].note == 'turn 3: the user says "Hello."'


def test_people_get_a_new_id_per_appearance_and_per_run() -> None:
    ids = []
    for _run in range(2):
        with VirtualPepper(time_scale=0.1) as pepper:
            first = pepper.user_does("User/Appears", 2.0).value and pepper.robot.people.user
            pepper.user_does("User/Leaves", True)
            pepper.user_does("User/Appears", 1.0)
            second = pepper.robot.people.user
            assert first is not None and second is not None and second != first
            ids.append(first)
    assert ids[0] != ids[1]


def test_a_face_is_analysed_only_near_and_while_face_characteristics_is_subscribed(
    pepper: VirtualPepper, client: Any
) -> None:
    memory = client.service("ALMemory")
    pepper.user_does("User/Appears", 1.0)
    pepper.user_does("User/Face", [0.0, 0.9, 0.0, 0.0, 0.1])
    person = pepper.robot.people.user
    key = f"PeoplePerception/Person/{person}/ExpressionProperties"
    time.sleep(0.3)
    with pytest.raises(RuntimeError, match="does not exist"):
        memory.getData(key)  # nobody subscribed ALFaceCharacteristics
    smiles = Recorder(memory, ["FaceCharacteristics/PersonSmiling"])
    client.service("ALFaceCharacteristics").subscribe("Bridge")
    assert wait_until(lambda: _stored(memory, key), 2.0) == [0.0, 0.9, 0.0, 0.0, 0.1]
    smiles.wait(1)
    assert smiles.values("FaceCharacteristics/PersonSmiling") == [person]
    pepper.user_does("User/Moves", 3.0)  # too far to analyse: the key is no longer refreshed
    pepper.user_does("User/Face", [0.0, 0.0, 0.0, 0.0, 1.0])
    time.sleep(0.3)
    assert memory.getData(key) == [0.0, 0.9, 0.0, 0.0, 0.1]


def test_recognition_needs_a_vocabulary_word_and_a_running_engine(pepper: VirtualPepper, client: Any) -> None:
    words = Recorder(client.service("ALMemory"), ["WordRecognized"])
    assert not pepper.user_does("User/Says", ["Hello.", 0.5]).delivered  # not subscribed
    listen_as_the_bridge_does(client)
    assert not pepper.user_does("User/Says", ["Where is the station?", 0.6]).delivered
    client.service("ALSpeechRecognition").pause(True)
    action = pepper.user_does("User/Says", ["Hello.", 0.5])
    assert not action.delivered and action.reason == "ALSpeechRecognition is paused"
    client.service("ALSpeechRecognition").pause(False)
    assert pepper.user_does("User/Says", ["Well, hello there!", 0.45]).delivered
    words.wait(1)
    assert words.values("WordRecognized") == [["<...> hello <...>", 0.45]]


def test_insert_data_notifies_nobody_and_raise_event_notifies_subscribers(client: Any) -> None:
    memory = client.service("ALMemory")
    recorder = Recorder(memory, ["Test/Key"])
    memory.insertData("Test/Key", 1)
    memory.raiseEvent("Test/Key", 2)
    recorder.wait(1)
    time.sleep(0.05)
    assert recorder.values("Test/Key") == [2]
    memory.insertData("Test/Key", 3)
    assert memory.getData("Test/Key") == 3
    assert memory.getListData(["Test/Key", "RobotConfig/Body/Type"]) == [3, "juliette"]


def test_subscriber_can_fail_with_invalid_signature_as_qi_3_reports_against_naoqi_2_5() -> None:
    with VirtualPepper(time_scale=0.1, subscriber_fails=True) as pepper:
        session = qi.Session()
        session.connect(pepper.url)
        try:
            memory = session.service("ALMemory")
            with pytest.raises(RuntimeError, match="Invalid signature"):
                memory.subscriber("WordRecognized")
            memory.raiseEvent("WordRecognized", ["hello", 0.5])
            assert memory.getData("WordRecognized") == ["hello", 0.5]  # polling still works
        finally:
            session.close()


def _stored(memory: Any, key: str) -> Any:
    try:
        return memory.getData(key)
    except RuntimeError:
        return None


def wait_until(predicate: Any, timeout: float) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    return predicate()


def test_a_step_can_wait_for_the_robots_say(pepper: VirtualPepper, client: Any) -> None:
    scenario = parse_scenario(
        '[[step]]\nat = 0\nevent = "WordRecognized"\nvalue = ["hello", 0.9]\n\n'
        '[[step]]\nafter = "say"\nat = 1.0\nevent = "FrontTactilTouched"\nvalue = 1\n',
        "after.toml",
    )
    memory, tts = client.service("ALMemory"), client.service("ALTextToSpeech")
    recorder = Recorder(memory, ["FrontTactilTouched"])
    replied = []
    words = memory.subscriber("WordRecognized")
    words.signal.connect(lambda value: replied.append(tts.say("Hi! " + "a" * 36, _async=True)))
    pepper.play(scenario)
    recorder.wait(1)
    say = pepper.calls("ALTextToSpeech", "say")[0]
    assert say.end is not None and say.end - say.t == pytest.approx(40 * 0.06 * SCALE, abs=0.03)
    touched = recorder.first("FrontTactilTouched", 1.0)
    assert touched - say.end == pytest.approx(1.0 * SCALE, abs=0.03)
    assert replied[0].value(1000) is None


def test_a_step_can_follow_the_step_before_it_whenever_that_came(pepper: VirtualPepper, client: Any) -> None:
    scenario = parse_scenario(
        '[[step]]\nat = 0\nevent = "WordRecognized"\nvalue = ["hello", 0.9]\n\n'
        '[[step]]\nafter = "say"\nat = 0.5\nevent = "WordRecognized"\nvalue = ["thank you", 0.6]\n\n'
        '[[step]]\nafter = "previous"\nat = 0.4\nevent = "FrontTactilTouched"\nvalue = 1\n',
        "previous.toml",
    )
    memory, tts = client.service("ALMemory"), client.service("ALTextToSpeech")
    recorder = Recorder(memory, ["WordRecognized", "FrontTactilTouched"])
    words = memory.subscriber("WordRecognized")
    replies = []
    words.signal.connect(
        lambda value: replies.append(tts.say("Hi! " + "a" * 36, _async=True)) if value[0] == "hello" else None
    )
    pepper.play(scenario)
    recorder.wait(3)
    thanked = recorder.first("WordRecognized", ["thank you", 0.6])
    touched = recorder.first("FrontTactilTouched", 1.0)
    assert touched - thanked == pytest.approx(0.4 * SCALE, abs=0.03)
    assert replies[0].value(1000) is None


# --- services: timing, concurrency, NAOqi behaviour --------------------------------------


def test_say_takes_time_in_proportion_to_the_text_and_never_blocks_memory(pepper: VirtualPepper, client: Any) -> None:
    tts, memory = client.service("ALTextToSpeech"), client.service("ALMemory")
    durations = {}
    for n in (20, 80):
        started = time.monotonic()
        tts.say("x" * n)
        durations[n] = time.monotonic() - started
    assert durations[20] == pytest.approx(20 * 0.06 * SCALE, abs=0.03)
    assert durations[80] == pytest.approx(80 * 0.06 * SCALE, abs=0.03)
    # a long say plus five queued ones (more than libqi's ~5 worker threads) ...
    futures = [tts.say("y" * 200, _async=True) for _ in range(6)]
    deadline = time.monotonic() + 2.0
    while len(pepper.calls("ALTextToSpeech", "say")) < 8 and time.monotonic() < deadline:
        time.sleep(0.005)
    started = time.monotonic()
    assert memory.getData("RobotConfig/Body/Type") == "juliette"  # ... does not delay ALMemory
    assert memory.ping() is True
    assert client.service("ALRobotPosture").getPosture() == "Stand"
    assert time.monotonic() - started < 0.1
    assert not futures[0].isFinished()
    tts.stopAll()  # interrupts the current one and drops the queue: every say() returns
    for future in futures:
        assert future.wait(1000) == qi.FutureState.FinishedWithValue


def test_animations_postures_and_motion_take_time_and_change_state(pepper: VirtualPepper, client: Any) -> None:
    started = time.monotonic()
    client.service("ALAnimationPlayer").run("animations/Stand/Gestures/Hey_1")
    assert time.monotonic() - started == pytest.approx(2.0 * SCALE, abs=0.03)
    motion, posture = client.service("ALMotion"), client.service("ALRobotPosture")
    motion.rest()
    assert motion.robotIsWakeUp() is False and posture.getPosture() == "Crouch"
    assert posture.goToPosture("Stand", 0.5) is True
    assert motion.robotIsWakeUp() is True and posture.getPosture() == "Stand"
    assert posture.goToPosture("Sit", 0.5) is False  # not a Pepper posture
    mark = len(pepper.journal)
    moving = posture.goToPosture("StandInit", 0.1, _async=True)
    # _async calls to a multi-threaded service can start in any order: wait for this one
    assert pepper.wait_for_call("ALRobotPosture", "goToPosture", since=mark) is not None
    # the journal has the call as it arrives; under load its body may not have started moving yet
    deadline = time.monotonic() + 5.0
    while not pepper.state()["moving"] and time.monotonic() < deadline:
        time.sleep(0.005)
    posture.stopMove()
    assert moving.value(1000) is False
    started = time.monotonic()
    client.service("ALAnimatedSpeech").say("Hello ^start(animations/Stand/Gestures/Hey_1) you")
    assert time.monotonic() - started == pytest.approx(len("Hello you") * 0.06 * SCALE, abs=0.03)


def test_errors_read_like_naoqi(client: Any) -> None:
    memory = client.service("ALMemory")
    with pytest.raises(RuntimeError) as error:
        memory.getData("Nobody/Wrote/This")
    assert str(error.value) == 'ALMemory::getData\n\tData value "Nobody/Wrote/This" does not exist'
    with pytest.raises(RuntimeError, match="text must be a string"):
        client.service("ALTextToSpeech").say(42)


def test_speech_recognition_refuses_a_vocabulary_while_it_runs(pepper: VirtualPepper, client: Any) -> None:
    asr = client.service("ALSpeechRecognition")
    asr.setVocabulary(["hello"], True)  # not running yet: fine
    asr.subscribe("Bridge")
    with pytest.raises(RuntimeError, match='A grammar named "modifiable_grammar" already exists'):
        asr.setVocabulary(["hello", "thank you"], True)
    asr.pause(True)
    asr.setVocabulary(["hello", "thank you"], True)
    asr.pause(False)
    state = pepper.state()["asr"]
    assert state["vocabulary"] == ["hello", "thank you"] and state["wordSpotting"] is True
    assert state["running"] is True and state["subscribers"] == ["Bridge"]


def test_strict_sensors_drop_events_of_unsubscribed_extractors(client: Any) -> None:
    with VirtualPepper(time_scale=SCALE, strict_sensors=True) as robot:
        session = qi.Session()
        session.connect(robot.url)
        try:
            memory = session.service("ALMemory")
            scenario = parse_scenario(f'[[step]]\nat = 0\nkind = "data"\nevent = "{SONAR}"\nvalue = 1.5\n')
            robot.play(scenario).wait(2)
            assert not robot.user_log[-1].delivered and "ALSonar" in str(robot.user_log[-1].reason)
            assert memory.getData(SONAR) == 5.0
            session.service("ALSonar").subscribe("Bridge")
            robot.play(scenario).wait(2)
            assert robot.user_log[-1].delivered and memory.getData(SONAR) == 1.5
        finally:
            session.close()


# --- the journal and the control service ----------------------------------------------------


def test_speech_and_recognition_keep_their_own_language(client: Any) -> None:
    tts, asr = client.service("ALTextToSpeech"), client.service("ALSpeechRecognition")
    tts.setLanguage("French")
    assert (tts.getLanguage(), asr.getLanguage()) == ("French", "English")
    with pytest.raises(RuntimeError, match='Language "Klingon" is not available'):
        asr.setLanguage("Klingon")
    assert "French" in asr.getAvailableLanguages()


def test_journal_records_every_call_in_order(pepper: VirtualPepper, client: Any) -> None:
    memory, tts = client.service("ALMemory"), client.service("ALTextToSpeech")
    mark = len(pepper.journal)
    memory.insertData("Bridge/Seen", [1, "a"])
    tts.setLanguage("English")
    tts.say("Hello.")
    with pytest.raises(RuntimeError):
        memory.getData("Missing")
    client.service("ALSonar").subscribe("Bridge")
    calls = pepper.calls(since=mark)
    assert [(c.service, c.method, c.args) for c in calls] == [
        ("ALMemory", "insertData", ["Bridge/Seen", [1, "a"]]),
        ("ALTextToSpeech", "setLanguage", ["English"]),
        ("ALTextToSpeech", "say", ["Hello."]),
        ("ALMemory", "getData", ["Missing"]),
        ("ALSonar", "subscribe", ["Bridge"]),
    ]
    assert [c.t for c in calls] == sorted(c.t for c in calls)
    assert all(c.end is not None and c.end >= c.t for c in calls)
    assert calls[3].error is not None and "does not exist" in calls[3].error
    assert [c.args for c in pepper.calls("ALTextToSpeech", "say")] == [["Hello."]]
    assert calls[0].row() == [calls[0].t, "ALMemory", "insertData", ["Bridge/Seen", [1, "a"]]]


def test_control_service_reads_the_journal_and_drives_the_user(pepper: VirtualPepper, client: Any) -> None:
    control = client.service("VirtualPepperControl")
    memory = client.service("ALMemory")
    recorder = Recorder(memory, ["WordRecognized", "TouchChanged"])
    start = control.journalSize()
    client.service("ALTextToSpeech").say("Hi.")
    rows = control.journal(start)
    assert [r[1:] for r in rows] == [
        ["ALMemory", "subscriber", ["WordRecognized"]],
        ["ALMemory", "subscriber", ["TouchChanged"]],
        ["ALTextToSpeech", "say", ["Hi."]],
    ][-len(rows) :]
    assert abs(rows[-1][0] - time.monotonic()) < 5  # the same monotonic clock, another process or not
    assert control.calls("ALTextToSpeech", "") == [control.journal()[-1]]
    # waitForCall answers when the call comes, without holding the caller
    waiting = control.waitForCall("ALMotion", "wakeUp", control.journalSize(), 2.0, _async=True)
    client.service("ALMotion").wakeUp()
    assert waiting.value(2000)[1:3] == ["ALMotion", "wakeUp"]
    assert control.waitForCall("ALMotion", "rest", control.journalSize(), 0.05) is None
    # the user acts through the control service
    getattr(control, "raise")("TouchChanged", [["Head/Touch/Middle", True]])
    control.insertData("Bridge/Mood", "fine")
    assert memory.getData("Bridge/Mood") == "fine"
    steps = control.play('[[step]]\nat = 0.5\nevent = "WordRecognized"\nvalue = ["hello", 0.7]\nnote = "hi"\n')
    assert steps == 1 and control.waitScenario(2.0) is True
    recorder.wait(2)
    assert recorder.values("TouchChanged") == [[["Head/Touch/Middle", True]]]
    assert recorder.values("WordRecognized") == [["hello", 0.7]]
    log = control.userLog()
    assert [(a["step"], a["key"], a["note"]) for a in log] == [
        (0, "TouchChanged", "VirtualPepperControl.raise"),
        (0, "Bridge/Mood", "VirtualPepperControl.insert"),
        (1, "WordRecognized", "hi"),
    ]
    assert control.scenarioStatus()["played"] == 1 and control.state()["awake"] is True
    assert control.userDoes("User/Appears", 2.0) is True
    assert control.state()["visiblePeople"] == [pepper.robot.people.user]
    assert control.userDoes("User/Face", "sad") is False  # not five scores: recorded, not perceived
    assert "User/Face" in control.userLog()[-1]["reason"]
    assert control.play("paper", 0.01) == len(load_scenario("paper").steps)
    assert control.waitScenario(3.0) is True
    with pytest.raises(RuntimeError, match=r"step 1 \(line 1\): unknown field `evnt`"):
        control.play('[[step]]\nat = 0\nevnt = "X"\nvalue = 1\n')


# --- scenario validation ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            '[[step]]\nat = 1\nevent = "X"\nvalue = 1\n[[step]]\nat = "soon"\nevent = "X"\nvalue = 1\n',
            r"s\.toml: step 2 \(line 5\): at: expected `float`, got `str`",
        ),
        (
            '[[step]]\nat = 2\nevent = "X"\nvalue = 1\n[[step]]\nat = 1\nevent = "X"\nvalue = 1\n',
            r"step 2 \(line 5\): at = 1 is earlier than step 1 \(at = 2\)",
        ),
        (
            '[[step]]\nat = 1\nevent = "WordRecognized"\nvalue = ["hello"]\n',
            r"step 1 \(line 1\): WordRecognized: expected \[phrase, confidence",
        ),
        (
            '[[step]]\nat = 1\nevent = "PeoplePerception/PeopleDetected"\nvalue = ["$now", [[1, 3.0]]]\n',
            r"step 1 \(line 1\): PeoplePerception/PeopleDetected: person 1 must be \[id, distance_m, pitch, yaw\]",
        ),
        (
            '[[step]]\nat = 1\nevent = "X"\nvalue = 1\nkind = "dat"\n',
            r"step 1 \(line 1\): kind: invalid enum value 'dat'",
        ),
        ('[[step]]\nevent = "X"\nvalue = 1\n', r"step 1 \(line 1\): missing field `at`"),
        ('[[step]]\nat = 1\nevent = "X"\n', r"step 1 \(line 1\): missing field `value`"),
        ('[[step]]\nat = 1\nevent = "X"\nvalue = 1\nafter = "speech"\n', r"step 1 \(line 1\): after = 'speech'"),
        ("[[step]\nat = 1\n", r"s\.toml: not valid TOML: .*line 1"),
        ('name = "empty"\n', r"s\.toml: no steps"),
    ],
)
def test_scenario_errors_name_the_file_the_step_and_the_problem(text: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(text, "s.toml")


def test_the_shipped_scenario_is_the_papers() -> None:
    scenario = load_scenario("paper")
    assert scenario.name == "paper" and scenario.duration == 14.5
    words = [s.value for s in scenario.steps if s.event == "User/Says"]
    assert words == [["Hello.", 0.5], ["Thank you.", 0.55]]  # word spotting's confidences
    assert [s.event for s in scenario.steps if s.event.startswith("User/")] == [
        "User/Appears",
        "User/Moves",
        "User/Says",
        "User/Face",
        "User/Says",
        "User/Leaves",
    ]
    thanks = next(s.at for s in scenario.steps if s.value == ["Thank you.", 0.55])
    pat = next(s.at for s in scenario.steps if s.event == "FrontTactilTouched")
    assert thanks is not None and pat is not None and 0.5 <= pat - thanks <= 1.5
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(REPO / "no-such.toml")


# --- the process: ready line, kill and restart on the same port, SIGSTOP, SIGTERM ---------------


def start_process(url: str, *extra: str) -> tuple[subprocess.Popen[str], str]:
    env = dict(os.environ, QI_LOG_LEVEL="error", PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-m", "pepper_pomdp.bridge_naoqi.virtual", "--listen", url, *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        cwd=REPO,
        env=env,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("ready "):
        proc.kill()
        proc.communicate()
        raise AssertionError(f"no ready line: {line!r}")
    return proc, line.split(" ", 1)[1].strip()


def wait_state(pid: int, wanted: str, timeout: float = 5.0) -> None:
    """Wait until /proc says the process is in state ``wanted`` (``T``: stopped)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with open(f"/proc/{pid}/stat") as stat:
            if stat.read().rsplit(")", 1)[1].split()[0] == wanted:
                return
        time.sleep(0.005)
    raise AssertionError(f"process {pid} never reached state {wanted}")


def connect(url: str) -> Any:
    session = qi.Session()
    session.connect(url)
    return session


def test_the_process_prints_ready_survives_kill_and_stop_and_exits_on_sigterm() -> None:
    url = f"tcp://127.0.0.1:{free_port()}"
    proc, ready = start_process(url, "--scenario", "paper", "--time-scale", "0.05")
    session = None
    try:
        assert ready == url
        session = connect(url)
        memory = session.service("ALMemory")
        subscriber = memory.subscriber("WordRecognized")  # starts the scenario (--start subscribe)
        assert memory.ping() is True
        proc.kill()  # killed mid-scenario ...
        proc.communicate(timeout=5)
        session.close()
        proc, ready = start_process(url)  # ... and back on the port it freed
        session = connect(url)
        memory = session.service("ALMemory")
        assert memory.getData("RobotConfig/Body/Type") == "juliette"
        proc.send_signal(signal.SIGSTOP)  # a hung robot: calls wait, nothing fails
        wait_state(proc.pid, "T")
        pending = memory.ping(_async=True)
        assert pending.wait(300) == qi.FutureState.Running
        proc.send_signal(signal.SIGCONT)
        assert pending.value(2000) is True
        started = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=5)
        assert proc.returncode == 0 and time.monotonic() - started < 2.0
        assert out.rstrip().endswith("stopped")
        del subscriber
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_a_parent_that_stops_reading_stdout_blocks_nothing() -> None:
    url = f"tcp://127.0.0.1:{free_port()}"
    proc, _ready = start_process(url)
    session = None
    try:
        session = connect(url)
        memory = session.service("ALMemory")
        for _ in range(1500):  # ~130 kB of lines: more than a pipe holds
            memory.insertData("Bridge/Filler", "x" * 40)
        started = time.monotonic()
        assert memory.ping() is True and time.monotonic() - started < 0.1
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0  # without ever reading the pipe
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        assert proc.stdout is not None
        proc.stdout.close()


def test_exit_after_scenario_and_a_busy_port(pepper: VirtualPepper) -> None:
    port = int(pepper.url.rsplit(":", 1)[1])
    with pytest.raises(VirtualPepperError, match="cannot listen on tcp://127.0.0.1:.*Address already in use"):
        VirtualPepper(f"tcp://127.0.0.1:{port}").start()
    env = dict(os.environ, QI_LOG_LEVEL="error", PYTHONPATH=str(REPO))
    busy = subprocess.run(
        [sys.executable, "-m", "pepper_pomdp.bridge_naoqi.virtual", "--listen", pepper.url],
        capture_output=True,
        text=True,
        timeout=20,
        cwd=REPO,
        env=env,
        check=False,
    )
    assert busy.returncode == 1 and "Address already in use" in busy.stderr
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pepper_pomdp.bridge_naoqi.virtual",
            "--listen",
            "tcp://127.0.0.1:0",
            "--scenario",
            "paper",
            "--start",
            "now",
            "--time-scale",
            "0.02",
            "--exit-after-scenario",
            "--grace",
            "0.1",
        ],
        capture_output=True,
        text=True,
        timeout=20,
        cwd=REPO,
        env=env,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("ready tcp://127.0.0.1:") and lines[-1] == "stopped"
    assert sum(" user   step " in line for line in lines) == len(load_scenario("paper").steps)
    assert any('turn 3: the user says "Hello."' in line for line in lines)
