"""The paper's dialogue at human pace: is every session right, and how soon does Pepper answer? Printed, not asserted.

Run: .venv/bin/python benchmarks/human_pace.py [--sessions N] [--seed S] [--concurrency K]
     [--people mixed|patient|impatient] [--json] [--save FILE] [--from FILE]

The paper's scenario (Table 1: far, near, "Hello.", a sad face, "Thank you."
with a pat on the head, leaving) is played many times against the virtual
Pepper, each session with its own timing drawn at random (an explicit
``numpy.random.Generator`` seeded by ``--seed``):

- the gaps between the user's acts, 0.8-3 s (``--gap``): for a *patient*
  person counted from the end of Pepper's spoken reply (the scenario's
  ``after = "say"``; one who gets no reply waits ``--patience-timeout``
  seconds, then acts anyway), for one who does *not* wait counted from the
  previous act (``after = "previous"``); half the sessions each, alternately
  (``--people``);
- the pat on the head 0.1-1.0 s after "Thank you." (``--pat``);
- word-spotting confidences 0.45-0.70 for "Hello." and "Thank you."
  (``--confidence``);
- the face, sad from turn 4 on, stays sad through "Thank you.".

Each session is one robot id with its own virtual Pepper (in this process)
and its own bridge (``pepper-bridge``, a process), all against one dialogue
service (``pepper-pomdp serve``, a process, with its default settings or
``--service-config``). The service times its turns in wall-clock seconds,
so the play is in real time (no time scale: a faster play would need the
turns' timing scaled too, and would measure that, not the service); sessions run
``--concurrency`` at a time to keep the run short. Whether that is
faithful is itself measured: ``--concurrency 1`` plays them one after the
other (see below).

Printed: the share of sessions whose actions are exactly the paper's six
(Call, Speak to, Greet, Cheer, Shy, End), each wrong session with its
timing, and the response latency per modality (median, p90, n): from the
recogniser's event on the robot to the moment Pepper starts answering. The
events are taken where the virtual Pepper raises or stores them
(``WordRecognized`` raised; the head's touch event raised; the face's
``ExpressionProperties`` first stored with sad on top; the first
``PeopleDetected`` with the user's new distance; ``JustLeft`` or a
``PeopleList`` without the user for leaving). The answer starts at the
first call in the virtual Pepper's journal of the command that answers
the act: the first command the service decided (by its ``stamp``) after
the act's first event. That call is an ``ALTextToSpeech.say``,
``ALAnimatedSpeech.say`` or ``ALAnimationPlayer.run``, or the
``ALRobotPosture.goToPosture`` that comes before them (End goes to Stand
first, which the virtual Pepper takes 2 s for; the JSON also holds each
act's time to the first say or run, ``spoken``). "Thank you." and its pat
are one act, opened by the words: the pat's latency is counted from the
pat to the start of that act's answer, and as 0 (said) when Pepper had
begun answering before the pat came. The act's answer is the first of
those commands with the paper's action for the act (Greet for "Hello."),
else the first of them: an act the paper's action never answered (its turn
gave another, or none) is counted with that command's latency, and said.

The same is printed for the shipped scenario at its own pace
(``paper.toml``, ``--paper-sessions``), for comparison. The goals:
at least 99% of sessions right, and for every modality a median response
within 1 s of the act and a p90 within 1.5 s.

``--json``: one JSON document with every session (its draw, its acts and
their events, the commands and when they started) and the summaries;
``--save FILE`` writes it beside the text.

Playing sessions at once is faithful here: with ``--seed 7``, 8 sessions
at human pace and 4 at paper pace gave the same actions in every session
at ``--concurrency 4`` as at ``--concurrency 1``, and every latency median
and p90 within 10 ms (2 CPUs, load average 1.5-2.4 from other work), in
79 s instead of 269 s. Each session costs a bridge process and a virtual
Pepper's threads, mostly idle; past a few sessions per core, check again.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("QI_LOG_LEVEL", "error")  # before libqi loads: it is chatty

import zenoh  # noqa: E402

from pepper_pomdp.bridge_naoqi.demo import PAPER_ACTIONS  # noqa: E402
from pepper_pomdp.bridge_naoqi.virtual.scenario import Scenario, load_scenario, parse_scenario  # noqa: E402
from pepper_pomdp.schemas import keys  # noqa: E402

__all__ = ["Draw", "SessionResult", "draw_sessions", "main", "run_benchmark", "scenario_for", "summarise"]

SAD = [0.05, 0.02, 0.03, 0.05, 0.85]  # neutral, happy, surprised, angry, sad: the paper's sad face
FAR_M, NEAR_M = 3.0, 0.8
PRESS_S = 0.3  # how long the hand stays on the head
FIRST_ACT_S = 1.0  # the user appears this long after the bridge subscribed, as in paper.toml
SPEAKING = {("ALTextToSpeech", "say"), ("ALAnimatedSpeech", "say"), ("ALAnimationPlayer", "run")}
MOVING = {("ALRobotPosture", "goToPosture"), ("ALMotion", "wakeUp"), ("ALMotion", "rest")}
# Latency rows, in print order: (the recogniser's event, its modality as shown).
ROWS = [
    ("hello", "speech"),
    ("thanks", "speech, a pat to follow"),
    ("pat", "touch"),
    ("face", "face"),
    ("far", "distance"),
    ("near", "distance"),
    ("leave", "leaving"),
]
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


# --- the draw ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Draw:
    """One session's timing: who the person is and how they pace their acts."""

    index: int
    patient: bool
    gaps: tuple[float, ...]  # before: moving near, "Hello.", the face, "Thank you.", leaving
    pat: float  # seconds from "Thank you." to the pat
    hello_confidence: float
    thanks_confidence: float

    def describe(self) -> str:
        who = "patient" if self.patient else "does not wait"
        gaps = " ".join(f"{g:.2f}" for g in self.gaps)
        return (
            f"{who}; gaps {gaps} s; pat {self.pat:.2f} s after the words; "
            f"confidences {self.hello_confidence:.2f}/{self.thanks_confidence:.2f}"
        )


