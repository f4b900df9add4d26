"""Playing a recording back onto the bus: what a running service received, or everything.

Into a service, the observations are published at their recorded pace
(``speed`` times faster), or as fast as the service answers: before each
observation the player waits until the service has published as many
belief snapshots for the robot as the recorded one had by then (bounded by
``answer_timeout``). The bridge goes with them: its liveliness token is
declared and undeclared as recorded, and its results are passed on for
the service's own commands (the replayed command in the place of the
recorded one, as ``replay --check`` does), so the service holds what the
user did while the robot acted as the recorded one did. At the recorded
pace, sender stamps are moved to the replay's clock (and compressed by
``speed``), so the service sees a dialogue happening now; as fast as the
service answers, they keep their recorded spacing (moved back so that none
is ahead of the replay's clock), because the spacing decides turns: a face
seen again after its ``max_age`` is news, within it is not.

``to_bus`` publishes every recorded message as it was, at its pace, with
liveliness tokens declared and undeclared as recorded: for other consumers
(a viewer, a logger, another service's test).
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Literal

import msgspec
import zenoh

from pepper_pomdp.runtime.recording import Entry, RecordingError
from pepper_pomdp.schemas import (
    ActionCommand,
    ActionResult,
    Liveliness,
    Observation,
    decode_observation,
    decoder_for,
    encode,
    keys,
)

__all__ = [
    "NOTICE_AFTER",
    "SERVICE_KEY",
    "SILENT_OBSERVATIONS",
    "PlayReport",
    "play_into_service",
    "play_to_bus",
    "service_on_bus",
]

#: The liveliness token every running service holds (``pepper/@service/{zenoh id}``).
SERVICE_KEY = "pepper/@service/*"
#: Seconds after which a replay that has heard nothing says so.
NOTICE_AFTER = 5.0
#: Observations in a row that the service left unanswered, with nothing answered before,
#: after which a replay as fast as the service answers gives up: 3 x 5 s, so a service that
#: never answers (it serves other robots) fails in 15 s, not after the whole recording.
SILENT_OBSERVATIONS = 3


class NoAnswer(RecordingError):
    """Raised when no service answers a replay: none on the bus, or one that ignores its robots."""


def service_on_bus(session: zenoh.Session, timeout: float = NOTICE_AFTER) -> bool:
    """Whether a service's liveliness token is seen within ``timeout`` seconds (asked again each second,
    for a session that is still connecting)."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        for reply in session.liveliness().get(SERVICE_KEY, timeout=max(0.1, min(1.0, left))):
            if reply.ok is not None:
                return True
        if deadline - time.monotonic() <= 0:
            return False
        time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))


@dataclass(slots=True)
class PlayReport:
    published: int = 0
    answered: int = 0  # belief snapshots the service published meanwhile
    timeouts: int = 0  # observations sent without the answer awaited
    results: int = 0  # the bridge's results passed on, for the service's own commands
    unmatched: int = 0  # results not passed on: the service did not send the command they answer
    skipped: int = 0  # recorded commands, results and liveliness changes that were not valid messages
    robots: set[str] = field(default_factory=set)


def _parsed(key: str) -> keys.BusKey | None:
    """A robot's key taken apart; None for any other (a service's own, say)."""
    try:
        return keys.parse(key)
    except ValueError:
        return None


def _rename(key: str, robot: str | None) -> str:
    if robot is None:
        return key
    try:
        return keys.parse(key)._replace(robot=robot).key()
    except ValueError:
        return key  # not a robot's key: played as recorded


def _observation(modality: str, payload: bytes) -> Observation | None:
    """The recorded observation, None when it is not a valid one (it is then passed on as it was)."""
    try:
        return decode_observation(modality, payload)
    except (KeyError, msgspec.DecodeError):
        return None


def _restamp(modality: str, payload: bytes, when: float) -> bytes:
    """The observation with its sender stamp set to ``when`` (unchanged when it had none or is not valid)."""
    observation = _observation(modality, payload)
    if observation is None or observation.stamp is None:
        return payload
    return encode(msgspec.structs.replace(observation, stamp=when))


def _enough(answered: dict[str, int], robot: str, count: int) -> Callable[[], bool]:
    return lambda: answered[robot] >= count


def _enough_commands(commanded: dict[str, list[str]], robot: str, index: int) -> Callable[[], bool]:
    return lambda: len(commanded[robot]) > index


def _shift_stamp(modality: str, payload: bytes, shift: float) -> bytes:
    """The observation with its sender stamp moved by ``shift`` seconds (unchanged when it had none or is not
    valid)."""
    observation = _observation(modality, payload)
    if observation is None or observation.stamp is None:
        return payload
    return encode(msgspec.structs.replace(observation, stamp=observation.stamp + shift))


def _with_id(result: ActionResult, command_id: str) -> bytes:
    """A recorded result for the replayed command ``command_id``."""
    return encode(msgspec.structs.replace(result, id=command_id))


def _timestamp(when: float, stamp_id: zenoh.TimestampId) -> zenoh.Timestamp:
    return zenoh.Timestamp(datetime.fromtimestamp(when, timezone.utc), stamp_id)


