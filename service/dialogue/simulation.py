"""A fleet on a simulated clock: the one loop that synthetic users and tests drive.

What arrives is scheduled at its time (``at``); ``advance(until)`` hands it to
the fleet in time order and fires the fleet's deadlines in between, as the
service's loop timer would, the clock jumping from one to the next. A
deadline due at the same moment as an arrival is fired first (it was due
"by" then). Arrivals within ``batch`` seconds of the first are handed over
together, as a hand-off under load would. What the fleet asks for goes to
``on_action`` as it is made, which may schedule more (a bridge answering a
command, a user answering the robot).
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable

import msgspec

from pepper_pomdp.dialogue.fleet import Action, Fleet
from pepper_pomdp.schemas import keys

__all__ = ["Arrival", "Simulation", "liveliness", "observation", "result"]


class Arrival(msgspec.Struct, frozen=True):
    """One input as the fleet takes it (the shape of ``runtime.bus.Inbound``)."""

    kind: str
    key: str
    payload: bytes
    bus_stamp: float | None
    arrival: float
    alive: bool = True
    size: int = 0


def observation(robot: str, modality: str, payload: bytes, stamp: float, arrival: float | None = None) -> Arrival:
    return Arrival(
        "obs",
        keys.observation(robot, modality),
        payload,
        stamp,
        stamp if arrival is None else arrival,
        size=len(payload),
    )


def result(robot: str, payload: bytes, at: float) -> Arrival:
    return Arrival("result", keys.result(robot), payload, at, at, size=len(payload))


def liveliness(robot: str, alive: bool, at: float, who: str = "bridge") -> Arrival:
    return Arrival("alive", keys.alive(robot, who), b"", None, at, alive)


class Simulation:
    def __init__(
        self,
        fleet: Fleet,
        *,
        start: float,
        on_action: Callable[[Action], object] = lambda action: None,
        on_input: Callable[[Arrival], object] = lambda item: None,
        batch: float = 0.0,
    ) -> None:
        self.fleet = fleet
        self.now = start
        self.on_action = on_action
        self.on_input = on_input  # told of each input as it is handed over (a recorder's view)
        self.batch = batch
        self._events: list[tuple[float, int, Arrival]] = []
        self._order = itertools.count()

    def at(self, when: float, item: Arrival) -> None:
        """``item`` reaches the fleet at ``when``."""
        heapq.heappush(self._events, (when, next(self._order), item))

    def advance(self, until: float) -> None:
        """Hand over what arrives and fire what is due, up to ``until``; the clock ends there."""
        fleet, events = self.fleet, self._events
        while True:
            deadline = fleet.next_deadline()
            arrival = events[0][0] if events else float("inf")
            if deadline is not None and deadline <= arrival and deadline <= until:
                self.now = max(self.now, deadline)
                self._act(fleet.tick(self.now))
                continue
            if arrival > until:
                break
            self.now = max(self.now, arrival)
            batch: list[Arrival] = []
            while events and events[0][0] <= arrival + self.batch:
                item = heapq.heappop(events)[2]
                self.on_input(item)
                batch.append(item)
            self._act(fleet.handle(batch, self.now))
        self.now = max(self.now, until)

    def run(self) -> None:
        """Until nothing is scheduled and nothing is due."""
        while True:
            deadline = self.fleet.next_deadline()
            times = [t for t in (self._events[0][0] if self._events else None, deadline) if t is not None]
            if not times:
                return
            self.advance(min(times))

    def _act(self, actions: list[Action]) -> None:
        for action in actions:
            self.on_action(action)
