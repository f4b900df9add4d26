"""The virtual Pepper's scripted user: what it did (``UserAction``) and a scenario played on its thread (``ScenarioRun``)."""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING, Any

from .journal import Call
from .scenario import Scenario

if TYPE_CHECKING:
    from .pepper import VirtualPepper

__all__ = ["MIN_GAP_S", "SCENE_STEPS", "ScenarioRun", "UserAction"]

MIN_GAP_S = 0.005  # real seconds between two steps due at the same time (keeps their order)
# Steps that set the scene rather than happen: played at once when a run starts later (``start_from``).
SCENE_STEPS = ("User/Appears", "User/Moves", "User/Face", "User/Leaves")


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
