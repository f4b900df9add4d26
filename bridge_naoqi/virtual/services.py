"""The NAOqi 2.5 services of the virtual Pepper, as ``qi`` objects.

Each service is a plain Python class registered on a ``qi.Session``; its
public methods carry the names and signatures of the real ones (see
``naoqi``), every call goes to the journal, and calls that take time on a
robot (``say``, ``run``, ``goToPosture``, ``wakeUp``...) return a
``qi.Future`` set by the robot's clock, so that no libqi thread sleeps
and a long ``say`` never delays ``ALMemory``. Errors are returned as
failed futures whose text reads like NAOqi's
(``ALMemory::getData\\n\\tData value "X" does not exist``).

Only the public methods of these classes are NAOqi methods: libqi binds
every callable attribute, even ``_private`` ones, so the logic lives on
``Robot`` and friends, not on the service classes.
"""

from __future__ import annotations

import functools
import re
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from typing import Any

import qi

from .clock import Scheduler, Timer
from .journal import Journal, plain

__all__ = [
    "DEFAULT_TIMING",
    "SERVICE_CLASSES",
    "Action",
    "NaoqiError",
    "Robot",
    "Timing",
    "speech_text",
]

NAOQI_VERSION = "2.5.5.5"
POSTURES = ("Stand", "StandInit", "StandZero", "Crouch")
LANGUAGES = ("English", "French", "German", "Italian", "Japanese", "Spanish", "Chinese", "Dutch")
LIFE_STATES = ("solitary", "interactive", "disabled", "safeguard")
BODY_LANGUAGE_MODES = ("disabled", "random", "contextual")

# Keys a real Pepper has from boot; getData on them does not fail.
INITIAL_DATA = {
    "RobotConfig/Body/Type": "juliette",
    "Device/SubDeviceList/Platform/Front/Sonar/Sensor/Value": 5.0,
    "Device/SubDeviceList/Platform/Back/Sonar/Sensor/Value": 5.0,
    "PeoplePerception/PeopleList": [],
    "PeoplePerception/VisiblePeopleList": [],
    "ALTextToSpeech/TextDone": 1,
    "ALTextToSpeech/TextStarted": 0,
}

# Which extractor must be subscribed for a key to be updated (with ``strict_sensors``).
SENSOR_OWNERS = [
    (r"WordRecognized|SpeechDetected|ALSpeechRecognition/.*", "ALSpeechRecognition"),
    (r"PeoplePerception/Person/\d+/ExpressionProperties", "ALFaceCharacteristics"),
    (r"PeoplePerception/.*|EngagementZones/.*", "ALPeoplePerception"),
    (r"Device/SubDeviceList/Platform/(Front|Back)/Sonar/.*|Sonar(Left|Right)(Detected|NothingDetected)",
     "ALSonar"),
]


class Timing:
    """How long the robot's actions take, in scenario seconds (multiplied by ``time_scale``)."""

    def __init__(self, speech_rate: float = 0.06, animation: float = 2.0, posture: float = 1.0,
                 motion: float = 1.5, time_scale: float = 1.0) -> None:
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


class NaoqiError(Exception):
    """Raised by a service method: returned to the client as a failed future."""


def failed(message: str) -> qi.Future:
    promise = qi.Promise()
    promise.setError(message)
    return promise.future()


class Action:
    """A call that ends later: its ``qi.Future``, set once by ``resolve`` or ``fail``."""

    def __init__(self) -> None:
        self._promise = qi.Promise()
        self._lock = threading.Lock()
        self._done = False
        self._callbacks: list[Callable[[str | None], object]] = []
        self.timer: Timer | None = None

    def future(self) -> qi.Future:
        return self._promise.future()

    @property
    def done(self) -> bool:
        return self._done

    def then(self, callback: Callable[[str | None], object]) -> None:
        """``callback(error_or_None)`` once the action is over (at once if it is)."""
        with self._lock:
            if not self._done:
                self._callbacks.append(callback)
                return
        callback(None)

    def resolve(self, value: Any = None) -> bool:
        return self._finish(value, None)

    def fail(self, message: str) -> bool:
        return self._finish(None, message)

    def _finish(self, value: Any, error: str | None) -> bool:
        with self._lock:
            if self._done:
                return False
            self._done = True
            callbacks, self._callbacks = self._callbacks, []
        if self.timer is not None:
            self.timer.cancel()
        for callback in callbacks:
            callback(error)
        if error is None:
            self._promise.setValue(value)
        else:
            self._promise.setError(error)
        return True


