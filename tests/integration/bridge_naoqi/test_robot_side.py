"""The robot side of the bridge (``bridge_naoqi.robot``) against real qi sessions on loopback.

``FakeRobot`` (``tests.support.naoqi_robot``) is a small robot of plain
Python services with NAOqi 2.5's names, signatures and memory semantics,
with faults to inject; the virtual Pepper (``bridge_naoqi.virtual``) plays
the paper's scenario, also with ``ALMemory.subscriber()`` failing.
"""

from __future__ import annotations

import time

import pytest

from pepper_pomdp.bridge_naoqi.robot import events
from tests.support.naoqi_robot import (
    FAST,
    FakeRobot,
    Recorder,
    command,
    free_port,
    start_link,
    wait_for,
)

# --- against a real qi session ------------------------------------------------------


def test_sensing_turns_events_into_ordered_observations(robot):
    robot.services["ALSpeechRecognition"].grammar_left_behind = True
    link, rec = start_link(robot.url, vocabulary=["hello", "goodbye"], asr_language="English")
    try:
        asr = [c for c in robot.journal if c[0].startswith("ALSpeechRecognition")]
        names = [c[0].split(".")[1] for c in asr]
        # a grammar left behind: unsubscribe, then the whole sequence once more
        assert names == [
            "pause",
            "setLanguage",
            "setVocabulary",
            "unsubscribe",
            "removeAllContext",
            "pause",
            "setLanguage",
            "setVocabulary",
            "pause",
            "subscribe",
        ]
        assert asr[-3] == ("ALSpeechRecognition.setVocabulary", ["hello", "goodbye"], True)
        assert robot.calls("ALPeoplePerception.subscribe") == [("PepperPomdpBridge",)]

        robot.raise_event("PeoplePerception/PeopleDetected", [[1, 0], [[17, 1.3, 0.0, 0.1]]])
        key = events.expression_key(17)
        assert wait_for(lambda: link.sensing.watched_people == (17,))
        # ExpressionProperties is data (insertData): read, never subscribed to
        robot.insert_data(key, [0.1, 0.7, 0.1, 0.05, 0.05])
        assert wait_for(lambda: rec.of("emotion"))
        assert (key,) not in robot.calls("ALMemory.subscriber")
        assert ([key],) in robot.calls("ALMemory.getListData")
        robot.raise_event("TouchChanged", [["Head", True], ["Head/Touch/Middle", True]])
        robot.raise_event("MiddleTactilTouched", 1.0)  # the same pat: merged
        robot.raise_event("MiddleTactilTouched", 0.0)  # release: ignored
        robot.raise_event("HandLeftBackTouched", 1.0)
        robot.raise_event("WordRecognized", ["<...> hello <...>", 0.72])
        robot.raise_event("WordRecognized", ["goodbye", 0.1])  # below the threshold
        robot.raise_event("PeoplePerception/PeopleDetected", [[2, 0], []])
        assert wait_for(lambda: len(rec.of("distance")) == 2)
        wait_for(lambda: len(rec.observations) >= 6)
        time.sleep(0.1)

        assert [{k: v for k, v in p.items() if k not in ("stamp", "seq")} for p in rec.of("distance")] == [
            {"metres": 1.3, "sensor": "people"},
            {"band": "none", "sensor": "people"},
        ]
        (emotion,) = rec.of("emotion")  # read several times, reported once
        assert emotion["person"] == 17 and emotion["scores"]["happy"] == 0.7
        assert link.sensing.watched_people == ()  # nobody seen: nobody read
        robot.raise_event("PeoplePerception/PeopleDetected", [[3, 0], [[18, 2.0, 0.0, 0.1]]])
        assert wait_for(lambda: link.sensing.watched_people == (18,))
        # qi delivers different events in any order: the pat is reported once, by either
        touches = sorted((p["part"], p["sensor"]) for p in rec.of("touch"))
        assert touches[0] == ("hand", "HandLeftBackTouched")
        assert touches[1] in {("head", "Head/Touch/Middle"), ("head", "MiddleTactilTouched")}
        assert len(touches) == 2
        assert [(p["text"], p["confidence"]) for p in rec.of("speech")] == [("hello", 0.72)]
        seqs = [o["payload"]["seq"] for o in rec.observations]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs) >= 6
        assert all(isinstance(o["payload"]["stamp"], float) for o in rec.observations)
    finally:
        link.close()
    assert robot.calls("ALSpeechRecognition.unsubscribe")[-1] == ("PepperPomdpBridge",)
    assert ("PepperPomdpBridge",) in robot.calls("ALPeoplePerception.unsubscribe")


