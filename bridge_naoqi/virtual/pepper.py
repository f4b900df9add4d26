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
the journal and drive the scripted user; see ``VirtualPepperControl``.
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
from .naoqi import ASR_FAULTS, SERVICE_CLASSES, MemoryStore, NaoqiError, Robot, Timing, failed
from .naoqi.speech import recognise
from .scenario import Scenario, ScenarioError, Step, expand, load_scenario, parse_scenario

__all__ = [
    "CONTROL_SERVICE",
    "ScenarioRun",
    "UserAction",
    "VirtualPepper",
    "VirtualPepperControl",
    "VirtualPepperError",
]

CONTROL_SERVICE = "VirtualPepperControl"
MIN_GAP_S = 0.005  # real seconds between two steps due at the same time (keeps their order)
LOOPBACK = ("127.0.0.1", "localhost", "::1", "[::1]")
USER_PREFIX = "User/"
# Steps that set the scene rather than happen: played at once when a run starts later (``start_from``).
SCENE_STEPS = ("User/Appears", "User/Moves", "User/Face", "User/Leaves")

Autoplay = Literal["now", "subscribe", "off"]


class VirtualPepperError(PepperPomdpError):
    """The virtual Pepper cannot start (e.g. its port is taken)."""


class UserAction:
    """One thing the scripted user did (or would have done: ``delivered`` false)."""

    __slots__ = ("delivered", "key", "kind", "note", "reason", "scenario", "step", "t", "value")

    def __init__(
        self,
        t: float,
        step: int,
        kind: str,
        key: str,
        value: Any,
        note: str,
        scenario: str,
        delivered: bool = True,
        reason: str | None = None,
    ) -> None:
        self.t = t
        self.step = step  # 1-based step number; 0 for VirtualPepperControl.raise / insert
        self.kind = kind  # "event", "data" or "user" (a User/* step: what the robot perceives follows)
        self.key = key
        self.value = value
        self.note = note
        self.scenario = scenario
        self.delivered = delivered
        self.reason = reason

    def as_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.__slots__}

    def __repr__(self) -> str:
        flag = "" if self.delivered else f" NOT DELIVERED ({self.reason})"
        return f"<UserAction step {self.step} {self.kind} {self.key}={self.value!r} at {self.t:.3f}{flag}>"


class ScenarioRun:
    """A scenario being played on its own thread; ``stop()`` ends it early."""

    def __init__(self, pepper: VirtualPepper, scenario: Scenario, time_scale: float, start_from: float = 0.0) -> None:
        if time_scale <= 0:
            raise ValueError(f"time_scale = {time_scale!r} must be > 0")
        self.pepper = pepper
        self.scenario = scenario
        self.time_scale = float(time_scale)
        self.start_from = float(start_from)
        self.started: float | None = None
        self.finished: float | None = None
        self.played = 0  # steps played so far
        self.timed_out: list[int] = []  # steps whose `after` wait timed out
        self._stop = threading.Event()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"scenario-{scenario.name}", daemon=True)

    def start(self) -> ScenarioRun:
        self.started = time.monotonic()
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self.started is not None and not self._done.is_set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def stop(self) -> None:
        self._stop.set()
        self.pepper.journal.wake()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def wait(self, timeout: float | None = None) -> bool:
        """True once every step was played (or the run was stopped)."""
        return self._done.wait(timeout)

    def status(self) -> dict[str, Any]:
        return {
            "name": self.scenario.name,
            "running": self.running,
            "stopped": self.stopped,
            "played": self.played,
            "steps": len(self.scenario.steps),
            "timeScale": self.time_scale,
            "started": self.started,
            "finished": self.finished,
            "timedOut": list(self.timed_out),
        }

    def _run(self) -> None:
        try:
            self._play()
        finally:
            self.finished = time.monotonic()
            self._done.set()

    def _play(self) -> None:
        journal = self.pepper.journal
        scale = self.time_scale
        assert self.started is not None
        origin = self.started - self.start_from * scale
        mark = journal.done_mark()
        last = 0.0
        skipping = self.start_from > 0
        for number, step in enumerate(self.scenario.steps, 1):
            assert step.at is not None
            if skipping:
                if step.after != "start" or step.at < self.start_from:
                    if step.event in SCENE_STEPS:
                        self.pepper._deliver(step, number, self.scenario.name)  # who is there, and how
                    continue
                skipping = False
            if step.after == "start":
                target = origin + step.at * scale
            elif step.after == "previous":
                target = (last or self.started) + step.at * scale
            else:
                wanted = step.waits_for()

                def awaited(c: Call, w: Any = wanted) -> bool:
                    return (c.service, c.method) in w and c.error is None

                call = journal.wait_done(awaited, mark, step.timeout * scale, self._stop)
                if self._stop.is_set():
                    return
                if call is None:
                    self.timed_out.append(number)
                base = call.end if call is not None and call.end is not None else time.monotonic()
                target = base + step.at * scale
            target = max(target, last + MIN_GAP_S)
            if self._stop.wait(max(0.0, target - time.monotonic())):
                return
            self.pepper._deliver(step, number, self.scenario.name)
            self.played += 1
            last = time.monotonic()
            mark = journal.done_mark()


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