def _arity(signature: str) -> int:
    """The number of top-level types in a qi signature body (``"s[s]b"`` is 3)."""
    depth = count = 0
    for char in signature:
        if char in "[{(<":
            if depth == 0:
                count += 1
            depth += 1
        elif char in "]})>":
            depth -= 1
        elif depth == 0:
            count += 1
    return count


def naoqi(returns: str = "v", params: str = "", name: str | None = None) -> Callable[[Callable], Callable]:
    """Make a method a NAOqi method: qi signature ``name::(params)`` returning ``returns``, journaled.

    The method may return a value, an ``Action`` (its future is what the
    client waits for) or raise ``NaoqiError`` (a failed future with text
    ``Service::method\\n\\t<message>``).
    """

    def decorate(function: Callable) -> Callable:
        method = name or function.__name__
        wanted = function.__code__.co_argcount - 1
        if _arity(params) != wanted:
            raise TypeError(f"{function.__qualname__}: signature ({params}) does not fit {wanted} arguments")

        @functools.wraps(function)
        def wrapper(self: _Service, *args: Any) -> Any:
            robot = self._robot
            service = self._service
            call = robot.journal.record(service, method, args)
            try:
                result = function(self, *args)
            except NaoqiError as exc:
                message = f"{service}::{method}\n\t{exc}"
                robot.journal.finish(call, message)
                return failed(message)
            except Exception as exc:  # a bug of the virtual Pepper: say so, loudly
                traceback.print_exc()
                message = f"{service}::{method}\n\tvirtual Pepper internal error: {exc!r}"
                robot.journal.finish(call, message)
                return failed(message)
            if isinstance(result, Action):
                result.then(lambda error: robot.journal.finish(call, error))
                return result.future()
            robot.journal.finish(call)
            return result

        del wrapper.__wrapped__  # libqi must see (self, *args), not the original arguments
        # libqi reads these to register the method under NAOqi's name and signature.
        setattr(wrapper, "__qi_name__", method)  # noqa: B010
        setattr(wrapper, "__qi_signature__", f"({params})")  # noqa: B010
        setattr(wrapper, "__qi_return_signature__", returns)  # noqa: B010
        return wrapper

    return decorate


# --- argument checks (libqi converts little for Python services) ---------------------


def _text(value: Any, what: str) -> str:
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if not isinstance(value, str):
        raise NaoqiError(f"{what} must be a string, got {type(value).__name__} {value!r}")
    return value


def _texts(value: Any, what: str) -> list[str]:
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise NaoqiError(f"{what} must be a list of strings, got {value!r}")
    return [_text(v, what + " item") for v in value]


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise NaoqiError(f"{what} must be a number, got {value!r}")
    return float(value)


def _flag(value: Any, what: str) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return bool(value)
    raise NaoqiError(f"{what} must be a boolean, got {value!r}")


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


# --- ALMemory's store ------------------------------------------------------------------


class MemorySubscriber:
    """What ``ALMemory.subscriber(key)`` returns: an object with a ``signal``."""

    def __init__(self) -> None:
        self.signal = qi.Signal("(m)")