def test_an_expression_stored_before_the_person_was_seen_is_read(robot):
    key = events.expression_key(4)
    robot.insert_data(key, [0.0, 0.0, 0.0, 0.9, 0.1])
    link, rec = start_link(robot.url)
    try:
        robot.raise_event("PeoplePerception/PeopleDetected", [[1, 0], [[4, 0.9, 0.0, 0.1]]])
        assert wait_for(lambda: rec.of("emotion"))
        assert rec.of("emotion")[0]["scores"]["angry"] == 0.9
    finally:
        link.close()


def test_sonar_events_and_polling(robot):
    link, rec = start_link(robot.url, sonar=True, sonar_poll_s=0.1, people=False, emotion=False)
    try:
        assert robot.calls("ALSonar.subscribe") == [("PepperPomdpBridge",)]
        robot.raise_event(events.SONAR_FRONT, 0.8)  # an event
        assert wait_for(lambda: rec.of("distance"))
        time.sleep(0.35)  # polls of an unchanged value report nothing
        assert [p["metres"] for p in rec.of("distance")] == [0.8]
        # as on a real robot, the DCM updates the key without an event: polled
        robot.insert_data(events.SONAR_FRONT, 1.25)
        assert wait_for(lambda: len(rec.of("distance")) == 2, 2.0)
        assert [p["metres"] for p in rec.of("distance")] == [0.8, 1.25]
        assert all(p["sensor"] == "sonar" for p in rec.of("distance"))
    finally:
        link.close()
    assert robot.calls("ALSonar.unsubscribe") == [("PepperPomdpBridge",)]


def test_actions_report_started_done_and_make_the_calls(robot):
    link, rec = start_link(robot.url)
    try:
        link.execute(command("c1", say="Hello there"))
        assert rec.result("c1", "done")
        assert rec.statuses("c1") == ["started", "done"]
        assert robot.calls("ALTextToSpeech.say") == [("Hello there",)]

        link.execute(
            command(
                "c2",
                say="Hi ^start(animations/Stand/Gestures/Hey_1) you",
                posture="Stand",
                animation="animations/Stand/Gestures/Hey_1",
            )
        )
        assert rec.result("c2", "done")
        assert robot.calls("ALRobotPosture.goToPosture") == [("Stand", 0.5)]
        assert robot.calls("ALAnimatedSpeech.say") == [("Hi ^start(animations/Stand/Gestures/Hey_1) you",)]
        assert robot.calls("ALAnimationPlayer.run") == [("animations/Stand/Gestures/Hey_1",)]

        link.execute(command("c3", action="wake_up"))
        link.execute(command("c3b", action="None"))  # pre-empts c3 if it still runs
        assert rec.result("c3b", "done")

        link.execute(command("c4", animation="animations/missing"))
        failed = rec.result("c4", "failed")
        assert failed and "Animation not found: animations/missing" in failed[2]
        assert "At:" not in failed[2]

        link.execute(command("c5", say="fail"))
        assert "speech engine broken" in rec.result("c5", "failed")[2]

        link.execute(command("c6", posture="Moonwalk"))
        assert rec.result("c6", "failed")[2] == 'ALRobotPosture.goToPosture("Moonwalk", 0.5) returned false'

        link.execute({"say": "no id"})
        assert rec.result("", "rejected")
    finally:
        link.close()