# --- the control service ------------------------------------------------------------------


def control(returns: str = "v", params: str = "", name: str | None = None) -> Callable[[Callable], Callable]:
    """A VirtualPepperControl method (not journaled); ``NaoqiError`` becomes a failed future."""

    def decorate(function: Callable) -> Callable:
        method = name or function.__name__

        def wrapper(self: VirtualPepperControl, *args: Any) -> Any:
            try:
                return function(self, *args)
            except (NaoqiError, ScenarioError, VirtualPepperError, ValueError) as exc:
                return failed(f"{CONTROL_SERVICE}::{method}\n\t{exc}")

        wrapper.__name__ = function.__name__
        wrapper.__doc__ = function.__doc__
        # libqi reads these to register the method under NAOqi's name and signature.
        setattr(wrapper, "__qi_name__", method)  # noqa: B010
        setattr(wrapper, "__qi_signature__", f"({params})")  # noqa: B010
        setattr(wrapper, "__qi_return_signature__", returns)  # noqa: B010
        return wrapper

    return decorate


def _in_thread(work: Callable[[], Any]) -> qi.Future:
    """Run a blocking wait on a plain thread and answer with a future (no libqi thread sleeps)."""
    promise = qi.Promise()

    def run() -> None:
        try:
            promise.setValue(work())
        except Exception as exc:
            promise.setError(f"{CONTROL_SERVICE}: {exc}")

    threading.Thread(target=run, daemon=True).start()
    return promise.future()


def _scenario_from_text(text: Any) -> Scenario:
    if not isinstance(text, str):
        raise NaoqiError(f"a scenario is TOML text or a name, got {text!r}")
    if "\n" not in text and "=" not in text:
        return load_scenario(text.strip())  # a built-in name or a path on the robot's side
    return parse_scenario(text, "<play>")