class MemoryStore:
    """The keys, their values and their subscribers. Thread-safe; emits outside its lock."""

    MAX_SUBSCRIBERS_PER_KEY = 1000

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._data: dict[str, Any] = dict(INITIAL_DATA)
        self._events: set[str] = set()
        self._subscribers: dict[str, deque[MemorySubscriber]] = {}
        self._legacy: dict[str, dict[str, str]] = {}  # event -> {module: method}
        self._stamps: dict[str, float] = {}

    def subscriber(self, key: str) -> MemorySubscriber:
        subscriber = MemorySubscriber()
        with self._lock:
            queue = self._subscribers.setdefault(key, deque(maxlen=self.MAX_SUBSCRIBERS_PER_KEY))
            queue.append(subscriber)
        return subscriber

    def subscriber_count(self, key: str | None = None) -> int:
        with self._lock:
            if key is None:
                return sum(len(q) for q in self._subscribers.values())
            return len(self._subscribers.get(key, ()))

    def put(self, key: str, value: Any, event: bool) -> int:
        """Store ``value`` at ``key`` and fire its subscribers; returns how many were fired."""
        value = plain(value)
        with self._lock:
            self._data[key] = value
            self._stamps[key] = time.time()
            if event:
                self._events.add(key)
            subscribers = list(self._subscribers.get(key, ()))
        for subscriber in subscribers:
            subscriber.signal(value)
        return len(subscribers)

    def get(self, key: str) -> Any:
        with self._lock:
            if key not in self._data:
                raise KeyError(key)
            return self._data[key]

    def has(self, key: str) -> bool:
        with self._lock:
            return key in self._data

    def declare(self, key: str) -> None:
        with self._lock:
            self._events.add(key)
            self._data.setdefault(key, None)

    def remove(self, key: str) -> None:
        with self._lock:
            self._data.pop(key, None)
            self._events.discard(key)

    def keys(self) -> list[str]:
        with self._lock:
            return sorted(self._data)

    def event_keys(self) -> list[str]:
        with self._lock:
            return sorted(self._events)

    def subscribe_legacy(self, event: str, module: str, method: str) -> None:
        with self._lock:
            self._legacy.setdefault(event, {})[module] = method
            self._events.add(event)
            self._data.setdefault(event, None)

    def unsubscribe_legacy(self, event: str, module: str) -> bool:
        with self._lock:
            return self._legacy.get(event, {}).pop(module, None) is not None

    def legacy_subscriptions(self) -> dict[str, dict[str, str]]:
        with self._lock:
            return {k: dict(v) for k, v in self._legacy.items() if v}

    def reset(self) -> None:
        with self._lock:
            self._data = dict(INITIAL_DATA)
            self._events.clear()
            self._legacy.clear()


# --- the speaking voice -------------------------------------------------------------------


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
            self._robot.timing.real(utterance.duration), functools.partial(self._finished, utterance))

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


# --- the robot: state shared by the services ---------------------------------------------------


class Robot:
    """Everything the services share: journal, clock, memory, voice and the robot's state."""

    def __init__(self, timing: Timing | None = None, strict_asr: bool = True,
                 strict_sensors: bool = False, journal: Journal | None = None) -> None:
        self.timing = timing or Timing()
        self.strict_asr = strict_asr
        self.strict_sensors = strict_sensors
        self.journal = journal if journal is not None else Journal()
        self.clock = Scheduler()
        self.memory = MemoryStore()
        self.voice = Voice(self)
        self.lock = threading.RLock()
        self._actions: set[Action] = set()
        self.on_subscribe: list[Callable[[str], object]] = []
        self.reset_state()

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
                name: {} for name in ("ALSpeechRecognition", "ALSonar", "ALPeoplePerception",
                                      "ALFaceCharacteristics")}
            self.life_state = "solitary"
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

    def asr_running(self) -> bool:
        with self.lock:
            return bool(self.extractors["ALSpeechRecognition"]) and not self.asr_paused

    def subscribed(self, key: str) -> None:
        for listener in list(self.on_subscribe):
            listener(key)

    # --- life cycle ------------------------------------------------------------------

    def shutdown(self) -> None:
        self.voice.cancel_all()
        self.clock.stop()
        with self.lock:
            actions = list(self._actions)
            self._actions.clear()
        for action in actions:
            action.fail("the virtual Pepper stopped")

    def state(self) -> dict[str, Any]:
        """A snapshot of the robot's state (for tests and ``VirtualPepperControl.state``)."""
        with self.lock:
            return {
                "awake": self.awake,
                "posture": self.posture,
                "moving": bool(self.postures_moving),
                "animations": sorted(self.animations.values()),
                "tts": {"language": self.tts_language, "volume": self.tts_volume,
                        "parameters": dict(self.tts_parameters), "speaking": self.voice.speaking,
                        "queued": self.voice.pending},
                "animatedSpeech": {"bodyLanguageMode": self.body_language_mode},
                "asr": {"language": self.asr_language, "vocabulary": list(self.asr_vocabulary),
                        "wordSpotting": self.asr_word_spotting, "paused": self.asr_paused,
                        "running": bool(self.extractors["ALSpeechRecognition"]) and not self.asr_paused,
                        "subscribers": sorted(self.extractors["ALSpeechRecognition"])},
                "extractors": {name: sorted(subs) for name, subs in self.extractors.items()},
                "autonomousLife": self.life_state,
                "basicAwareness": self.awareness,
                "memorySubscribers": self.memory.subscriber_count(),
                "legacySubscriptions": self.memory.legacy_subscriptions(),
            }


