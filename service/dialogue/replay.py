"""A recorded dialogue played again through a fresh dialogue on a simulated clock, and compared.

What the recorded service received (observations, the bridge's results and
liveliness) is given to a new ``RobotDialogue`` per robot at the times the
recorder received it, the clock jumping from one input (or due deadline)
to the next; what it decides is compared turn by turn with what the
recorded service decided (its belief snapshots, or its commands when no
snapshot was recorded). Command ids are new in the replay, so a recorded
result is passed on for the replayed command in the same place. When the
recorded service restarted (its liveliness token went and came back), the
replayed one starts afresh too.

A turn differs when its action, acting stratum or command (what to say,
play, and the posture) differ, or when one side has a turn the other lacks.
"""

from __future__ import annotations

import heapq
import json
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import msgspec

from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.robot import Publish, RobotDialogue
from pepper_pomdp.dialogue.settings import DialogueSettings
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.schemas import (
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    decoder_for,
    encode,
    keys,
)

__all__ = ["CheckReport", "Decision", "Difference", "check"]


@dataclass(frozen=True, slots=True)
class Decision:
    """What one turn decided."""

    turn: int
    action: str | None
    stratum: str | None
    command: tuple[str, str | None, str | None] | None  # say, animation, posture; None if nothing was sent

    def describe(self) -> str:
        if self.action is None:
            return "no action"
        what = f"{self.action} ({self.stratum})"
        if self.command is None:
            return what + ", nothing sent"
        say, animation, posture = self.command
        parts = [f"say {say!r}"] + ([f"play {animation}"] if animation else []) + ([f"posture {posture}"] if posture else [])
        return f"{what}: " + ", ".join(parts)

    def same(self, other: Decision) -> bool:
        return (self.action, self.stratum, self.command) == (other.action, other.stratum, other.command)


@dataclass(frozen=True, slots=True)
class Difference:
    robot: str
    index: int  # the turn's place in the robot's recorded sequence, from 1
    recorded: Decision | None
    replayed: Decision | None

    def describe(self) -> str:
        turn = self.recorded.turn if self.recorded else self.replayed.turn if self.replayed else self.index
        rec = self.recorded.describe() if self.recorded else "(no such turn)"
        rep = self.replayed.describe() if self.replayed else "(no such turn)"
        return f"robot {self.robot}, turn {turn}: recorded {rec}; replayed {rep}"


@dataclass(slots=True)
class CheckReport:
    turns: dict[str, int] = field(default_factory=dict)  # robot -> turns compared
    differences: list[Difference] = field(default_factory=list)
    compared: str = "belief snapshots"  # or "commands", when no snapshot was recorded
    skipped: int = 0  # inputs that were not valid messages
    recorded: dict[str, list[Decision]] = field(default_factory=dict)  # robot -> decisions, turn by turn
    replayed: dict[str, list[Decision]] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class _Sample:
    payload: bytes
    bus_stamp: float | None
    arrival: float


def _command(cmd: ActionCommand) -> tuple[str, str | None, str | None]:
    return cmd.say, cmd.animation, cmd.posture


class _Robot:
    def __init__(self, dialogue: RobotDialogue) -> None:
        self.dialogue = dialogue
        self.snapshots: list[BeliefSnapshot] = []
        self.commands: list[ActionCommand] = []
        self.recorded_ids: list[str] = []  # recorded command ids, in order
        self.pending_results: dict[str, list[tuple[float, bytes]]] = defaultdict(list)
        self.bridge_alive = False
        self.service_gone = False

    def take(self, out: list[Publish]) -> None:
        for p in out:
            if p.key.endswith("/state/belief"):
                self.snapshots.append(decoder_for(BeliefSnapshot).decode(p.payload))
            elif p.key.endswith("/cmd/action"):
                self.commands.append(decoder_for(ActionCommand).decode(p.payload))

    def translate(self, recorded_id: str) -> str | None:
        """The replayed command in the place of recorded command ``recorded_id``."""
        try:
            index = self.recorded_ids.index(recorded_id)
        except ValueError:
            return None
        return self.commands[index].id if index < len(self.commands) else None