@dataclass(frozen=True, slots=True)
class _Step:
    """One recorded message to pass on: an observation (``index``: the belief snapshots its robot's
    service had published before it), a result (``index``: the place of its command among the
    robot's recorded commands) or the bridge's liveliness."""

    kind: Literal["obs", "result", "alive"]
    entry: Entry
    key: keys.BusKey
    index: int = 0
    alive: bool = False
    result: ActionResult | None = None  # a result step's recorded result


def _steps(ordered: Sequence[Entry]) -> tuple[list[_Step], int]:
    """The recorded messages to pass on, in order, and how many commands, results and liveliness
    changes were not valid messages (skipped)."""
    snapshots: dict[str, int] = defaultdict(int)
    commands: dict[str, list[str]] = defaultdict(list)
    steps: list[_Step] = []
    skipped = 0
    for e in ordered:
        key = _parsed(e.key)
        if key is None:
            continue
        try:
            if key.channel == "state" and key.name == "belief":
                snapshots[key.robot] += 1
            elif key.channel == "obs":
                steps.append(_Step("obs", e, key, snapshots[key.robot]))
            elif key.channel == "cmd" and key.name == "action":
                commands[key.robot].append(decoder_for(ActionCommand).decode(e.payload).id)
            elif key.channel == "evt" and key.name == "action":
                result = decoder_for(ActionResult).decode(e.payload)
                if result.id in commands[key.robot]:
                    steps.append(_Step("result", e, key, commands[key.robot].index(result.id), result=result))
            elif key.channel == "alive" and key.name == "bridge":
                alive = decoder_for(Liveliness).decode(e.payload).alive
                steps.append(_Step("alive", e, key, alive=alive))
        except msgspec.DecodeError:
            skipped += 1
    return steps, skipped


def play_into_service(
    session: zenoh.Session,
    entries: Sequence[Entry],
    *,
    speed: float | None = 1.0,
    robot: str | None = None,
    answer_timeout: float = 5.0,
    settle: float = 1.0,
    handover: float = 0.1,
    notice: Callable[[str], None] | None = None,
) -> PlayReport:
    """Publish the recording's observations, and its bridge's liveliness and results; ``speed`` None:
    as fast as the service answers, with ``handover`` seconds on each side of a result or liveliness change.

    ``notice`` is told of the recorded messages that are not valid and are not passed on, and, once,
    when nothing has answered ``NOTICE_AFTER`` seconds after the first observation; as fast as the
    service answers, ``NoAnswer`` is raised when the first ``SILENT_OBSERVATIONS`` observations in a
    row go unanswered."""
    report = PlayReport()
    steps, report.skipped = _steps(sorted(entries, key=lambda e: e.log_time))
    observations = [step for step in steps if step.kind == "obs"]
    if not observations:
        return report
    if report.skipped and notice is not None:
        notice(f"{report.skipped} recorded commands, results or liveliness changes are not valid: not passed on")
    answered: dict[str, int] = defaultdict(int)
    commanded: dict[str, list[str]] = defaultdict(list)  # robot -> ids of the service's commands, in order
    cond = threading.Condition()

    def on_belief(sample: zenoh.Sample) -> None:
        with cond:
            answered[keys.robot_of(str(sample.key_expr))] += 1
            report.answered += 1
            cond.notify_all()

    def on_command(sample: zenoh.Sample) -> None:
        try:
            command = decoder_for(ActionCommand).decode(sample.payload.to_bytes())
        except msgspec.DecodeError:
            return
        with cond:
            commanded[keys.robot_of(str(sample.key_expr))].append(command.id)
            cond.notify_all()

    targets = {robot or step.key.robot for step in observations}
    subscribers = [session.declare_subscriber(keys.belief(r), on_belief) for r in targets]
    subscribers += [session.declare_subscriber(keys.command(r), on_command) for r in targets]
    publishers: dict[str, zenoh.Publisher] = {}
    tokens: dict[str, zenoh.LivelinessToken] = {}
    t0 = observations[0].entry.log_time
    start = time.time()
    # As fast as the service answers, the sender's clock keeps its recorded pace (a face seen
    # again 3 s later is news after a 1 s max_age, whatever the replay's pace), set back so
    # that no stamp is ahead of the replay's clock.
    shift = start - max(step.entry.log_time for step in observations)
    stamp_id = session.new_timestamp().get_id()

    def publish(key: str, payload: bytes, timestamp: zenoh.Timestamp) -> None:
        publisher = publishers.get(key)
        if publisher is None:
            publisher = publishers[key] = session.declare_publisher(
                key, encoding=zenoh.Encoding.APPLICATION_JSON, congestion_control=zenoh.CongestionControl.BLOCK
            )
        publisher.put(payload, timestamp=timestamp)

    observed = False  # observations published since the last result or liveliness change
    silent = 0  # observations in a row without their answer
    silence: threading.Timer | None = None  # says so if nothing answered NOTICE_AFTER s after the first

    def tell_silence() -> None:
        if report.answered == 0 and notice is not None:
            notice(
                f"nothing has answered the {report.published} observations published in the last "
                f"{NOTICE_AFTER:g} s (no belief snapshot of {', '.join(sorted(targets))})"
            )

    try:
        for step in steps:
            entry = step.entry
            target = robot or step.key.robot
            if speed is not None:
                delay = start + (entry.log_time - t0) / speed - time.time()
                if delay > 0:
                    time.sleep(delay)
            if step.kind == "obs":
                report.robots.add(target)
                if speed is None:
                    with cond:
                        if not cond.wait_for(_enough(answered, target, step.index), timeout=answer_timeout):
                            report.timeouts += 1
                            silent += 1
                            if report.answered == 0 and silent >= SILENT_OBSERVATIONS:
                                raise NoAnswer(
                                    f"no answer from the service: {silent} observations of "
                                    f"{', '.join(sorted(targets))} in a row got no belief snapshot within "
                                    f"{answer_timeout:g} s each (does the service serve these robots?)"
                                )
                        else:
                            silent = 0
                    payload, timestamp = (
                        _shift_stamp(step.key.name, entry.payload, shift),
                        _timestamp(entry.log_time + shift, stamp_id),
                    )
                else:
                    payload, timestamp = (
                        _restamp(step.key.name, entry.payload, start + (entry.log_time - t0) / speed),
                        session.new_timestamp(),
                    )
                publish(keys.observation(target, step.key.name), payload, timestamp)
                report.published += 1
                if silence is None and notice is not None:
                    silence = threading.Timer(NOTICE_AFTER, tell_silence)
                    silence.daemon = True
                    silence.start()
                observed = True
                continue
            if speed is None and observed:
                time.sleep(handover)  # the observations before it are taken first (see below)
            observed = False
            if step.kind == "alive":
                key = keys.alive(target, "bridge")
                if step.alive and key not in tokens:
                    tokens[key] = session.liveliness().declare_token(key)
                elif not step.alive and key in tokens:
                    tokens.pop(key).undeclare()
                else:
                    continue
            else:
                # The service's command in the place of the recorded one, as ``replay --check`` does.
                with cond:
                    if speed is None:
                        cond.wait_for(_enough_commands(commanded, target, step.index), timeout=answer_timeout)
                    replayed = commanded[target][step.index] if len(commanded[target]) > step.index else None
                if replayed is None:
                    report.unmatched += 1
                    continue
                assert step.result is not None  # every result step holds its result
                publish(keys.result(target), _with_id(step.result, replayed), session.new_timestamp())
                report.results += 1
            if speed is None:
                # The service takes each subscription on a thread of its own (zenoh's callbacks),
                # so what is published back to back on two of them may be taken in either order:
                # a moment on each side of a result (or the bridge's coming and going) keeps it
                # between the observations before and after it, as the recorded service took them.
                time.sleep(handover)
        time.sleep(settle)
    finally:
        if silence is not None:
            silence.cancel()
        for token in tokens.values():
            token.undeclare()
        for p in publishers.values():
            p.undeclare()
        for s in subscribers:
            s.undeclare()
    return report


