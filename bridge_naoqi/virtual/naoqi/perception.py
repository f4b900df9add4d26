"""Perception: ALPeoplePerception, ALFaceCharacteristics and ALSonar, and ``People``,
the people in front of the virtual Pepper (driven by the scripted user's
``User/*`` steps).

What NAOqi 2.5 documents, and what ``People`` therefore does:

- "ALPeoplePerception API"
  (http://doc.aldebaran.com/2-5/naoqi/peopleperception/alpeopleperception-api.html)
  and its overview (.../alpeopleperception.html): an extractor that keeps a
  population of people, each with an id; a person who cannot be associated
  with a known one is new, with a **new id** (ids are not kept across an
  appearance, nor across a restart of NAOqi: ``People`` starts from a random
  id). While people are seen, ``PeoplePerception/PeopleDetected`` is raised
  with ``[[s, us], [[id, distance, pitch, yaw], ...], camera pose in torso
  frame, camera pose in robot frame, camera id]``; ``JustArrived`` (the id)
  is raised when someone joins the population, ``JustLeft`` (the id) when
  someone is removed from it, ``PeopleList`` / ``VisiblePeopleList`` (ids)
  when those lists change; ``Person/<id>/Distance`` and ``IsVisible`` are
  data. Nothing documents that ``PeopleDetected`` is raised with an empty
  list when nobody is left, so it is not: when the user walks away,
  ``PeopleDetected`` simply stops; the person leaves ``VisiblePeopleList`` at
  once and the population ``getTimeBeforeVisiblePersonDisappears()`` later
  (2 s by default; ``getTimeBeforePersonDisappears()``, 10 s, is for people
  out of the field of view). The maximum detection range is 3.5 m.
- "ALFaceCharacteristics API"
  (http://doc.aldebaran.com/2-5/naoqi/peopleperception/alfacecharacteristics-api.html):
  while subscribed, it analyses the faces of the people ALPeoplePerception
  tracks and **stores** ``PeoplePerception/Person/<id>/ExpressionProperties``
  (``[neutral, happy, surprised, angry, sad]``) with ``insertData``: no
  event. Its one event is ``FaceCharacteristics/PersonSmiling`` (the id),
  raised when a person's smile degree passes ``setSmilingThreshold`` (0.7 by
  default). A face is analysed only when close enough to be seen well:
  ``People.face_range`` (1.5 m, our assumption; the documentation gives no
  figure). When the person leaves, the key is left as it was (stale).
- "ALSonar API" (http://doc.aldebaran.com/2-5/naoqi/sensors/alsonar-api.html):
  the front sonar's key is updated only while ALSonar has a subscriber.
"""

from __future__ import annotations

import random
import threading
import time
from typing import TYPE_CHECKING, Any

import qi

from .common import Extractor, as_flag, as_number, naoqi

if TYPE_CHECKING:
    from ..clock import Timer
    from .robot import Robot

__all__ = ["ALFaceCharacteristics", "ALPeoplePerception", "ALSonar", "People", "Person"]

MIN_FRAME_S = 0.05
CAMERA_POSE = [0.0, 0.0, 1.2, 0.0, 0.0, 0.0]
PEOPLE = "PeoplePerception/"


def person_key(person: int, name: str) -> str:
    return f"{PEOPLE}Person/{person}/{name}"


class Person:
    __slots__ = ("distance", "face", "id", "pitch", "seen_until", "smiling", "visible", "yaw")

    def __init__(self, id_: int, distance: float, pitch: float, yaw: float) -> None:
        self.id = id_
        self.distance = distance
        self.pitch = pitch
        self.yaw = yaw
        self.face: list[float] | None = None
        self.visible = True
        self.smiling = False
        self.seen_until: float | None = None  # when a person who left is removed (monotonic)