def draw_sessions(
    rng: np.random.Generator,
    count: int,
    *,
    people: str = "mixed",
    gap: tuple[float, float] = (0.8, 3.0),
    pat: tuple[float, float] = (0.1, 1.0),
    confidence: tuple[float, float] = (0.45, 0.70),
) -> list[Draw]:
    """``count`` sessions' timing; ``people``: "mixed" (patient and not, alternately), "patient" or "impatient"."""
    draws = []
    for index in range(count):
        patient = people == "patient" or (people == "mixed" and index % 2 == 0)
        draws.append(
            Draw(
                index=index,
                patient=patient,
                gaps=tuple(float(g) for g in rng.uniform(gap[0], gap[1], size=5)),
                pat=float(rng.uniform(pat[0], pat[1])),
                hello_confidence=float(rng.uniform(confidence[0], confidence[1])),
                thanks_confidence=float(rng.uniform(confidence[0], confidence[1])),
            )
        )
    return draws


def scenario_for(draw: Draw, patience_timeout: float = 6.0) -> Scenario:
    """The paper's scenario with ``draw``'s timing, as the TOML ``scenario.py`` reads (parsed, so checked)."""

    def anchor(gap: float) -> str:
        if draw.patient:
            return f'after = "say"\nat = {gap:.3f}\ntimeout = {patience_timeout:g}'
        return f'after = "previous"\nat = {gap:.3f}'

    moves, hello, face, thanks, leaves = draw.gaps
    steps = [
        f'at = {FIRST_ACT_S:g}\nevent = "User/Appears"\nvalue = {FAR_M}\nnote = "turn 1: a user stands far away"',
        f'{anchor(moves)}\nevent = "User/Moves"\nvalue = {NEAR_M}\nnote = "turn 2: the user comes near"',
        f'{anchor(hello)}\nevent = "User/Says"\nvalue = ["Hello.", {draw.hello_confidence:.3f}]\n'
        'note = "turn 3: Hello."',
        f'{anchor(face)}\nevent = "User/Face"\nvalue = {SAD}\nnote = "turn 4: the user looks sad (and stays so)"',
        f'{anchor(thanks)}\nevent = "User/Says"\nvalue = ["Thank you.", {draw.thanks_confidence:.3f}]\n'
        'note = "turn 5: Thank you."',
        f'after = "previous"\nat = {draw.pat:.3f}\nevent = "FrontTactilTouched"\nvalue = 1.0\n'
        'note = "turn 5: ... and a pat on the head"',
        'after = "previous"\nat = 0\nevent = "TouchChanged"\nvalue = [["Head/Touch/Front", true]]',
        f'after = "previous"\nat = {PRESS_S}\nevent = "FrontTactilTouched"\nvalue = 0.0',
        'after = "previous"\nat = 0\nevent = "TouchChanged"\nvalue = [["Head/Touch/Front", false]]',
        # The press ends PRESS_S after the pat: one who does not wait leaves `leaves` after the pat.
        f'{anchor(leaves if draw.patient else max(0.0, leaves - PRESS_S))}\nevent = "User/Leaves"\nvalue = true\n'
        'note = "turn 6: the user walks away"',
    ]
    text = f'name = "human-pace-{draw.index}"\ndescription = "{draw.describe()}"\n\n'
    text += "\n\n".join(f"[[step]]\n{step}" for step in steps) + "\n"
    return parse_scenario(text, f"<human pace {draw.index}>")


