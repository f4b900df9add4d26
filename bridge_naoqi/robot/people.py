"""Who is there, for ``sensing.Sensing``: the people tracked, the user leaving, and their expressions.

The rules are those of ``sensing``'s docstring: the nearest
``max_tracked_people`` of ``PeopleDetected`` are tracked; the user leaving
(``JustLeft``, a ``PeopleList`` without them, an empty ``PeopleDetected``, or
``people_timeout_s`` without a detection) is reported once; the tracked
people's expressions are read (``getListData``) and reported when they
change. ``People`` shares its ``Sensing``'s lock, queue and task queue, and
reads the current connection's ALMemory and generation from it.
"""

import logging
import time

from . import events
from .compat import native
from .session import is_connection_error

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Dict, Optional, Tuple  # noqa: F401  # novm

# Its lines are sensing's: one logger for what the robot perceives.
log = logging.getLogger("bridge_naoqi.robot.sensing")


class People(object):
    """The people ``sensing`` perceives; its callbacks run on qi threads and only convert and enqueue."""

    def __init__(self, sensing):
        # type: (Any) -> None
        self._sensing = sensing
        self.config = sensing.config
        self.queue = sensing.queue
        self._lock = sensing._lock
        self._tasks = sensing._tasks
        self.reset()

    def reset(self):
        # type: () -> None
        """Nobody known (a new connection: NAOqi's ids may have changed)."""
        with self._lock:
            self._tracked = ()  # type: Tuple[int, ...]  # ids of the tracked people, nearest first
            self._reported = {}  # type: Dict[int, Any]  # person id -> last expression reported
            self._present = False  # somebody was detected and has not left
            self._nobody_reported = False  # "band none" was reported since the last detection
            self._last_seen = 0.0
            self._last_distance = None  # type: Optional[float]

    @property
    def tracked(self):
        # type: () -> Tuple[int, ...]
        """Ids of the people whose expressions are read now."""
        with self._lock:
            return tuple(sorted(self._tracked))

    def read_people_list(self, generation):
        # type: (object) -> None
        """Who is there now (ids are those of this NAOqi run; the old ones are forgotten)."""
        try:
            ids = events.person_ids(self._sensing._memory.getData(native(events.PEOPLE_LIST)))
        except Exception as exc:
            if is_connection_error(exc):
                raise
            return
        if ids and generation is self._sensing._generation:
            with self._lock:
                self._tracked = tuple(ids[:max(1, int(self.config.max_tracked_people))])
                self._present = True
                self._last_seen = time.time()
            log.info("people present at connection: %s", ", ".join(str(i) for i in ids))

    def on_people(self, value):
        # type: (Any) -> None
        payload, people = events.people_detected(value)
        if payload is None:
            log.debug("ignoring PeopleDetected %r", value)
            return
        if not people:
            self._left("an empty PeopleDetected")
            return
        with self._lock:
            self._present = True
            self._nobody_reported = False
            self._last_seen = time.time()
            tracked = tuple(people[:max(1, int(self.config.max_tracked_people))])
            changed = tracked != self._tracked
            self._tracked = tracked
            for person in list(self._reported):
                if person not in tracked:
                    del self._reported[person]
        if self.config.people:
            # PeopleDetected comes several times a second: report a distance that moved (1 cm).
            with self._lock:
                moved = self._last_distance is None or abs(payload["metres"] - self._last_distance) >= 0.01
                if moved:
                    self._last_distance = payload["metres"]
            if moved:
                self.queue.put("distance", payload)
        if changed and self.config.emotion:
            log.info("tracking the expressions of person(s) %s", ", ".join(str(p) for p in tracked))
            self._tasks.put(("faces", self._sensing._generation))

    def on_just_left(self, value):
        # type: (Any) -> None
        person = events.person_id(value)
        with self._lock:
            if person is None or person not in self._tracked:
                return
            rest = tuple(p for p in self._tracked if p != person)
            self._tracked = rest
            self._reported.pop(person, None)
        if not rest:
            self._left("JustLeft %d" % person)

    def on_people_list(self, value):
        # type: (Any) -> None
        ids = events.person_ids(value)
        if ids is None:
            return
        with self._lock:
            if not self._present and not self._tracked:
                return
            rest = tuple(p for p in self._tracked if p in ids)
            self._tracked = rest
        if not rest and not ids:
            self._left("an empty PeopleList")

    def _left(self, why):
        # type: (str) -> None
        """Nobody is there any more: report it once and stop tracking anybody."""
        with self._lock:
            was_present = self._present
            first = not self._nobody_reported
            self._present = False
            self._nobody_reported = True
            self._tracked = ()
            self._reported = {}
            self._last_distance = None
        if was_present:
            log.info("the user left (%s)", why)
        # Once per absence; an empty PeopleDetected before anybody came also says nobody is there.
        if self.config.people and (was_present or (first and why == "an empty PeopleDetected")):
            self.queue.put("distance", dict(events.NOBODY))

    def on_smiling(self, value):
        # type: (Any) -> None
        person = events.person_id(value)
        with self._lock:
            tracked = person is not None and person in self._tracked
        if tracked:
            self._tasks.put(("faces", self._sensing._generation))

    def _put_expression(self, value, person):
        # type: (Any, int) -> bool
        payload = events.expression_properties(value, person)
        if payload is None:
            log.debug("ignoring expression %r of person %s", value, person)
            return False
        self.queue.put("emotion", payload)
        return True

    def read_faces(self):
        # type: () -> None
        """Read the tracked people's expressions (one getListData) and report what changed."""
        memory = self._sensing._memory
        generation = self._sensing._generation
        with self._lock:
            tracked = self._tracked
        if memory is None or not tracked:
            return
        keys = [native(events.expression_key(person)) for person in tracked]
        try:
            values = list(memory.getListData(keys))
        except Exception as exc:
            if is_connection_error(exc):
                raise
            # Some NAOqi versions fail the whole call for one missing key: read them one by one.
            values = []
            for key in keys:
                try:
                    values.append(memory.getData(key))
                except Exception as key_exc:
                    if is_connection_error(key_exc):
                        raise
                    values.append(None)
        for person, value in zip(tracked, values):
            with self._lock:
                if generation is not self._sensing._generation or person not in self._tracked:
                    continue  # the person left meanwhile: the value may be stale
                if value is None or self._reported.get(person) == value:
                    continue
                self._reported[person] = value
            self._put_expression(value, person)

    def check_timeout(self, now):
        # type: (float) -> None
        limit = float(self.config.people_timeout_s)
        with self._lock:
            overdue = self._present and limit > 0 and now - self._last_seen >= limit
        if overdue:
            self._left("nobody detected for %.1f s" % limit)
