"""Turn alignment: from a stream of timestamped readings to turns of evidence.

Rules (all time stamps are Unix seconds: the message's own ``stamp``, else
zenoh's timestamp, else the arrival time; windows run on the service's
monotonic clock):

- **Event** modalities (speech, touch) open a turn with every reading.
  **State** modalities (distance) keep their latest value; a reading whose
  value differs from the previous one (a new distance band), or follows one
  older than ``max_age``, opens a turn, and the latest value is held over:
  it contributes to every turn while it is fresh (``max_age`` seconds, 0 for
  ever). **Change** modalities (emotion) are states that are evidence once:
  a new value (a new dominant expression, or the same one after the face was
  gone for longer than ``max_age``) opens or joins a turn, and the same value
  read again later (a user who still looks sad) is remembered but is not
  evidence again, so it is never held over into later turns.
- A turn closes ``window`` seconds after it opened, or as soon as every
  modality the acting stratum listens to has reported (held-over state
  values count, and so does a change modality whose value is known). The
  window may depend on the modalities in the turn (``{"default": 0.5,
  "speech": 1.5}``: a turn with words waits longer, because people pat the
  robot 0.5-1.5 s after their words); a turn's window is the longest of
  its modalities'. A second reading of an event modality already in the open turn
  closes that turn and opens the next, and so does a state reading whose
  value differs from the one already in the open turn.
- **Duplicates** (the same modality and key: the caller's identity of a
  reading, e.g. its sequence number and stamp) are dropped and counted. The
  memory keeps the last ``duplicate_memory`` keys per modality; keys are
  small and fixed-size, so the memory is bounded in bytes too.
- **Late** readings, stamped before the latest turn opened (before its
  window's start, while it is still open), are dropped and counted: that
  turn's decision has been made without them. Their keys are remembered
  apart from those of readings taken, so a burst of stale readings (a clock
  in 1970) cannot push real ones out of the duplicate memory.
- **Held** readings: while the robot is still carrying out a command, the
  readings of ``holdable`` modalities (the dialogue's) wait; when the
  command is over they make one turn, with the latest reading of each
  modality. Other modalities (the top stratum's: the user leaving) are
  never held back.
- When the sender restarts (``new_source``), duplicate memory and the late
  horizon start afresh: its sequence numbers begin again.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import msgspec

from pepper_pomdp.pomdp.belief import EvidenceValue

__all__ = ["Kind", "Reading", "Turn", "TurnAligner"]

Kind = Literal["state", "event", "change"]
_STATES = ("state", "change")
Outcome = Literal["opened", "joined", "stored", "held", "duplicate", "late"]


class Reading(msgspec.Struct, frozen=True):
    """One observation, mapped to a model modality's evidence."""

    modality: str
    value: EvidenceValue
    label: str
    stamp: float
    key: Hashable


@dataclass(slots=True)
class Turn:
    opened: float  # stamp of the reading that opened it
    opened_at: float  # monotonic time it opened
    cause: str
    readings: dict[str, Reading] = field(default_factory=dict)
    #: How long it stays open: the longest window of its modalities (``TurnAligner._join`` keeps it).
    window: float = 0.0


