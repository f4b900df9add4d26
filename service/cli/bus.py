"""The bus subcommands: ``serve``, ``inject`` and ``watch``."""

from __future__ import annotations

import argparse
import sys
import threading
import time

import msgspec
import zenoh

from pepper_pomdp.cli.view import add_view_arguments, view_settings
from pepper_pomdp.errors import ConfigError, EvidenceError
from pepper_pomdp.runtime.zenoh_config import ZenohFlags, add_zenoh_arguments, open_session, zenoh_config
from pepper_pomdp.schemas import (
    MODALITIES,
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    decode_observation,
    decoder_for,
    encode,
    keys,
)
from pepper_pomdp.serving import RunningService, ServeSettings

__all__ = ["add_commands"]


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "serve",
        help="run the dialogue service on the zenoh bus",
        description="Subscribe to pepper/{robot}/obs/*, align observations into turns, update the "
        "beliefs and publish pepper/{robot}/cmd/action and pepper/{robot}/state/belief; answer "
        "pepper/{robot}/cfg/catalogue with the vocabulary and actions the bridges use. "
        "With no configuration: the paper's model, any robot id, zenoh peer mode listening on "
        "tcp/127.0.0.1:7447 only. Stops cleanly on SIGINT/SIGTERM.",
    )
    p.add_argument("--config", metavar="FILE", help="the service configuration (TOML); every setting has a default")
    p.add_argument(
        "--record",
        metavar="DIR",
        help="also record every robot's bus traffic into MCAP files in DIR "
        "(as `pepper-pomdp record` does, a zenoh client of the service in this process)",
    )
    p.add_argument(
        "--metrics-listen",
        metavar="HOST:PORT",
        help="serve Prometheus metrics (per-robot drop counters and more) on http://HOST:PORT/metrics",
    )
    p.add_argument(
        "--metrics-credentials",
        metavar="FILE",
        help="user:password lines the metrics ask for (HTTP basic authentication, as a Prometheus "
        "basic_auth scrape sends them); needed beyond loopback, unless --allow-open",
    )
    add_zenoh_arguments(p)
    add_view_arguments(p, default=None)
    p.set_defaults(handler=serve_command)

    p = sub.add_parser(
        "inject",
        help="publish one observation, as a bridge would",
        description="Validate JSON as an observation of MODALITY and publish it on "
        "pepper/ROBOT/obs/MODALITY. By default connects to the service on tcp/127.0.0.1:7447 and "
        "waits for it to be subscribed.",
    )
    p.add_argument("robot")
    p.add_argument("modality", choices=MODALITIES)
    p.add_argument("json", help='the observation, e.g. \'{"band": "far"}\'')
    p.add_argument(
        "--wait",
        type=float,
        default=3.0,
        metavar="SECONDS",
        help="how long to wait for a subscriber before giving up (default 3)",
    )
    add_zenoh_arguments(p)
    p.set_defaults(handler=inject_command)

    p = sub.add_parser(
        "watch",
        help="print belief snapshots, commands and results as they happen",
        description="Subscribe to one robot's (or every robot's) beliefs, commands and results and "
        "print them, one line each, until Ctrl-C.",
    )
    p.add_argument("robot", nargs="?", default="*", help="robot id (default: every robot)")
    p.add_argument("--json", action="store_true", help="print the raw JSON payloads, with their key")
    p.add_argument("--count", type=int, default=0, help="exit after this many messages (default: run until Ctrl-C)")
    add_zenoh_arguments(p)
    p.set_defaults(handler=watch_command)


# --- serve ------------------------------------------------------------------


def serve_command(args: argparse.Namespace) -> int:
    RunningService.prepare(serve_settings(args)).run()
    return 0


def serve_settings(args: argparse.Namespace) -> ServeSettings:
    """``serve``'s command line as the settings the running service is made from."""
    return ServeSettings(
        config=args.config,
        log_format=args.log_format,
        log_level=args.log_level if args.log_level_given else None,
        zenoh=ZenohFlags.from_arguments(args),
        record=args.record,
        metrics_listen=args.metrics_listen,
        metrics_credentials=args.metrics_credentials,
        allow_open=args.allow_open,
        view=view_settings(args) if args.view_listen else None,
    )


# --- inject -----------------------------------------------------------------


def _open(args: argparse.Namespace) -> zenoh.Session:
    return open_session(zenoh_config("connect", None, ZenohFlags.from_arguments(args)))