def test_stop_timeout_and_idle(robot):
    link, rec = start_link(robot.url)
    try:
        link.execute(command("long1", say="long sentence"))
        assert rec.result("long1", "started")
        t0 = time.monotonic()
        link.stop_current()
        assert rec.result("long1", "failed")[2] == "stopped"
        assert time.monotonic() - t0 < 1.0
        assert wait_for(lambda: robot.calls("ALTextToSpeech.stopAll"))

        link.execute(command("long2", say="long again", timeout=0.3))
        assert rec.result("long2", "failed")[2] == "timeout after 0.3 s"

        link.execute(command("long-a", say="long words"))
        assert rec.result("long-a", "started")
        mark = len(robot.journal)
        link.execute(command("next", say="next words"))
        assert rec.result("long-a", "failed")[2] == "preempted by next"
        assert rec.result("next", "done")
        names = [c[0] for c in robot.journal[mark:]]
        # the stop reached the robot before the next command's speech
        assert names.index("ALTextToSpeech.stopAll") < names.index("ALTextToSpeech.say")

        link.execute(command("long3", say="long three"))
        assert rec.result("long3", "started")
        link.go_idle("Stand")
        assert rec.result("long3", "failed")[2] == "stopped: going idle"
        assert wait_for(lambda: robot.calls("ALRobotPosture.goToPosture") == [("Stand", 0.5)])
        assert rec.statuses("idle") == []
    finally:
        link.close()


def test_disconnect_rejects_and_reconnects_on_the_same_port(robot, record_property):
    link, rec = start_link(robot.url)
    try:
        link.execute(command("slow", say="long words"))
        assert rec.result("slow", "started")
        t0 = time.monotonic()
        robot.stop()
        assert wait_for(lambda: not link.connected, 2.0)
        lost = time.monotonic() - t0
        assert wait_for(lambda: rec.states[-1][0] == "disconnected", 2.0)
        assert rec.result("slow", "failed")
        link.execute(command("c-off", say="anyone?"))
        assert rec.result("c-off", "rejected")[2] == "robot not connected"
        assert lost < 1.0, lost

        robot.start()
        t0 = time.monotonic()
        assert link.wait_state("connected", 5.0)
        record_property("reconnect_s", round(time.monotonic() - t0, 3))
        record_property("loss_seen_s", round(lost, 3))
        robot.raise_event("FrontTactilTouched", 1.0)
        assert wait_for(lambda: rec.of("touch"))
        link.execute(command("c-back", say="back"))
        assert rec.result("c-back", "done")
        assert [s for s, _r in rec.states] == ["connected", "disconnected", "connected"]
    finally:
        link.close()


def test_first_connection_failure_is_reported_and_retried(qi_module):
    from pepper_pomdp.bridge_naoqi.robot.link import NaoqiLink

    rec = Recorder()
    port = free_port()
    link = NaoqiLink(url=f"tcp://127.0.0.1:{port}", **FAST)
    link.start(rec.on_observation, rec.on_result, rec.on_state)
    try:
        assert wait_for(lambda: rec.states, 3.0)
        assert rec.states[0][0] == "disconnected"
        link.execute(command("early", say="hi"))
        assert rec.result("early", "rejected")
        fake = FakeRobot(port=port).start()
        try:
            assert link.wait_state("connected", 3.0)
        finally:
            link.close()
            fake.stop()
    finally:
        link.close()


# --- against the virtual Pepper (bridge_naoqi.virtual) ------------------------------


def virtual_pepper_class():
    module = pytest.importorskip("pepper_pomdp.bridge_naoqi.virtual.pepper", reason="no virtual Pepper")
    return module.VirtualPepper


def shown(payload):
    return payload.get("metres", payload.get("band"))