class TurnAligner:
    def __init__(
        self,
        kinds: Mapping[str, Kind],
        *,
        window: float | Mapping[str, float],
        max_age: Mapping[str, float] | None = None,
        holdable: Iterable[str] = (),
        duplicate_memory: int = 256,
    ) -> None:
        self.kinds = dict(kinds)
        if isinstance(window, Mapping):
            self.windows = {str(m): float(w) for m, w in window.items() if m != "default"}
            self.window = float(window.get("default", max(self.windows.values(), default=0.5)))
        else:
            self.windows = {}
            self.window = float(window)
        self.max_age = dict(max_age or {})
        self.holdable = frozenset(holdable)
        self._memory = duplicate_memory
        self._recent: dict[str, OrderedDict[Hashable, None]] = {m: OrderedDict() for m in self.kinds}
        self._late: dict[str, OrderedDict[Hashable, None]] = {m: OrderedDict() for m in self.kinds}
        self._latest: dict[str, Reading] = {}
        self._open: Turn | None = None
        self._closed: deque[Turn] = deque()
        self._held: list[Reading] = []
        self._horizon = float("-inf")
        self.counts = {"duplicate": 0, "late": 0, "held": 0, "turns": 0}

    # -- input -----------------------------------------------------------------

    def offer(self, reading: Reading, now: float, *, hold: bool = False) -> Outcome:
        """Take one reading (offer a batch in stamp order)."""
        if self._open is not None and now >= self._open.opened_at + self._open.window:
            self._close()  # its window is over, whether or not anybody asked yet
        recent = self._recent.get(reading.modality)
        if recent is None:  # a modality not named at the start (its defaults were not made per call)
            recent = self._recent[reading.modality] = OrderedDict()
            self._late[reading.modality] = OrderedDict()
        late = self._late[reading.modality]
        if reading.key in recent or reading.key in late:
            self.counts["duplicate"] += 1
            return "duplicate"
        horizon = self._horizon - (self._open.window if self._open is not None else 0.0)
        if reading.stamp < horizon:
            outcome: Outcome = "late"
            self.counts["late"] += 1
        elif hold and reading.modality in self.holdable:
            outcome = "held"
            self._held.append(reading)
            self.counts["held"] += 1
        else:
            outcome = self._place(reading, now)
        # Late readings are remembered apart: a burst of them cannot push the keys of
        # readings taken out of the memory, and a late one offered again is still a repeat.
        memory = late if outcome == "late" else recent
        memory[reading.key] = None
        if len(memory) > self._memory:
            memory.popitem(last=False)
        return outcome

    def _place(self, reading: Reading, now: float) -> Outcome:
        kind = self.kinds.get(reading.modality, "event")
        if kind in _STATES:
            previous = self._latest.get(reading.modality)
            if previous is not None and reading.stamp < previous.stamp:
                self.counts["late"] += 1  # an older value never replaces a newer one
                return "late"
            self._latest[reading.modality] = reading
            # A value past its max_age is gone (the face left): the same value again is news.
            age = self.max_age.get(reading.modality, 0.0)
            stale = previous is not None and age > 0.0 and previous.stamp < reading.stamp - age
            changed = previous is None or previous.label != reading.label or stale
            if self._open is not None:
                in_turn = self._open.readings.get(reading.modality)
                if in_turn is None and not changed and kind == "change":
                    return "stored"  # the same face again: not new evidence for this turn
                if in_turn is None or in_turn.label == reading.label:
                    self._join(self._open, reading)
                    return "joined"
                self._close()  # the state changed again: that is the next turn
            elif not changed:
                return "stored"
            self._start(reading, now)
            return "opened"
        if self._open is not None:
            if reading.modality not in self._open.readings:
                self._join(self._open, reading)
                return "joined"
            self._close()
        self._start(reading, now)
        return "opened"

    def _start(self, reading: Reading, now: float) -> None:
        self._open = Turn(opened=reading.stamp, opened_at=now, cause=reading.modality, readings={reading.modality: reading},
                          window=self._window_of(reading.modality))
        self._horizon = max(self._horizon, reading.stamp)

    def _join(self, turn: Turn, reading: Reading) -> None:
        turn.readings[reading.modality] = reading
        window = self._window_of(reading.modality)
        if window > turn.window:
            turn.window = window

    def _close(self) -> None:
        assert self._open is not None
        self._closed.append(self._open)
        self.counts["turns"] += 1
        self._open = None

    def release_held(self, now: float) -> int:
        """The robot is free again: what the user did meanwhile becomes one turn.

        The turn holds the latest held reading of each modality: a robot that
        acted for a while answers once, not once per flicker of a face.
        """
        held, self._held = sorted(self._held, key=lambda r: r.stamp), []
        latest = {r.modality: r for r in held}
        readings: dict[str, Reading] = {}
        for modality, reading in latest.items():
            kind = self.kinds.get(modality, "event")
            if kind in _STATES:
                previous = self._latest.get(modality)
                if previous is not None and reading.stamp < previous.stamp:
                    self.counts["late"] += 1
                    continue
                self._latest[modality] = reading
                if kind == "change" and previous is not None and previous.label == reading.label:
                    continue  # unchanged while the robot acted: not new evidence
            readings[modality] = reading
        if readings:
            if self._open is not None:
                self._close()
            first = min(readings.values(), key=lambda r: r.stamp)
            self._open = Turn(opened=first.stamp, opened_at=now, cause="held", readings=readings,
                              window=max(self._window_of(m) for m in readings))
            self._horizon = max(self._horizon, first.stamp)
        return len(held)

    def new_source(self) -> None:
        """The sender restarted (the bridge came back): its sequence numbers and stamps start afresh."""
        for memory in (*self._recent.values(), *self._late.values()):
            memory.clear()
        self._horizon = float("-inf")

    def drop_held(self) -> int:
        """Forget held readings (their dialogue is over)."""
        n, self._held = len(self._held), []
        return n

    # -- output ----------------------------------------------------------------

    def deadline(self) -> float | None:
        """Monotonic time at which the open turn closes by its window."""
        return None if self._open is None else self._open.opened_at + self._open.window

    def _window_of(self, modality: str) -> float:
        """How long a turn with this modality in it stays open at least."""
        return self.windows.get(modality, self.window)

    def _reported(self, turn: Turn) -> set[str]:
        carried = {m for m, r in self._latest.items() if self._fresh(r, turn)}
        # A change modality whose value is known has nothing new to say unless it changes.
        known = {m for m in self._latest if self.kinds.get(m) == "change"}
        return set(turn.readings) | carried | known

    def _fresh(self, reading: Reading, turn: Turn) -> bool:
        """Held over into ``turn``: a state value (not a change) young enough."""
        if self.kinds.get(reading.modality, "event") != "state":
            return False
        age = self.max_age.get(reading.modality, 0.0)
        return age <= 0.0 or reading.stamp >= turn.opened - age

    def next_turn(self, now: float, expected: Iterable[str]) -> Turn | None:
        """A closed turn, if one is ready: closed earlier, by its window, or complete."""
        if not self._closed and self._open is not None:
            turn = self._open
            wanted = expected if isinstance(expected, (set, frozenset)) else set(expected)
            if now >= turn.opened_at + turn.window or turn.readings.keys() >= wanted or wanted <= self._reported(turn):
                self._close()
        return self._closed.popleft() if self._closed else None

    def evidence(self, turn: Turn) -> dict[str, EvidenceValue]:
        """The turn's readings plus the fresh latest values of state modalities."""
        evidence = {m: r.value for m, r in self._latest.items() if self._fresh(r, turn)}
        evidence.update({m: r.value for m, r in turn.readings.items()})
        return evidence

    @property
    def held(self) -> int:
        return len(self._held)
