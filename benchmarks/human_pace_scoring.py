"""The scoring of ``human_pace.py``: Pepper's commands matched to its journal, each act's answer and latency, the summary.

A helper module of ``benchmarks/human_pace.py`` (which see), beside it.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from human_pace_people import ROWS, Draw

from pepper_pomdp.bridge_naoqi.demo import PAPER_ACTIONS

__all__ = [
    "Command",
    "SessionResult",
    "match_starts",
    "print_record",
    "print_summary",
    "rescored",
    "result_from_record",
    "score",
    "summarise",
]

SPEAKING = {("ALTextToSpeech", "say"), ("ALAnimatedSpeech", "say"), ("ALAnimationPlayer", "run")}
MOVING = {("ALRobotPosture", "goToPosture"), ("ALMotion", "wakeUp"), ("ALMotion", "rest")}
# An event that is part of an act another event opens: the pat goes with "Thank you.".
PART_OF = {"pat": "thanks"}
# The paper's answer to each act (Table 1): an act first answered by another action was lost or merged.
PAPER_ANSWERS = {
    "far": "Call",
    "near": "Speak to",
    "hello": "Greet",
    "face": "Cheer",
    "thanks": "Shy",
    "pat": "Shy",
    "leave": "End",
}
GOAL_SHARE, GOAL_MEDIAN_S, GOAL_P90_S = 0.99, 1.0, 1.5


# --- one session's score ---------------------------------------------------------------------


@dataclass
class Command:
    id: str
    action: str
    say: str
    animation: str | None
    posture: str | None
    decided: float  # monotonic: the service's stamp, or when it arrived here
    started: float | None = None  # the first call of it in the journal: posture, motion, say or run
    spoke: float | None = None  # the first say or run of it in the journal
    status: str = ""


@dataclass
class SessionResult:
    """What one session did: its draw (``None`` for the shipped scenario), its acts and Pepper's commands."""

    robot: str
    draw: Draw | None
    actions: list[str]
    right: bool
    finished: bool
    origin: float  # monotonic: when the scenario started
    events: dict[str, float | None]  # act -> monotonic time of its recogniser event
    # event -> seconds to the first call of its act's answer (< 0: the answer began before this event)
    latency: dict[str, float | None]
    spoken: dict[str, float | None]  # event -> seconds to the first say or run of its act's answer
    answered_by: dict[str, str | None]  # event -> the action that answered its act
    commands: list[Command] = field(default_factory=list)
    undelivered: list[str] = field(default_factory=list)
    log_tail: str = ""

    def timeline(self) -> str:
        """Acts and commands in time order, in seconds from the start."""
        items = [(t, f"{act}") for act, t in self.events.items() if t is not None]
        items += [
            (
                c.started if c.started is not None else c.decided,
                f"{c.action.upper() if c.action != 'None' else c.action}",
            )
            for c in self.commands
        ]
        return "  ".join(f"{t - self.origin:5.2f} {what}" for t, what in sorted(items))

    def as_dict(self) -> dict[str, Any]:
        record = asdict(self)
        record["draw"] = None if self.draw is None else asdict(self.draw)
        rel = {k: (None if v is None else round(v - self.origin, 4)) for k, v in self.events.items()}
        record["events"] = rel
        record["commands"] = [
            {
                **asdict(c),
                "decided": round(c.decided - self.origin, 4),
                "started": None if c.started is None else round(c.started - self.origin, 4),
                "spoke": None if c.spoke is None else round(c.spoke - self.origin, 4),
            }
            for c in self.commands
        ]
        record.pop("origin")
        return record


def _fits(command: Command, call: Any) -> bool:
    arg = str(call.args[0]) if call.args else ""
    if call.method == "say":
        return bool(command.say) and (arg == command.say or command.say in arg)
    if call.method == "run":
        return command.animation is not None and arg == command.animation
    if call.method == "goToPosture":
        return command.posture is not None and arg == command.posture
    return True  # wakeUp / rest: the only motion of its command


