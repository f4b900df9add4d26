"""``python -m pepper_pomdp.bridge_naoqi.virtual`` (or ``pepper-pomdp virtual-pepper``): run a virtual Pepper.

Prints ``ready <url>`` on stdout (flushed) once clients can connect, then
one line per thing the robot is asked to do and per thing the scripted
user does, until SIGINT/SIGTERM (or, with ``--exit-after-scenario``, until
the scenario has played and ``--grace`` seconds more). Exit status: 0
after a normal stop, 1 when it cannot listen, 2 for bad arguments or an
invalid scenario.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any, TextIO

__all__ = ["add_arguments", "build_parser", "main", "run"]

READY_PREFIX = "ready "
QUIET_METHODS = ("ping", "version", "robotIsWakeUp")


DESCRIPTION = "A virtual Pepper (NAOqi 2.5 services on a real qi session) with a scripted user."


def build_parser(prog: str = "python -m pepper_pomdp.bridge_naoqi.virtual") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=DESCRIPTION)
    add_arguments(parser)
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options, for a parser of one's own (e.g. a ``virtual-pepper`` subcommand); then ``run(args)``."""
    parser.add_argument(
        "--listen",
        default="tcp://127.0.0.1:9559",
        metavar="URL",
        help="where to listen (default %(default)s; port 0 picks a free port)",
    )
    parser.add_argument(
        "--scenario", metavar="FILE|NAME", help="the scripted user: a TOML file or a built-in name ('paper')"
    )
    parser.add_argument(
        "--start",
        choices=("subscribe", "now"),
        default="subscribe",
        help="start the scenario at the first ALMemory subscription (default) or now",
    )
    parser.add_argument(
        "--from",
        dest="start_from",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="skip the scenario steps before this scenario time (the scene they set, "
        "who is there and their face, is set at once)",
    )
    parser.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        metavar="X",
        help="multiply every duration and scenario time (0.1: ten times faster)",
    )
    parser.add_argument(
        "--speech-rate",
        type=float,
        default=0.06,
        metavar="S",
        help="seconds per spoken character at time scale 1 (default %(default)s)",
    )
    parser.add_argument(
        "--exit-after-scenario", action="store_true", help="exit once the scenario has played (plus --grace)"
    )
    parser.add_argument(
        "--grace",
        type=float,
        default=2.0,
        metavar="SECONDS",
        help="with --exit-after-scenario: keep running this long after the last step",
    )
    parser.add_argument(
        "--strict-sensors",
        action="store_true",
        help="drop the user's events while the extractor producing them has no subscriber",
    )
    parser.add_argument(
        "--subscriber-fails",
        action="store_true",
        help="ALMemory.subscriber() raises 'Invalid signature', as qi 3 clients report "
        "against NAOqi 2.5 robots (clients must poll)",
    )
    parser.add_argument(
        "--autonomous-dialog",
        action="store_true",
        help="Autonomous Life's dialogue runs, as on a Pepper as it comes: ALDialog holds "
        "ALSpeechRecognition until ALAutonomousLife.setState('disabled')",
    )
    parser.add_argument(
        "--asr-fault",
        choices=("grammar", "subscribe"),
        help="ALSpeechRecognition fault: a grammar left behind (setVocabulary fails until "
        "unsubscribe/removeAllContext), or subscribe refused",
    )
    parser.add_argument(
        "--lenient-asr", action="store_true", help="let setVocabulary succeed while the ASR runs (a robot refuses)"
    )
    parser.add_argument("--verbose", action="store_true", help="also print getters, ping and version")
    parser.add_argument("--quiet", action="store_true", help="print only the ready and stopped lines")
    parser.add_argument("--check", action="store_true", help="only validate --scenario and print its steps")
    parser.add_argument("--list-scenarios", action="store_true", help="print the built-in scenarios")