# --- the services ---------------------------------------------------------------------------


class _Service:
    """Base of every service: the ALModule methods every NAOqi module has."""

    _service = "ALModule"

    def __init__(self, robot: Robot) -> None:
        self._robot = robot

    @naoqi("b")
    def ping(self) -> bool:
        return True

    @naoqi("s")
    def version(self) -> str:
        return NAOQI_VERSION


class _Languages:
    """setLanguage / getLanguage / getAvailableLanguages, as ALTextToSpeech and ALSpeechRecognition both have.

    Each keeps its own language on the robot, in the attribute ``_language_attribute`` names.
    """

    _language_attribute = ""
    _robot: Robot

    @naoqi("v", "s")
    def setLanguage(self, language: Any) -> None:
        language = _text(language, "language")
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
class ALMemory(_Service):
    _service = "ALMemory"

    @naoqi("o", "s")
    def subscriber(self, key: Any) -> MemorySubscriber:
        key = _text(key, "key")
        subscriber = self._robot.memory.subscriber(key)
        self._robot.subscribed(key)
        return subscriber

    @naoqi("m", "s")
    def getData(self, key: Any) -> Any:
        key = _text(key, "key")
        try:
            return self._robot.memory.get(key)
        except KeyError:
            raise NaoqiError(f'Data value "{key}" does not exist') from None

    @naoqi("m", "si", name="getData")
    def getData_deprecated(self, key: Any, _deprecated: Any) -> Any:
        key = _text(key, "key")
        try:
            return self._robot.memory.get(key)
        except KeyError:
            raise NaoqiError(f'Data value "{key}" does not exist') from None

    @naoqi("m", "m")
    def getListData(self, keys: Any) -> list[Any]:
        values = []
        for key in _texts(keys, "keys"):
            try:
                values.append(self._robot.memory.get(key))
            except KeyError:
                raise NaoqiError(f'Data value "{key}" does not exist') from None
        return values

    @naoqi("v", "sm")
    def insertData(self, key: Any, value: Any) -> None:
        self._robot.memory.put(_text(key, "key"), value, False)

    @naoqi("v", "m")
    def insertListData(self, pairs: Any) -> None:
        if not isinstance(pairs, (list, tuple)):
            raise NaoqiError("expected a list of [key, value] pairs")
        for pair in pairs:
            if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                raise NaoqiError(f"expected [key, value], got {pair!r}")
            self._robot.memory.put(_text(pair[0], "key"), pair[1], False)

    @naoqi("v", "sm")
    def raiseEvent(self, key: Any, value: Any) -> None:
        self._robot.memory.put(_text(key, "event"), value, True)

    @naoqi("v", "s")
    def declareEvent(self, name: Any) -> None:
        self._robot.memory.declare(_text(name, "event"))

    @naoqi("v", "ss", name="declareEvent")
    def declareEvent_extractor(self, name: Any, _extractor: Any) -> None:
        self._robot.memory.declare(_text(name, "event"))

    @naoqi("v", "s")
    def removeData(self, key: Any) -> None:
        self._robot.memory.remove(_text(key, "key"))

    @naoqi("[s]", "s")
    def getDataList(self, filter: Any) -> list[str]:
        part = _text(filter, "filter")
        return [key for key in self._robot.memory.keys() if part in key]

    @naoqi("[s]")
    def getDataListName(self) -> list[str]:
        return self._robot.memory.keys()

    @naoqi("[s]")
    def getEventList(self) -> list[str]:
        return self._robot.memory.event_keys()

    @naoqi("v", "sss")
    def subscribeToEvent(self, name: Any, module: Any, method: Any) -> None:
        """Recorded only: the virtual Pepper does not call modules back (use ``subscriber``)."""
        name = _text(name, "event")
        self._robot.memory.subscribe_legacy(name, _text(module, "module"), _text(method, "callback"))
        self._robot.subscribed(name)

    @naoqi("v", "ss")
    def unsubscribeToEvent(self, name: Any, module: Any) -> None:
        name, module = _text(name, "event"), _text(module, "module")
        if not self._robot.memory.unsubscribe_legacy(name, module):
            raise NaoqiError(f'Module "{module}" is not subscribed to event "{name}"')


