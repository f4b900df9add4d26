"""Sensing: subscribe to the robot's events and turn them into queued observations.

On every (re)connection, ``Sensing`` fetches ALMemory and subscribes
(``ALMemory.subscriber(key).signal.connect(cb)``; the subscriber objects
are kept: a dropped one silently stops delivering) to

- ``PeoplePerception/PeopleDetected`` -> distance of the nearest person, or
  ``{"band": "none"}`` when nobody is there (see ``events``);
- ``PeoplePerception/Person/<id>/ExpressionProperties`` -> emotion
  ``scores`` with ``person``: **subscribed per person id** as people appear
  in ``PeopleDetected`` (the ``max_tracked_people`` nearest, default 1:
  the user); the watch of a person who left is dropped when a new person
  needs its place; right after subscribing, the
  key is read once (``getData``) so scores written before the subscription
  are not lost (used only if no event came first);
- ``TouchChanged``, ``Front/Middle/RearTactilTouched``,
  ``HandLeft/RightBackTouched`` -> touch (presses only, merged per part,
  see ``events.TouchMerger``);
- ``WordRecognized`` -> speech, with ALSpeechRecognition set up for
  ``vocabulary`` (pause(True), setVocabulary, pause(False), subscribe);
  a failure such as "modifiable_grammar already exists" left by an unclean
  exit is handled by unsubscribing and retrying once;
- the front sonar key, when ``sonar`` is on (ALSonar subscribed): the
  key's events are used, and where none come (on a real robot the DCM
  updates the key without raising it) it is read every ``sonar_poll_s`` and
  reported when it differs from the last reported value by 1 cm or more.

Subscriptions and reads run on the connection's thread (at connect) or on
the sensing worker thread, never inside a qi callback. The qi callbacks
only convert and enqueue.
"""

import logging
import threading
import time

from . import events
from .compat import Empty, TaskQueue, native
from .session import call_async, error_text, is_connection_error, wait_future

log = logging.getLogger("bridge_naoqi.robot.sensing")

_CLEANUP_TIMEOUT_S = 1.0