class Printer:
    """One readable line per event, written by its own thread.

    The services call ``line()`` from libqi's threads; a parent process
    that reads the ready line and then stops reading stdout would
    otherwise block them once the pipe is full. Past ``maxlines`` waiting
    lines, lines are dropped (and counted); a closed stdout silences it.
    """

    def __init__(
        self, stream: TextIO, origin: float, verbose: bool = False, quiet: bool = False, maxlines: int = 10000
    ) -> None:
        self.stream = stream
        self.origin = origin
        self.verbose = verbose
        self.quiet = quiet
        self.dropped = 0
        self._queue: queue.Queue[str | None] = queue.Queue(maxsize=maxlines)
        self._broken = False
        self._lock = threading.Lock()
        self._held: list[str] | None = []
        self._thread = threading.Thread(target=self._write, name="virtual-pepper-printer", daemon=True)
        self._thread.start()

    def line(self, text: str, force: bool = False) -> None:
        if (self.quiet and not force) or self._broken:
            return
        with self._lock:
            if self._held is not None:  # before the ready line
                if len(self._held) < self._queue.maxsize:
                    self._held.append(text)
                return
        try:
            self._queue.put_nowait(text)
        except queue.Full:
            self.dropped += 1

    def release(self, first: str) -> None:
        """Write ``first`` (the ready line), then the lines that came before it, then the rest."""
        with self._lock:
            held, self._held = self._held or [], None
            for text in [first, *held]:
                try:
                    self._queue.put_nowait(text)
                except queue.Full:
                    self.dropped += 1

    def close(self, timeout: float = 1.0) -> bool:
        """Write what is queued; False when stdout did not take it within ``timeout``."""
        try:
            self._queue.put(None, timeout=timeout)
        except queue.Full:
            return False
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _write(self) -> None:
        while True:
            text = self._queue.get()
            if text is None:
                return
            if self.dropped:
                text = f"({self.dropped} lines dropped: stdout was not read)\n{text}"
                self.dropped = 0
            try:
                self.stream.write(text + "\n")
                self.stream.flush()
            except (OSError, ValueError):
                self._broken = True
                return

    def stamp(self, t: float | None = None) -> str:
        return f"[{(time.monotonic() if t is None else t) - self.origin:8.3f}]"

    def call(self, call: Any) -> None:
        if not self.verbose and (call.method in QUIET_METHODS or call.method.startswith(("get", "is"))):
            return
        self.line(f"{self.stamp(call.t)} robot  {call.name}({_args(call.args)})")

    def done(self, call: Any) -> None:
        if call.error is not None:
            first = " ".join(part.strip() for part in call.error.splitlines()[1:]) or call.error
            self.line(f"{self.stamp(call.end)} robot  {call.name} failed: {first}")

    def user(self, action: Any) -> None:
        verb = {"event": "raiseEvent ", "data": "insertData ", "user": ""}.get(action.kind, "")
        what = f"{verb}{action.key} = {_json(action.value)}"
        head = f"step {action.step}" if action.step else "control"
        note = f"{action.note}  | " if action.note else ""
        lost = "" if action.delivered else f"  (NOT DELIVERED: {action.reason})"
        self.line(f"{self.stamp(action.t)} user   {head}: {note}{what}{lost}")


def _json(value: Any) -> str:
    try:
        return json.dumps(value, ensure_ascii=False)
    except (TypeError, ValueError):
        return repr(value)


def _args(args: Sequence[Any]) -> str:
    return ", ".join(_json(a) for a in args)


def _is_loopback(url: str) -> bool:
    rest = url.split("://", 1)[-1]
    host = rest.rsplit(":", 1)[0] if rest.count(":") >= 1 else rest
    return host in ("127.0.0.1", "localhost", "::1", "[::1]")


