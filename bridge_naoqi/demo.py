"""``pepper-pomdp demo``: the whole robot loop on one machine, the paper's scenario.

A virtual Pepper (a real qi session on loopback) plays the scripted user;
the bridge (``pepper-bridge``) and the dialogue service (``pepper-pomdp
serve``) run as their own processes over the embedded zenoh default (peer
mode on loopback). The terminal shows, turn by turn, what the user did, what
Pepper observed, the beliefs and what Pepper said and did. The exit status
is 0 when the robot did what the paper's Table 1 says (for the paper's
scenario), 1 otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import itertools
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import zenoh

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.zenoh_config import DEFAULT_ENDPOINT
from pepper_pomdp.schemas import (
    OBSERVATION_TYPES,
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    DistanceObservation,
    EmotionObservation,
    Observation,
    TouchObservation,
    decode_observation,
    decoder_for,
    keys,
)

__all__ = ["PAPER_ACTIONS", "add_arguments", "run"]

PAPER_ACTIONS = ["Call", "Speak to", "Greet", "Cheer", "Shy", "End"]
ROBOT = "pepper"
VIEW = "127.0.0.1:8470"
# The service's default turn timing (``pepper_pomdp.dialogue.settings.TurnSpec``; a test
# keeps the two alike), which is the user's timing: a user played faster gets it scaled alike.
TURN_RESPOND = {"default": 0.5}
TURN_JOIN = {"default": {"default": 0.5}, "speech": {"touch": 1.5}, "touch": {"speech": 1.0}}
TURN_BARGE_IN = {"speech": 1.0, "touch": 1.0}


def service_config(time_scale: float) -> str:
    """The service's configuration for a user played ``time_scale`` times slower (TOML)."""

    def table(row: dict[str, float]) -> str:
        return "{ " + ", ".join(f"{m} = {w * time_scale:g}" for m, w in row.items()) + " }"

    lines = ["[turns]", f"respond = {table(TURN_RESPOND)}", f"barge_in = {table(TURN_BARGE_IN)}", "[turns.join]"]
    lines += [f"{opener} = {table(row)}" for opener, row in TURN_JOIN.items()]
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario", default="paper", metavar="FILE|NAME", help="the scripted user (default: the paper's scenario)"
    )
    parser.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        metavar="X",
        help="multiply the scenario's times and the robot's durations (0.5: twice as fast)",
    )
    parser.add_argument(
        "--zenoh-port",
        type=int,
        default=int(DEFAULT_ENDPOINT.rsplit(":", 1)[1]),
        help="loopback port of the service's zenoh peer (default: the embedded default's)",
    )
    parser.add_argument("--timeout", type=float, default=90.0, metavar="SECONDS", help="give up after this long")
    parser.add_argument("--show-logs", action="store_true", help="print the service's and the bridge's logs at the end")
    parser.add_argument(
        "--view",
        default=VIEW,
        metavar="HOST:PORT|off",
        help=f"serve the live web view there while the scenario plays (default {VIEW}, or any free "
        "port if that one is taken; 'off': no view)",
    )
    parser.add_argument(
        "--keep-view", action="store_true", help="keep the view (and the service) up after the scenario, until Ctrl-C"
    )
    parser.add_argument(
        "--record",
        metavar="DIR",
        help="record the dialogue's bus traffic into MCAP files in DIR "
        "(the service's serve --record), e.g. for pepper-pomdp replay --check",
    )


