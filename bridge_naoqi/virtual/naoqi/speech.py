"""Speech: ALTextToSpeech, ALAnimatedSpeech and ALSpeechRecognition.

- "ALTextToSpeech API" (http://doc.aldebaran.com/2-5/naoqi/audio/altexttospeech-api.html):
  ``say`` blocks until the text is spoken; utterances queue, one at a time;
  ``stopAll`` interrupts them (their ``say`` returns normally); the events
  ``ALTextToSpeech/TextStarted``, ``TextDone``, ``CurrentSentence`` and
  ``Status`` are raised as it goes; ``\\pau=500\\``-style tags are not spoken.
- "ALAnimatedSpeech API" (http://doc.aldebaran.com/2-5/naoqi/audio/alanimatedspeech-api.html):
  the same voice, with ``^start(animation)`` / ``^run(animation)`` markers.
- "ALSpeechRecognition API" (http://doc.aldebaran.com/2-5/naoqi/audio/alspeechrecognition-api.html):
  an extractor; it recognises only while subscribed and not paused
  (``pause(True)``); ``setVocabulary(words, wordSpotting)`` while the engine
  runs fails (on a 2.5 robot with "A grammar named modifiable_grammar
  already exists", also left behind by an unclean exit); ``WordRecognized``
  is raised as ``[phrase, confidence, ...]``, and with word spotting the
  phrase is wrapped as ``"<...> hello <...>"``. A phrase outside the
  vocabulary is never recognised. Word-spotting confidences are commonly
  0.4-0.65 (robot teams set thresholds of 0.3-0.5); the scenario sets them.
- "ALSpeechRecognition" (http://doc.aldebaran.com/2-8/naoqi/audio/alspeechrecognition.html):
  "a low level module [...] fully integrated in ALDialog". While ALDialog
  runs (``Robot.dialog_subscribers``: a dialogue application, or
  Autonomous Life's own dialogue, see ``life``) it is subscribed to
  ALSpeechRecognition as ``ALDialog`` (``getSubscribersInfo`` lists it),
  its topics are what is recognised (not the vocabulary another client
  set), and ``setVocabulary`` fails with the error robot teams report when
  ALDialog holds the engine ("A grammar named modifiable_grammar already
  exists"), paused or not; ``removeAllContext`` does not free it.

Faults (``Robot.asr_fault``), as robot teams report them: ``"grammar"``, a
grammar left behind by an unclean exit: ``setVocabulary`` fails with the
same error until ``unsubscribe`` or ``removeAllContext`` clears it;
``"subscribe"``, a subscription refused (a plausible case NAOqi does not
document: the recogniser reserved by another module), ``subscribe`` fails.
"""

from __future__ import annotations

import functools
import re
import threading
from collections import deque
from typing import TYPE_CHECKING, Any

import qi

from .common import (
    Action,
    Extractor,
    NaoqiError,
    Service,
    as_flag,
    as_number,
    as_text,
    as_texts,
    naoqi,
)

if TYPE_CHECKING:
    from .robot import Robot

__all__ = [
    "GRAMMAR_EXISTS",
    "LANGUAGES",
    "ALAnimatedSpeech",
    "ALSpeechRecognition",
    "ALTextToSpeech",
    "Voice",
    "recognise",
    "speech_text",
]

LANGUAGES = ("English", "French", "German", "Italian", "Japanese", "Spanish", "Chinese", "Dutch")
BODY_LANGUAGE_MODES = ("disabled", "random", "contextual")


_TTS_TAG = re.compile(r"\\\\?[a-z]+=[^\\]*\\\\?")
_PAUSE = re.compile(r"\\\\?pau=(\d+)\\\\?")
_MARKER = re.compile(r"\^([A-Za-z]+)\(([^)]*)\)")


def speech_text(text: str) -> tuple[str, float, list[tuple[str, str]]]:
    """``(spoken text, pauses in s, [(marker, argument), ...])`` of a say's text.

    TTS tags (``\\\\pau=500\\\\``, ``\\\\rspd=120\\\\``) and ALAnimatedSpeech
    markers (``^start(animations/...)``, ``^run(...)``) are not spoken.
    """
    pauses = sum(int(ms) for ms in _PAUSE.findall(text)) / 1000.0
    markers = [(m.group(1), m.group(2).strip()) for m in _MARKER.finditer(text)]
    spoken = _MARKER.sub(" ", text)
    spoken = _TTS_TAG.sub(" ", spoken)
    spoken = re.sub(r"\s+", " ", spoken).strip()
    return spoken, pauses, markers


