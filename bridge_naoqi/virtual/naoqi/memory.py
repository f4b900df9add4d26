"""ALMemory: the robot's key-value store and its hub of events.

As "ALMemory API" (http://doc.aldebaran.com/2-5/naoqi/core/almemory-api.html)
and its overview (http://doc.aldebaran.com/2-5/naoqi/core/almemory.html)
describe it:

- ``insertData(key, value)`` / ``insertListData`` **store** a value and
  notify nobody; ``getData`` / ``getListData`` read what is stored (an
  unknown key is an error: ``Data value "X" does not exist``);
- ``raiseEvent(key, value)`` (and ``raiseMicroEvent``) store the value
  **and** notify the subscribers of ``key``: the ``qi.Signal`` of every
  object ``subscriber(key)`` returned (NAOqi 2.x), and the modules that
  called ``subscribeToEvent(event, module, method)`` (NAOqi 1.x's way: the
  robot calls ``module.method`` back; the virtual Pepper records such
  subscriptions but calls nobody back, see FIELD_NOTES);
- ``getDataList(filter)``, ``getDataListName``, ``getEventList``,
  ``declareEvent``, ``removeData`` as documented.

``subscriber_fails``: ``subscriber()`` raises ``Invalid signature``, as users
report from qi 3.0/3.1 clients against NAOqi 2.5 robots
(aldebaran/libqi-python issues 13 and 18; ros-naoqi/naoqi_driver2 issue 4),
so that a client's fallback can be tested.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Any

import qi

from ..journal import plain
from .common import NaoqiError, Service, as_text, as_texts, naoqi

if TYPE_CHECKING:
    pass

__all__ = ["INITIAL_DATA", "INVALID_SIGNATURE", "ALMemory", "MemoryStore", "MemorySubscriber"]

INVALID_SIGNATURE = "Invalid signature"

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
        """Store ``value`` at ``key``; an ``event`` also fires its subscribers (``insertData``
        fires nobody, as on a robot). Returns how many subscribers were fired."""
        value = plain(value)
        with self._lock:
            self._data[key] = value
            self._stamps[key] = time.time()
            if event:
                self._events.add(key)
            subscribers = list(self._subscribers.get(key, ())) if event else []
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


@qi.multiThreaded()
class ALMemory(Service):
    _service = "ALMemory"

    @naoqi("o", "s")
    def subscriber(self, key: Any) -> MemorySubscriber:
        key = as_text(key, "key")
        if self._robot.subscriber_fails:
            self._robot.subscribed(key)  # the client is up and asking: the scripted user may start
            raise NaoqiError(INVALID_SIGNATURE)
        subscriber = self._robot.memory.subscriber(key)
        self._robot.subscribed(key)
        return subscriber

    @naoqi("m", "s")
    def getData(self, key: Any) -> Any:
        key = as_text(key, "key")
        try:
            return self._robot.memory.get(key)
        except KeyError:
            raise NaoqiError(f'Data value "{key}" does not exist') from None

    @naoqi("m", "si", name="getData")
    def getData_deprecated(self, key: Any, _deprecated: Any) -> Any:
        key = as_text(key, "key")
        try:
            return self._robot.memory.get(key)
        except KeyError:
            raise NaoqiError(f'Data value "{key}" does not exist') from None

    @naoqi("m", "m")
    def getListData(self, keys: Any) -> list[Any]:
        values = []
        for key in as_texts(keys, "keys"):
            try:
                values.append(self._robot.memory.get(key))
            except KeyError:
                raise NaoqiError(f'Data value "{key}" does not exist') from None
        return values

    @naoqi("v", "sm")
    def insertData(self, key: Any, value: Any) -> None:
        self._robot.memory.put(as_text(key, "key"), value, False)

    @naoqi("v", "m")
    def insertListData(self, pairs: Any) -> None:
        if not isinstance(pairs, (list, tuple)):
            raise NaoqiError("expected a list of [key, value] pairs")
        for pair in pairs:
            if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                raise NaoqiError(f"expected [key, value], got {pair!r}")
            self._robot.memory.put(as_text(pair[0], "key"), pair[1], False)

    @naoqi("v", "sm")
    def raiseEvent(self, key: Any, value: Any) -> None:
        self._robot.memory.put(as_text(key, "event"), value, True)

    @naoqi("v", "sm")
    def raiseMicroEvent(self, key: Any, value: Any) -> None:
        self._robot.memory.put(as_text(key, "event"), value, True)

    @naoqi("v", "s")
    def declareEvent(self, name: Any) -> None:
        self._robot.memory.declare(as_text(name, "event"))

    @naoqi("v", "ss", name="declareEvent")
    def declareEvent_extractor(self, name: Any, _extractor: Any) -> None:
        self._robot.memory.declare(as_text(name, "event"))

    @naoqi("v", "s")
    def removeData(self, key: Any) -> None:
        self._robot.memory.remove(as_text(key, "key"))

    @naoqi("[s]", "s")
    def getDataList(self, filter: Any) -> list[str]:
        part = as_text(filter, "filter")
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
        name = as_text(name, "event")
        self._robot.memory.subscribe_legacy(name, as_text(module, "module"), as_text(method, "callback"))
        self._robot.subscribed(name)

    @naoqi("v", "ss")
    def unsubscribeToEvent(self, name: Any, module: Any) -> None:
        name, module = as_text(name, "event"), as_text(module, "module")
        if not self._robot.memory.unsubscribe_legacy(name, module):
            raise NaoqiError(f'Module "{module}" is not subscribed to event "{name}"')
