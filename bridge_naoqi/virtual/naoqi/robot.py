"""``Robot``: the state the virtual Pepper's services share (journal, clock, memory,
voice, the people it perceives), and ``Timing``, how long its actions take.

Not a NAOqi module itself; each service module says which NAOqi behaviour it
imitates.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable
from typing import Any

from ..clock import Scheduler
from ..journal import Journal
from .common import Action
from .leds import DEFAULT_COLOURS
from .memory import MemoryStore
from .perception import People
from .speech import Voice, speech_text

__all__ = ["ASR_FAULTS", "DEFAULT_TIMING", "SENSOR_OWNERS", "Robot", "Timing"]

# Faults of ALSpeechRecognition to imitate (see ``speech``): none, a grammar left
# behind by an unclean exit, or a subscription refused.
ASR_FAULTS = (None, "grammar", "subscribe")
# What ALDialog subscribes to ALSpeechRecognition as while it runs.
DIALOG_SUBSCRIBER = "ALDialog"
# The subscriber of ALDialog that Autonomous Life's own dialogue is.
LIFE_DIALOG = "ALAutonomousLife"

# Which extractor must be subscribed for a key to be updated (with ``strict_sensors``).
SENSOR_OWNERS = [
    (r"WordRecognized|SpeechDetected|ALSpeechRecognition/.*", "ALSpeechRecognition"),
    (r"PeoplePerception/Person/\d+/ExpressionProperties", "ALFaceCharacteristics"),
    (r"PeoplePerception/.*|EngagementZones/.*", "ALPeoplePerception"),
    (r"Device/SubDeviceList/Platform/(Front|Back)/Sonar/.*|Sonar(Left|Right)(Detected|NothingDetected)", "ALSonar"),
]


class Timing:
    """How long the robot's actions take, in scenario seconds (multiplied by ``time_scale``)."""

    def __init__(
        self,
        speech_rate: float = 0.06,
        animation: float = 2.0,
        posture: float = 1.0,
        motion: float = 1.5,
        time_scale: float = 1.0,
    ) -> None:
        self.speech_rate = float(speech_rate)  # seconds per spoken character
        self.animation = float(animation)  # one ALAnimationPlayer.run / runTag / ^run
        self.posture = float(posture)  # goToPosture at speed 1.0 (slower speeds take longer)
        self.motion = float(motion)  # ALMotion.wakeUp / rest
        self.time_scale = float(time_scale)
        for name, value in vars(self).items():
            if not value >= 0:
                raise ValueError(f"timing {name} = {value!r} must be >= 0")
        if self.time_scale <= 0:
            raise ValueError(f"time_scale = {self.time_scale!r} must be > 0")

    def real(self, seconds: float) -> float:
        return seconds * self.time_scale

    def as_dict(self) -> dict[str, float]:
        return dict(vars(self))


DEFAULT_TIMING = Timing()