def match_starts(commands: list[Command], calls: Sequence[Any]) -> None:
    """Each command's first call, and first say/run, in the journal (by what it says or plays, in order, once each)."""
    for wanted, attribute in ((SPEAKING, "spoke"), (SPEAKING | MOVING, "started")):
        used: set[int] = set()
        actions = [c for c in calls if (c.service, c.method) in wanted]
        for command in commands:
            for call in actions:
                if call.seq not in used and call.t >= command.decided - 0.005 and _fits(command, call):
                    used.add(call.seq)
                    setattr(command, attribute, call.t)
                    break


def _answers(events: dict[str, float | None], commands: list[Command]) -> dict[str, Command | None]:
    """The command that answers each event's act, among those the service decided after the act's first
    event (for the pat: after "Thank you.", which it goes with, or after the pat had the words been lost):
    the first with the paper's action for the act, else the first of them.

    The paper's action first, because an act perceived just before the previous act's decision (a
    sad face 0.3 s after "Hello.") is answered by the command after that one.
    """
    ordered = sorted(commands, key=lambda c: c.decided)
    answers: dict[str, Command | None] = {}
    for name, t in events.items():
        opener = events.get(PART_OF.get(name, name))
        first = opener if opener is not None else t
        after = [c for c in ordered if first is not None and c.decided >= first]
        answers[name] = next((c for c in after if c.action == PAPER_ANSWERS[name]), after[0] if after else None)
    return answers


def score(result: SessionResult) -> SessionResult:
    """``result`` with each act's answer found and timed from its events and commands."""
    events = result.events
    answers = _answers(events, result.commands)
    result.latency = {act: _since(events[act], None if a is None else a.started) for act, a in answers.items()}
    result.spoken = {act: _since(events[act], None if a is None else a.spoke) for act, a in answers.items()}
    result.answered_by = {act: None if a is None else a.action for act, a in answers.items()}
    return result


def result_from_record(record: dict[str, Any]) -> SessionResult:
    """A session of a saved ``--json`` record (times from its start), scored afresh."""
    draw = record.get("draw")
    commands = [Command(**c) for c in record["commands"]]
    return score(
        SessionResult(
            robot=record["robot"],
            draw=None if draw is None else Draw(**{**draw, "gaps": tuple(draw["gaps"])}),
            actions=list(record["actions"]),
            right=bool(record["right"]),
            finished=bool(record["finished"]),
            origin=0.0,
            events=dict(record["events"]),
            latency={},
            spoken={},
            answered_by={},
            commands=commands,
            undelivered=list(record.get("undelivered", [])),
            log_tail=record.get("log_tail", ""),
        )
    )


def _since(t: float | None, later: float | None) -> float | None:
    return None if t is None or later is None else later - t


def _stats(values: list[float]) -> dict[str, Any]:
    if not values:
        return {"n": 0, "median": None, "p90": None, "max": None}
    ordered = sorted(values)
    p90 = float(np.percentile(ordered, 90)) if len(ordered) > 1 else ordered[0]
    return {"n": len(ordered), "median": statistics.median(ordered), "p90": p90, "max": ordered[-1]}


def summarise(results: list[SessionResult]) -> dict[str, Any]:
    """The share right, the wrong sessions and the latency per act (median, p90, n, unanswered)."""
    rows = []
    for act, modality in ROWS:
        values = [v for v in (r.latency.get(act) for r in results) if v is not None]
        unanswered = sum(1 for r in results if r.events.get(act) is not None and r.latency.get(act) is None)
        unperceived = sum(1 for r in results if r.events.get(act) is None)
        otherwise = sum(1 for r in results if r.answered_by.get(act) not in (None, PAPER_ANSWERS[act]))
        stats = _stats([max(0.0, v) for v in values])  # an answer begun before the event: no wait at all
        meets = stats["n"] > 0 and stats["median"] <= GOAL_MEDIAN_S and stats["p90"] <= GOAL_P90_S and unanswered == 0
        rows.append(
            {
                "act": act,
                "modality": modality,
                "meets": meets,
                **stats,
                "unanswered": unanswered,
                "unperceived": unperceived,
                "answered_otherwise": otherwise,
                "answered_before": sum(1 for v in values if v < 0),
            }
        )
    right = sum(r.right for r in results)
    share = right / len(results) if results else 0.0
    people = {
        name: [r for r in results if r.draw is not None and r.draw.patient == patient]
        for name, patient in (("patient", True), ("does not wait", False))
    }
    return {
        "sessions": len(results),
        "right": right,
        "share_right": share,
        "by_people": {
            name: {"sessions": len(group), "right": sum(r.right for r in group)}
            for name, group in people.items()
            if group
        },
        "wrong": [
            {
                "robot": r.robot,
                "actions": r.actions,
                "timing": r.draw.describe() if r.draw else "paper.toml",
                "timeline": r.timeline(),
            }
            for r in results
            if not r.right
        ],
        "latency": rows,
        "meets_goals": share >= GOAL_SHARE and all(row["meets"] for row in rows),
    }