class _Utterance:
    __slots__ = ("action", "duration", "id", "service", "text")

    def __init__(self, id_: int, text: str, duration: float, service: str, action: Action) -> None:
        self.id = id_
        self.text = text
        self.duration = duration
        self.service = service
        self.action = action


class Voice:
    """ALTextToSpeech's queue, shared with ALAnimatedSpeech: one utterance at a time, in order."""

    def __init__(self, robot: Robot) -> None:
        self._robot = robot
        self._lock = threading.Lock()
        self._queue: deque[_Utterance] = deque()
        self._current: _Utterance | None = None
        self._next_id = 1

    def speak(self, text: str, seconds: float, service: str) -> Action:
        action = Action()
        with self._lock:
            utterance = _Utterance(self._next_id, text, seconds, service, action)
            self._next_id += 1
            self._queue.append(utterance)
        self._robot.memory.put("ALTextToSpeech/Status", [utterance.id, "enqueued"], True)
        self._advance()
        return action

    @property
    def speaking(self) -> str | None:
        with self._lock:
            return None if self._current is None else self._current.text

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._queue)

    def stop_all(self) -> int:
        """Interrupt the current utterance and drop the queued ones; their say() return normally."""
        with self._lock:
            stopped = ([self._current] if self._current is not None else []) + list(self._queue)
            current, self._current = self._current, None
            self._queue.clear()
        memory = self._robot.memory
        for utterance in stopped:
            memory.put("ALTextToSpeech/Status", [utterance.id, "stopped"], True)
            utterance.action.resolve(None)
        if current is not None:
            memory.put("ALTextToSpeech/TextInterrupted", 1, True)
            memory.put("ALTextToSpeech/TextStarted", 0, True)
            memory.put("ALTextToSpeech/TextDone", 1, True)
        self._advance()
        return len(stopped)

    def _advance(self) -> None:
        with self._lock:
            if self._current is not None or not self._queue:
                return
            utterance = self._current = self._queue.popleft()
        memory = self._robot.memory
        memory.put("ALTextToSpeech/TextDone", 0, True)
        memory.put("ALTextToSpeech/CurrentSentence", utterance.text, True)
        memory.put("ALTextToSpeech/TextStarted", 1, True)
        memory.put("ALTextToSpeech/Status", [utterance.id, "started"], True)
        utterance.action.timer = self._robot.clock.call_later(
            self._robot.timing.real(utterance.duration), functools.partial(self._finished, utterance)
        )

    def _finished(self, utterance: _Utterance) -> None:
        with self._lock:
            if self._current is not utterance:
                return  # stopped meanwhile
            self._current = None
        memory = self._robot.memory
        memory.put("ALTextToSpeech/TextStarted", 0, True)
        memory.put("ALTextToSpeech/TextDone", 1, True)
        memory.put("ALTextToSpeech/Status", [utterance.id, "done"], True)
        utterance.action.resolve(None)
        self._advance()

    def cancel_all(self) -> None:
        """At shutdown: end every say with an error."""
        with self._lock:
            stopped = ([self._current] if self._current is not None else []) + list(self._queue)
            self._current = None
            self._queue.clear()
        for utterance in stopped:
            utterance.action.fail("ALTextToSpeech::say\n\tthe virtual Pepper stopped")


class Languages:
    """setLanguage / getLanguage / getAvailableLanguages, as ALTextToSpeech and ALSpeechRecognition both have.

    Each keeps its own language on the robot, in the attribute ``_language_attribute`` names.
    """

    _language_attribute = ""
    _robot: Robot

    @naoqi("v", "s")
    def setLanguage(self, language: Any) -> None:
        language = as_text(language, "language")
        if language not in LANGUAGES:
            raise NaoqiError(f'Language "{language}" is not available')
        with self._robot.lock:
            setattr(self._robot, self._language_attribute, language)

    @naoqi("s")
    def getLanguage(self) -> str:
        return str(getattr(self._robot, self._language_attribute))

    @naoqi("[s]")
    def getAvailableLanguages(self) -> list[str]:
        return list(LANGUAGES)