class _Printer:
    """Lines from several threads, one at a time, in the order they happened.

    What happened reaches the demo by several paths (the user's notes and
    Pepper's calls in this process, observations from the bridge, decisions
    from the service), so a decision can arrive before the observation it
    was made on. Each line carries the time it happened (the message's own
    stamp, all clocks being this machine's) and is printed ``HOLD`` seconds
    later, in the order of those times.
    """

    HOLD = 0.2

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lines: list[tuple[float, int, str]] = []
        self._order = itertools.count()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="demo printer", daemon=True)
        self._thread.start()

    def __call__(self, who: str, text: str, stamp: float | None = None) -> None:
        with self._lock:
            heapq.heappush(
                self._lines, (time.time() if stamp is None else stamp, next(self._order), f"{who:<9} {text}")
            )

    def _flush(self, before: float) -> None:
        with self._lock:
            while self._lines and self._lines[0][0] <= before:
                sys.stdout.write(heapq.heappop(self._lines)[2] + "\n")
            sys.stdout.flush()

    def _run(self) -> None:
        while not self._done.wait(0.05):
            self._flush(time.time() - self.HOLD)

    def close(self) -> None:
        """Print what is left, and stop (again: nothing more)."""
        self._done.set()
        self._thread.join()
        self._flush(float("inf"))


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a port in TIME_WAIT is usable
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _observed(obs: Observation) -> str:
    if isinstance(obs, DistanceObservation):
        where = f"{obs.metres:.1f} m" if obs.metres is not None else f"band {obs.band}"
        return f"distance {where} ({obs.sensor if obs.sensor is not None else '?'})"
    if isinstance(obs, EmotionObservation):
        if obs.scores is not None:
            scores = obs.scores.as_dict()
            top = max(scores, key=lambda name: scores[name])
            return (
                f"face: {top} {scores[top]:.2f} ("
                + ", ".join(f"{k} {v:.2f}" for k, v in scores.items() if k != top)
                + ")"
            )
        return f"face: {obs.label}"
    if isinstance(obs, TouchObservation):
        return f"touch: {obs.part} ({obs.sensor if obs.sensor is not None else '?'})"
    return f"speech: {obs.text!r} (confidence {obs.confidence:.2f})"


def _belief_line(snapshot: BeliefSnapshot) -> str:
    parts = []
    for stratum in snapshot.strata:
        if stratum.updated:
            belief = "  ".join(f"{s} {p:.2f}" for s, p in stratum.belief.items())
            parts.append(f"{stratum.name}: {belief}")
    action, value = snapshot.action, snapshot.value
    if action is None:
        decision = "-> (no action)"
    else:
        decision = f"-> {action} ({value:.2f})" if value is not None else f"-> {action}"
    return f"{' | '.join(parts)}   {decision}"


def _pepper_line(call: Any) -> str | None:
    args = call.args
    if call.method == "say" and call.service in ("ALTextToSpeech", "ALAnimatedSpeech"):
        return f"says {args[0]!r}"
    if call.name == "ALAnimationPlayer.run":
        return f"plays {args[0]}"
    if call.name == "ALRobotPosture.goToPosture":
        return f"goes to posture {args[0]}"
    if call.service == "ALMotion" and call.method in ("wakeUp", "rest"):
        return f"motion: {call.method}"
    return None


@contextlib.contextmanager
def _process(args: list[str], log: Path, ready: str, timeout: float) -> Iterator[subprocess.Popen[bytes]]:
    """A child process whose stderr goes to ``log``; waits until ``ready`` appears in it."""
    with log.open("wb") as sink:
        proc = subprocess.Popen(
            args,
            stdout=subprocess.DEVNULL,
            stderr=sink,
            env={**os.environ, "QI_LOG_LEVEL": "error", "PYTHONUNBUFFERED": "1"},
        )
    try:
        deadline = time.monotonic() + timeout
        while ready not in log.read_text(errors="replace"):
            if proc.poll() is not None:
                raise ConfigError(
                    f"{Path(args[2]).name if len(args) > 2 else args[0]} exited early:\n{log.read_text()[-2000:]}"
                )
            if time.monotonic() > deadline:
                raise ConfigError(f"{' '.join(args[:4])}: not ready after {timeout:g} s:\n{log.read_text()[-2000:]}")
            time.sleep(0.05)
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("QI_LOG_LEVEL", "error")  # before libqi loads
    port = args.zenoh_port
    if not _port_free(port):
        raise ConfigError(
            f"127.0.0.1:{port} is in use (a service or zenoh router already running?); "
            "stop it or pick another port with --zenoh-port"
        )
    say = _Printer()
    try:
        return _play(args, say, port)
    finally:
        say.close()  # whatever happened, every line is out