def print_summary(title: str, summary: dict[str, Any]) -> None:
    print(
        f"\n{title}: {summary['right']} of {summary['sessions']} sessions gave "
        f"{', '.join(PAPER_ACTIONS)} ({summary['share_right']:.0%}; goal >= {GOAL_SHARE:.0%})"
    )
    if len(summary["by_people"]) > 1:
        print(
            "  "
            + "; ".join(
                f"{name}: {group['right']} of {group['sessions']}" for name, group in summary["by_people"].items()
            )
        )
    for wrong in summary["wrong"]:
        print(f"  wrong: {wrong['robot']}: {', '.join(wrong['actions']) or 'nothing'}")
        print(f"         {wrong['timing']}")
        print(f"         {wrong['timeline']}")
    print(
        f"  response latency, recogniser's event on the robot -> Pepper starts answering "
        f"(goal: median <= {GOAL_MEDIAN_S:g} s, p90 <= {GOAL_P90_S:g} s):"
    )
    for row in summary["latency"]:
        if row["n"] == 0 and row["unperceived"] == summary["sessions"]:
            continue
        figures = (
            f"median {row['median']:.2f} s, p90 {row['p90']:.2f} s, max {row['max']:.2f} s, n {row['n']}"
            if row["n"]
            else "no answer"
        )
        extra = []
        if row["unanswered"]:
            extra.append(f"{row['unanswered']} unanswered")
        if row["unperceived"]:
            extra.append(f"{row['unperceived']} not perceived")
        if row["answered_before"]:
            extra.append(f"{row['answered_before']} answered before it came (counted as 0)")
        if row["answered_otherwise"]:
            extra.append(
                f"{row['answered_otherwise']} never answered by {PAPER_ANSWERS[row['act']]} (timed to the next command)"
            )
        verdict = "meets the goal" if row["meets"] else "misses the goal"
        name = f"{row['modality']} ({row['act']})"
        print(f"    {name:<34} {figures}{'; ' + ', '.join(extra) if extra else ''}  [{verdict}]")
    print(f"  goals met: {'yes' if summary['meets_goals'] else 'no'}")


def rescored(record: dict[str, Any]) -> dict[str, Any]:
    """A saved record's runs summarised afresh, by this version's scoring (``--from``)."""
    for name in ("paper_pace", "human_pace"):
        if name in record:
            results = [result_from_record(d) for d in record[name]["sessions_detail"]]
            record[name] = {"summary": summarise(results), "sessions_detail": [r.as_dict() for r in results]}
    return record


def print_record(record: dict[str, Any]) -> None:
    print(
        f"human pace: the paper's scenario against the virtual Pepper, seed {record['seed']}, "
        f"{record['concurrency']} sessions at a time, {record['cpus']} CPUs, load average "
        f"{record['load_before'][0]:.2f} before, {record['load_after'][0]:.2f} after, "
        f"{record['seconds']:.0f} s in all"
    )
    if "paper_pace" in record:
        print_summary("paper pace (paper.toml)", record["paper_pace"]["summary"])
    if "human_pace" in record:
        gap, pat = record["gap"], record["pat"]
        print_summary(
            f"human pace ({record['people']} people, gaps {gap[0]:g}-{gap[1]:g} s, pat {pat[0]:g}-{pat[1]:g} s)",
            record["human_pace"]["summary"],
        )
