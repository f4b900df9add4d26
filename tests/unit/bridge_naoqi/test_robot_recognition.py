"""The robot side's speech recognition set-up and status, against recognisers that fail as NAOqi's do.

``Recognition`` only calls a proxy's methods, so plain objects stand in for
ALSpeechRecognition here (no qi): each failure robot teams report, one by one.
"""

from __future__ import annotations

import pytest

from pepper_pomdp.bridge_naoqi.robot.config import RobotConfig, check_vocabulary, colour_code
from pepper_pomdp.bridge_naoqi.robot.recognition import Recognition

GRAMMAR = 'ALSpeechRecognition::setVocabulary\n\tNuanceContext::addContext\n\tA grammar named "modifiable_grammar" already exists.'


class Asr:
    """An ALSpeechRecognition proxy: calls journaled, failures on demand."""

    def __init__(self, *, grammar_stays=False, subscribers=None, no_info=False):
        self.calls = []
        self.grammar_stays = grammar_stays
        self.subscribers = list(subscribers or [])
        self.no_info = no_info
        self.paused = False

    def _note(self, *call):
        self.calls.append(call)

    def pause(self, flag):
        self._note("pause", flag)
        self.paused = flag

    def setLanguage(self, language):
        self._note("setLanguage", language)

    def setVocabulary(self, words, spotting):
        self._note("setVocabulary", list(words), spotting)
        if self.grammar_stays:
            raise RuntimeError(GRAMMAR)

    def subscribe(self, name):
        self._note("subscribe", name)
        self.subscribers.append(name)

    def unsubscribe(self, name):
        self._note("unsubscribe", name)
        if name in self.subscribers:
            self.subscribers.remove(name)

    def removeAllContext(self):
        self._note("removeAllContext")

    def getSubscribersInfo(self):
        if self.no_info:
            raise RuntimeError("ALSpeechRecognition::getSubscribersInfo\n\tmethod not found")
        return [[name, 30, 0.0] for name in self.subscribers]

    def names(self):
        return [c[0] for c in self.calls]


class Session:
    def __init__(self, asr):
        self.asr = asr

    def service(self, name):
        if name == "ALSpeechRecognition":
            return self.asr
        if name == "ALAutonomousLife":
            return Life()
        raise RuntimeError(f"no {name}")


class Life:
    def getState(self):
        return "interactive"


class Connection:
    connected = True

    def __init__(self, session):
        self._session = session

    def add_listener(self, *_args):
        pass

    def service(self, name):
        return self._session.service(name)

    def check_error(self, _error):
        return False


def recognition(asr, **settings):
    statuses = []
    config = RobotConfig(**settings)
    rec = Recognition(config, Connection(Session(asr)), statuses.append)
    return rec, statuses


def test_a_grammar_that_stays_is_deaf_with_naoqis_words_and_the_engine_is_not_left_paused(caplog):
    caplog.set_level("WARNING", logger="bridge_naoqi.robot.recognition")
    asr = Asr(grammar_stays=True)
    rec, statuses = recognition(asr, vocabulary=["hello"])
    rec.on_connected(Session(asr))
    assert asr.names() == [
        "pause",
        "setVocabulary",
        "unsubscribe",
        "removeAllContext",
        "pause",
        "setVocabulary",
        "pause",
    ]
    assert asr.paused is False
    status = statuses[-1]
    assert status["state"] == "deaf" and status["words"] == 1
    assert "ALSpeechRecognition.setVocabulary refused: ALSpeechRecognition::setVocabulary" in status["reason"]
    assert "modifiable_grammar" in status["reason"] and "such as ALDialog's" in status["reason"]
    assert "\n" not in status["reason"]
    assert caplog.text.count("speech recognition is deaf") == 1
    assert "Traceback" not in caplog.text


def test_dialog_holding_the_recogniser_is_deaf_and_left_alone():
    asr = Asr(subscribers=["ALDialog"])
    rec, statuses = recognition(asr, vocabulary=["hello", "goodbye"])
    rec.on_connected(Session(asr))
    assert asr.calls == []  # ALDialog's grammar is not touched
    assert statuses[-1]["state"] == "deaf"
    assert "ALDialog holds ALSpeechRecognition (Autonomous Life: interactive)" in statuses[-1]["reason"]
    asr.subscribers.remove("ALDialog")  # the dialogue stops: the next check applies the vocabulary
    rec._refresh()
    assert statuses[-1] == {"state": "listening", "reason": "2 phrase(s), word spotting on", "words": 2}
    assert asr.names() == ["pause", "setVocabulary", "pause", "subscribe"]


def test_a_recogniser_that_does_not_list_its_subscribers_is_trusted():
    asr = Asr(no_info=True)
    rec, statuses = recognition(asr, vocabulary=["hello"], word_spotting=False, asr_language="English")
    rec.on_connected(Session(asr))
    assert asr.calls == [
        ("pause", True),
        ("setLanguage", "English"),
        ("setVocabulary", ["hello"], False),
        ("pause", False),
        ("subscribe", "PepperPomdpBridge"),
    ]
    assert statuses[-1]["state"] == "listening"
    rec._refresh()  # nothing changed: nothing is called again, nothing reported again
    assert len(asr.calls) == 5 and len(statuses) == 2


def test_a_subscription_lost_behind_its_back_is_made_again():
    asr = Asr()
    rec, statuses = recognition(asr, vocabulary=["hello"])
    rec.on_connected(Session(asr))
    asr.subscribers.clear()  # e.g. another client's unsubscribe with our name
    rec._refresh()
    assert asr.names()[-1] == "subscribe" and asr.names().count("subscribe") == 2
    assert statuses[-1]["state"] == "listening"


def test_an_emptied_vocabulary_unsubscribes_and_is_deaf():
    asr = Asr()
    rec, statuses = recognition(asr, vocabulary=["hello"])
    rec.on_connected(Session(asr))
    rec.set_vocabulary([])
    rec._refresh()
    assert asr.names()[-1] == "unsubscribe"
    assert statuses[-1]["state"] == "deaf" and "no vocabulary" in statuses[-1]["reason"]
    assert [s["state"] for s in statuses] == ["unknown", "listening", "deaf"]


def test_the_status_before_any_connection():
    _, statuses = recognition(Asr())
    assert statuses == [{"state": "deaf", "reason": statuses[0]["reason"], "words": 0}]
    _, statuses = recognition(Asr(), vocabulary="hello, thank you")
    assert statuses == [{"state": "unknown", "reason": "not connected to the robot yet", "words": 2}]


def test_vocabularies_and_colours_are_checked():
    assert check_vocabulary([" hello ", "hello", "", "thank you"]) == ["hello", "thank you"]
    assert check_vocabulary("a,b") == ["a", "b"]
    with pytest.raises(ValueError, match="a vocabulary is a list of phrases, got str"):
        check_vocabulary("a,b", allow_text=False)
    with pytest.raises(ValueError, match="got NoneType None"):
        check_vocabulary(None)
    with pytest.raises(ValueError, match="phrase must be a string, got int 3"):
        check_vocabulary(["a", 3])
    assert colour_code("#00FF00") == 0x00FF00 == colour_code("0x00ff00") == colour_code(65280)
    for bad in ("#fff", "green", -1, 0x1000000, 1.5, None):
        with pytest.raises(ValueError, match="a colour is"):
            colour_code(bad)