@pytest.mark.parametrize("subscriber_fails", [False, True], ids=["subscriber", "subscriber-fails"])
def test_paper_scenario_on_the_virtual_pepper(qi_module, subscriber_fails, caplog):
    VirtualPepper = virtual_pepper_class()
    caplog.set_level("INFO", logger="bridge_naoqi.robot.sensing")
    with VirtualPepper(
        time_scale=0.1, autoplay="off", strict_sensors=True, first_person_id=17361, subscriber_fails=subscriber_fails
    ) as pepper:
        link, rec = start_link(
            pepper.url,
            vocabulary=["hello", "thank you", "goodbye"],
            sonar=True,
            sonar_poll_s=0.05,
            memory_poll_s=0.02,
            expression_poll_s=0.05,
        )
        try:
            pepper.play("paper")
            assert pepper.wait_scenario(timeout=10)
            # JustLeft comes 2 s (0.2 s here) after the user walked away; nobody raises an empty PeopleDetected.
            assert wait_for(lambda: "none" in [shown(p) for p in rec.of("distance") if p["sensor"] == "people"], 3.0)
            time.sleep(0.1)

            people = [shown(p) for p in rec.of("distance") if p["sensor"] == "people"]
            assert people == [3.0, 0.8, "none"]
            assert [(p["text"], p["confidence"]) for p in rec.of("speech")] == [
                ("hello", 0.5),
                ("thank you", 0.55),
            ]
            # stored by ALFaceCharacteristics with insertData, read by polling, reported once
            (emotion,) = rec.of("emotion")
            assert emotion["person"] == 17361 and emotion["scores"]["sad"] == 0.85
            (touch,) = rec.of("touch")  # FrontTactilTouched and TouchChanged: one pat
            assert touch["part"] == "head"
            seqs = [o["payload"]["seq"] for o in rec.observations]
            assert seqs == list(range(1, len(seqs) + 1))
            asr = [c.method for c in pepper.calls("ALSpeechRecognition") if c.method != "getSubscribersInfo"]
            assert asr == ["pause", "setVocabulary", "pause", "subscribe"]
            paths = set(link.sensing.paths.values())
            assert paths == ({"polling"} if subscriber_fails else {"subscriber"})
            if subscriber_fails:
                assert "WordRecognized: ALMemory.subscriber failed (ALMemory::subscriber" in caplog.text
                assert "Invalid signature" in caplog.text
            if subscriber_fails:
                return

            link.execute(command("v1", say="Hello!"))
            assert rec.result("v1", "done")
            link.execute(command("v2", say="Hi ^start(animations/Stand/Gestures/Hey_1)", animation="a/b"))
            assert rec.result("v2", "done")
            assert [c.args for c in pepper.calls("ALTextToSpeech", "say")] == [["Hello!"]]
            assert [c.args for c in pepper.calls("ALAnimationPlayer", "run")] == [["a/b"]]
            assert len(pepper.calls("ALAnimatedSpeech", "say")) == 1
            link.execute(command("v3", say="a rather long sentence " * 5))
            assert rec.result("v3", "started")
            link.stop_current()
            assert rec.result("v3", "failed")[2] == "stopped"
            assert wait_for(lambda: pepper.calls("ALTextToSpeech", "stopAll"))
        finally:
            link.close()
        assert [c.args for c in pepper.calls("ALSpeechRecognition", "unsubscribe")] == [["PepperPomdpBridge"]]


# --- Python 2.7 compatibility -------------------------------------------------------


# --- what NAOqi only stores, and people who leave quietly ------------------------------


def test_a_stored_sad_face_is_reported_within_the_polling_period(robot):
    link, rec = start_link(robot.url, expression_poll_s=0.1)
    try:
        robot.raise_event("PeoplePerception/PeopleDetected", [[1, 0], [[7, 0.9, 0.0, 0.0]]])
        assert wait_for(lambda: link.sensing.watched_people == (7,))
        time.sleep(0.2)
        stored = time.monotonic()
        robot.insert_data(events.expression_key(7), [0.05, 0.02, 0.03, 0.05, 0.85])  # no event
        assert wait_for(lambda: rec.of("emotion"), 2.0)
        assert time.monotonic() - stored < 0.1 + 0.15
        assert rec.of("emotion")[0]["scores"]["sad"] == 0.85
        # refreshed with the same scores: nothing new to report; changed: reported
        time.sleep(0.3)
        assert len(rec.of("emotion")) == 1
        robot.insert_data(events.expression_key(7), [0.1, 0.8, 0.05, 0.0, 0.05])
        assert wait_for(lambda: len(rec.of("emotion")) == 2, 2.0)
    finally:
        link.close()