# --- what the robot perceived, and when ----------------------------------------------------


class MemoryTap:
    """The moments the virtual Pepper raises or stores the keys a recogniser feeds.

    Wraps the robot's ``MemoryStore.put`` (which every sensor of the virtual
    Pepper goes through) and notes, before the value is stored or raised,
    what the bridge will read from it.
    """

    TOUCH = ("FrontTactilTouched", "MiddleTactilTouched", "RearTactilTouched", "TouchChanged")

    def __init__(self, memory: Any) -> None:
        self.lock = threading.Lock()
        self.events: list[tuple[float, str, Any]] = []
        self._put = memory.put
        memory.put = self.put

    def put(self, key: str, value: Any, event: bool) -> int:
        note = self._note(key, value)
        if note is not None:
            with self.lock:
                self.events.append((time.monotonic(), note[0], note[1]))
        return int(self._put(key, value, event))

    @classmethod
    def _note(cls, key: str, value: Any) -> tuple[str, Any] | None:
        if key == "WordRecognized" and isinstance(value, list) and value:
            return "words", str(value[0])
        if key in cls.TOUCH:
            pressed = value == 1.0 if key != "TouchChanged" else any(bool(e[1]) for e in value)
            return ("press", key) if pressed else None
        if key == "PeoplePerception/PeopleDetected" and isinstance(value, list) and len(value) > 1:
            people = value[1]
            return "detected", (min(p[1] for p in people) if people else None)
        if key.endswith("/ExpressionProperties") and isinstance(value, list) and len(value) == 5:
            return "face", int(max(range(5), key=lambda i: value[i]))
        if key == "PeoplePerception/JustLeft":
            return "left", value
        if key == "PeoplePerception/PeopleList":
            return "people", list(value)
        return None

    def first(self, kind: str, after: float, test: Any = None) -> float | None:
        with self.lock:
            for t, k, v in self.events:
                if k == kind and t >= after and (test is None or test(v)):
                    return t
        return None


def act_events(tap: MemoryTap, user_log: Sequence[Any]) -> dict[str, float | None]:
    """Each act's recogniser event (monotonic seconds), ``None`` when the robot never perceived it."""

    def when(what: str, number: int = 1) -> float | None:
        times = [a.t for a in user_log if a.key == what and a.delivered]
        return times[number - 1] if len(times) >= number else None

    appeared, moved, left = when("User/Appears"), when("User/Moves"), when("User/Leaves")
    events: dict[str, float | None] = {name: None for name, _m in ROWS}
    start = appeared if appeared is not None else 0.0
    if appeared is not None:
        events["far"] = tap.first("detected", appeared - 0.01, lambda d: d is not None and abs(d - FAR_M) < 0.05)
    if moved is not None:
        events["near"] = tap.first("detected", moved - 0.01, lambda d: d is not None and abs(d - NEAR_M) < 0.05)
    events["hello"] = tap.first("words", start, lambda w: "hello" in w.lower())
    events["face"] = tap.first("face", start, lambda top: top == 4)
    events["thanks"] = tap.first("words", start, lambda w: "thank you" in w.lower())
    events["pat"] = tap.first("press", events["thanks"] or start)
    if left is not None:
        gone = [t for t in (tap.first("left", left), tap.first("people", left, lambda ids: not ids)) if t is not None]
        events["leave"] = min(gone) if gone else None
    return events


# --- one session -------------------------------------------------------------------------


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