class Robot:
    """Everything the services share: journal, clock, memory, voice and the robot's state."""

    def __init__(
        self,
        timing: Timing | None = None,
        strict_asr: bool = True,
        strict_sensors: bool = False,
        journal: Journal | None = None,
        subscriber_fails: bool = False,
        first_person_id: int | None = None,
        autonomous_dialog: bool = False,
        asr_fault: str | None = None,
    ) -> None:
        if asr_fault not in ASR_FAULTS:
            raise ValueError(f"asr_fault = {asr_fault!r}: expected one of {', '.join(map(repr, ASR_FAULTS))}")
        self.timing = timing or Timing()
        self.strict_asr = strict_asr
        self.autonomous_dialog = autonomous_dialog
        self.asr_fault = asr_fault
        self.strict_sensors = strict_sensors
        self.subscriber_fails = subscriber_fails
        self.journal = journal if journal is not None else Journal()
        self.clock = Scheduler()
        self.memory = MemoryStore()
        self.voice = Voice(self)
        self.people = People(self, first_person_id)
        self.lock = threading.RLock()
        self._actions: set[Action] = set()
        self.on_subscribe: list[Callable[[str], object]] = []
        self.reset_state()
        self.life_changed()

    def reset_state(self) -> None:
        with self.lock:
            self.awake = True
            self.posture = "Stand"
            self.breath: dict[str, bool] = {"Body": True}
            self.tts_language = "English"
            self.tts_volume = 0.8
            self.tts_parameters: dict[str, float] = {"speed": 100.0, "pitchShift": 1.0, "volume": 80.0}
            self.body_language_mode = "contextual"
            self.asr_language = "English"
            self.asr_vocabulary: list[str] = []
            self.asr_word_spotting = False
            self.asr_paused = False
            self.asr_parameters: dict[str, float] = {}
            self.asr_audio_expression = True
            self.asr_visual_expression = True
            self.extractors: dict[str, dict[str, list[float]]] = {
                name: {} for name in ("ALSpeechRecognition", "ALSonar", "ALPeoplePerception", "ALFaceCharacteristics")
            }
            self.life_state = "solitary"
            self.leds: dict[str, int] = dict(DEFAULT_COLOURS)
            self.dialog_subscribers: set[str] = set()
            self.life_abilities: dict[str, bool] = {}
            self.awareness = True
            self.engagement_mode = "Unengaged"
            self.people_fast_mode = False
            self.people_range = 3.5
            self.postures_moving: set[Action] = set()
            self.animations: dict[Action, str] = {}

    # --- durations ---------------------------------------------------------------

    def speech_seconds(self, text: str, animated: bool = False) -> float:
        """Scenario seconds to say ``text``: characters x speech_rate / (speed / 100) + pauses."""
        spoken, pauses, markers = speech_text(text)
        with self.lock:
            speed = max(10.0, float(self.tts_parameters.get("speed", 100.0)))
        seconds = len(spoken) * self.timing.speech_rate * 100.0 / speed + pauses
        if animated:
            seconds += self.timing.animation * sum(1 for m, _a in markers if m in ("run", "runTag"))
        return seconds

    def later(self, seconds: float, action: Action, finish: Callable[[], Any]) -> Action:
        """Resolve ``action`` with ``finish()`` after ``seconds`` scenario seconds."""
        with self.lock:
            self._actions.add(action)

        def forget(_error: str | None) -> None:
            with self.lock:
                self._actions.discard(action)

        action.then(forget)

        def done() -> None:
            if not action.done:
                action.resolve(finish())

        action.timer = self.clock.call_later(self.timing.real(seconds), done)
        return action

    # --- sensors -------------------------------------------------------------------

    def sensor_blocked(self, key: str) -> str | None:
        """Why a real robot would not update ``key`` now (with ``strict_sensors``), else ``None``."""
        if not self.strict_sensors:
            return None
        for pattern, owner in SENSOR_OWNERS:
            if re.fullmatch(pattern, key):
                with self.lock:
                    if not self.extractors[owner]:
                        return f"{owner} has no subscriber"
                    if owner == "ALSpeechRecognition" and self.asr_paused:
                        return "ALSpeechRecognition is paused"
                return None
        return None

    def people_perceived(self) -> bool:
        """ALPeoplePerception runs: it has a subscriber, or ALBasicAwareness (on by default) uses it."""
        with self.lock:
            return bool(self.extractors["ALPeoplePerception"]) or self.awareness

    def faces_analysed(self) -> bool:
        """ALFaceCharacteristics runs only while it has a subscriber."""
        with self.lock:
            return bool(self.extractors["ALFaceCharacteristics"])

    def asr_running(self) -> bool:
        with self.lock:
            return bool(self.extractors["ALSpeechRecognition"]) and not self.asr_paused

    # --- the dialogue engine ----------------------------------------------------------

    def life_changed(self) -> None:
        """Autonomous Life's dialogue runs in its solitary and interactive states (with
        ``autonomous_dialog``), and stops in the disabled and safeguard states."""
        with self.lock:
            if self.autonomous_dialog and self.life_state in ("solitary", "interactive"):
                self.dialog_subscribers.add(LIFE_DIALOG)
            else:
                self.dialog_subscribers.discard(LIFE_DIALOG)
            self.dialog_changed()

    def dialog_changed(self) -> None:
        """ALDialog holds ALSpeechRecognition while it has a subscriber (call under the lock)."""
        with self.lock:
            if self.dialog_subscribers:
                self.extractors["ALSpeechRecognition"].setdefault(DIALOG_SUBSCRIBER, [30.0, 0.0])
            else:
                self.extractors["ALSpeechRecognition"].pop(DIALOG_SUBSCRIBER, None)

    def asr_holder(self) -> str | None:
        """The module whose topics ALSpeechRecognition listens for instead of its vocabulary."""
        with self.lock:
            return DIALOG_SUBSCRIBER if self.dialog_subscribers else None

    def subscribed(self, key: str) -> None:
        for listener in list(self.on_subscribe):
            listener(key)

    # --- life cycle ------------------------------------------------------------------

    def shutdown(self) -> None:
        self.people.stop()
        self.voice.cancel_all()
        self.clock.stop()
        with self.lock:
            actions = list(self._actions)
            self._actions.clear()
        for action in actions:
            action.fail("the virtual Pepper stopped")

    def state(self) -> dict[str, Any]:
        """A snapshot of the robot's state (for tests and ``VirtualPepperControl.state``)."""
        # Read before taking the robot's lock: People takes its own lock, then the robot's.
        people, visible = self.people.ids(), self.people.ids(visible_only=True)
        with self.lock:
            return {
                "awake": self.awake,
                "posture": self.posture,
                "moving": bool(self.postures_moving),
                "animations": sorted(self.animations.values()),
                "tts": {
                    "language": self.tts_language,
                    "volume": self.tts_volume,
                    "parameters": dict(self.tts_parameters),
                    "speaking": self.voice.speaking,
                    "queued": self.voice.pending,
                },
                "animatedSpeech": {"bodyLanguageMode": self.body_language_mode},
                "asr": {
                    "language": self.asr_language,
                    "vocabulary": list(self.asr_vocabulary),
                    "wordSpotting": self.asr_word_spotting,
                    "paused": self.asr_paused,
                    "running": bool(self.extractors["ALSpeechRecognition"]) and not self.asr_paused,
                    "subscribers": sorted(self.extractors["ALSpeechRecognition"]),
                },
                "extractors": {name: sorted(subs) for name, subs in self.extractors.items()},
                "autonomousLife": self.life_state,
                "dialog": {"subscribers": sorted(self.dialog_subscribers), "holdsAsr": bool(self.dialog_subscribers)},
                "asrFault": self.asr_fault,
                "leds": dict(self.leds),
                "basicAwareness": self.awareness,
                "memorySubscribers": self.memory.subscriber_count(),
                "legacySubscriptions": self.memory.legacy_subscriptions(),
                "people": people,
                "visiblePeople": visible,
                "subscriberFails": self.subscriber_fails,
            }