def test_person_smiling_makes_the_bridge_read_at_once(robot):
    link, rec = start_link(robot.url, expression_poll_s=30.0)
    try:
        robot.raise_event("PeoplePerception/PeopleDetected", [[1, 0], [[7, 0.9, 0.0, 0.0]]])
        assert wait_for(lambda: rec.of("distance"))
        first_reads = len(robot.calls("ALMemory.getListData"))
        robot.insert_data(events.expression_key(7), [0.1, 0.85, 0.0, 0.0, 0.05])
        robot.raise_event("FaceCharacteristics/PersonSmiling", 7)
        assert wait_for(lambda: rec.of("emotion"), 2.0)
        assert len(robot.calls("ALMemory.getListData")) > first_reads
    finally:
        link.close()


@pytest.mark.parametrize(
    "leaving",
    [
        ("PeoplePerception/JustLeft", 7),
        ("PeoplePerception/PeopleList", []),
        None,  # nothing at all: the time without detection decides
    ],
    ids=["just-left", "people-list", "timeout"],
)
def test_the_user_leaving_is_seen_without_an_empty_people_detected(robot, leaving):
    link, rec = start_link(robot.url, people_timeout_s=0.5)
    try:
        robot.raise_event("PeoplePerception/PeopleDetected", [[1, 0], [[7, 0.9, 0.0, 0.0]]])
        assert wait_for(lambda: link.sensing.watched_people == (7,))
        robot.insert_data(events.expression_key(7), [0.05, 0.02, 0.03, 0.05, 0.85])
        assert wait_for(lambda: rec.of("emotion"))
        left = time.monotonic()
        if leaving is not None:
            robot.raise_event(*leaving)
        assert wait_for(lambda: [shown(p) for p in rec.of("distance")] == [0.9, "none"], 2.0)
        if leaving is None:
            assert time.monotonic() - left >= 0.45
        else:
            assert time.monotonic() - left < 0.4
        assert link.sensing.watched_people == ()
        # the person is gone: a later write to their key is stale, and not reported
        robot.insert_data(events.expression_key(7), [0.1, 0.8, 0.05, 0.0, 0.05])
        robot.raise_event("PeoplePerception/JustLeft", 7)  # a second sign of the same departure
        time.sleep(0.8)
        assert len(rec.of("emotion")) == 1
        assert [shown(p) for p in rec.of("distance")] == [0.9, "none"]  # reported once
    finally:
        link.close()


def test_person_ids_are_forgotten_on_reconnection(robot):
    link, rec = start_link(robot.url)
    try:
        robot.raise_event("PeoplePerception/PeopleDetected", [[1, 0], [[7, 0.9, 0.0, 0.0]]])
        assert wait_for(lambda: link.sensing.watched_people == (7,))
        robot.stop()
        assert wait_for(lambda: not link.connected, 2.0)
        robot.start()  # NAOqi restarted: its ids start afresh
        robot.insert_data("PeoplePerception/PeopleList", [3])
        assert link.wait_state("connected", 5.0)
        assert wait_for(lambda: link.sensing.watched_people == (3,), 2.0)
        robot.insert_data(events.expression_key(3), [0.05, 0.02, 0.03, 0.05, 0.85])
        assert wait_for(lambda: rec.of("emotion"), 2.0)
        assert rec.of("emotion")[0]["person"] == 3
    finally:
        link.close()


def test_keys_whose_subscriber_fails_are_polled(qi_module, caplog):
    caplog.set_level("INFO", logger="bridge_naoqi.robot.sensing")
    robot = FakeRobot(subscriber_fails=True).start()
    try:
        robot.insert_data("WordRecognized", ["<...> old <...>", 0.9])  # there before: not reported
        link, rec = start_link(robot.url, vocabulary=["hello"], memory_poll_s=0.02)
        try:
            assert link.sensing.paths[events.WORD_RECOGNIZED] == "polling"
            assert "0 ALMemory keys by subscriber, 11 by polling" in caplog.text
            robot.raise_event("WordRecognized", ["<...> hello <...>", 0.5])
            robot.raise_event("PeoplePerception/PeopleDetected", [[1, 0], [[7, 0.9, 0.0, 0.0]]])
            assert wait_for(lambda: rec.of("speech") and rec.of("distance"), 2.0)
            assert [p["text"] for p in rec.of("speech")] == ["hello"]
            time.sleep(0.2)
            assert len(rec.of("speech")) == 1  # read again and again, reported once
        finally:
            link.close()
    finally:
        robot.stop()