def _play(args: argparse.Namespace, say: _Printer, port: int) -> int:
    from .virtual.pepper import VirtualPepper

    endpoint = f"tcp/127.0.0.1:{port}"
    zenoh_flags = [] if endpoint == DEFAULT_ENDPOINT else ["--listen", endpoint]
    if args.record:
        zenoh_flags += ["--record", str(Path(args.record).resolve())]
    bridge_flags = [] if endpoint == DEFAULT_ENDPOINT else ["--connect", endpoint]
    commands: list[str] = []
    finished = threading.Event()
    end_seen = threading.Event()
    view_flags = _view_flags(args.view)

    with tempfile.TemporaryDirectory(prefix="pepper-demo-") as tmp:
        logs = Path(tmp)
        config = logs / "service.toml"
        config.write_text(service_config(args.time_scale), encoding="utf-8")
        print("pepper-pomdp demo: the dialogue service, the bridge and a virtual Pepper on this machine")
        with VirtualPepper(
            "tcp://127.0.0.1:0", scenario=args.scenario, autoplay="subscribe", time_scale=args.time_scale
        ) as pepper:
            print(f"  virtual Pepper: {pepper.url}   zenoh: {endpoint} (peer, loopback only)\n")

            def on_user(note: str) -> None:
                say("user", note)

            def on_call(call: Any) -> None:
                line = _pepper_line(call)
                if line:
                    say("pepper", line)

            pepper.on_user_note(on_user)  # as the user acts: before Pepper observes it
            pepper.on_call(on_call)
            with _process(
                [
                    sys.executable,
                    "-m",
                    "pepper_pomdp",
                    "--log-format",
                    "console",
                    "serve",
                    "--config",
                    str(config),
                    *zenoh_flags,
                    *view_flags,
                ],
                logs / "service.log",
                "view ready" if view_flags else "service ready",
                60,
            ):
                view_url = _view_url(logs / "service.log") if view_flags else None
                if view_url:
                    print(f"  live view: {view_url}  (open it in a browser)\n", flush=True)
                with zenoh.open(_watch_config(endpoint)) as session:
                    subs = _watch(session, say, commands, end_seen)
                    bridge_cmd = [
                        sys.executable,
                        "-m",
                        "pepper_pomdp.bridge_naoqi",
                        "--log-format",
                        "console",
                        "--robot",
                        ROBOT,
                        "--robot-url",
                        pepper.url,
                        *bridge_flags,
                    ]
                    with _process(bridge_cmd, logs / "bridge.log", "bridge ready", 30):
                        deadline = time.monotonic() + args.timeout
                        played: float | None = None
                        while time.monotonic() < deadline:
                            if played is None and pepper.wait_scenario(0):
                                played = time.monotonic()
                            # After the last step, what the robot perceives goes on: a user who
                            # walked away is forgotten (JustLeft) 2 s later. Wait for End, or
                            # for a scenario of one's own, that long and a little more.
                            settled = played is not None and time.monotonic() - played >= 3.0 * args.time_scale
                            if played is not None and (end_seen.is_set() or (args.scenario != "paper" and settled)):
                                finished.set()
                                break
                            time.sleep(0.1)
                        time.sleep(1.0 * args.time_scale)  # let the last action finish on screen
                    for s in subs:
                        s.undeclare()
                    say.close()
                if view_url and args.keep_view:
                    print(f"\nthe scenario is over; the live view stays at {view_url} (Ctrl-C to stop)", flush=True)
                    _until_signalled()
            if args.show_logs:
                for name in ("service.log", "bridge.log"):
                    print(f"\n--- {name}\n{(logs / name).read_text(errors='replace')}")
    print()
    if not finished.is_set():
        print(f"the scenario did not finish within {args.timeout:g} s; Pepper did: {', '.join(commands) or 'nothing'}")
        return 1
    if args.scenario == "paper":
        verdict = "as in the paper's Table 1" if commands == PAPER_ACTIONS else f"expected {', '.join(PAPER_ACTIONS)}"
        print(f"Pepper did: {', '.join(commands)} ({verdict})")
        return 0 if commands == PAPER_ACTIONS else 1
    print(f"Pepper did: {', '.join(commands) or 'nothing'}")
    return 0


