"""Sensing: read the robot's events and stored data, and turn them into queued observations.

NAOqi's ALMemory keeps data apart from events: ``raiseEvent`` stores a value
and notifies the subscribers, ``insertData`` only stores it. So the bridge
subscribes to events and **polls** what is only stored.

On every (re)connection, ``Sensing`` fetches ALMemory and subscribes
(``ALMemory.subscriber(key).signal.connect(cb)``; the subscriber objects
are kept: a dropped one silently stops delivering) to

- ``PeoplePerception/PeopleDetected`` -> distance of the nearest person, or
  ``{"band": "none"}`` for an empty list (see ``events``); the nearest
  ``max_tracked_people`` (default 1: the user) become the **tracked**
  people;
- **the user leaving**, whichever comes first: ``PeoplePerception/JustLeft``
  naming a tracked person, ``PeoplePerception/PeopleList`` without any
  tracked person, an empty ``PeopleDetected``, or ``people_timeout_s``
  without any detection (NAOqi does not document an empty
  ``PeopleDetected`` when the last person goes, and the sonar is off by
  default). Once: ``{"band": "none", "sensor": "people"}``, and the
  tracked people are dropped;
- **expressions**: ``PeoplePerception/Person/<id>/ExpressionProperties`` is
  data that ALFaceCharacteristics refreshes with ``insertData``: no event
  ever comes. While someone is tracked, the worker reads the tracked
  people's keys every ``expression_poll_s`` (one ``getListData``) and
  reports a value when it differs from the last one reported for that
  person; ``FaceCharacteristics/PersonSmiling`` naming a tracked person
  triggers a read at once. A person no longer tracked is no longer read, so
  a stale key (person gone, key not refreshed) is never reported;
- ``TouchChanged``, ``Front/Middle/RearTactilTouched``,
  ``HandLeft/RightBackTouched`` -> touch (presses only, merged per part,
  see ``events.TouchMerger``);
- ``WordRecognized`` -> speech (always subscribed: the vocabulary may come
  later), with ALSpeechRecognition set up for the vocabulary by
  ``recognition.Recognition`` (pause(True), setVocabulary, pause(False),
  subscribe; retried once after a failure such as "modifiable_grammar
  already exists"; deaf reported when it cannot listen);
- the front sonar key, when ``sonar`` is on (ALSonar subscribed): the
  key's events are used, and where none come (on a real robot the DCM
  updates the key without raising it) it is read every ``sonar_poll_s`` and
  reported when it differs from the last reported value by 1 cm or more.

**When ``ALMemory.subscriber()`` fails** (qi 3.0/3.1 clients against NAOqi
2.5 robots report ``RuntimeError: Invalid signature``), the key is polled
instead: read every ``memory_poll_s`` with ``getData``, and its handler
called when the value differs from the last one read (the value there at
the start is not reported). The log says, per key, which path was taken.
Polling cannot tell two identical events apart, nor see a press shorter
than the period; NAOqi 1's ``subscribeToEvent`` would need a module
registered in this process and reachable by the robot, which a companion PC
behind a NAT or the loopback cannot offer.

Person ids change per appearance and when NAOqi restarts: on a
reconnection nobody is tracked until ``PeopleList`` (read at connect) or
the next ``PeopleDetected`` says who is there.

Subscriptions and reads run on the connection's thread (at connect) or on
the sensing worker thread, never inside a qi callback. The qi callbacks
only convert and enqueue, and ask ``feedback`` (``feedback.HearingFeedback``,
if given) to show that a phrase or a touch was perceived; that too only
queues.

Who is there, and their expressions, is ``people.People``'s; the rest is here.
"""

import logging
import threading
import time

from . import events
from .compat import Empty, TaskQueue, native
from .people import People
from .recognition import Recognition
from .session import call_async, error_text, is_connection_error, wait_future

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot.sensing")

_CLEANUP_TIMEOUT_S = 1.0
_MISSING = object()


