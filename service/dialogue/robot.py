"""Everything the service keeps for one robot, and nothing shared between robots.

``RobotDialogue`` takes raw payloads (bytes from the bus) and the time, and
returns what to publish; it does no I/O itself, so it is tested without a
bus and the bus adapter stays a thin loop around it. The wall clock (for the
stamps it writes) and the source of command ids are given to it, so the same
input gives the same dialogue wherever it runs.

Every input it does not use is counted by cause in ``drops`` and logged at a
bounded rate (``pepper_pomdp.dialogue.drops``); a turn is logged at debug
level only: at fleet rates a line per turn would cost more than the turn.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import msgspec
import structlog

from pepper_pomdp.dialogue.drops import Cause, Drops
from pepper_pomdp.dialogue.evidence import EvidenceMapper, Mapped
from pepper_pomdp.dialogue.settings import (
    DialogueSettings,
    LimitSpec,
)
from pepper_pomdp.dialogue.turns import Reading, Turn, TurnAligner
from pepper_pomdp.errors import EvidenceError
from pepper_pomdp.pomdp.belief import EvidenceValue
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.pomdp.strata import StrataController, TurnOutcome
from pepper_pomdp.schemas import (
    OBSERVATION_TYPES,
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    Observation,
    SpeechObservation,
    StratumBelief,
    decode_observation,
    decoder_for,
    encode,
    keys,
)

__all__ = ["Publish", "RobotDialogue", "Sample"]

log = structlog.get_logger("pepper_pomdp.robot")

#: How far ahead of its arrival an observation's stamp may be (clock skew allowed).
MAX_CLOCK_AHEAD = 2.0


class Publish(msgspec.Struct, frozen=True):
    key: str
    payload: bytes
    #: Sent ahead of other traffic (commands): see ``DialogueService._publish``.
    urgent: bool = False


class Sample(Protocol):
    """What the dialogue needs of a bus sample (``service.bus.Inbound`` is one)."""

    @property
    def payload(self) -> bytes: ...
    @property
    def bus_stamp(self) -> float | None: ...
    @property
    def arrival(self) -> float: ...


class _Decoded(msgspec.Struct, frozen=True):
    key: str
    modality: str
    obs: Observation
    stamp: float
    identity: Hashable


@dataclass(slots=True)
class _Pending:
    command: ActionCommand
    deadline: float
    sent: float  # monotonic time the command went out
    started: bool = False


def _evidence_json(evidence: Mapping[str, object]) -> dict[str, str | dict[str, float]]:
    """Evidence as a snapshot carries it: hard values by name, soft ones as {value: p}."""
    out: dict[str, str | dict[str, float]] = {}
    for modality, value in evidence.items():
        if isinstance(value, str):
            out[modality] = value
        elif isinstance(value, Mapping):
            out[modality] = {str(k): round(float(v), 6) for k, v in value.items()}
    return out


class RobotDialogue:
    """The dialogue with one robot's user: aligner, beliefs, pending command, counters."""

    def __init__(
        self,
        robot: str,
        config: DialogueSettings,
        model: Model,
        policy: Policy,
        *,
        clock: Callable[[], float],
        new_id: Callable[[], str],
        limits: LimitSpec | None = None,
    ) -> None:
        self.robot = robot
        self.config = config
        self.clock = clock  # Unix time, for the stamps of what it publishes
        self.new_id = new_id
        self.limits = limits if limits is not None else LimitSpec()
        self.drops = Drops(self.limits.log_interval)
        self._caps = dict(self.limits.payload_bytes)
        self._other_cap = self.limits.payload_cap("result")  # for a modality with no cap of its own
        self._command_key = keys.command(robot)
        self._belief_key = keys.belief(robot)
        #: Each modality's observation key, made once (a decoded reading carries it for what it logs).
        self._observation_keys = {m: keys.observation(robot, m) for m in OBSERVATION_TYPES}
        self.controller = StrataController(model, policy)
        self.mapper = EvidenceMapper(config, model)
        obs = config.observations
        top = set(model.top.modalities)
        self.aligner = TurnAligner(
            obs.kinds(),
            window=config.turns.window,
            respond=config.turns.respond,
            join=config.turns.join,
            max_age={s.modality: s.max_age for s in obs.specs()},
            holdable={m for s in model.strata[1:] for m in s.modalities} - top,
            duplicate_memory=config.turns.duplicate_memory,
        )
        self.pending: _Pending | None = None
        #: The turn decided and not yet committed: (turn, outcome, evidence, command).
        self._deciding: tuple[Turn, TurnOutcome, dict[str, EvidenceValue], ActionCommand | None] | None = None
        self.bridge_alive = False
        #: Written into each command: the id of the service sending it, when services share the robots.
        self.service: str | None = None
        #: The last snapshot published, and the latest stamp of a reading taken: what a hand-over carries.
        self.last_snapshot: BeliefSnapshot | None = None
        self.taken_until: float | None = None
        #: The latest stamp of a reading weighed into a decided turn: what a snapshot carries.
        self._weighed_until: float | None = None
        #: Readings stamped up to this were weighed by the service that served the robot before.
        self._skip_until = float("-inf")
        self.counts = {
            "observations": 0,
            "invalid": 0,
            "unmapped": 0,
            "future": 0,
            "commands": 0,
            "lost": 0,
            "results": 0,
            "interrupted": 0,
        }
        self.log = log.bind(robot=robot)

    # -- input -----------------------------------------------------------------

    def observe_batch(self, items: Sequence[tuple[str, Sample]], now: float) -> list[Publish]:
        """Observations (modality, sample) that arrived together: decoded, then taken in stamp order.

        Ends with a poll at ``now``, as if ``poll(now)`` were called after it.
        """
        decoded = [d for modality, item in items if (d := self._decode(modality, item, now)) is not None]
        if len(decoded) > 1:
            decoded.sort(key=lambda d: d.stamp)
        out: list[Publish] = []
        polled = False
        for d in decoded:
            # Mapped one at a time, in order: distance hysteresis depends on the band before.
            mapped = self.mapper.map(d.modality, d.obs)
            if not isinstance(mapped, Mapped):
                self.counts["unmapped"] += 1
                self.log.debug("observation gives no evidence", key=d.key, reason=mapped.reason)
                continue
            if d.stamp <= self._skip_until:
                continue  # the service before this one weighed it (a hand-over)
            reading = Reading(mapped.modality, mapped.value, mapped.label, d.stamp, d.identity)
            hold = (
                self.pending is not None
                and self.config.turns.hold_while_busy
                and not self._interrupts(mapped.modality, now)
            )
            outcome = self.aligner.offer(reading, now, hold=hold)
            if outcome == "duplicate" or outcome == "late":
                self.drop(outcome, now, key=d.key, stamp=d.stamp)
                continue
            self.mapper.commit(mapped)  # only a reading taken moves the hysteresis
            if self.taken_until is None or d.stamp > self.taken_until:
                self.taken_until = d.stamp
            if outcome == "held":
                self.log.debug("observation held while the robot acts", key=d.key)
            # A turn may be complete after any reading: decide before the next one.
            out += self.poll(now)
            polled = True
        if not polled:
            out += self.poll(now)  # a turn's window may be over, whatever came
        return out

    def drop(self, cause: Cause, now: float, n: int = 1, **why: object) -> None:
        """Count ``n`` dropped inputs; log the first at once, then a line per ``log_interval``."""
        since = self.drops.note(cause, now, n)
        if since is not None:
            self.log.warning(
                f"input dropped: {cause.replace('_', ' ')}",
                cause=cause,
                dropped=since,
                total=self.drops.counts[cause],
                **why,
            )

    def _decode(self, modality: str, item: Sample, now: float) -> _Decoded | None:
        key = self._observation_keys.get(modality) or keys.observation(self.robot, modality)
        size = getattr(item, "size", None) or len(item.payload)  # an Inbound over its cap carries no payload
        cap = self._caps.get(modality, self._other_cap)
        if size > cap:
            self.drop("over_cap", now, key=key, error=f"payload of {size} bytes, over the cap of {cap}")
            return None
        payload = item.payload
        try:
            obs = decode_observation(modality, payload)
        except KeyError:
            self.counts["invalid"] += 1
            self.drop("invalid", now, key=key, error="unknown modality", modalities=list(OBSERVATION_TYPES))
            return None
        except msgspec.DecodeError as exc:
            self.counts["invalid"] += 1
            self.drop("invalid", now, key=key, error=str(exc)[:200], payload=payload[:80].decode("utf-8", "replace"))
            return None
        if isinstance(obs, SpeechObservation) and len(obs.text) > self.limits.text_chars:
            self.drop(
                "over_cap",
                now,
                key=key,
                error=f"text of {len(obs.text)} characters, over the cap of {self.limits.text_chars}",
            )
            return None
        self.counts["observations"] += 1
        stamp = obs.stamp if obs.stamp is not None else item.bus_stamp if item.bus_stamp is not None else item.arrival
        if stamp > item.arrival + MAX_CLOCK_AHEAD:
            # A clock far ahead (or a stamp in milliseconds) would make every later
            # reading look late: trust the arrival time instead.
            self.counts["future"] += 1
            if self.counts["future"] == 1:
                self.log.warning(
                    "observation stamped in the future; using its arrival time",
                    key=key,
                    stamp=stamp,
                    arrival=item.arrival,
                )
            stamp = item.arrival
        # A small, fixed-size key: the memory of recent readings never holds payloads.
        # A sequence number goes with the sender's own stamp, so a sender that numbers
        # from 1 again (restarted, its token still up) is not taken for a repeat.
        identity = hash(("seq", obs.seq, obs.stamp) if obs.seq is not None else ("content", stamp, payload))
        return _Decoded(key, modality, obs, stamp, identity)

    def on_result(self, payload: bytes, now: float) -> list[Publish]:
        """A result from ``pepper/{robot}/evt/action``."""
        key = keys.result(self.robot)
        try:
            result = decoder_for(ActionResult).decode(payload)
        except msgspec.DecodeError as exc:
            self.counts["invalid"] += 1
            self.drop("invalid", now, key=key, error=str(exc)[:200])
            return []
        self.counts["results"] += 1
        pending = self.pending
        if pending is None or result.id != pending.command.id:
            self.log.info("result for a command not awaited", id=result.id, status=result.status)
            return []
        if result.status == "started":
            pending.started = True
            self.log.debug("command started", id=result.id)
            return []
        level = "info" if result.status == "done" else "warning"
        getattr(self.log, level)(
            f"command {result.status}", id=result.id, action=pending.command.action, reason=result.reason
        )
        return self._free(now)

    def on_bridge(self, alive: bool, now: float) -> list[Publish]:
        """The robot's bridge appeared or went away (its liveliness token)."""
        if alive == self.bridge_alive:
            return []
        self.bridge_alive = alive
        self.aligner.new_source()  # a restarted bridge numbers its observations from 1 again
        self.log.info("bridge " + ("up" if alive else "gone"))
        if not alive and self.pending is not None:
            self.log.warning("command abandoned: the bridge is gone", id=self.pending.command.id)
            return self._free(now)
        return []

    # -- time ------------------------------------------------------------------

    def deadline(self) -> float | None:
        """The next monotonic time ``poll`` has something to do."""
        turn = self.aligner.deadline()
        if self.pending is None:
            return turn
        due = [t for t in (turn, self.pending.deadline, self._interrupt_at()) if t is not None]
        return min(due)

    def _interrupts(self, modality: str, now: float) -> bool:
        """Whether an act of ``modality`` now takes the floor from Pepper's answer (``turns.barge_in``)."""
        after = self.config.turns.barge_in.get(modality)
        return (
            after is not None
            and self.pending is not None
            and not self.aligner.held
            and now >= self.pending.sent + after
        )

    def _interrupt_at(self) -> float | None:
        """When the acts waiting for Pepper's answer to end interrupt it instead, if one of them may."""
        if self.pending is None or not self.aligner.held:
            return None
        barge_in = self.config.turns.barge_in
        afters = [barge_in[m] for m in self.aligner.held_modalities() if m in barge_in]
        return self.pending.sent + min(afters) if afters else None

    def poll(self, now: float) -> list[Publish]:
        """Do what is due: command timeouts first, then turns to decide and turns to commit."""
        out: list[Publish] = []
        if self.pending is not None and now >= self.pending.deadline:
            self.counts["lost"] += 1
            command = self.pending.command
            self.log.warning(
                "command lost: no result in time",
                id=command.id,
                action=command.action,
                timeout=self.config.turns.command_timeout,
                started=self.pending.started,
            )
            out += self._free(now)
        interrupt = self._interrupt_at() if self.pending is not None else None
        if interrupt is not None and now >= interrupt:
            assert self.pending is not None
            self.counts["interrupted"] += 1
            self.log.info(
                "answer interrupted by the person's act", id=self.pending.command.id, action=self.pending.command.action
            )
            out += self._free(now)
        aligner = self.aligner
        while (event := aligner.next_event(now, self.controller.acting_modalities())) is not None:
            kind, turn = event
            out += self._decide(turn, now) if kind == "decide" else self._commit(turn)
        return out

    def _free(self, now: float) -> list[Publish]:
        """The robot is free: the acts held meanwhile are answered, the next once this one's command is over."""
        self.pending = None
        self.aligner.release_held(now)
        out = self.poll(now)
        while self.pending is None and self.aligner.held_acts:  # decided with nothing to do: the next act
            self.aligner.release_held(now)
            out += self.poll(now)
        return out

    # -- decisions -------------------------------------------------------------

    def _decide(self, turn: Turn, now: float) -> list[Publish]:
        """The policy's choice on the evidence so far: the command goes out now, the snapshot when the turn commits."""
        self._deciding = None
        evidence = self.aligner.evidence(turn)
        try:
            outcome = self.controller.step(evidence)
        except EvidenceError as exc:  # the start-up checks make this a bug, but never a crash
            self.log.error("turn refused by the model", error=str(exc))
            self.aligner.listen_on(turn, ())
            return []
        self.aligner.listen_on(turn, self.controller.weighed_modalities())
        self._weighed(turn)
        if outcome.left:
            dropped = self.aligner.drop_held()
            if dropped:
                self.log.info("held observations dropped: their stratum was left", count=dropped)
        if outcome.impossible:
            self.log.warning(
                "evidence impossible under the model; kept the predicted belief",
                turn=outcome.turn,
                evidence=_evidence_json(evidence),
            )
        out: list[Publish] = []
        command = self._command(outcome, now)
        if command is not None:
            out.append(Publish(self._command_key, encode(command), urgent=True))
        if self.aligner.close_if_over(turn, now):  # nothing can join it: committed with its decision
            out.append(self._publish_snapshot(outcome, evidence, command))
        else:
            self._deciding = (turn, outcome, evidence, command)
            if self.service is not None:
                # Shared: its snapshot goes out with the decision too, and again once committed, so
                # that a service taking the robot over from one that died knows what was decided.
                out.append(self._publish_snapshot(outcome, evidence, command))
        if self.log.is_enabled_for(logging.DEBUG):  # not even its fields are made otherwise
            self.log.debug(
                "turn",
                turn=outcome.turn,
                cause=turn.cause,
                evidence=_evidence_json(evidence),
                action=outcome.action,
                stratum=outcome.stratum,
                value=outcome.value,
                command=command.id if command else None,
            )
        return out

    def _commit(self, turn: Turn) -> list[Publish]:
        """The act is over: what joined it after the decision is weighed in, and the turn's snapshot goes out."""
        deciding, self._deciding = self._deciding, None
        if deciding is None or deciding[0] is not turn:
            return []  # its decision was refused
        _turn, outcome, evidence, command = deciding
        self._weighed(turn)
        late = self.aligner.late_evidence(turn)
        if late:
            try:
                outcome = self.controller.amend(outcome, late)
            except EvidenceError as exc:
                self.log.error("late evidence refused by the model", error=str(exc))
            else:
                evidence = {**evidence, **late}
                if self.log.is_enabled_for(logging.DEBUG):
                    self.log.debug("turn amended", turn=outcome.turn, late=_evidence_json(late))
        return [self._publish_snapshot(outcome, evidence, command)]

    def _weighed(self, turn: Turn) -> None:
        latest = max((r.stamp for r in turn.readings.values()), default=None)
        if latest is not None and (self._weighed_until is None or latest > self._weighed_until):
            self._weighed_until = latest

    def _publish_snapshot(
        self, outcome: TurnOutcome, evidence: Mapping[str, object], command: ActionCommand | None
    ) -> Publish:
        snapshot = self.last_snapshot = self._snapshot(outcome, evidence, command)
        return Publish(self._belief_key, encode(snapshot))

    # -- changing hands --------------------------------------------------------

    def at_turn_boundary(self) -> bool:
        """No turn open, no act waiting and no command under way: the dialogue may change hands."""
        return self.pending is None and self._deciding is None and self.aligner.idle

    def continue_after(self, taken_until: float | None) -> None:
        """Taken over: readings stamped up to ``taken_until`` were the previous service's."""
        if taken_until is not None:
            self._skip_until = taken_until
            self.taken_until = self._weighed_until = taken_until

    def _command(self, outcome: TurnOutcome, now: float) -> ActionCommand | None:
        if outcome.action is None or outcome.stratum is None:
            return None
        spec = self.config.action(outcome.action)
        if not spec.send:
            return None
        timeout = self.config.turns.command_timeout
        command = ActionCommand(
            id=self.new_id(),
            robot=self.robot,
            turn=outcome.turn,
            stratum=outcome.stratum,
            action=outcome.action,
            say=spec.say,
            animation=spec.animation,
            posture=spec.posture,
            timeout=timeout,
            stamp=self.clock(),
            service=self.service,
        )
        self.counts["commands"] += 1
        if self.pending is not None:
            self.log.info("command superseded", id=self.pending.command.id, by=command.id)
        # Without a bridge nobody will answer: do not hold the dialogue for a result.
        self.pending = _Pending(command, now + timeout, now) if self.bridge_alive else None
        return command

    def _snapshot(
        self, outcome: TurnOutcome, evidence: Mapping[str, object], command: ActionCommand | None
    ) -> BeliefSnapshot:
        last_action = self.controller.last_action
        return BeliefSnapshot(
            robot=self.robot,
            turn=outcome.turn,
            strata=[
                StratumBelief(
                    name=r.stratum,
                    belief=r.belief_dict(),
                    updated=r.updated,
                    action=r.action,
                    value=r.value,
                    impossible=r.impossible,
                    runner_up=r.runner_up,
                    runner_up_value=r.runner_up_value,
                    last_action=last if (last := last_action(r.stratum)) != r.action else None,
                )
                for r in outcome.reports
            ],
            action=outcome.action,
            acting_stratum=outcome.stratum,
            value=outcome.value,
            command_id=command.id if command else None,
            evidence=_evidence_json(evidence),
            taken_until=self._weighed_until,
            stamp=self.clock(),
        )