@qi.multiThreaded()
class ALTextToSpeech(Languages, Service):
    _service = "ALTextToSpeech"
    _language_attribute = "tts_language"

    @naoqi("v", "s")
    def say(self, text: Any) -> Action:
        text = as_text(text, "text")
        return self._robot.voice.speak(text, self._robot.speech_seconds(text), self._service)

    @naoqi("v", "ss", name="say")
    def say_language(self, text: Any, language: Any) -> Action:
        text = as_text(text, "text")
        if as_text(language, "language") not in LANGUAGES:
            raise NaoqiError(f'Language "{language}" is not available')
        return self._robot.voice.speak(text, self._robot.speech_seconds(text), self._service)

    @naoqi("v")
    def stopAll(self) -> None:
        self._robot.voice.stop_all()

    @naoqi("v", "f")
    def setVolume(self, volume: Any) -> None:
        volume = as_number(volume, "volume")
        if not 0.0 <= volume <= 1.0:
            raise NaoqiError(f"volume {volume} must be between 0.0 and 1.0")
        with self._robot.lock:
            self._robot.tts_volume = volume
            self._robot.tts_parameters["volume"] = volume * 100.0

    @naoqi("f")
    def getVolume(self) -> float:
        return self._robot.tts_volume

    @naoqi("v", "sf")
    def setParameter(self, name: Any, value: Any) -> None:
        name, value = as_text(name, "parameter"), as_number(value, "value")
        if name == "speed" and not 50.0 <= value <= 400.0:
            raise NaoqiError(f"speed {value} must be between 50 and 400")
        with self._robot.lock:
            self._robot.tts_parameters[name] = value

    @naoqi("f", "s")
    def getParameter(self, name: Any) -> float:
        name = as_text(name, "parameter")
        with self._robot.lock:
            if name not in self._robot.tts_parameters:
                raise NaoqiError(f'unknown parameter "{name}"')
            return self._robot.tts_parameters[name]


@qi.multiThreaded()
class ALAnimatedSpeech(Service):
    _service = "ALAnimatedSpeech"

    @naoqi("v", "s")
    def say(self, text: Any) -> Action:
        text = as_text(text, "text")
        return self._robot.voice.speak(text, self._robot.speech_seconds(text, animated=True), self._service)

    @naoqi("v", "sm", name="say")
    def say_configuration(self, text: Any, configuration: Any) -> Action:
        text = as_text(text, "text")
        if not isinstance(configuration, (dict, list, tuple)):
            raise NaoqiError(f"configuration must be a map, got {configuration!r}")
        return self._robot.voice.speak(text, self._robot.speech_seconds(text, animated=True), self._service)

    @naoqi("v", "I")
    def setBodyLanguageMode(self, mode: Any) -> None:
        index = int(as_number(mode, "mode"))
        if not 0 <= index < len(BODY_LANGUAGE_MODES):
            raise NaoqiError(f"body language mode {index} must be 0, 1 or 2")
        with self._robot.lock:
            self._robot.body_language_mode = BODY_LANGUAGE_MODES[index]

    @naoqi("v", "s")
    def setBodyLanguageModeFromStr(self, mode: Any) -> None:
        mode = as_text(mode, "mode")
        if mode not in BODY_LANGUAGE_MODES:
            raise NaoqiError(f'body language mode "{mode}" must be one of {", ".join(BODY_LANGUAGE_MODES)}')
        with self._robot.lock:
            self._robot.body_language_mode = mode

    @naoqi("I")
    def getBodyLanguageMode(self) -> int:
        return BODY_LANGUAGE_MODES.index(self._robot.body_language_mode)

    @naoqi("s")
    def getBodyLanguageModeToStr(self) -> str:
        return self._robot.body_language_mode


GRAMMAR_EXISTS = 'NuanceContext::addContext\n\tA grammar named "modifiable_grammar" already exists.'
ENGINE_RESERVED = "the speech recognition engine is reserved by another module"


