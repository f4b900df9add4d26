"""What the robot hears and shows: the vocabulary on every route, deafness said, the eyes' feedback.

Against the virtual Pepper (real qi services on loopback) with its
ALSpeechRecognition faults, ALDialog holding the recogniser as Autonomous
Life's dialogue does, and its journaled ALLeds; the line protocol between
a ``LineServer`` and a ``LineProtoLink`` over real TCP.
"""

from __future__ import annotations

import threading
import time

import pytest

from tests.support.naoqi_robot import FAST, Recorder, command, wait_for


@pytest.fixture
def pepper_class(qi_module):
    module = pytest.importorskip("pepper_pomdp.bridge_naoqi.virtual.pepper", reason="no virtual Pepper")
    return module.VirtualPepper


class AsrRecorder(Recorder):
    def __init__(self):
        super().__init__()
        self.asr = []

    def on_asr(self, status):
        self.asr.append(status)

    def last(self, state, timeout=5.0):
        return wait_for(lambda: self.asr and self.asr[-1]["state"] == state and self.asr[-1], timeout)


def start(url, rec=None, **settings):
    from pepper_pomdp.bridge_naoqi.robot.link import NaoqiLink

    rec = rec or AsrRecorder()
    link = NaoqiLink(**dict(FAST, url=url, **settings))
    link.start(rec.on_observation, rec.on_result, rec.on_state, rec.on_asr)
    assert link.wait_state("connected", 5.0), rec.states
    return link, rec


def says(pepper, phrase, confidence=0.6):
    return pepper.user_does("User/Says", [phrase, confidence])


# --- the vocabulary, and deafness said --------------------------------------------------


def test_an_empty_vocabulary_is_deaf_until_one_comes(pepper_class, caplog):
    caplog.set_level("WARNING", logger="bridge_naoqi.robot.recognition")
    with pepper_class(time_scale=0.1, autoplay="off") as pepper:
        link, rec = start(pepper.url)
        try:
            assert rec.asr[0] == {"state": "deaf", "reason": rec.asr[0]["reason"], "words": 0}
            assert "no vocabulary" in rec.asr[0]["reason"]
            assert not pepper.calls("ALSpeechRecognition", "subscribe")
            assert not says(pepper, "hello").delivered
            assert caplog.text.count("speech recognition is deaf") == 1  # one line, not one per check
            assert "Traceback" not in caplog.text

            link.set_vocabulary(["hello", "thank you"])  # after start, from any thread
            status = rec.last("listening")
            assert status["words"] == 2, rec.asr
            assert pepper.robot.state()["asr"]["vocabulary"] == ["hello", "thank you"]
            assert says(pepper, "well hello there").delivered
            assert wait_for(lambda: rec.of("speech"))
            assert rec.of("speech")[0]["text"] == "hello"

            link.set_vocabulary(["goodbye"])  # a change is applied: pause, setVocabulary, pause
            assert wait_for(lambda: pepper.robot.state()["asr"]["vocabulary"] == ["goodbye"])

            def asr_methods():
                return [c.method for c in pepper.calls("ALSpeechRecognition") if c.method != "getSubscribersInfo"]

            assert wait_for(lambda: asr_methods()[-3:] == ["pause", "setVocabulary", "pause"]), asr_methods()
            methods = asr_methods()
            assert methods.count("subscribe") == 1
            # its status comes after the robot's calls: wait for it, not for the "listening" of before
            assert wait_for(lambda: rec.asr[-1]["state"] == "listening" and rec.asr[-1]["words"] == 1), rec.asr[-3:]
            with pytest.raises(ValueError, match="a vocabulary phrase must be a string"):
                link.set_vocabulary(["hello", 3])
            with pytest.raises(ValueError, match="a vocabulary is a list of phrases"):
                link.set_vocabulary("hello")
        finally:
            link.close()


def test_the_vocabulary_is_applied_again_on_every_reconnection(pepper_class):
    with pepper_class(time_scale=0.1, autoplay="off") as first:
        url = first.url
        link, rec = start(url)
        link.set_vocabulary(["hello"])
        assert rec.last("listening")
    try:
        assert rec.last("unknown")
        assert "disconnected" in rec.asr[-1]["reason"]
        port = int(url.rsplit(":", 1)[1])
        with pepper_class(f"tcp://127.0.0.1:{port}", time_scale=0.1, autoplay="off") as second:
            assert link.wait_state("connected", 5.0)
            assert rec.last("listening")
            assert second.robot.state()["asr"]["vocabulary"] == ["hello"]
            assert second.robot.state()["asr"]["subscribers"] == ["PepperPomdpBridge"]
    finally:
        link.close()