class Watch:
    """Every robot's commands and results on the bus, kept per robot (one zenoh session)."""

    def __init__(self, endpoint: str) -> None:
        config = zenoh.Config()
        for key, value in {
            "mode": '"peer"',
            "scouting/multicast/enabled": "false",
            "listen/endpoints": "[]",
            "connect/endpoints": json.dumps([endpoint]),
        }.items():
            config.insert_json5(key, value)
        self.session = zenoh.open(config)
        self.lock = threading.Lock()
        self.commands: dict[str, list[Command]] = {}
        self.ended: dict[str, threading.Event] = {}
        self._offset = time.time() - time.monotonic()
        self._subs = [
            self.session.declare_subscriber(keys.command("*"), self._on_command),
            self.session.declare_subscriber(keys.result("*"), self._on_result),
        ]

    def expect(self, robot: str) -> threading.Event:
        with self.lock:
            self.commands[robot] = []
            event = self.ended[robot] = threading.Event()
        return event

    def _on_command(self, sample: zenoh.Sample) -> None:
        arrived = time.monotonic()
        body = json.loads(sample.payload.to_bytes())
        stamp = body.get("stamp")
        decided = min(arrived, stamp - self._offset) if isinstance(stamp, int | float) else arrived
        command = Command(
            id=str(body["id"]),
            action=str(body["action"]),
            say=str(body.get("say") or ""),
            animation=body.get("animation"),
            posture=body.get("posture"),
            decided=decided,
        )
        with self.lock:
            self.commands.setdefault(str(sample.key_expr).split("/")[1], []).append(command)

    def _on_result(self, sample: zenoh.Sample) -> None:
        robot = str(sample.key_expr).split("/")[1]
        body = json.loads(sample.payload.to_bytes())
        with self.lock:
            for command in self.commands.get(robot, []):
                if command.id == body.get("id") and command.status not in ("done", "failed", "rejected"):
                    command.status = str(body.get("status"))
                    if command.action == "End" and command.status in ("done", "failed", "rejected"):
                        self.ended[robot].set()

    def of(self, robot: str) -> list[Command]:
        with self.lock:
            return list(self.commands.get(robot, []))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


def _fits(command: Command, call: Any) -> bool:
    arg = str(call.args[0]) if call.args else ""
    if call.method == "say":
        return bool(command.say) and (arg == command.say or command.say in arg)
    if call.method == "run":
        return command.animation is not None and arg == command.animation
    if call.method == "goToPosture":
        return command.posture is not None and arg == command.posture
    return True  # wakeUp / rest: the only motion of its command


def _match_starts(commands: list[Command], calls: Sequence[Any]) -> None:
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


@contextlib.contextmanager
def _process(args: list[str], log: Path, ready: str, timeout: float) -> Iterator[subprocess.Popen[bytes]]:
    """A child process whose stderr goes to ``log``; waits until ``ready`` appears in it."""
    with log.open("wb") as sink:
        proc = subprocess.Popen(
            args, stdout=subprocess.DEVNULL, stderr=sink, env={**os.environ, "PYTHONUNBUFFERED": "1"}
        )
    try:
        deadline = time.monotonic() + timeout
        while ready not in log.read_text(errors="replace"):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{' '.join(args[:5])}: not ready ({ready!r}):\n{log.read_text()[-2000:]}")
            time.sleep(0.05)
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def play_session(
    robot: str, scenario: Scenario, draw: Draw | None, endpoint: str, watch: Watch, logs: Path, timeout: float = 90.0
) -> SessionResult:
    """One robot: a virtual Pepper playing ``scenario``, its bridge, until Pepper's End (or ``timeout``)."""
    from pepper_pomdp.bridge_naoqi.virtual.pepper import VirtualPepper

    ended = watch.expect(robot)
    log = logs / f"bridge-{robot}.log"
    with VirtualPepper("tcp://127.0.0.1:0", scenario=scenario, autoplay="subscribe") as pepper:
        tap = MemoryTap(pepper.robot.memory)
        bridge = [
            sys.executable,
            "-m",
            "pepper_pomdp.bridge_naoqi",
            "--log-format",
            "console",
            "--robot",
            robot,
            "--robot-url",
            pepper.url,
            "--connect",
            endpoint,
        ]
        with _process(bridge, log, "bridge ready", 60):
            deadline = time.monotonic() + timeout
            played: float | None = None
            while time.monotonic() < deadline:
                if played is None and pepper.wait_scenario(0):
                    played = time.monotonic()
                if ended.wait(0.1):
                    time.sleep(0.3)  # what the robot still does after End
                    break
                if played is not None and time.monotonic() - played > 8.0:
                    break  # the user left long ago (JustLeft comes 2 s after), and no End
        pepper.stop_scenario()
        run = pepper.run
        origin = run.started if run is not None and run.started is not None else 0.0
        with pepper._lock:
            user_log = list(pepper.user_log)
        calls = pepper.calls()
        events = act_events(tap, user_log)
    commands = watch.of(robot)
    _match_starts(commands, calls)
    actions = [c.action for c in commands]
    result = score(
        SessionResult(
            robot=robot,
            draw=draw,
            actions=actions,
            right=actions == PAPER_ACTIONS,
            finished=ended.is_set(),
            origin=origin,
            events=events,
            latency={},
            spoken={},
            answered_by={},
            commands=commands,
            undelivered=[f"{a.key}: {a.reason}" for a in user_log if not a.delivered],
        )
    )
    if not result.right:
        result.log_tail = log.read_text(errors="replace")[-3000:]
    return result