def _matching(status: object) -> bool:
    """Whether a zenoh MatchingStatus says a subscriber matches (the object itself is always truthy)."""
    return bool(getattr(status, "matching", False))


def _robot_argument(text: str, *, any_allowed: bool = False) -> str:
    """The ROBOT argument, checked before it becomes part of a key expression."""
    if any_allowed and text == "*":
        return text
    try:
        return keys.check_robot_id(text)
    except ValueError as exc:
        hint = ' (or "*" for every robot)' if any_allowed else ""
        raise ConfigError(f"ROBOT argument: {exc}{hint}") from None


def inject_command(args: argparse.Namespace) -> int:
    _robot_argument(args.robot)
    try:
        observation = decode_observation(args.modality, args.json)
    except msgspec.DecodeError as exc:
        raise EvidenceError(f"not a valid {args.modality} observation: {exc}") from None
    key = keys.observation(args.robot, args.modality)
    with _open(args) as session:
        publisher = session.declare_publisher(
            key,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        matched = threading.Event()

        def on_matching(status: object) -> None:
            if _matching(status):
                matched.set()

        listener = publisher.declare_matching_listener(on_matching)
        if _matching(publisher.matching_status):
            matched.set()
        if not matched.wait(args.wait):
            listener.undeclare()
            publisher.undeclare()
            raise ConfigError(
                f"nobody subscribes to {key} after {args.wait:g} s: is the service running, and reachable "
                "with these zenoh settings?"
            )
        publisher.put(encode(observation), timestamp=session.new_timestamp())
        time.sleep(0.1)  # put() returning is not delivery; give the sample time to leave
        listener.undeclare()
        publisher.undeclare()
    print(f"published on {key}: {encode(observation).decode()}")
    return 0


# --- watch ------------------------------------------------------------------


def _format(key: str, payload: bytes) -> str:
    parsed = keys.parse(key)
    robot, what = parsed.robot, (parsed.channel, parsed.name)
    if what == ("state", "belief"):
        snap = decoder_for(BeliefSnapshot).decode(payload)
        strata = "; ".join(
            f"{s.name}: " + " ".join(f"{state} {p:.2f}" for state, p in s.belief.items()) for s in snap.strata
        )
        evidence = " ".join(
            f"{m}={v if isinstance(v, str) else max(v, key=v.__getitem__)}" for m, v in snap.evidence.items()
        )
        action = (
            f"-> {snap.action} ({snap.value:.3f})"
            if snap.action is not None and snap.value is not None
            else "-> (no action)"
        )
        return f"[{robot}] turn {snap.turn}  {evidence:<32} {strata}  {action}"
    if what == ("cmd", "action"):
        cmd = decoder_for(ActionCommand).decode(payload)
        extra = f" + {cmd.animation}" if cmd.animation else ""
        return f"[{robot}] command {cmd.id[:8]} {cmd.action}: say {cmd.say!r}{extra}"
    result = decoder_for(ActionResult).decode(payload)
    reason = f" ({result.reason})" if result.reason else ""
    return f"[{robot}] result  {result.id[:8]} {result.status}{reason}"


def watch_command(args: argparse.Namespace) -> int:
    _robot_argument(args.robot, any_allowed=True)
    lines: list[str] = []
    cond = threading.Condition()

    def on_sample(sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if args.json:
            line = f"{key} {payload.decode('utf-8', 'replace')}"
        else:
            try:
                line = _format(key, payload)
            except (msgspec.DecodeError, ValueError) as exc:
                line = f"{key}: undecodable payload ({exc})"
        with cond:
            lines.append(line)
            cond.notify()

    seen = 0
    with _open(args) as session:
        subscribers = [
            session.declare_subscriber(key, on_sample)
            for key in (keys.belief(args.robot), keys.command(args.robot), keys.result(args.robot))
        ]
        print(
            f"watching {keys.PREFIX}/{args.robot}/{{state/belief,cmd/action,evt/action}} (Ctrl-C to stop)",
            file=sys.stderr,
        )
        try:
            while not args.count or seen < args.count:
                with cond:
                    cond.wait_for(lambda: bool(lines), timeout=0.5)
                    batch, lines[:] = lines[:], []
                for line in batch:
                    if args.count and seen >= args.count:
                        break
                    print(line, flush=True)
                    seen += 1
        except KeyboardInterrupt:
            pass
        finally:
            for s in subscribers:
                s.undeclare()
    return 0