class Sensing(object):
    def __init__(self, config, obs_queue, connection):
        self.config = config
        self.queue = obs_queue
        self.connection = connection
        self._lock = threading.RLock()
        self._touch = events.TouchMerger(config.touch_merge_s)
        self._tasks = TaskQueue()
        self._stop = threading.Event()
        self._worker = None
        self._reset()
        connection.add_listener(self._on_connected, self._on_lost)

    def _reset(self):
        self._generation = None
        self._memory = None
        self._subscribers = {}  # key -> (subscriber, link id); kept referenced on purpose
        self._people = {}  # person id -> (subscriber, link id)
        self._people_seen = {}  # person id -> True once an event came
        self._order = []  # watched person ids, oldest first
        self._tracked = ()
        self._asr = None
        self._sonar = None
        self._extractors = []
        self._last_sonar_event = 0.0
        self._last_sonar = None

    @property
    def watched_people(self):
        """Ids of the people whose expressions are subscribed to now."""
        return tuple(sorted(self._people))

    def start(self):
        if self._worker is None:
            self._worker = threading.Thread(target=self._work, name="naoqi-sensing")
            self._worker.daemon = True
            self._worker.start()

    def close(self):
        """Unsubscribe what can be (ASR, sonar, extractors) and stop the worker."""
        self._stop.set()
        self._tasks.put(None)
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(5.0)
        self._cleanup_robot()
        self._reset()

    # --- connection listener ----------------------------------------------------

    def _on_connected(self, session):
        # No lock held here: remote calls made while a qi callback waits on a
        # lock can starve qi's threads.
        watched = tuple(self._order)
        self._reset()
        self._generation = object()
        self._memory = session.service("ALMemory")
        if self.config.people or self.config.emotion:
            self._subscribe(events.PEOPLE_DETECTED, self._on_people)
        if self.config.touch:
            self._subscribe(events.TOUCH_CHANGED, self._on_touch_changed)
            for name in events.TACTILE_EVENTS:
                self._subscribe(name, self._tactile_callback(name))
        if self.config.sonar:
            self._subscribe(events.SONAR_FRONT, self._on_sonar)
            self._sonar = self._subscribe_module(session, "ALSonar")
        if self.config.subscribe_extractors and (self.config.people or self.config.emotion):
            for name in ("ALPeoplePerception", "ALFaceCharacteristics"):
                if name == "ALFaceCharacteristics" and not self.config.emotion:
                    continue
                module = self._subscribe_module(session, name)
                if module is not None:
                    self._extractors.append(module)
        if self.config.vocabulary:
            self._subscribe(events.WORD_RECOGNIZED, self._on_word)
            self._setup_asr(session)
        if self.config.emotion and watched:
            # After a reconnection, watch the same people again at once rather
            # than waiting for the next PeopleDetected (their expression may
            # change before it comes).
            self._tracked = watched
            self._tasks.put(("people", self._generation, watched))
        log.info("sensing: subscribed to %d ALMemory keys", len(self._subscribers))

    def _on_lost(self, _reason):
        watched = list(self._order)
        self._reset()  # the session is gone: nothing to unsubscribe from
        self._order = watched  # remembered, to watch them again after reconnecting

    # --- subscribing ----------------------------------------------------------

    def _subscribe(self, key, callback):
        subscriber = self._memory.subscriber(native(key))
        link = subscriber.signal.connect(self._guard(key, callback))
        self._subscribers[key] = (subscriber, link)
        return subscriber

    def _guard(self, key, callback):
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

    def _setup_asr(self, session):
        name = native(self.config.subscriber_name)
        words = [native(w) for w in self.config.vocabulary]
        asr = session.service("ALSpeechRecognition")
        for attempt in (1, 2):
            try:
                asr.pause(True)
                if self.config.asr_language:
                    asr.setLanguage(native(self.config.asr_language))
                asr.setVocabulary(words, bool(self.config.word_spotting))
                asr.pause(False)
                asr.subscribe(name)
                self._asr = asr
                log.info("speech recognition on: %d words, word spotting %s",
                         len(words), bool(self.config.word_spotting))
                return
            except Exception as exc:
                if is_connection_error(exc):
                    raise
                if attempt == 2:
                    log.error("speech recognition not set up: %s", error_text(exc))
                    return
                log.warning("setting up speech recognition failed (%s); "
                            "unsubscribing %r and retrying once", error_text(exc), name)
                for method, args in (("unsubscribe", (name,)), ("removeAllContext", ())):
                    try:
                        getattr(asr, method)(*args)
                    except Exception as cleanup_exc:
                        log.debug("ASR %s: %s", method, error_text(cleanup_exc))

    def _cleanup_robot(self):
        """Unsubscribe from the robot's modules, each call bounded in time."""
        if not self.connection.connected:
            return
        name = native(self.config.subscriber_name)
        modules = [m for m in [self._asr, self._sonar] + list(self._extractors) if m is not None]
        futures = []
        for module in modules:
            try:
                futures.append(call_async(module.unsubscribe, name))
            except Exception as exc:
                log.debug("unsubscribe: %s", error_text(exc))
        for key, (subscriber, link) in list(self._subscribers.items()) + list(self._people.items()):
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

    def _on_people(self, value):
        payload, people = events.people_detected(value)
        if payload is None:
            log.debug("ignoring PeopleDetected %r", value)
            return
        if self.config.people:
            self.queue.put("distance", payload)
        if self.config.emotion:
            tracked = tuple(people[:max(1, int(self.config.max_tracked_people))])
            if tracked and tracked != self._tracked:
                self._tracked = tracked
                self._tasks.put(("people", self._generation, tracked))

    def _expression_callback(self, person):
        def on_expression(value):
            self._people_seen[person] = True
            self._put_expression(value, person)
        return on_expression

    def _put_expression(self, value, person):
        payload = events.expression_properties(value, person)
        if payload is None:
            log.debug("ignoring expression %r of person %s", value, person)
            return
        self.queue.put("emotion", payload)

    def _on_touch_changed(self, value):
        with self._lock:
            now = time.time()
            for group, payload in events.touch_changed(value):
                if self._touch.accept(group, now):
                    self.queue.put("touch", payload)

    def _tactile_callback(self, name):
        def on_tactile(value):
            press = events.tactile_event(name, value)
            if press is None:
                return
            with self._lock:
                if self._touch.accept(press[0], time.time()):
                    self.queue.put("touch", press[1])
        return on_tactile

    def _on_word(self, value):
        payload = events.word_recognized(value, float(self.config.speech_min_confidence))
        if payload is None:
            log.debug("ignoring WordRecognized %r", value)
            return
        self.queue.put("speech", payload)

    def _on_sonar(self, value):
        self._last_sonar_event = time.time()
        payload = events.sonar_value(value, float(self.config.sonar_nothing_m))
        if payload is not None:
            self._last_sonar = payload.get("metres", -1.0)
            self.queue.put("distance", payload)

    # --- worker thread ------------------------------------------------------------

    def _work(self):
        poll = float(self.config.sonar_poll_s) if self.config.sonar else 0.0
        next_poll = time.time() + poll
        while not self._stop.is_set():
            timeout = max(0.01, next_poll - time.time()) if poll > 0 else 1.0
            try:
                task = self._tasks.get(timeout=timeout)
            except Empty:
                task = ()
            if task is None:
                break
            try:
                if task and task[0] == "people":
                    self._track_people(task[1], task[2])
                if poll > 0 and time.time() >= next_poll:
                    next_poll = time.time() + poll
                    self._poll_sonar(poll)
            except Exception as exc:
                if not self.connection.check_error(exc):
                    log.exception("sensing task %r failed", task)

    def _track_people(self, generation, tracked):
        """Watch the expressions of the ``tracked`` people (worker thread only).

        At most ``max_tracked_people`` subscriptions are kept: a person who
        is no longer detected stays watched until a newly detected one needs
        the place (so a flickering detection does not churn subscriptions).
        """
        memory = self._memory
        if generation is not self._generation or memory is None:
            return
        limit = max(1, int(self.config.max_tracked_people))
        new = [person for person in tracked if person not in self._people]
        for person in list(self._order):
            if len(self._people) + len(new) <= limit:
                break
            if person in tracked:
                continue
            self._order.remove(person)
            subscriber, link = self._people.pop(person)
            self._people_seen.pop(person, None)
            try:
                subscriber.signal.disconnect(link)
            except Exception as exc:
                log.debug("disconnecting person %s: %s", person, error_text(exc))
        for person in new:
            key = events.expression_key(person)
            subscriber = memory.subscriber(native(key))
            link = subscriber.signal.connect(self._guard(key, self._expression_callback(person)))
            self._people[person] = (subscriber, link)
            self._order.append(person)
            log.info("watching the expressions of person %d", person)
        for person in new:
            try:
                value = memory.getData(native(events.expression_key(person)))
            except Exception as exc:
                if is_connection_error(exc):
                    raise
                continue  # no scores yet
            if generation is self._generation and not self._people_seen.get(person):
                self._put_expression(value, person)

    def _poll_sonar(self, period):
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