def test_a_grammar_left_behind_is_cleared_and_the_robot_listens(pepper_class):
    with pepper_class(time_scale=0.1, autoplay="off", asr_fault="grammar") as pepper:
        link, rec = start(pepper.url, vocabulary=["hello"])
        try:
            assert rec.last("listening")
            methods = [c.method for c in pepper.calls("ALSpeechRecognition") if c.method != "getSubscribersInfo"]
            assert methods[:5] == ["pause", "setVocabulary", "unsubscribe", "removeAllContext", "pause"]
            assert "deaf" not in [s["state"] for s in rec.asr]
        finally:
            link.close()


def test_a_refused_subscription_is_deaf_with_naoqis_reason(pepper_class, caplog):
    caplog.set_level("INFO", logger="bridge_naoqi.robot")
    with pepper_class(time_scale=0.1, autoplay="off", asr_fault="subscribe") as pepper:
        link, rec = start(pepper.url, vocabulary=["hello"])
        try:
            status = rec.last("deaf")
            assert status and "ALSpeechRecognition.subscribe refused" in status["reason"], rec.asr
            assert "reserved by another module" in status["reason"]
            assert not pepper.robot.state()["asr"]["paused"]  # not left paused for its other users
            assert "Traceback" not in caplog.text
        finally:
            link.close()


def test_autonomous_lifes_dialogue_holding_the_recogniser_is_deaf_until_it_stops(pepper_class, qi_module):
    with pepper_class(time_scale=0.1, autoplay="off", autonomous_dialog=True) as pepper:
        link, rec = start(pepper.url, vocabulary=["hello"], asr_check_s=0.2)
        try:
            status = rec.last("deaf")
            assert status and "ALDialog holds ALSpeechRecognition" in status["reason"], rec.asr
            assert "Autonomous Life: solitary" in status["reason"]
            assert not says(pepper, "hello").delivered  # ALDialog's topics are listened for, not ours

            session = qi_module.Session()
            session.connect(pepper.url)
            try:
                session.service("ALAutonomousLife").setState("disabled")  # what the reason advises
                assert rec.last("listening", 3.0), rec.asr
                assert says(pepper, "hello").delivered
                assert wait_for(lambda: rec.of("speech"))
                # and a dialogue application that starts later is seen within a check
                session.service("ALDialog").subscribe("SomeApp")
                assert rec.last("deaf", 3.0), rec.asr
                session.service("ALDialog").unsubscribe("SomeApp")
                assert rec.last("listening", 3.0), rec.asr
            finally:
                session.close()
        finally:
            link.close()


def test_the_virtual_peppers_control_turns_the_dialogue_and_the_faults_on(pepper_class, qi_module):
    with pepper_class(time_scale=0.1, autoplay="off") as pepper:
        link, rec = start(pepper.url, vocabulary=["hello"], asr_check_s=0.2)
        session = qi_module.Session()
        session.connect(pepper.url)
        try:
            control = session.service("VirtualPepperControl")
            assert rec.last("listening")
            control.setAutonomousDialog(True)  # Autonomous Life is solitary: its dialogue starts
            assert rec.last("deaf", 3.0)
            assert control.state()["dialog"] == {"subscribers": ["ALAutonomousLife"], "holdsAsr": True}
            control.setAutonomousDialog(False)
            assert rec.last("listening", 3.0)
            with pytest.raises(RuntimeError, match="unknown ASR fault 'bogus'"):
                control.setAsrFault("bogus")
            control.setAsrFault("subscribe")
            assert control.state()["asrFault"] == "subscribe"
            control.setAsrFault("")
            assert control.state()["asrFault"] is None
        finally:
            session.close()
            link.close()


# --- the eyes' feedback ---------------------------------------------------------------------


def fades(pepper):
    return [c for c in pepper.calls("ALLeds") if c.method == "fadeRGB"]


def test_the_eyes_show_at_once_that_a_phrase_or_a_touch_was_perceived(pepper_class):
    with pepper_class(time_scale=0.1, autoplay="off") as pepper:
        link, rec = start(pepper.url, vocabulary=["hello"], hear_feedback_s=0.2)
        try:
            assert rec.last("listening")
            heard = says(pepper, "hello", 0.6)
            assert wait_for(lambda: fades(pepper), 2.0)
            (fade,) = fades(pepper)
            assert fade.args == ["FaceLeds", 0x00FF00, pytest.approx(0.05)]
            assert fade.t - heard.t < 0.25, fade.t - heard.t  # feedback at once, not after the turn
            assert wait_for(lambda: pepper.calls("ALLeds", "reset"), 2.0)
            (reset,) = pepper.calls("ALLeds", "reset")
            assert reset.args == ["FaceLeds"] and 0.15 < reset.t - fade.t < 0.6
            assert pepper.robot.state()["leds"]["LeftFaceLeds"] == 0xFFFFFF  # back to default

            says(pepper, "hello", 0.1)  # below speech_min_confidence: not heard, no feedback
            time.sleep(0.3)
            assert len(fades(pepper)) == 1

            pressed = pepper.raise_event("RearTactilTouched", 1.0)
            assert wait_for(lambda: len(fades(pepper)) == 2, 2.0)
            assert fades(pepper)[1].t - pressed.t < 0.25
        finally:
            link.close()