@qi.multiThreaded()
class ALTextToSpeech(_Languages, _Service):
    _service = "ALTextToSpeech"
    _language_attribute = "tts_language"

    @naoqi("v", "s")
    def say(self, text: Any) -> Action:
        text = _text(text, "text")
        return self._robot.voice.speak(text, self._robot.speech_seconds(text), self._service)

    @naoqi("v", "ss", name="say")
    def say_language(self, text: Any, language: Any) -> Action:
        text = _text(text, "text")
        if _text(language, "language") not in LANGUAGES:
            raise NaoqiError(f'Language "{language}" is not available')
        return self._robot.voice.speak(text, self._robot.speech_seconds(text), self._service)

    @naoqi("v")
    def stopAll(self) -> None:
        self._robot.voice.stop_all()

    @naoqi("v", "f")
    def setVolume(self, volume: Any) -> None:
        volume = _number(volume, "volume")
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
        name, value = _text(name, "parameter"), _number(value, "value")
        if name == "speed" and not 50.0 <= value <= 400.0:
            raise NaoqiError(f"speed {value} must be between 50 and 400")
        with self._robot.lock:
            self._robot.tts_parameters[name] = value

    @naoqi("f", "s")
    def getParameter(self, name: Any) -> float:
        name = _text(name, "parameter")
        with self._robot.lock:
            if name not in self._robot.tts_parameters:
                raise NaoqiError(f'unknown parameter "{name}"')
            return self._robot.tts_parameters[name]


@qi.multiThreaded()
class ALAnimatedSpeech(_Service):
    _service = "ALAnimatedSpeech"

    @naoqi("v", "s")
    def say(self, text: Any) -> Action:
        text = _text(text, "text")
        return self._robot.voice.speak(text, self._robot.speech_seconds(text, animated=True), self._service)

    @naoqi("v", "sm", name="say")
    def say_configuration(self, text: Any, configuration: Any) -> Action:
        text = _text(text, "text")
        if not isinstance(configuration, (dict, list, tuple)):
            raise NaoqiError(f"configuration must be a map, got {configuration!r}")
        return self._robot.voice.speak(text, self._robot.speech_seconds(text, animated=True), self._service)

    @naoqi("v", "I")
    def setBodyLanguageMode(self, mode: Any) -> None:
        index = int(_number(mode, "mode"))
        if not 0 <= index < len(BODY_LANGUAGE_MODES):
            raise NaoqiError(f"body language mode {index} must be 0, 1 or 2")
        with self._robot.lock:
            self._robot.body_language_mode = BODY_LANGUAGE_MODES[index]

    @naoqi("v", "s")
    def setBodyLanguageModeFromStr(self, mode: Any) -> None:
        mode = _text(mode, "mode")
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


@qi.multiThreaded()
class ALAnimationPlayer(_Service):
    _service = "ALAnimationPlayer"

    @naoqi("v", "s")
    def run(self, name: Any) -> Action:
        return play_animation(self._robot, _text(name, "animation"))

    @naoqi("v", "s")
    def runTag(self, tag: Any) -> Action:
        return play_animation(self._robot, "tag:" + _text(tag, "tag"))

    @naoqi("v")
    def reset(self) -> None:
        return None


@qi.multiThreaded()
class ALRobotPosture(_Service):
    _service = "ALRobotPosture"

    @naoqi("b", "sf")
    def goToPosture(self, name: Any, speed: Any) -> Any:
        return go_to_posture(self._robot, name, speed)

    @naoqi("b", "sf")
    def applyPosture(self, name: Any, speed: Any) -> Any:
        return go_to_posture(self._robot, name, speed)

    @naoqi("s")
    def getPosture(self) -> str:
        return self._robot.posture

    @naoqi("[s]")
    def getPostureList(self) -> list[str]:
        return list(POSTURES)

    @naoqi("s")
    def getPostureFamily(self) -> str:
        return {"Crouch": "Crouching"}.get(self._robot.posture, "Standing")

    @naoqi("v")
    def stopMove(self) -> None:
        stop_moves(self._robot)


def play_animation(robot: Robot, name: str) -> Action:
    action = Action()
    with robot.lock:
        robot.animations[action] = name

    def finish() -> None:
        with robot.lock:
            robot.animations.pop(action, None)

    return robot.later(robot.timing.animation, action, finish)


