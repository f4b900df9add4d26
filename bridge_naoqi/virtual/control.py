"""``VirtualPepperControl``: the qi service through which a test in another process reads the journal and drives the scripted user."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import qi

from .naoqi import ASR_FAULTS, NaoqiError, Timing, failed
from .pepper import VirtualPepperError
from .scenario import Scenario, ScenarioError, load_scenario, parse_scenario

if TYPE_CHECKING:
    from .pepper import VirtualPepper

__all__ = ["CONTROL_SERVICE", "VirtualPepperControl"]

CONTROL_SERVICE = "VirtualPepperControl"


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