@qi.multiThreaded()
class ALSpeechRecognition(Languages, Extractor):
    """ASR with the real one's trap: setVocabulary while it runs (subscribed, not paused) fails."""

    _service = "ALSpeechRecognition"
    _language_attribute = "asr_language"

    @naoqi("v", "b")
    def pause(self, paused: Any) -> None:
        with self._robot.lock:
            self._robot.asr_paused = as_flag(paused, "paused")

    @naoqi("v", "[s]b")
    def setVocabulary(self, words: Any, word_spotting: Any) -> None:
        words, spotting = as_texts(words, "vocabulary"), as_flag(word_spotting, "wordSpotting")
        robot = self._robot
        if robot.asr_holder() is not None or robot.asr_fault == "grammar":
            raise NaoqiError(GRAMMAR_EXISTS)
        if robot.strict_asr and robot.asr_running():
            raise NaoqiError(GRAMMAR_EXISTS)
        with robot.lock:
            robot.asr_vocabulary = words
            robot.asr_word_spotting = spotting

    @naoqi("[s]")
    def getVocabulary(self) -> list[str]:
        with self._robot.lock:
            return list(self._robot.asr_vocabulary)

    @naoqi("v", "b")
    def setAudioExpression(self, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.asr_audio_expression = as_flag(enabled, "enabled")

    @naoqi("v", "b")
    def setVisualExpression(self, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.asr_visual_expression = as_flag(enabled, "enabled")

    @naoqi("v", "sf")
    def setParameter(self, name: Any, value: Any) -> None:
        with self._robot.lock:
            self._robot.asr_parameters[as_text(name, "parameter")] = as_number(value, "value")

    @naoqi("f", "s")
    def getParameter(self, name: Any) -> float:
        name = as_text(name, "parameter")
        with self._robot.lock:
            if name not in self._robot.asr_parameters:
                raise NaoqiError(f'unknown parameter "{name}"')
            return self._robot.asr_parameters[name]

    @naoqi("v")
    def removeAllContext(self) -> None:
        with self._robot.lock:
            self._robot.asr_vocabulary = []
            if self._robot.asr_fault == "grammar":
                self._robot.asr_fault = None

    @naoqi("v", "s")
    def subscribe(self, name: Any) -> None:
        name = as_text(name, "name")
        if self._robot.asr_fault == "subscribe":
            raise NaoqiError(ENGINE_RESERVED)
        with self._robot.lock:
            self._robot.extractors[self._service][name] = [30.0, 0.0]

    @naoqi("v", "s")
    def unsubscribe(self, name: Any) -> None:
        with self._robot.lock:
            self._robot.extractors[self._service].pop(as_text(name, "name"), None)
            if self._robot.asr_fault == "grammar":
                self._robot.asr_fault = None


def _words(text: str) -> str:
    return " ".join(re.sub(r"[^\w\s']+", " ", text.lower()).split())


def recognise(robot: Robot, said: str, confidence: float) -> tuple[list[Any] | None, str | None]:
    """What ALSpeechRecognition raises when the user says ``said``: ``(WordRecognized value, None)``,
    or ``(None, why nothing)`` (not running, or no vocabulary entry in what was said).

    With word spotting, the longest vocabulary entry found as whole words in
    ``said`` is recognised, wrapped in ``<...>`` markers; without it, ``said``
    must be a vocabulary entry.
    """
    holder = robot.asr_holder()
    if holder is not None:
        return None, f"{holder} holds ALSpeechRecognition: its topics, not the vocabulary, are listened for"
    with robot.lock:
        running = bool(robot.extractors["ALSpeechRecognition"]) and not robot.asr_paused
        paused = robot.asr_paused
        vocabulary = list(robot.asr_vocabulary)
        spotting = robot.asr_word_spotting
    if not running:
        return None, "ALSpeechRecognition is paused" if paused else "ALSpeechRecognition has no subscriber"
    heard = _words(said)
    entries = sorted(vocabulary, key=len, reverse=True)
    if spotting:
        for entry in entries:
            if f" {_words(entry)} " in f" {heard} ":
                return [f"<...> {entry} <...>", float(confidence)], None
    else:
        for entry in entries:
            if _words(entry) == heard:
                return [entry, float(confidence)], None
    return None, f"{said!r} holds no word of the vocabulary"