# --- many sessions -----------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def service(logs: Path, config: Path | None = None) -> Iterator[str]:
    """The dialogue service on a free loopback port; yields its zenoh endpoint."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    args = [
        sys.executable,
        "-m",
        "pepper_pomdp",
        "--log-format",
        "console",
        "serve",
        "--listen",
        endpoint,
        "--no-multicast-scouting",
    ]
    if config is not None:
        args += ["--config", str(config)]
    with _process(args, logs / "service.log", "service ready", 180):
        yield endpoint


def run_sessions(
    plays: Sequence[tuple[str, Scenario, Draw | None]],
    endpoint: str,
    watch: Watch,
    logs: Path,
    concurrency: int,
    progress: bool = True,
) -> list[SessionResult]:
    """Every play, ``concurrency`` at a time, in the order given."""
    results: list[SessionResult | None] = [None] * len(plays)
    pending = list(enumerate(plays))
    lock = threading.Lock()
    errors: list[BaseException] = []

    def worker() -> None:
        while True:
            with lock:
                if not pending or errors:
                    return
                index, (robot, scenario, draw) = pending.pop(0)
            try:
                results[index] = play_session(robot, scenario, draw, endpoint, watch, logs)
            except BaseException as exc:  # reported once the others are done
                with lock:
                    errors.append(exc)
                return
            if progress:
                result = results[index]
                assert result is not None
                mark = "ok" if result.right else "WRONG: " + ", ".join(result.actions)
                sys.stderr.write(f"  {robot}: {mark}\n")

    threads = [threading.Thread(target=worker, name=f"session-{n}") for n in range(max(1, concurrency))]
    for n, thread in enumerate(threads):
        thread.start()
        if n + 1 < len(threads):
            time.sleep(1.3)  # spread the sessions' acts over time rather than all at once
    for thread in threads:
        thread.join()
    if errors:
        raise errors[0]
    return [r for r in results if r is not None]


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


def _print_summary(title: str, summary: dict[str, Any]) -> None:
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


def run_benchmark(args: argparse.Namespace) -> dict[str, Any]:
    """Both runs (human pace, then the shipped pace) against one service; the JSON record."""
    rng = np.random.default_rng(args.seed)
    draws = draw_sessions(
        rng,
        args.sessions,
        people=args.people,
        gap=tuple(args.gap),
        pat=tuple(args.pat),
        confidence=tuple(args.confidence),
    )
    tag = f"{args.seed % 10000:04d}"
    human = [(f"human-{tag}-{d.index:03d}", scenario_for(d, args.patience_timeout), d) for d in draws]
    paper = load_scenario("paper")
    shipped = [(f"paper-{tag}-{n:02d}", paper, None) for n in range(args.paper_sessions)]
    record: dict[str, Any] = {
        "seed": args.seed,
        "sessions": args.sessions,
        "paper_sessions": args.paper_sessions,
        "concurrency": args.concurrency,
        "people": args.people,
        "gap": list(args.gap),
        "pat": list(args.pat),
        "confidence": list(args.confidence),
        "cpus": os.cpu_count(),
        "load_before": list(os.getloadavg()),
    }
    with tempfile.TemporaryDirectory(prefix="pepper-human-pace-") as tmp:
        logs = Path(args.logs) if args.logs else Path(tmp)
        logs.mkdir(parents=True, exist_ok=True)
        started = time.monotonic()
        with service(logs, Path(args.service_config) if args.service_config else None) as endpoint:
            watch = Watch(endpoint)
            try:
                runs = {}
                if shipped:
                    sys.stderr.write(f"paper pace: {len(shipped)} sessions, {args.concurrency} at a time\n")
                    runs["paper_pace"] = run_sessions(shipped, endpoint, watch, logs, args.concurrency)
                if human:
                    sys.stderr.write(f"human pace: {len(human)} sessions, {args.concurrency} at a time\n")
                    runs["human_pace"] = run_sessions(human, endpoint, watch, logs, args.concurrency)
            finally:
                watch.close()
        record["seconds"] = time.monotonic() - started
    record["load_after"] = list(os.getloadavg())
    for name, results in runs.items():
        record[name] = {"summary": summarise(results), "sessions_detail": [r.as_dict() for r in results]}
    return record


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--sessions", type=int, default=40, help="sessions at human pace (default 40)")
    parser.add_argument(
        "--paper-sessions",
        type=int,
        default=4,
        help="sessions of the shipped scenario at its own pace, for comparison (default 4; 0: none)",
    )
    parser.add_argument("--seed", type=int, default=1, help="seed of the draw (default 1)")
    parser.add_argument(
        "--concurrency",
        type=int,
        default=4,
        help="sessions played at once, each its own robot id (default 4; 1: one after the other)",
    )
    parser.add_argument(
        "--people",
        choices=("mixed", "patient", "impatient"),
        default="mixed",
        help="who acts: patient people wait for Pepper's reply, impatient ones do not (default mixed: alternately)",
    )
    parser.add_argument(
        "--gap",
        type=float,
        nargs=2,
        default=[0.8, 3.0],
        metavar=("LOW", "HIGH"),
        help="seconds between acts, drawn uniformly (default 0.8 3.0)",
    )
    parser.add_argument(
        "--pat",
        type=float,
        nargs=2,
        default=[0.1, 1.0],
        metavar=("LOW", "HIGH"),
        help='seconds from "Thank you." to the pat, drawn uniformly (default 0.1 1.0)',
    )
    parser.add_argument(
        "--confidence",
        type=float,
        nargs=2,
        default=[0.45, 0.70],
        metavar=("LOW", "HIGH"),
        help="word-spotting confidences, drawn uniformly (default 0.45 0.70)",
    )
    parser.add_argument(
        "--patience-timeout",
        type=float,
        default=6.0,
        metavar="SECONDS",
        help="a patient person who gets no spoken reply acts anyway after this long (default 6)",
    )
    parser.add_argument(
        "--service-config", metavar="FILE", help="the service's configuration (default: none, its defaults)"
    )
    parser.add_argument("--logs", metavar="DIR", help="keep the service's and the bridges' logs in DIR")
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of the text")
    parser.add_argument("--save", metavar="FILE", help="also write the JSON document to FILE")
    parser.add_argument(
        "--from",
        dest="from_file",
        metavar="FILE",
        help="play nothing: print a saved JSON document (--save, --json), scored afresh",
    )
    return parser


def rescored(record: dict[str, Any]) -> dict[str, Any]:
    """A saved record's runs summarised afresh, by this version's scoring (``--from``)."""
    for name in ("paper_pace", "human_pace"):
        if name in record:
            results = [result_from_record(d) for d in record[name]["sessions_detail"]]
            record[name] = {"summary": summarise(results), "sessions_detail": [r.as_dict() for r in results]}
    return record


def _print_record(record: dict[str, Any]) -> None:
    print(
        f"human pace: the paper's scenario against the virtual Pepper, seed {record['seed']}, "
        f"{record['concurrency']} sessions at a time, {record['cpus']} CPUs, load average "
        f"{record['load_before'][0]:.2f} before, {record['load_after'][0]:.2f} after, "
        f"{record['seconds']:.0f} s in all"
    )
    if "paper_pace" in record:
        _print_summary("paper pace (paper.toml)", record["paper_pace"]["summary"])
    if "human_pace" in record:
        gap, pat = record["gap"], record["pat"]
        _print_summary(
            f"human pace ({record['people']} people, gaps {gap[0]:g}-{gap[1]:g} s, pat {pat[0]:g}-{pat[1]:g} s)",
            record["human_pace"]["summary"],
        )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.from_file:
        record = rescored(json.loads(Path(args.from_file).read_text(encoding="utf-8")))
    else:
        if args.sessions < 0 or args.paper_sessions < 0 or args.concurrency < 1:
            raise SystemExit("--sessions and --paper-sessions must be >= 0, --concurrency >= 1")
        for name in ("gap", "pat", "confidence"):
            low, high = getattr(args, name)
            if not 0 <= low <= high:
                raise SystemExit(f"--{name}: expected 0 <= LOW <= HIGH, got {low:g} {high:g}")
        record = run_benchmark(args)
    if args.save:
        Path(args.save).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(record, indent=1))
    else:
        _print_record(record)
    # libqi can abort at interpreter exit once goToPosture was served here (End's posture).
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