def test_no_feedback_while_acting_nor_when_switched_off(pepper_class):
    with pepper_class(time_scale=1.0, autoplay="off") as pepper:
        link, rec = start(pepper.url, vocabulary=["hello"], hear_feedback_colour="#0000ff")
        try:
            assert rec.last("listening")
            link.execute(command("a1", say="a sentence that takes a while to say"))
            assert rec.result("a1", "started")
            says(pepper, "hello")
            assert wait_for(lambda: rec.of("speech"))  # heard and reported, but no feedback
            time.sleep(0.2)
            assert not fades(pepper)
            link.stop_current()
            assert rec.result("a1", "failed")
            assert wait_for(lambda: not link.actions.busy)
            says(pepper, "hello")
            assert wait_for(lambda: fades(pepper))
            assert fades(pepper)[0].args[1] == 0x0000FF
        finally:
            link.close()
    with pepper_class(time_scale=0.1, autoplay="off") as pepper:
        link, rec = start(pepper.url, vocabulary=["hello"], hear_feedback="off")
        try:
            assert rec.last("listening")
            says(pepper, "hello")
            assert wait_for(lambda: rec.of("speech"))
            time.sleep(0.2)
            assert not pepper.calls("ALLeds")
        finally:
            link.close()


def test_bad_feedback_settings_are_refused_by_name():
    from pepper_pomdp.bridge_naoqi.robot.config import RobotConfig

    with pytest.raises(ValueError, match="hear_feedback must be one of eyes, off"):
        RobotConfig(hear_feedback="nod")
    with pytest.raises(ValueError, match="a colour is '#rrggbb'"):
        RobotConfig(hear_feedback_colour="greenish")
    assert RobotConfig(hear_feedback_colour=0x123456).hear_feedback_colour == 0x123456


# --- over the line protocol -------------------------------------------------------------------


def test_the_line_protocol_carries_the_vocabulary_and_the_asr_status(pepper_class):
    from pepper_pomdp.bridge_naoqi.robot.lineproto import LineProtoLink
    from pepper_pomdp.bridge_naoqi.robot.link import NaoqiLink
    from pepper_pomdp.bridge_naoqi.robot.server import LineServer

    with pepper_class(time_scale=0.1, autoplay="off") as pepper:
        server = LineServer(NaoqiLink(**dict(FAST, url=pepper.url)))  # the robot side knows no words
        host, port = server.listen("127.0.0.1", 0)
        server.start()
        threading.Thread(target=server.serve_tcp, daemon=True).start()
        rec = AsrRecorder()
        client = LineProtoLink(host, port, reconnect_initial_s=0.05, reconnect_max_s=0.2)
        client.set_vocabulary(["hello", "thank you"])  # before start: sent once connected
        client.start(rec.on_observation, rec.on_result, rec.on_state, rec.on_asr)
        try:
            assert wait_for(lambda: client.connected, 5.0)
            status = rec.last("listening")
            assert status == {"state": "listening", "reason": status["reason"], "words": 2}, rec.asr
            assert says(pepper, "thank you").delivered
            assert wait_for(lambda: rec.of("speech"))

            client.set_vocabulary([])  # the bus side's word is the robot side's law
            assert rec.last("deaf")["words"] == 0
            client.set_vocabulary(["goodbye"])
            # its status comes after the robot's calls: wait for it, not for the "listening" of before
            assert wait_for(lambda: rec.asr[-1]["state"] == "listening" and rec.asr[-1]["words"] == 1), rec.asr[-3:]

            for bad in ("hello", [1, 2], None):  # refused, with an error line; the words stay
                client._send({"type": "vocabulary", "words": bad})
            time.sleep(0.3)
            assert pepper.robot.state()["asr"]["vocabulary"] == ["goodbye"]
            assert rec.asr[-1]["state"] == "listening"

            server.close()  # the robot side goes: what the robot hears is unknown
            status = rec.last("unknown")
            assert status and "robot side link lost" in status["reason"] and status["words"] == 1

            # a new robot side, knowing no words, on the same port: the vocabulary is sent again
            server = LineServer(NaoqiLink(**dict(FAST, url=pepper.url)))
            server.listen(host, port)
            server.start()
            threading.Thread(target=server.serve_tcp, daemon=True).start()
            # its status comes after the robot's calls: wait for it, not for the "listening" of before
            assert wait_for(lambda: rec.asr[-1]["state"] == "listening" and rec.asr[-1]["words"] == 1), rec.asr[-3:]
            assert server.link.sensing.recognition.words == ["goodbye"]
        finally:
            client.close()
            server.close()