class Sensing(object):
    def __init__(self, config, obs_queue, connection, feedback=None, on_asr=None):
        # type: (Any, Any, Any, Any, Optional[Callable[[Dict[str, Any]], None]]) -> None
        self.config = config
        self.queue = obs_queue
        self.connection = connection
        self.feedback = feedback
        self.recognition = Recognition(config, connection, on_asr)
        self._lock = threading.RLock()
        self._touch = events.TouchMerger(config.touch_merge_s)
        self._tasks = TaskQueue()
        self._stop = threading.Event()
        self._worker = None  # type: Optional[threading.Thread]
        self.people = People(self)
        self._reset()
        connection.add_listener(self._on_connected, self._on_lost)

    def _reset(self):
        # type: () -> None
        with self._lock:
            self._generation = None  # type: Optional[object]
            self._memory = None  # type: Any
            # key -> (subscriber, link id); kept referenced on purpose
            self._subscribers = {}  # type: Dict[str, Tuple[Any, Any]]
            # key -> [handler, last value read]: the keys whose subscriber() failed
            self._polled = {}  # type: Dict[str, List[Any]]
            self.paths = {}  # type: Dict[str, str]  # key -> "subscriber" or "polling"
            self._sonar = None
            self._extractors = []  # type: List[Any]
            self._last_sonar_event = 0.0
            self._last_sonar = None  # type: Optional[float]
        self.people.reset()

    @property
    def watched_people(self):
        # type: () -> Tuple[int, ...]
        """Ids of the people whose expressions are read now."""
        return self.people.tracked

    def start(self):
        # type: () -> None
        self.recognition.start()
        if self._worker is None:
            self._worker = threading.Thread(target=self._work, name="naoqi-sensing")
            self._worker.daemon = True
            self._worker.start()

    def close(self):
        # type: () -> None
        """Unsubscribe what can be (ASR, sonar, extractors) and stop the worker."""
        self._stop.set()
        self._tasks.put(None)
        self.recognition.close()
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(5.0)
        self._cleanup_robot()
        self._reset()

    # --- connection listener ----------------------------------------------------

    def _on_connected(self, session):
        # type: (Any) -> None
        # No lock held while calling the robot: remote calls made while a qi
        # callback waits on a lock can starve qi's threads.
        self._reset()
        generation = object()
        self._generation = generation
        self._memory = session.service("ALMemory")
        people = self.config.people or self.config.emotion
        if people:
            self._subscribe(events.PEOPLE_DETECTED, self.people.on_people)
            self._subscribe(events.JUST_LEFT, self.people.on_just_left)
            self._subscribe(events.PEOPLE_LIST, self.people.on_people_list)
        if self.config.emotion:
            self._subscribe(events.PERSON_SMILING, self.people.on_smiling)
        if self.config.touch:
            self._subscribe(events.TOUCH_CHANGED, self._on_touch_changed)
            for name in events.TACTILE_EVENTS:
                self._subscribe(name, self._tactile_callback(name))
        if self.config.sonar:
            self._subscribe(events.SONAR_FRONT, self._on_sonar)
            self._sonar = self._subscribe_module(session, "ALSonar")
        if self.config.subscribe_extractors and people:
            for name in ("ALPeoplePerception", "ALFaceCharacteristics"):
                if name == "ALFaceCharacteristics" and not self.config.emotion:
                    continue
                module = self._subscribe_module(session, name)
                if module is not None:
                    self._extractors.append(module)
        self._subscribe(events.WORD_RECOGNIZED, self._on_word)
        self.recognition.on_connected(session)
        if people:
            self.people.read_people_list(generation)
        polled = sorted(k for k, path in self.paths.items() if path == "polling")
        log.info("sensing: %d ALMemory keys by subscriber, %d by polling%s",
                 len(self._subscribers), len(polled),
                 (" (%s)" % ", ".join(polled)) if polled else "")

    def _on_lost(self, reason):
        # type: (Any) -> None
        self._reset()  # the session is gone: nothing to unsubscribe from; ids may change
        self.recognition.on_lost(reason)

    # --- subscribing ----------------------------------------------------------

    def _subscribe(self, key, callback):
        # type: (str, Callable[..., None]) -> Any
        handler = self._guard(key, callback)
        try:
            subscriber = self._memory.subscriber(native(key))
            link = subscriber.signal.connect(handler)
        except Exception as exc:
            if is_connection_error(exc):
                raise
            self._poll_instead(key, handler, exc)
            return None
        self._subscribers[key] = (subscriber, link)
        self.paths[key] = "subscriber"
        log.debug("%s: by ALMemory.subscriber", key)
        return subscriber

    def _poll_instead(self, key, handler, exc):
        # type: (str, Callable[..., None], Exception) -> None
        try:
            current = self._memory.getData(native(key))
        except Exception as read_exc:
            if is_connection_error(read_exc):
                raise
            current = _MISSING  # no value yet: the first one stored will be reported
        with self._lock:
            self._polled[key] = [handler, current]
        self.paths[key] = "polling"
        log.warning("%s: ALMemory.subscriber failed (%s); reading it every %.2f s instead",
                    key, error_text(exc), float(self.config.memory_poll_s))

    def _guard(self, key, callback):
        # type: (str, Callable[..., None]) -> Callable[..., None]
        generation = self._generation

        def deliver(*args):
            if generation is not self._generation:
                return  # a late event from a previous session
            try:
                callback(*args)
            except Exception:
                log.exception("handling %s %r failed", key, args)
        return deliver

    def _subscribe_module(self, session, name):
        # type: (Any, str) -> Any
        try:
            module = session.service(name)
            module.subscribe(native(self.config.subscriber_name))
            log.info("subscribed %s as %r", name, self.config.subscriber_name)
            return module
        except Exception as exc:
            if is_connection_error(exc):
                raise
            log.warning("cannot subscribe %s: %s", name, error_text(exc))
            return None

    def _cleanup_robot(self):
        # type: () -> None
        """Unsubscribe from the robot's modules, each call bounded in time."""
        if not self.connection.connected:
            return
        name = native(self.config.subscriber_name)
        modules = [m for m in [self.recognition.module, self._sonar] + list(self._extractors)
                   if m is not None]
        futures = []
        for module in modules:
            try:
                futures.append(call_async(module.unsubscribe, name))
            except Exception as exc:
                log.debug("unsubscribe: %s", error_text(exc))
        for _key, (subscriber, link) in list(self._subscribers.items()):
            try:
                futures.append(call_async(subscriber.signal.disconnect, link))
            except Exception:
                pass
        deadline = time.time() + _CLEANUP_TIMEOUT_S
        for future in futures:
            try:
                wait_future(future, max(0.0, deadline - time.time()))
            except Exception:
                pass

    # --- qi callbacks (qi threads: convert and enqueue only) ----------------------

    def _on_touch_changed(self, value):
        # type: (Any) -> None
        with self._lock:
            now = time.time()
            for group, payload in events.touch_changed(value):
                if self._touch.accept(group, now):
                    self.queue.put("touch", payload)
                    self._perceived("touch")

    def _tactile_callback(self, name):
        # type: (str) -> Callable[[Any], None]
        def on_tactile(value):
            press = events.tactile_event(name, value)
            if press is None:
                return
            with self._lock:
                if self._touch.accept(press[0], time.time()):
                    self.queue.put("touch", press[1])
                    self._perceived("touch")
        return on_tactile

    def _on_word(self, value):
        # type: (Any) -> None
        payload = events.word_recognized(value, float(self.config.speech_min_confidence))
        if payload is None:
            log.debug("ignoring WordRecognized %r", value)
            return
        self.queue.put("speech", payload)
        self._perceived("speech")

    def _perceived(self, what):
        # type: (str) -> None
        if self.feedback is not None:
            self.feedback.show(what)

    def _on_sonar(self, value):
        # type: (Any) -> None
        self._last_sonar_event = time.time()
        payload = events.sonar_value(value, float(self.config.sonar_nothing_m))
        if payload is not None:
            self._last_sonar = payload.get("metres", -1.0)
            self.queue.put("distance", payload)

    # --- worker thread ------------------------------------------------------------

    def _work(self):
        # type: () -> None
        periods = {
            "sonar": float(self.config.sonar_poll_s) if self.config.sonar else 0.0,
            "faces": float(self.config.expression_poll_s) if self.config.emotion else 0.0,
            "memory": float(self.config.memory_poll_s),
            "people": 0.25 if float(self.config.people_timeout_s) > 0 else 0.0,
        }
        due = {name: time.time() + period for name, period in periods.items() if period > 0}
        while not self._stop.is_set():
            timeout = max(0.01, min(due.values()) - time.time()) if due else 1.0
            try:
                task = self._tasks.get(timeout=timeout)
            except Empty:
                task = ()
            if task is None:
                break
            try:
                if task and task[0] == "faces" and task[1] is self._generation:
                    self.people.read_faces()
                now = time.time()
                for name in [n for n, when in due.items() if now >= when]:
                    due[name] = now + periods[name]
                    if name == "sonar":
                        self._poll_sonar(periods[name])
                    elif name == "faces":
                        self.people.read_faces()
                    elif name == "memory":
                        self._poll_memory()
                    elif name == "people":
                        self.people.check_timeout(now)
            except Exception as exc:
                if not self.connection.check_error(exc):
                    log.exception("sensing task %r failed", task)

    def _poll_memory(self):
        # type: () -> None
        """Keys whose subscriber() failed: call their handler when the stored value changed."""
        memory = self._memory
        generation = self._generation
        with self._lock:
            polled = list(self._polled.items())
        if memory is None or not polled:
            return
        for key, entry in polled:
            try:
                value = memory.getData(native(key))
            except Exception as exc:
                if is_connection_error(exc):
                    raise
                continue  # not stored yet
            if generation is not self._generation:
                return
            if entry[1] is not _MISSING and value == entry[1]:
                continue
            entry[1] = value
            entry[0](value)

    def _poll_sonar(self, period):
        # type: (float) -> None
        memory = self._memory
        if memory is None or time.time() - self._last_sonar_event < period:
            return
        payload = events.sonar_value(memory.getData(native(events.SONAR_FRONT)),
                                     float(self.config.sonar_nothing_m))
        if payload is None or time.time() - self._last_sonar_event < period:
            return
        metres = payload.get("metres", -1.0)  # -1: band none
        if self._last_sonar is not None and abs(metres - self._last_sonar) < 0.01:
            return
        self._last_sonar = metres
        self.queue.put("distance", payload)