def play_to_bus(
    session: zenoh.Session,
    entries: Sequence[Entry],
    *,
    speed: float = 1.0,
    robot: str | None = None,
    notice: Callable[[str], None] | None = None,
) -> PlayReport:
    """Publish every recorded message as it was, at the recorded pace (``speed`` times faster).

    A liveliness change that is not a valid ``Liveliness`` is skipped (counted in ``skipped``, and
    ``notice`` is told at the end)."""
    report = PlayReport()
    ordered = sorted(entries, key=lambda e: e.log_time)
    if not ordered:
        return report
    publishers: dict[str, zenoh.Publisher] = {}
    tokens: dict[str, zenoh.LivelinessToken] = {}
    t0, start = ordered[0].log_time, time.time()
    try:
        for entry in ordered:
            delay = start + (entry.log_time - t0) / speed - time.time()
            if delay > 0:
                time.sleep(delay)
            key = _rename(entry.key, robot)
            report.robots.add(keys.robot_of(key))
            parsed = _parsed(key)
            if parsed is not None and parsed.channel == "alive":
                try:
                    alive = decoder_for(Liveliness).decode(entry.payload).alive
                except msgspec.DecodeError:
                    report.skipped += 1
                    continue
                if alive and key not in tokens:
                    tokens[key] = session.liveliness().declare_token(key)
                elif not alive and key in tokens:
                    tokens.pop(key).undeclare()
            else:
                publisher = publishers.get(key)
                if publisher is None:
                    publisher = publishers[key] = session.declare_publisher(
                        key, encoding=zenoh.Encoding.APPLICATION_JSON, congestion_control=zenoh.CongestionControl.BLOCK
                    )
                publisher.put(entry.payload)
            report.published += 1
    finally:
        for token in tokens.values():
            token.undeclare()
        for p in publishers.values():
            p.undeclare()
    if report.skipped and notice is not None:
        notice(f"{report.skipped} recorded liveliness changes are not valid: not passed on")
    return report
