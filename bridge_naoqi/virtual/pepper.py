"""``VirtualPepper``: a qi session that looks like a Pepper running NAOqi 2.5, and its scripted user.

::

    with VirtualPepper(time_scale=0.1) as pepper:        # listens on tcp://127.0.0.1:<free port>
        session = qi.Session()
        session.connect(pepper.url)
        memory = session.service("ALMemory")
        subscriber = memory.subscriber("WordRecognized")  # keep it referenced
        subscriber.signal.connect(print)
        pepper.play("paper")                               # the scripted user starts
        pepper.wait_scenario(timeout=5)
        print(pepper.calls("ALTextToSpeech", "say"))

Besides the NAOqi services (``naoqi.SERVICE_CLASSES``) the session
offers ``VirtualPepperControl`` so that a test in another process can read
the journal and drive the scripted user; see ``control.VirtualPepperControl``.
The scripted user's runs are ``user.ScenarioRun``.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import qi

from pepper_pomdp.errors import PepperPomdpError

from .journal import Call, Journal, plain
from .naoqi import SERVICE_CLASSES, MemoryStore, Robot, Timing
from .naoqi.speech import recognise
from .scenario import Scenario, Step, expand, load_scenario
from .user import ScenarioRun, UserAction

__all__ = ["VirtualPepper", "VirtualPepperError"]

LOOPBACK = ("127.0.0.1", "localhost", "::1", "[::1]")
USER_PREFIX = "User/"

Autoplay = Literal["now", "subscribe", "off"]


class VirtualPepperError(PepperPomdpError):
    """The virtual Pepper cannot start (e.g. its port is taken)."""


class VirtualPepper:
    """A virtual Pepper on a real qi session: NAOqi 2.5 services, a journal, a scripted user.

    ``listen``: where to listen (loopback; port 0 picks a free port, see
    ``url``). ``time_scale`` multiplies every duration (speech, animations,
    postures) and the scenario times: 0.1 runs ten times faster.
    ``speech_rate``: seconds per spoken character at time scale 1 (a
    ``timing=Timing(...)`` replaces both and sets the other durations).
    ``scenario`` (a built-in name such as ``"paper"``, a path or a
    ``Scenario``) is played at ``start()`` (``autoplay="now"``), at the
    first ``ALMemory.subscriber``/``subscribeToEvent`` call
    (``"subscribe"``) or only by ``play()`` (``"off"``).
    ``strict_asr``: ``setVocabulary`` fails while the ASR runs, as on a
    robot. ``strict_sensors``: the scripted user's events are dropped
    while the extractor that produces them (ALSonar, ALPeoplePerception,
    ALFaceCharacteristics, ALSpeechRecognition) has no subscriber.
    ``subscriber_fails``: ``ALMemory.subscriber()`` raises ``Invalid
    signature``, as qi 3 clients report against NAOqi 2.5 robots.
    ``first_person_id``: the id of the first person who appears (default:
    random, as NAOqi's ids differ from one run to the next).
    ``autonomous_dialog``: Autonomous Life's dialogue runs (in the solitary
    and interactive states, as on a Pepper as it comes) and so ALDialog
    holds ALSpeechRecognition until ``ALAutonomousLife.setState("disabled")``
    (see ``naoqi.life`` and ``naoqi.speech``). ``asr_fault``: ``"grammar"``
    (a grammar left behind: ``setVocabulary`` fails until ``unsubscribe`` or
    ``removeAllContext``) or ``"subscribe"`` (``subscribe`` refused).

    Steps whose event is ``User/...`` are what the user does, and the
    robot's perception turns them into NAOqi's keys and events
    (``naoqi.perception.People``, ``naoqi.speech.recognise``):
    ``User/Appears`` (metres), ``User/Moves`` (metres), ``User/Face``
    (five scores), ``User/Says`` ([phrase, confidence]), ``User/Leaves``.
    """

    def __init__(
        self,
        listen: str = "tcp://127.0.0.1:0",
        *,
        time_scale: float = 1.0,
        speech_rate: float = 0.06,
        timing: Timing | None = None,
        scenario: str | Path | Scenario | None = None,
        autoplay: Autoplay = "now",
        start_from: float = 0.0,
        strict_asr: bool = True,
        strict_sensors: bool = False,
        subscriber_fails: bool = False,
        first_person_id: int | None = None,
        autonomous_dialog: bool = False,
        asr_fault: str | None = None,
        control: bool = True,
    ) -> None:
        if autoplay not in ("now", "subscribe", "off"):
            raise ValueError(f"autoplay = {autoplay!r}: expected 'now', 'subscribe' or 'off'")
        self.listen = listen
        self.timing = timing or Timing(speech_rate=speech_rate, time_scale=time_scale)
        self.scenario = load_scenario(scenario) if scenario is not None else None
        self.autoplay = autoplay
        self.start_from = float(start_from)
        self.journal = Journal()
        self.robot = Robot(
            self.timing,
            strict_asr=strict_asr,
            strict_sensors=strict_sensors,
            journal=self.journal,
            subscriber_fails=subscriber_fails,
            first_person_id=first_person_id,
            autonomous_dialog=autonomous_dialog,
            asr_fault=asr_fault,
        )
        self.session: qi.Session | None = None
        self.user_log: list[UserAction] = []
        self.run: ScenarioRun | None = None
        self.started_at: float | None = None
        self._control = control
        self._lock = threading.RLock()
        self._user_listeners: list[Callable[[UserAction], object]] = []
        self._intent_listeners: list[Callable[[str], object]] = []
        self._url: str | None = None
        self._autoplayed = False
        self._stopped = False
        self._services: list[tuple[int, object]] = []

    # --- life cycle -------------------------------------------------------------------

    def start(self) -> VirtualPepper:
        if self.session is not None:
            raise VirtualPepperError("this virtual Pepper was already started")
        session = qi.Session()
        try:
            session.listenStandalone(self.listen)
        except RuntimeError as exc:
            session.close()
            self.robot.shutdown()
            detail = re.sub(r"\s*\[system:.*", "", str(exc).strip().splitlines()[-1])
            raise VirtualPepperError(f"cannot listen on {self.listen}: {detail}") from None
        self.session = session
        self.started_at = time.monotonic()
        for cls in SERVICE_CLASSES:
            service = cls(self.robot)
            self._services.append((session.registerService(cls.__name__, service), service))
        if self._control:
            from .control import CONTROL_SERVICE, VirtualPepperControl  # it imports this module

            control = VirtualPepperControl(self)
            self._services.append((session.registerService(CONTROL_SERVICE, control), control))
        endpoints = [e for e in session.endpoints() if e.startswith(("tcp://", "tcps://"))]
        self._url = endpoints[0] if endpoints else session.url()
        if self.scenario is not None:
            if self.autoplay == "now":
                self._autoplayed = True
                self.play(self.scenario, start_from=self.start_from)
            elif self.autoplay == "subscribe":
                self.robot.on_subscribe.append(self._on_first_subscribe)
        return self

    def stop(self) -> None:
        """Stop the scenario, end pending calls with an error and close the session."""
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
            run = self.run
        if run is not None:
            run.stop()
        self.robot.shutdown()
        if self.session is not None:
            # Unregister before closing: a process that closes a session with
            # clients connected and exits at once dies in libqi's teardown
            # about one time in seven ("terminate called without an active
            # exception", SIGABRT); unregistering first avoided it (0 in 160).
            for service_id, _service in reversed(self._services):
                try:
                    self.session.unregisterService(service_id)
                except RuntimeError:
                    pass
            self.session.close()

    def __enter__(self) -> VirtualPepper:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    @property
    def url(self) -> str:
        """The URL clients connect to, e.g. ``tcp://127.0.0.1:40123``."""
        if self._url is None:
            raise VirtualPepperError("the virtual Pepper is not started")
        return self._url

    @property
    def memory(self) -> MemoryStore:
        return self.robot.memory

    # --- the journal ---------------------------------------------------------------------

    def calls(self, service: str | None = None, method: str | None = None, since: int = 0) -> list[Call]:
        """The calls clients made, in arrival order (optionally one service/method)."""
        return self.journal.calls(service, method, since)

    def wait_for_call(
        self, service: str | None = None, method: str | None = None, since: int = 0, timeout: float = 5.0
    ) -> Call | None:
        return self.journal.wait_for(service, method, since, timeout)

    def on_call(self, listener: Callable[[Call], object]) -> None:
        """``listener(call)`` for every call, on the calling qi thread (keep it short)."""
        self.journal.on_call(listener)

    def on_done(self, listener: Callable[[Call], object]) -> None:
        self.journal.on_done(listener)

    def on_user(self, listener: Callable[[UserAction], object]) -> None:
        """``listener(action)`` for everything the scripted user does, once the robot had it."""
        with self._lock:
            self._user_listeners.append(listener)

    def on_user_note(self, listener: Callable[[str], object]) -> None:
        """``listener(note)`` as the user acts, before the robot perceives it: a narration that
        comes before what the robot observes of it (``on_user`` comes after, and says whether
        the robot got it)."""
        with self._lock:
            self._intent_listeners.append(listener)

    def _announce(self, note: str) -> None:
        if note:
            with self._lock:
                listeners = list(self._intent_listeners)
            for listener in listeners:
                listener(note)

    def state(self) -> dict[str, Any]:
        state = self.robot.state()
        state["scenario"] = self.run.status() if self.run is not None else None
        return state

    # --- the scripted user -------------------------------------------------------------------

    def play(
        self, scenario: str | Path | Scenario, time_scale: float | None = None, start_from: float = 0.0
    ) -> ScenarioRun:
        """Play a scenario (stopping the one playing); ``time_scale`` defaults to the robot's."""
        scenario = load_scenario(scenario)
        run = ScenarioRun(self, scenario, self.timing.time_scale if time_scale is None else time_scale, start_from)
        with self._lock:
            if self._stopped:
                raise VirtualPepperError("the virtual Pepper is stopped")
            previous, self.run = self.run, run
        if previous is not None:
            previous.stop()
        return run.start()

    def wait_scenario(self, timeout: float | None = None) -> bool:
        """True when the current scenario has played every step (False on timeout or none)."""
        run = self.run
        return run.wait(timeout) if run is not None else False

    def stop_scenario(self) -> None:
        run = self.run
        if run is not None:
            run.stop()

    def raise_event(self, key: str, value: Any, note: str = "") -> UserAction:
        """``ALMemory.raiseEvent`` as the robot's sensors do it (not journaled; in ``user_log``)."""
        return self._user(0, "event", key, value, note, "control")

    def insert_data(self, key: str, value: Any, note: str = "") -> UserAction:
        """``ALMemory.insertData`` as the robot's sensors do it (not journaled; in ``user_log``)."""
        return self._user(0, "data", key, value, note, "control")

    def get_data(self, key: str) -> Any:
        return self.robot.memory.get(key)

    def _deliver(self, step: Step, number: int, scenario: str) -> UserAction:
        if step.event.startswith(USER_PREFIX):
            return self.user_does(step.event, step.value, step.note, number, scenario)
        reason = self.robot.sensor_blocked(step.event)
        return self._user(number, step.kind, step.event, expand(step.value), step.note, scenario, reason)

    def user_does(
        self, what: str, value: Any, note: str = "", number: int = 0, scenario: str = "control"
    ) -> UserAction:
        """The user acts (``User/Appears`` ...); the robot perceives it as NAOqi would."""
        people = self.robot.people
        reason: str | None = None
        self._announce(note)
        try:
            if what == "User/Appears":
                people.appears(float(value))
            elif what == "User/Moves":
                people.moves(float(value))
            elif what == "User/Face":
                people.face([float(v) for v in value])
            elif what == "User/Leaves":
                people.leaves()
            elif what == "User/Says":
                recognised, reason = recognise(self.robot, str(value[0]), float(value[1]))
                if recognised is not None:
                    self.robot.memory.put("WordRecognized", recognised, True)
            else:
                raise ValueError(f"unknown user action {what!r}")
        except (ValueError, TypeError, IndexError) as exc:
            reason = f"{what}: {exc}"  # e.g. a face with nobody there: recorded, not delivered
        action = UserAction(
            time.monotonic(), number, "user", what, plain(value), note, scenario, reason is None, reason
        )
        with self._lock:
            self.user_log.append(action)
            listeners = list(self._user_listeners)
        for listener in listeners:
            listener(action)
        return action

    def _user(
        self, number: int, kind: str, key: str, value: Any, note: str, scenario: str, blocked: str | None = None
    ) -> UserAction:
        value = plain(value)
        action = UserAction(time.monotonic(), number, kind, key, value, note, scenario, blocked is None, blocked)
        with self._lock:
            self.user_log.append(action)
            listeners = list(self._user_listeners)
        self._announce(note)
        if blocked is None:
            self.robot.memory.put(key, value, kind == "event")
        for listener in listeners:
            listener(action)
        return action

    def _on_first_subscribe(self, _key: str) -> None:
        with self._lock:
            if self._autoplayed or self._stopped or self.scenario is None:
                return
            self._autoplayed = True
        self.play(self.scenario, start_from=self.start_from)
