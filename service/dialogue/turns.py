"""Turn alignment: from a stream of timestamped readings to turns of evidence.

Rules (all time stamps are Unix seconds: the message's own ``stamp``, else
zenoh's timestamp, else the arrival time; deadlines run on the service's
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
- **A turn is one act of the user.** It is *decided* ``respond`` seconds after
  the reading that opened it (per opening modality), or as soon as every
  modality the acting stratum listens to has reported (held-over state
  values count, and so does a change modality whose value is known): the
  policy chooses then, and the robot answers. The turn still *listens on*:
  a reading of another modality stamped within ``join[opener][joiner]``
  seconds of the opening reading is part of the same act (the pat that
  follows "thank you"), before or after the decision. One that joins after
  the decision cannot change what the robot is already doing; it is weighed
  into the belief when the turn is *committed*, so the next decision uses
  it. A turn is committed when no modality can join it any more, or when a
  reading comes that cannot join (a second reading of a modality already in
  the turn, a state value that changed again, or one beyond its pair's
  window: the next act), which opens the next turn.
- ``window`` (one number or a table by modality) is the older, single-window
  rule: a turn waits that long and takes everything within it; it is
  ``respond`` and ``join`` both set to it.
- **Duplicates** (the same modality and key: the caller's identity of a
  reading, e.g. its sequence number and stamp) are dropped and counted. The
  memory keeps the last ``duplicate_memory`` keys per modality; keys are
  small and fixed-size, so the memory is bounded in bytes too.
- **Late** readings, stamped before the latest turn opened (less its
  ``respond`` while it is still open), are dropped and counted: that turn's
  decision has been made without them. Their keys are remembered apart from
  those of readings taken, so a burst of stale readings (a clock in 1970)
  cannot push real ones out of the duplicate memory.
- **Held** readings: while the robot is still carrying out a command, the
  readings of ``holdable`` modalities (the dialogue's) wait, unless they
  join the open turn: the act the robot is answering, or one a reading that
  is never held opened meanwhile (the pat that comes just as the user steps
  away belongs to that act, not to one of its own); when the command is over they are
  answered act by act, oldest first, each decided at once (``release_held``).
  Other modalities (the top stratum's: the user leaving) are never held back.
- When the sender restarts (``new_source``), duplicate memory and the late
  horizon start afresh: its sequence numbers begin again.

``next_event`` gives, in order, each turn to decide and each turn to
commit; a turn is always committed before the next one is decided.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import msgspec

from pepper_pomdp.pomdp.belief import EvidenceValue

__all__ = ["Event", "Kind", "Reading", "Turn", "TurnAligner"]

Kind = Literal["state", "event", "change"]
_STATES = ("state", "change")
Outcome = Literal["opened", "joined", "stored", "held", "duplicate", "late"]
#: Acts made while the robot was busy that wait to be answered, one at a time; beyond it the
#: oldest are dropped: a person who made more while one answer played has moved on.
MAX_HELD_ACTS = 3
#: What ``next_event`` asks of its caller: decide a turn, or commit one (weigh its late readings).
Event = tuple[Literal["decide", "commit"], "Turn"]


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
    #: Seconds after ``opened_at`` at which it is decided, whatever has come.
    respond: float = 0.0
    #: The modalities the decision weighed (None until it is decided).
    decided: frozenset[str] | None = None
    #: The evidence the decision weighed, fixed when it was decided.
    decision_evidence: dict[str, EvidenceValue] = field(default_factory=dict)
    #: The modalities that may still join once it is decided (None: any): those of the
    #: strata that weighed its evidence, since only they can weigh more (``listen_on``).
    late_ok: frozenset[str] | None = None

    @property
    def late(self) -> dict[str, Reading]:
        """Readings that joined after the decision."""
        decided = self.decided or frozenset()
        return {m: r for m, r in self.readings.items() if m not in decided}


class TurnAligner:
    def __init__(
        self,
        kinds: Mapping[str, Kind],
        *,
        window: float | Mapping[str, float] | None = None,
        respond: float | Mapping[str, float] | None = None,
        join: Mapping[str, Mapping[str, float]] | None = None,
        max_age: Mapping[str, float] | None = None,
        holdable: Iterable[str] = (),
        duplicate_memory: int = 256,
    ) -> None:
        self.kinds = dict(kinds)
        if window is not None:
            # The single window: decide when it closes, and take everything within it.
            self._respond, self._respond_default = _by_modality(window)
            self._join_table: dict[str, dict[str, float]] = {}
            self._legacy = True
        else:
            self._respond, self._respond_default = _by_modality(0.5 if respond is None else respond)
            self._join_table = {str(a): {str(b): float(w) for b, w in row.items()} for a, row in (join or {}).items()}
            self._legacy = False
        self._joins: dict[tuple[str, str], float] = {}
        self.max_age = dict(max_age or {})
        self.holdable = frozenset(holdable)
        self._memory = duplicate_memory
        self._recent: dict[str, OrderedDict[Hashable, None]] = {m: OrderedDict() for m in self.kinds}
        self._late: dict[str, OrderedDict[Hashable, None]] = {m: OrderedDict() for m in self.kinds}
        self._latest: dict[str, Reading] = {}
        self._open: Turn | None = None
        self._events: deque[Event] = deque()
        self._held: list[Reading] = []
        self._acts: deque[dict[str, Reading]] = deque()
        self._horizon = float("-inf")
        self.counts = {"duplicate": 0, "late": 0, "held": 0, "held_dropped": 0, "turns": 0, "joined_late": 0}

    # -- timing rules ---------------------------------------------------------------

    def respond_of(self, modality: str) -> float:
        """Seconds a turn opened by ``modality`` waits before it is decided."""
        return self._respond.get(modality, self._respond_default)

    def join_of(self, opener: str, joiner: str) -> float:
        """Seconds after a reading of ``opener`` within which one of ``joiner`` is the same act."""
        key = (opener, joiner)
        window = self._joins.get(key)
        if window is None:
            if self._legacy:
                window = self.respond_of(opener)
            else:
                window = _lookup(self._join_table, opener, joiner)
            self._joins[key] = window
        return window

    def _can_join(self, turn: Turn, reading: Reading) -> bool:
        if turn.decided is not None and turn.late_ok is not None and reading.modality not in turn.late_ok:
            return False
        return reading.stamp - turn.opened <= self.join_of(turn.cause, reading.modality)

    def _commit_at(self, turn: Turn) -> float:
        """Monotonic time after which no modality can join ``turn`` any more."""
        if self._legacy:
            return float("-inf")  # the single window: nothing joins after the decision
        last = float("-inf")
        readings = turn.readings
        for modality in self.kinds if turn.late_ok is None else turn.late_ok:
            if modality not in readings:
                window = self.join_of(turn.cause, modality)
                if turn.opened_at + window > last:
                    last = turn.opened_at + window
        return last

    # -- input -----------------------------------------------------------------

    def offer(self, reading: Reading, now: float, *, hold: bool = False) -> Outcome:
        """Take one reading (offer a batch in stamp order)."""
        self._advance(now, None)
        recent = self._recent.get(reading.modality)
        if recent is None:  # a modality not named at the start (its defaults were not made per call)
            recent = self._recent[reading.modality] = OrderedDict()
            self._late[reading.modality] = OrderedDict()
        late = self._late[reading.modality]
        if reading.key in recent or reading.key in late:
            self.counts["duplicate"] += 1
            return "duplicate"
        open_turn = self._open
        horizon = self._horizon - (open_turn.respond if open_turn is not None else 0.0)
        if reading.stamp < horizon:
            outcome: Outcome = "late"
            self.counts["late"] += 1
        elif (
            hold
            and reading.modality in self.holdable
            and not (open_turn is not None and self._joinable(open_turn, reading))
        ):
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

    def _joinable(self, turn: Turn, reading: Reading) -> bool:
        """Whether ``reading`` would join ``turn`` as part of the same act."""
        in_turn = turn.readings.get(reading.modality)
        if in_turn is not None:
            return self.kinds.get(reading.modality, "event") in _STATES and in_turn.label == reading.label
        return self._can_join(turn, reading)

    def _place(self, reading: Reading, now: float) -> Outcome:
        kind = self.kinds.get(reading.modality, "event")
        turn = self._open
        if kind in _STATES:
            previous = self._latest.get(reading.modality)
            if previous is not None and reading.stamp < previous.stamp:
                self.counts["late"] += 1  # an older value never replaces a newer one
                return "late"
            # A value past its max_age is gone (the face left): the same value again is news.
            age = self.max_age.get(reading.modality, 0.0)
            stale = previous is not None and age > 0.0 and previous.stamp < reading.stamp - age
            changed = previous is None or previous.label != reading.label or stale
            outcome: Outcome | None = None
            if turn is not None:
                in_turn = turn.readings.get(reading.modality)
                if in_turn is None and not changed and kind == "change":
                    outcome = "stored"  # the same face again: not new evidence for this turn
                elif in_turn is not None and in_turn.label == reading.label:
                    turn.readings[reading.modality] = reading  # the same value, read again
                    outcome = "joined"
                elif in_turn is None and self._can_join(turn, reading):
                    self._join(turn, reading)
                    outcome = "joined"
                elif not changed:
                    outcome = "stored"  # held over anyway; not a new act
                else:
                    self._finish()  # the state changed: that is the next act (decided without it)
            elif not changed:
                outcome = "stored"
            self._latest[reading.modality] = reading
            if outcome is not None:
                return outcome
            self._start(reading, now)
            return "opened"
        if turn is not None:
            if reading.modality not in turn.readings and self._can_join(turn, reading):
                self._join(turn, reading)
                return "joined"
            self._finish()
        self._start(reading, now)
        return "opened"

    def _start(self, reading: Reading, now: float) -> None:
        self._open = Turn(
            opened=reading.stamp,
            opened_at=now,
            cause=reading.modality,
            readings={reading.modality: reading},
            respond=self.respond_of(reading.modality),
        )
        self._horizon = max(self._horizon, reading.stamp)

    def _join(self, turn: Turn, reading: Reading) -> None:
        turn.readings[reading.modality] = reading
        if turn.decided is not None:
            self.counts["joined_late"] += 1

    def _decide(self, turn: Turn) -> None:
        turn.decided = frozenset(turn.readings)
        turn.decision_evidence = self._evidence_now(turn)
        self._events.append(("decide", turn))

    def listen_on(self, turn: Turn, modalities: Iterable[str]) -> None:
        """Once ``turn`` is decided, only these modalities may still join it (the strata
        that weighed its evidence: a reading for another stratum is the next turn's)."""
        turn.late_ok = frozenset(modalities)

    def close_if_over(self, turn: Turn, now: float) -> bool:
        """Once ``turn`` is decided and told who may join (``listen_on``): when nothing can join it
        any more, it is over now, with no commit to come (the caller has the whole act). Most turns
        end so (a distance band, a turn every modality reported in): one step, not two."""
        if self._open is not turn or turn.decided is None or now < self._commit_at(turn):
            return False
        if len(turn.readings) > len(turn.decided):  # one joined after the decision: weighed at commit
            return False
        self.counts["turns"] += 1
        self._open = None
        return True

    def _finish(self) -> None:
        """The open turn is over: decided now if it was not yet, and committed."""
        turn = self._open
        assert turn is not None
        if turn.decided is None:
            self._decide(turn)
        self._events.append(("commit", turn))
        self.counts["turns"] += 1
        self._open = None

    def _advance(self, now: float, expected: Iterable[str] | None) -> None:
        """Decide and commit what is due at ``now``."""
        turn = self._open
        if turn is None:
            return
        if turn.decided is None:
            due = now >= turn.opened_at + turn.respond
            if not due and expected is not None:
                wanted = expected if isinstance(expected, (set, frozenset)) else set(expected)
                due = turn.readings.keys() >= wanted or wanted <= self._reported(turn)
            if not due:
                return
            self._decide(turn)
            if not self._legacy:
                return  # committed on the next call, once the caller has said who may still join
        if now >= self._commit_at(turn):
            self._finish()

    def release_held(self, now: float) -> int:
        """The robot is free again: the first act the user made meanwhile becomes a turn, decided at once.

        Held readings are grouped into acts by the same rules as live ones (a
        pat joins the words before it within its pair's window, a second
        reading of a modality is the next act), and the acts are answered one
        at a time, oldest first: call again when the robot is free again
        (``held_acts`` says how many wait). Acts that only change a state (a
        face that flickers while the robot acts) are one act, with the newest
        value; a face unchanged since the last turn is not news. At most
        ``MAX_HELD_ACTS`` wait, the oldest dropped beyond (counted). The
        person has waited already, so a released turn is not kept waiting for
        more; what joins it later is weighed in. Returns how many held
        readings were taken up.
        """
        held, self._held = sorted(self._held, key=lambda r: r.stamp), []
        for act in self._group(held):
            self._acts.append(act)
        while len(self._acts) > MAX_HELD_ACTS:
            self._acts.popleft()
            self.counts["held_dropped"] += 1
        if self._acts:
            readings = self._acts.popleft()
            if self._open is not None:
                self._finish()
            first = min(readings.values(), key=lambda r: r.stamp)
            self._open = Turn(opened=first.stamp, opened_at=now, cause=first.modality, readings=readings, respond=0.0)
            self._horizon = max(self._horizon, first.stamp)
        return len(held)

    def _group(self, held: list[Reading]) -> list[dict[str, Reading]]:
        """Held readings (in stamp order) as acts, each the readings of one turn."""
        acts: list[dict[str, Reading]] = []
        for reading in held:
            kind = self.kinds.get(reading.modality, "event")
            if kind in _STATES:
                previous = self._latest.get(reading.modality)
                if previous is not None and reading.stamp < previous.stamp:
                    self.counts["late"] += 1
                    continue
                self._latest[reading.modality] = reading
                if previous is not None and previous.label == reading.label:
                    continue  # unchanged while the robot acted: not new evidence
            act = acts[-1] if acts else None
            if act is not None:
                first = min(act.values(), key=lambda r: r.stamp)
                if reading.modality not in act and reading.stamp - first.stamp <= self.join_of(
                    first.modality, reading.modality
                ):
                    act[reading.modality] = reading
                    continue
                if kind in _STATES and all(self.kinds.get(m, "event") in _STATES for m in act):
                    act[reading.modality] = reading  # a state that changed again: the newest value stands
                    continue
            acts.append({reading.modality: reading})
        return acts

    def held_modalities(self) -> set[str]:
        """The modalities of the readings waiting for the robot."""
        return {r.modality for r in self._held} | {m for act in self._acts for m in act}

    @property
    def idle(self) -> bool:
        """No turn open and no act waiting: a turn boundary, where the dialogue may change hands."""
        return self._open is None and not self._held and not self._acts

    @property
    def held_acts(self) -> int:
        """Acts released from the hold and still waiting for the robot to be free."""
        return len(self._acts)

    def new_source(self) -> None:
        """The sender restarted (the bridge came back): its sequence numbers and stamps start afresh."""
        for memory in (*self._recent.values(), *self._late.values()):
            memory.clear()
        self._horizon = float("-inf")

    def drop_held(self) -> int:
        """Forget held readings and acts (their dialogue is over)."""
        n = len(self._held) + sum(len(a) for a in self._acts)
        self._held = []
        self._acts.clear()
        return n

    # -- output ----------------------------------------------------------------

    def deadline(self) -> float | None:
        """Monotonic time at which the open turn is next due: its decision, then its commit."""
        turn = self._open
        if turn is None:
            return None
        if turn.decided is None:
            return turn.opened_at + turn.respond
        return self._commit_at(turn)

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

    def next_event(self, now: float, expected: Iterable[str]) -> Event | None:
        """The next turn to decide or to commit, in order, if one is due at ``now``.

        ``expected``: the modalities the acting stratum listens to; a turn in
        which all of them have reported is decided at once.
        """
        if not self._events:
            self._advance(now, expected)
        return self._events.popleft() if self._events else None

    def next_turn(self, now: float, expected: Iterable[str]) -> Turn | None:
        """The next turn to decide, if one is due (for callers that do not weigh late readings)."""
        while (event := self.next_event(now, expected)) is not None:
            if event[0] == "decide":
                return event[1]
        return None

    def _evidence_now(self, turn: Turn) -> dict[str, EvidenceValue]:
        evidence = {m: r.value for m, r in self._latest.items() if self._fresh(r, turn)}
        evidence.update({m: r.value for m, r in turn.readings.items()})
        return evidence

    def evidence(self, turn: Turn) -> dict[str, EvidenceValue]:
        """The evidence of the turn's decision: its readings then, plus fresh held-over state values."""
        return turn.decision_evidence if turn.decided is not None else self._evidence_now(turn)

    def late_evidence(self, turn: Turn) -> dict[str, EvidenceValue]:
        """The evidence that joined the turn after its decision."""
        return {m: r.value for m, r in turn.late.items()}

    @property
    def held(self) -> int:
        """Readings waiting for the robot: held, or in acts released and not yet answered."""
        if not self._acts:  # the usual case, asked on every poll
            return len(self._held)
        return len(self._held) + sum(len(a) for a in self._acts)


def _lookup(table: Mapping[str, Mapping[str, float]], opener: str, joiner: str) -> float:
    """``table[opener][joiner]``, falling back on each side to "default", then 0 (no join)."""
    for row_name in (opener, "default"):
        row = table.get(row_name)
        if row is not None:
            for column in (joiner, "default"):
                window = row.get(column)
                if window is not None:
                    return float(window)
    return 0.0


def _by_modality(value: float | Mapping[str, float]) -> tuple[dict[str, float], float]:
    """A number, or a table by modality with an optional "default": (table, default)."""
    if isinstance(value, Mapping):
        table = {str(m): float(w) for m, w in value.items() if m != "default"}
        return table, float(value.get("default", max(table.values(), default=0.5)))
    return {}, float(value)