def main(argv: Sequence[str] | None = None, prog: str = "python -m pepper_pomdp.bridge_naoqi.virtual") -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the virtual Pepper; returns the exit status."""
    return run(build_parser(prog).parse_args(argv))


def run(args: argparse.Namespace, stdout: TextIO | None = None) -> int:
    """Run the virtual Pepper with parsed options (see ``add_arguments``); returns the exit status."""
    out = stdout if stdout is not None else sys.stdout
    err = sys.stderr
    os.environ.setdefault("QI_LOG_LEVEL", "error")  # before qi is imported: libqi is chatty

    from .scenario import ScenarioError, builtin_scenarios, load_scenario

    if args.list_scenarios:
        for name in builtin_scenarios():
            out.write(name + "\n")
        return 0
    try:
        scenario = load_scenario(args.scenario) if args.scenario else None
    except ScenarioError as exc:
        err.write(f"error: {exc}\n")
        return 2
    if args.check:
        if scenario is None:
            err.write("error: --check needs --scenario\n")
            return 2
        out.write(f"{scenario.name}: {len(scenario.steps)} steps, {scenario.duration:g} s\n")
        for number, step in enumerate(scenario.steps, 1):
            when = f"at {step.at:g} s" if step.after == "start" else f"{step.at:g} s after {step.after}"
            note = f"  # {step.note}" if step.note else ""
            out.write(f"  {number:3d} {when}: {step.describe()}{note}\n")
        return 0
    if args.time_scale <= 0 or args.speech_rate < 0 or args.grace < 0:
        err.write("error: --time-scale must be > 0, --speech-rate and --grace >= 0\n")
        return 2
    if not args.listen.startswith("tcp://"):
        err.write(f"error: --listen {args.listen}: expected tcp://HOST:PORT\n")
        return 2
    if not _is_loopback(args.listen):
        err.write(f"warning: listening on {args.listen}, not only on loopback\n")

    from .pepper import VirtualPepper, VirtualPepperError

    pepper = VirtualPepper(
        args.listen,
        time_scale=args.time_scale,
        speech_rate=args.speech_rate,
        scenario=scenario,
        autoplay=args.start,
        start_from=args.start_from,
        strict_asr=not args.lenient_asr,
        strict_sensors=args.strict_sensors,
        subscriber_fails=args.subscriber_fails,
        autonomous_dialog=args.autonomous_dialog,
        asr_fault=args.asr_fault,
    )
    printer = Printer(out, time.monotonic(), verbose=args.verbose, quiet=args.quiet)
    pepper.on_call(printer.call)
    pepper.on_done(printer.done)
    pepper.on_user(printer.user)

    stop = threading.Event()
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            previous[signum] = signal.signal(signum, lambda _n, _f: stop.set())
    try:
        pepper.start()
    except VirtualPepperError as exc:
        printer.close()
        for number, handler in previous.items():
            signal.signal(number, handler)
        err.write(f"error: {exc}\n")
        return 1
    try:
        printer.release(READY_PREFIX + pepper.url)  # first, whatever clients did meanwhile
        if scenario is not None:
            when = "now" if args.start == "now" else "at the first ALMemory subscription"
            printer.line(
                f"{printer.stamp()} scenario {scenario.name!r}: {len(scenario.steps)} steps over "
                f"{scenario.duration * args.time_scale:g} s, starting {when}"
            )
        _serve(pepper, printer, stop, args.exit_after_scenario, args.grace)
    finally:
        pepper.stop()
        printer.line("stopped", force=True)
        drained = printer.close()
        for number, handler in previous.items():
            signal.signal(number, handler)
    if not drained and stdout is None:
        # Nobody reads our stdout and its pipe is full: the interpreter's last
        # flush would block the exit forever.
        os._exit(0)
    return 0


def _serve(pepper: Any, printer: Printer, stop: threading.Event, exit_after: bool, grace: float) -> None:
    """Until a signal sets ``stop`` (or the scenario is over, with ``exit_after``)."""
    finished_at: float | None = None
    while not stop.wait(0.05):
        if not exit_after:
            continue
        run = pepper.run
        if run is None or not run.wait(0):
            continue
        if finished_at is None:
            finished_at = time.monotonic()
            printer.line(f"{printer.stamp()} scenario over; exiting in {grace:g} s")
        if time.monotonic() - finished_at >= grace:
            return