class People:
    """The people in front of the robot, as ALPeoplePerception and ALFaceCharacteristics see them.

    ``appears(distance)``, ``moves(distance)``, ``face(scores)``, ``leaves()``
    act on the current user (the last who appeared). Every ``period``
    scenario seconds, while somebody is seen, the robot raises
    ``PeopleDetected`` and refreshes the stored keys.
    """

    def __init__(self, robot: Robot, first_id: int | None = None, period: float = 0.2, face_range: float = 1.5) -> None:
        self._robot = robot
        self._lock = threading.RLock()
        self._next_id = first_id if first_id is not None else random.randint(10000, 60000)
        self._people: dict[int, Person] = {}
        self._user: Person | None = None
        self._timer: Timer | None = None
        self.period = period
        self.face_range = face_range
        self.visible_timeout = 2.0  # setTimeBeforeVisiblePersonDisappears
        self.hidden_timeout = 10.0  # setTimeBeforePersonDisappears
        self.smiling_threshold = 0.7

    @property
    def user(self) -> int | None:
        with self._lock:
            return None if self._user is None else self._user.id

    def ids(self, visible_only: bool = False) -> list[int]:
        with self._lock:
            return [p.id for p in self._people.values() if p.visible or not visible_only]

    # --- what the scripted user does -------------------------------------------------

    def appears(self, distance: float, pitch: float = -0.1, yaw: float = 0.0) -> int:
        with self._lock:
            person = Person(self._next_id, distance, pitch, yaw)
            self._next_id += 1
            self._people[person.id] = person
            self._user = person
        memory = self._robot.memory
        memory.put(person_key(person.id, "Distance"), distance, False)
        memory.put(person_key(person.id, "IsVisible"), True, False)
        memory.put(PEOPLE + "JustArrived", person.id, True)
        self._lists_changed()
        self._tick()
        return person.id

    def moves(self, distance: float) -> None:
        with self._lock:
            if self._user is None:
                raise ValueError("nobody is there to move (add a User/Appears step first)")
            self._user.distance = distance
            self._user.visible = True
            self._user.seen_until = None
        self._tick()

    def face(self, scores: list[float]) -> None:
        with self._lock:
            if self._user is None:
                raise ValueError("nobody is there to make a face (add a User/Appears step first)")
            self._user.face = list(scores)

    def leaves(self) -> None:
        with self._lock:
            person = self._user
            if person is None:
                return
            self._user = None
            person.visible = False
            person.seen_until = time.monotonic() + self._robot.timing.real(self.visible_timeout)
        self._robot.memory.put(person_key(person.id, "IsVisible"), False, False)
        self._lists_changed()

    def reset(self) -> None:
        """``ALPeoplePerception.resetPopulation``: everybody forgotten (they will come back with new ids)."""
        with self._lock:
            self._people.clear()
            self._user = None

    # --- what the robot does on its own ---------------------------------------------

    def _lists_changed(self) -> None:
        memory = self._robot.memory
        memory.put(PEOPLE + "PeopleList", self.ids(), True)
        memory.put(PEOPLE + "VisiblePeopleList", self.ids(visible_only=True), True)

    def _tick(self) -> None:
        """One frame of perception; schedules the next while anybody is known."""
        robot = self._robot
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            now = time.monotonic()
            gone = [p for p in self._people.values() if p.seen_until is not None and now >= p.seen_until]
            for person in gone:
                del self._people[person.id]
            seen = sorted((p for p in self._people.values() if p.visible), key=lambda p: p.distance)
            seen = [p for p in seen if p.distance <= robot.people_range]
            analysed = [p for p in seen if p.face is not None and p.distance <= self.face_range]
            faces, smiles = [], []
            if analysed and robot.faces_analysed():
                for person in analysed:
                    assert person.face is not None
                    faces.append((person.id, list(person.face)))
                    smiling = person.face[1] >= self.smiling_threshold
                    if smiling and not person.smiling:
                        smiles.append(person.id)
                    person.smiling = smiling
            busy = bool(self._people)
        memory = robot.memory
        for person in gone:
            memory.put(PEOPLE + "JustLeft", person.id, True)
        if gone:
            self._lists_changed()
        if seen and robot.people_perceived():
            for person in seen:
                memory.put(person_key(person.id, "Distance"), person.distance, False)
            stamp = time.time()
            seconds = int(stamp)
            memory.put(
                PEOPLE + "PeopleDetected",
                [
                    [seconds, int((stamp - seconds) * 1e6)],
                    [[p.id, p.distance, p.pitch, p.yaw] for p in seen],
                    list(CAMERA_POSE),
                    list(CAMERA_POSE),
                    0,
                ],
                True,
            )
        if faces:
            for person_id, scores in faces:
                memory.put(person_key(person_id, "ExpressionProperties"), scores, False)
            for person_id in smiles:
                memory.put("FaceCharacteristics/PersonSmiling", person_id, True)
        if busy:
            with self._lock:
                if self._timer is None:
                    # A frame rate is the robot's own: scaled with the scenario, but never above 20 Hz.
                    frame = max(MIN_FRAME_S, robot.timing.real(self.period))
                    self._timer = robot.clock.call_later(frame, self._tick)

    def stop(self) -> None:
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None


@qi.multiThreaded()
class ALSonar(Extractor):
    _service = "ALSonar"


@qi.multiThreaded()
class ALFaceCharacteristics(Extractor):
    _service = "ALFaceCharacteristics"

    @naoqi("b", "i")
    def analyzeFaceCharacteristics(self, person: Any) -> bool:
        return int(as_number(person, "id")) in self._robot.people.ids(visible_only=True)

    @naoqi("v", "f")
    def setSmilingThreshold(self, threshold: Any) -> None:
        self._robot.people.smiling_threshold = as_number(threshold, "threshold")

    @naoqi("f")
    def getSmilingThreshold(self) -> float:
        return self._robot.people.smiling_threshold


@qi.multiThreaded()
class ALPeoplePerception(Extractor):
    _service = "ALPeoplePerception"

    @naoqi("v")
    def resetPopulation(self) -> None:
        memory = self._robot.memory
        for key in memory.keys():
            if key.startswith("PeoplePerception/Person/"):
                memory.remove(key)
        self._robot.people.reset()
        memory.put("PeoplePerception/PeopleList", [], True)
        memory.put("PeoplePerception/VisiblePeopleList", [], True)

    @naoqi("v", "f")
    def setTimeBeforePersonDisappears(self, seconds: Any) -> None:
        self._robot.people.hidden_timeout = as_number(seconds, "seconds")

    @naoqi("f")
    def getTimeBeforePersonDisappears(self) -> float:
        return self._robot.people.hidden_timeout

    @naoqi("v", "f")
    def setTimeBeforeVisiblePersonDisappears(self, seconds: Any) -> None:
        self._robot.people.visible_timeout = as_number(seconds, "seconds")

    @naoqi("f")
    def getTimeBeforeVisiblePersonDisappears(self) -> float:
        return self._robot.people.visible_timeout

    @naoqi("v", "b")
    def setFastModeEnabled(self, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.people_fast_mode = as_flag(enabled, "enabled")

    @naoqi("b")
    def isFastModeEnabled(self) -> bool:
        return self._robot.people_fast_mode

    @naoqi("v", "f")
    def setMaximumDetectionRange(self, metres: Any) -> None:
        with self._robot.lock:
            self._robot.people_range = as_number(metres, "range")

    @naoqi("f")
    def getMaximumDetectionRange(self) -> float:
        return self._robot.people_range