def go_to_posture(robot: Robot, name: Any, speed: Any) -> Any:
    name, speed = _text(name, "posture"), _number(speed, "speed")
    if name not in POSTURES:
        return False  # NAOqi logs "Posture ... not found" and returns false
    if not 0.0 < speed <= 1.0:
        raise NaoqiError(f"speed {speed} must be in ]0, 1]")
    action = Action()
    with robot.lock:
        robot.postures_moving.add(action)
        robot.awake = True

    def finish() -> bool:
        with robot.lock:
            robot.postures_moving.discard(action)
            robot.posture = name
        return True

    return robot.later(robot.timing.posture / max(speed, 0.05), action, finish)


def stop_moves(robot: Robot) -> None:
    """Interrupt every goToPosture: they return false, as on a robot."""
    with robot.lock:
        moving = list(robot.postures_moving)
        robot.postures_moving.clear()
    for action in moving:
        action.resolve(False)


@qi.multiThreaded()
class ALMotion(_Service):
    _service = "ALMotion"

    @naoqi("v")
    def wakeUp(self) -> Action:
        robot = self._robot

        def finish() -> None:
            with robot.lock:
                robot.awake = True
                if robot.posture == "Crouch":
                    robot.posture = "Stand"

        return robot.later(robot.timing.motion, Action(), finish)

    @naoqi("v")
    def rest(self) -> Action:
        robot = self._robot
        stop_moves(robot)

        def finish() -> None:
            with robot.lock:
                robot.awake = False
                robot.posture = "Crouch"

        return robot.later(robot.timing.motion, Action(), finish)

    @naoqi("b")
    def robotIsWakeUp(self) -> bool:
        return self._robot.awake

    @naoqi("v", "sb")
    def setBreathEnabled(self, chain: Any, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.breath[_text(chain, "chain")] = _flag(enabled, "enabled")

    @naoqi("b", "s")
    def getBreathEnabled(self, chain: Any) -> bool:
        with self._robot.lock:
            return self._robot.breath.get(_text(chain, "chain"), False)

    @naoqi("v")
    def stopMove(self) -> None:
        stop_moves(self._robot)


class _Extractor(_Service):
    """ALExtractor's subscribe / unsubscribe; subscribers survive their client, as on a robot."""

    @naoqi("v", "s")
    def subscribe(self, name: Any) -> None:
        with self._robot.lock:
            self._robot.extractors[self._service][_text(name, "name")] = [30.0, 0.0]

    @naoqi("v", "sif", name="subscribe")
    def subscribe_period(self, name: Any, period: Any, precision: Any) -> None:
        entry = [_number(period, "period"), _number(precision, "precision")]
        with self._robot.lock:
            self._robot.extractors[self._service][_text(name, "name")] = entry

    @naoqi("v", "s")
    def unsubscribe(self, name: Any) -> None:
        with self._robot.lock:
            self._robot.extractors[self._service].pop(_text(name, "name"), None)

    @naoqi("m")
    def getSubscribersInfo(self) -> list[list[Any]]:
        with self._robot.lock:
            return [[name, p, q] for name, (p, q) in self._robot.extractors[self._service].items()]

    @naoqi("i")
    def getCurrentPeriod(self) -> int:
        with self._robot.lock:
            periods = [p for p, _q in self._robot.extractors[self._service].values()]
        return int(min(periods, default=0))


@qi.multiThreaded()
class ALSonar(_Extractor):
    _service = "ALSonar"


@qi.multiThreaded()
class ALFaceCharacteristics(_Extractor):
    _service = "ALFaceCharacteristics"

    @naoqi("b", "i")
    def analyzeFaceCharacteristics(self, person: Any) -> bool:
        return self._robot.memory.has(f"PeoplePerception/Person/{int(_number(person, 'id'))}/Distance")


@qi.multiThreaded()
class ALPeoplePerception(_Extractor):
    _service = "ALPeoplePerception"

    @naoqi("v")
    def resetPopulation(self) -> None:
        memory = self._robot.memory
        for key in memory.keys():
            if key.startswith("PeoplePerception/Person/"):
                memory.remove(key)
        memory.put("PeoplePerception/PeopleList", [], False)
        memory.put("PeoplePerception/VisiblePeopleList", [], False)

    @naoqi("v", "b")
    def setFastModeEnabled(self, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.people_fast_mode = _flag(enabled, "enabled")

    @naoqi("b")
    def isFastModeEnabled(self) -> bool:
        return self._robot.people_fast_mode

    @naoqi("v", "f")
    def setMaximumDetectionRange(self, metres: Any) -> None:
        with self._robot.lock:
            self._robot.people_range = _number(metres, "range")

    @naoqi("f")
    def getMaximumDetectionRange(self) -> float:
        return self._robot.people_range


GRAMMAR_EXISTS = 'NuanceContext::addContext\n\tA grammar named "modifiable_grammar" already exists.'


@qi.multiThreaded()
class ALSpeechRecognition(_Languages, _Extractor):
    """ASR with the real one's trap: setVocabulary while it runs (subscribed, not paused) fails."""

    _service = "ALSpeechRecognition"
    _language_attribute = "asr_language"

    @naoqi("v", "b")
    def pause(self, paused: Any) -> None:
        with self._robot.lock:
            self._robot.asr_paused = _flag(paused, "paused")

    @naoqi("v", "[s]b")
    def setVocabulary(self, words: Any, word_spotting: Any) -> None:
        words, spotting = _texts(words, "vocabulary"), _flag(word_spotting, "wordSpotting")
        robot = self._robot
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
            self._robot.asr_audio_expression = _flag(enabled, "enabled")

    @naoqi("v", "b")
    def setVisualExpression(self, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.asr_visual_expression = _flag(enabled, "enabled")

    @naoqi("v", "sf")
    def setParameter(self, name: Any, value: Any) -> None:
        with self._robot.lock:
            self._robot.asr_parameters[_text(name, "parameter")] = _number(value, "value")

    @naoqi("f", "s")
    def getParameter(self, name: Any) -> float:
        name = _text(name, "parameter")
        with self._robot.lock:
            if name not in self._robot.asr_parameters:
                raise NaoqiError(f'unknown parameter "{name}"')
            return self._robot.asr_parameters[name]

    @naoqi("v")
    def removeAllContext(self) -> None:
        with self._robot.lock:
            self._robot.asr_vocabulary = []


@qi.multiThreaded()
class ALAutonomousLife(_Service):
    _service = "ALAutonomousLife"

    @naoqi("s")
    def getState(self) -> str:
        return self._robot.life_state

    @naoqi("v", "s")
    def setState(self, state: Any) -> None:
        state = _text(state, "state")
        if state not in LIFE_STATES:
            raise NaoqiError(f'"{state}" is not a state; states: {", ".join(LIFE_STATES)}')
        with self._robot.lock:
            self._robot.life_state = state

    @naoqi("v", "sb")
    def setAutonomousAbilityEnabled(self, ability: Any, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.life_abilities[_text(ability, "ability")] = _flag(enabled, "enabled")

    @naoqi("b", "s")
    def getAutonomousAbilityEnabled(self, ability: Any) -> bool:
        with self._robot.lock:
            return self._robot.life_abilities.get(_text(ability, "ability"), True)


@qi.multiThreaded()
class ALBasicAwareness(_Service):
    _service = "ALBasicAwareness"

    @naoqi("v", "b")
    def setEnabled(self, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.awareness = _flag(enabled, "enabled")

    @naoqi("b")
    def isEnabled(self) -> bool:
        return self._robot.awareness

    @naoqi("v")
    def startAwareness(self) -> None:
        with self._robot.lock:
            self._robot.awareness = True

    @naoqi("v")
    def stopAwareness(self) -> None:
        with self._robot.lock:
            self._robot.awareness = False

    @naoqi("b")
    def isAwarenessRunning(self) -> bool:
        return self._robot.awareness

    @naoqi("v", "s")
    def setEngagementMode(self, mode: Any) -> None:
        with self._robot.lock:
            self._robot.engagement_mode = _text(mode, "mode")

    @naoqi("s")
    def getEngagementMode(self) -> str:
        return self._robot.engagement_mode


SERVICE_CLASSES: tuple[type[_Service], ...] = (
    ALMemory, ALTextToSpeech, ALAnimatedSpeech, ALAnimationPlayer, ALRobotPosture, ALMotion,
    ALSpeechRecognition, ALSonar, ALFaceCharacteristics, ALPeoplePerception,
    ALAutonomousLife, ALBasicAwareness,
)
