"""A recorded dialogue played again through a fresh dialogue on a simulated clock, and compared.

What the recorded service received (observations, the bridge's results and
liveliness) is given to a fresh fleet (``Fleet``, every robot served, none
expiring) at the times the recorder received it, on a simulated clock
(``Simulation``) jumping from one input (or due deadline) to the next; what it decides is compared turn by turn with what the
recorded service decided (its belief snapshots, or its commands when no
snapshot was recorded). Command ids are new in the replay, so a recorded
result is passed on for the replayed command in the same place. When the
recorded service restarted (its liveliness token went and came back), the
replayed one starts afresh too.

A turn differs when its action, acting stratum or command (what to say,
play, and the posture) differ, or when one side has a turn the other lacks.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import msgspec

from pepper_pomdp.dialogue.fleet import Action, Fleet
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.robot import Publish
from pepper_pomdp.dialogue.settings import DialogueSettings, LimitSpec
from pepper_pomdp.dialogue.simulation import Simulation, liveliness, observation, result
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.schemas import (
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    Liveliness,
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
        parts = (
            [f"say {say!r}"]
            + ([f"play {animation}"] if animation else [])
            + ([f"posture {posture}"] if posture else [])
        )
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


def _command(cmd: ActionCommand) -> tuple[str, str | None, str | None]:
    return cmd.say, cmd.animation, cmd.posture


class _Robot:
    def __init__(self) -> None:
        self.snapshots: list[BeliefSnapshot] = []
        self.commands: list[ActionCommand] = []
        self.recorded_ids: list[str] = []  # recorded command ids, in order
        self.pending_results: dict[str, list[bytes]] = defaultdict(list)
        self.service_gone = False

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
    # Every robot of the recording served, none forgotten: the recorded service's own cap
    # and expiry are not what is checked.
    limits = LimitSpec(robots=len(ordered) + 1, idle_expiry=0.0)
    fleet = Fleet(
        config,
        model,
        policy,
        robots=["*"],
        clock=lambda: sim.now,
        new_id=CommandIds("replay"),
        limits=limits,
        quiet=True,
    )

    def take(action: Action) -> None:
        """What the replayed fleet publishes, and the results that waited for its commands."""
        if not isinstance(action, Publish):
            return
        key = keys.parse(action.key)
        robot = robots[key.robot]
        if key.channel == "state" and key.name == "belief":
            robot.snapshots.append(decoder_for(BeliefSnapshot).decode(action.payload))
        elif key.channel == "cmd":
            robot.commands.append(decoder_for(ActionCommand).decode(action.payload))
            deliver(key.robot, robot)

    def deliver(robot_id: str, robot: _Robot) -> None:
        """Results that waited for the replayed command they answer."""
        for recorded_id in list(robot.pending_results):
            new_id = robot.translate(recorded_id)
            if new_id is not None:
                for payload in robot.pending_results.pop(recorded_id):
                    sim.at(sim.now, result(robot_id, _with_id(payload, new_id), sim.now))

    sim = Simulation(fleet, start=ordered[0][0] if ordered else 0.0, on_action=take)
    for log_time, key, payload in ordered:
        try:
            parsed = keys.parse(key)
        except ValueError:
            report.skipped += 1
            continue
        sim.advance(log_time)
        robot = robots.setdefault(parsed.robot, _Robot())
        now = sim.now
        try:
            if parsed.channel == "obs":
                sim.at(now, observation(parsed.robot, parsed.name, payload, log_time, log_time))
            elif parsed.channel == "evt":
                answer = decoder_for(ActionResult).decode(payload)
                new_id = robot.translate(answer.id)
                if new_id is None:
                    robot.pending_results[answer.id].append(payload)
                else:
                    sim.at(now, result(parsed.robot, _with_id(payload, new_id), now))
            elif parsed.channel == "alive" and parsed.name == "bridge":
                sim.at(now, liveliness(parsed.robot, decoder_for(Liveliness).decode(payload).alive, now))
            elif parsed.channel == "alive" and parsed.name == "service":
                alive = decoder_for(Liveliness).decode(payload).alive
                if alive and robot.service_gone:
                    # The recorded service restarted: so does the replayed one, with the bridge as it is.
                    for action in fleet.restart(parsed.robot, now):
                        take(action)
                robot.service_gone = not alive
            elif parsed.channel == "cmd":
                command = decoder_for(ActionCommand).decode(payload)
                robot.recorded_ids.append(command.id)
                recorded_commands[parsed.robot].append(command)
                deliver(parsed.robot, robot)
            elif parsed.channel == "state" and parsed.name == "belief":  # not the robot's health
                recorded_snapshots[parsed.robot].append(decoder_for(BeliefSnapshot).decode(payload))
        except (msgspec.DecodeError, ValueError):
            report.skipped += 1
        sim.advance(now)  # what was given now is taken now
    sim.advance(sim.now + 3600.0)  # every window and timeout that is still open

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
