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

Beside this script: ``human_pace_people.py`` (the draw, the scenarios, what
the robot perceived) and ``human_pace_scoring.py`` (the answers, latencies and
summaries).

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
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("QI_LOG_LEVEL", "error")  # before libqi loads: it is chatty

import zenoh  # noqa: E402
from human_pace_people import Draw, MemoryTap, act_events, draw_sessions, scenario_for  # noqa: E402
from human_pace_scoring import (  # noqa: E402
    Command,
    SessionResult,
    match_starts,
    print_record,
    rescored,
    score,
    summarise,
)

from pepper_pomdp.bridge_naoqi.demo import PAPER_ACTIONS  # noqa: E402
from pepper_pomdp.bridge_naoqi.virtual.scenario import Scenario, load_scenario  # noqa: E402
from pepper_pomdp.schemas import keys  # noqa: E402

__all__ = ["main", "run_benchmark"]


# --- one session -------------------------------------------------------------------------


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
    match_starts(commands, calls)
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
        print_record(record)
    # libqi can abort at interpreter exit once goToPosture was served here (End's posture).
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