@qi.multiThreaded()
class VirtualPepperControl:
    """The test harness's service (not on a real robot).

    - ``journal()`` / ``journal(start)``: ``[[t, service, method, args], ...]``
      (``t``: ``time.monotonic()`` of the virtual Pepper's process; ``start``:
      a count of calls, e.g. a previous ``journalSize()``);
    - ``journalSize()``; ``clearJournal()``;
    - ``calls(service, method)`` (``""`` matches any) in the same rows;
    - ``waitForCall(service, method, start, timeout)``: the first such row
      from ``start`` on, waiting up to ``timeout`` s; ``None`` on timeout;
    - ``play(scenario)`` / ``play(scenario, time_scale)`` /
      ``play(scenario, time_scale, start_from)``: TOML text or a built-in
      name; returns the number of steps; validation errors come back as
      the call's error;
    - ``stopScenario()``; ``scenarioStatus()``; ``waitScenario(timeout)``;
    - ``raise(key, value)`` / ``insert(key, value)``: the robot's sensors raise or
      store a key now (from Python: ``raiseEvent`` / ``insertData``, or
      ``getattr(control, "raise")``);
    - ``userDoes(what, value)``: the user acts (``User/Appears``, ``User/Says``...),
      and the robot perceives it as NAOqi would; true if it did;
    - ``userLog()``: ``[{t, step, kind, key, value, note, scenario, delivered, reason}, ...]``;
    - ``state()``: the robot's state (posture, ASR, subscribers...);
    - ``now()``; ``timing()``; ``setTiming({name: value})`` (speech_rate,
      animation, posture, motion, time_scale);
    - ``setAutonomousDialog(on)``: Autonomous Life's dialogue runs (ALDialog
      holds ALSpeechRecognition while the life state is solitary or
      interactive) or not; ``setAsrFault(fault)``: ``""``, ``"grammar"`` or
      ``"subscribe"`` (see ``VirtualPepper``).
    """

    def __init__(self, pepper: VirtualPepper) -> None:
        self._pepper = pepper

    @control("m")
    def journal(self) -> list[list[Any]]:
        return self._pepper.journal.rows()

    @control("m", "i", name="journal")
    def journal_since(self, start: Any) -> list[list[Any]]:
        return self._pepper.journal.rows(since=int(start))

    @control("i")
    def journalSize(self) -> int:
        return len(self._pepper.journal)

    @control("v")
    def clearJournal(self) -> None:
        self._pepper.journal.clear()

    @control("m", "ss")
    def calls(self, service: Any, method: Any) -> list[list[Any]]:
        return [c.row() for c in self._pepper.calls(service or None, method or None)]

    @control("m", "ssif")
    def waitForCall(self, service: Any, method: Any, start: Any, timeout: Any) -> qi.Future:
        journal = self._pepper.journal

        def wait() -> list[Any] | None:
            call = journal.wait_for(service or None, method or None, int(start), float(timeout))
            return None if call is None else call.row()

        return _in_thread(wait)

    @control("i", "s")
    def play(self, scenario: Any) -> int:
        return len(self._pepper.play(_scenario_from_text(scenario)).scenario.steps)

    @control("i", "sf", name="play")
    def play_scaled(self, scenario: Any, time_scale: Any) -> int:
        return len(self._pepper.play(_scenario_from_text(scenario), float(time_scale)).scenario.steps)

    @control("i", "sff", name="play")
    def play_from(self, scenario: Any, time_scale: Any, start_from: Any) -> int:
        run = self._pepper.play(_scenario_from_text(scenario), float(time_scale), float(start_from))
        return len(run.scenario.steps)

    @control("v")
    def stopScenario(self) -> None:
        self._pepper.stop_scenario()

    @control("m")
    def scenarioStatus(self) -> dict[str, Any] | None:
        run = self._pepper.run
        return None if run is None else run.status()

    @control("b", "f")
    def waitScenario(self, timeout: Any) -> qi.Future:
        pepper = self._pepper
        return _in_thread(lambda: pepper.wait_scenario(float(timeout)))

    @control("v", "sm", name="raise")
    def raise_(self, key: Any, value: Any) -> None:
        self._pepper.raise_event(str(key), value, "VirtualPepperControl.raise")

    @control("v", "sm")
    def insert(self, key: Any, value: Any) -> None:
        self._pepper.insert_data(str(key), value, "VirtualPepperControl.insert")

    @control("b", "sm")
    def userDoes(self, what: Any, value: Any) -> bool:
        """The user acts (``User/Appears``, ``User/Says``...); true if the robot perceived it."""
        return self._pepper.user_does(str(what), value, "VirtualPepperControl.userDoes").delivered

    @control("v", "sm")
    def raiseEvent(self, key: Any, value: Any) -> None:
        """``raise`` under a name Python can call (``control.raise`` is a syntax error)."""
        self._pepper.raise_event(str(key), value, "VirtualPepperControl.raise")

    @control("v", "sm")
    def insertData(self, key: Any, value: Any) -> None:
        self._pepper.insert_data(str(key), value, "VirtualPepperControl.insert")

    @control("m")
    def userLog(self) -> list[dict[str, Any]]:
        with self._pepper._lock:
            return [a.as_dict() for a in self._pepper.user_log]

    @control("m")
    def state(self) -> dict[str, Any]:
        return self._pepper.state()

    @control("v", "b")
    def setAutonomousDialog(self, on: Any) -> None:
        robot = self._pepper.robot
        with robot.lock:
            robot.autonomous_dialog = bool(on)
        robot.life_changed()

    @control("v", "s")
    def setAsrFault(self, fault: Any) -> None:
        value = str(fault) or None
        if value not in ASR_FAULTS:
            raise NaoqiError(f'unknown ASR fault {value!r}; faults: grammar, subscribe (or "" for none)')
        robot = self._pepper.robot
        with robot.lock:
            robot.asr_fault = value

    @control("d")
    def now(self) -> float:
        return time.monotonic()

    @control("m")
    def timing(self) -> dict[str, float]:
        return self._pepper.timing.as_dict()

    @control("v", "m")
    def setTiming(self, values: Any) -> None:
        timing = self._pepper.timing
        if not isinstance(values, dict):
            raise NaoqiError(f"expected a map of timings, got {values!r}")
        current = timing.as_dict()
        unknown = sorted(set(values) - set(current))
        if unknown:
            raise NaoqiError(f"unknown timing {unknown[0]!r}; timings: {', '.join(sorted(current))}")
        checked = Timing(**{**current, **{k: float(v) for k, v in values.items()}})
        for key, value in checked.as_dict().items():
            setattr(timing, key, value)