def _until_signalled() -> None:
    """Until SIGINT or SIGTERM (libqi keeps Ctrl-C from becoming a KeyboardInterrupt here)."""
    stop = threading.Event()
    previous = {n: signal.signal(n, lambda _n, _f: stop.set()) for n in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop.wait(0.2):
            pass
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def _view_flags(where: str) -> list[str]:
    """The service's flags for the live view: none when it is off or aiohttp is missing."""
    if where == "off":
        return []
    import importlib.util

    if importlib.util.find_spec("aiohttp") is None:
        print("  (no live view: it needs pip install 'pepper-pomdp[view]')")
        return []
    host, _, port = where.rpartition(":")
    if where == VIEW and not _port_free(int(port)):
        where = f"{host}:0"  # another demo or view has it: any free port
    return ["--view-listen", where]


def _view_url(log: Path) -> str | None:
    match = re.search(r"view ready.*?url=(\S+)", log.read_text(errors="replace"))
    return match[1] if match else None


def _watch_config(endpoint: str) -> zenoh.Config:
    config = zenoh.Config()
    for key, value in {
        "mode": '"peer"',
        "scouting/multicast/enabled": "false",
        "listen/endpoints": "[]",
        "connect/endpoints": json.dumps([endpoint]),
    }.items():
        config.insert_json5(key, value)
    return config


def observation_line(key: str, payload: bytes) -> tuple[str, float | None]:
    """What the demo shows of an observation put on ``key``, and when it happened.

    ValueError (``msgspec.DecodeError`` is one) for a key that is not an
    observation's or a payload that does not fit its modality's schema.
    """
    parsed = keys.parse(key)
    if parsed.channel != "obs" or parsed.name not in OBSERVATION_TYPES:
        raise ValueError(f"{key!r} is not an observation's key")
    obs = decode_observation(parsed.name, payload)
    return _observed(obs), obs.stamp


def _watch(
    session: zenoh.Session, say: _Printer, commands: list[str], end_seen: threading.Event
) -> list[zenoh.Subscriber]:
    def guarded(handle: Callable[[str, bytes], None]) -> Callable[[zenoh.Sample], None]:
        """``handle(key, payload)`` for each sample; a payload that fits no schema is said, not fatal."""

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                handle(key, sample.payload.to_bytes())
            except ValueError as exc:  # msgspec.DecodeError included
                say("bus", f"ignored on {key}: {_short(str(exc))}")

        return on_sample

    def on_obs(key: str, payload: bytes) -> None:
        line, stamp = observation_line(key, payload)
        say("observed", line, stamp)

    def on_belief(_key: str, payload: bytes) -> None:
        snapshot = decoder_for(BeliefSnapshot).decode(payload)
        say(f"turn {snapshot.turn}", _belief_line(snapshot), snapshot.stamp)

    pending: dict[str, str] = {}
    # A result and its command come on different keys, in either order: a result whose command
    # has not come yet waits for it (a few at most).
    early: dict[str, ActionResult] = {}
    matching = threading.Lock()  # the two subscriptions are called back on zenoh's threads

    def on_command(_key: str, payload: bytes) -> None:
        command = decoder_for(ActionCommand).decode(payload)
        with matching:
            commands.append(command.action)
            pending[command.id] = command.action
            result = early.pop(command.id, None)
        if result is not None:
            report(result, command.action)

    def on_result(_key: str, payload: bytes) -> None:
        result = decoder_for(ActionResult).decode(payload)
        with matching:
            action = pending.get(result.id) or result.action
            if action is None:
                early[result.id] = result
                if len(early) > 64:
                    del early[next(iter(early))]
                return
        report(result, action)

    def report(result: ActionResult, action: str) -> None:
        if result.status in ("failed", "rejected"):
            say("pepper", f"{action}: {result.status} ({result.reason})")
        if action == "End" and result.status in ("done", "failed", "rejected"):
            end_seen.set()

    return [
        session.declare_subscriber(keys.observation(ROBOT, "*"), guarded(on_obs)),
        session.declare_subscriber(keys.belief(ROBOT), guarded(on_belief)),
        session.declare_subscriber(keys.command(ROBOT), guarded(on_command)),
        session.declare_subscriber(keys.result(ROBOT), guarded(on_result)),
    ]


def _short(text: str, limit: int = 200) -> str:
    """``text`` cut for one line on the terminal: a peer decides how long a decoding error is."""
    return text if len(text) <= limit else text[: limit - 3] + "..."