def check(
    entries: Iterable[tuple[float, str, bytes]],
    config: DialogueSettings,
    model: Model,
    policy: Policy,
) -> CheckReport:
    """Replay ``entries`` (bus time, key, payload) and compare the decisions.

    The bus time is when the recorded service received the message, to a
    millisecond on one network: the replay's clock, arrival and bus stamp.
    """
    report = CheckReport()
    robots: dict[str, _Robot] = {}
    recorded_snapshots: dict[str, list[BeliefSnapshot]] = defaultdict(list)
    recorded_commands: dict[str, list[ActionCommand]] = defaultdict(list)
    ordered = sorted(entries, key=lambda e: e[0])
    ids = CommandIds("replay")

    def robot_for(robot_id: str) -> _Robot:
        robot = robots.get(robot_id)
        if robot is None:
            robot = robots[robot_id] = _Robot(RobotDialogue(robot_id, config, model, policy, clock=lambda: now, new_id=ids))
            order[robot_id] = len(order)
        return robot

    now = ordered[0][0] if ordered else 0.0
    # The robots' deadlines in a heap (earliest first, then the first robot seen), each robot's
    # rescheduled whenever it was given something: a recording of many robots costs each input
    # its own robot's work, not a look at every robot.
    due: list[tuple[float, int, str]] = []
    scheduled: dict[str, float] = {}
    order: dict[str, int] = {}

    def schedule(robot_id: str) -> None:
        deadline = robots[robot_id].dialogue.deadline()
        if deadline is None:
            scheduled.pop(robot_id, None)
        elif scheduled.get(robot_id) != deadline:
            scheduled[robot_id] = deadline
            heapq.heappush(due, (deadline, order[robot_id], robot_id))

    def advance(until: float) -> None:
        nonlocal now
        while due and due[0][0] <= until:
            when, _, robot_id = heapq.heappop(due)
            if scheduled.get(robot_id) != when:
                continue  # rescheduled since
            del scheduled[robot_id]
            robot = robots[robot_id]
            if robot.dialogue.deadline() == when:
                now = max(now, when)
                robot.take(robot.dialogue.poll(now))
                deliver(robot)
            schedule(robot_id)
        now = max(now, until)

    def deliver(robot: _Robot) -> None:
        """Results that waited for the replayed command they answer."""
        for recorded_id in list(robot.pending_results):
            new_id = robot.translate(recorded_id)
            if new_id is not None:
                for _, payload in robot.pending_results.pop(recorded_id):
                    robot.take(robot.dialogue.on_result(_with_id(payload, new_id), now))

    for log_time, key, payload in ordered:
        try:
            parsed = keys.parse(key)
        except ValueError:
            report.skipped += 1
            continue
        advance(log_time)
        robot = robot_for(parsed.robot)
        try:
            if parsed.channel == "obs":
                robot.take(robot.dialogue.observe_batch([(parsed.name, _Sample(payload, log_time, log_time))], now))
            elif parsed.channel == "evt":
                result = decoder_for(ActionResult).decode(payload)
                new_id = robot.translate(result.id)
                if new_id is None:
                    robot.pending_results[result.id].append((log_time, payload))
                else:
                    robot.take(robot.dialogue.on_result(_with_id(payload, new_id), now))
            elif parsed.channel == "alive" and parsed.name == "bridge":
                robot.bridge_alive = bool(json.loads(payload).get("alive"))
                robot.take(robot.dialogue.on_bridge(robot.bridge_alive, now))
            elif parsed.channel == "alive" and parsed.name == "service":
                alive = bool(json.loads(payload).get("alive"))
                if alive and robot.service_gone:
                    # The recorded service restarted: so does the replayed one, with the bridge as it is.
                    robot.dialogue = RobotDialogue(parsed.robot, config, model, policy, clock=lambda: now, new_id=ids)
                    robot.take(robot.dialogue.on_bridge(robot.bridge_alive, now))
                robot.service_gone = not alive
            elif parsed.channel == "cmd":
                command = decoder_for(ActionCommand).decode(payload)
                robot.recorded_ids.append(command.id)
                recorded_commands[parsed.robot].append(command)
            elif parsed.channel == "state" and parsed.name == "belief":  # not the robot's health
                recorded_snapshots[parsed.robot].append(decoder_for(BeliefSnapshot).decode(payload))
        except (msgspec.DecodeError, ValueError, AttributeError):
            report.skipped += 1
        deliver(robot)
        schedule(parsed.robot)
    advance(now + 3600.0)  # every window and timeout that is still open

    use_snapshots = any(recorded_snapshots.values())
    report.compared = "belief snapshots" if use_snapshots else "commands"
    for robot_id, robot in robots.items():
        if use_snapshots:
            recorded = _from_snapshots(recorded_snapshots[robot_id], recorded_commands[robot_id])
            replayed = _from_snapshots(robot.snapshots, robot.commands)
        else:
            recorded = [Decision(c.turn, c.action, c.stratum, _command(c)) for c in recorded_commands[robot_id]]
            replayed = [Decision(c.turn, c.action, c.stratum, _command(c)) for c in robot.commands]
        report.turns[robot_id] = max(len(recorded), len(replayed))
        report.recorded[robot_id], report.replayed[robot_id] = recorded, replayed
        for i in range(max(len(recorded), len(replayed))):
            a = recorded[i] if i < len(recorded) else None
            b = replayed[i] if i < len(replayed) else None
            if a is None or b is None or not a.same(b):
                report.differences.append(Difference(robot_id, i + 1, a, b))
    return report


def _from_snapshots(snapshots: Sequence[BeliefSnapshot], commands: Sequence[ActionCommand]) -> list[Decision]:
    by_id = {c.id: c for c in commands}
    out = []
    for s in snapshots:
        command = by_id.get(s.command_id or "")
        out.append(Decision(s.turn, s.action, s.acting_stratum, _command(command) if command else None))
    return out


def _with_id(payload: bytes, new_id: str) -> bytes:
    result = decoder_for(ActionResult).decode(payload)
    return encode(msgspec.structs.replace(result, id=new_id))
