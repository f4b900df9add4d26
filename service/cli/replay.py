"""The ``replay`` subcommand: a recording played into a running service or onto the bus, or checked afresh.

``--check`` needs no bus: a fresh dialogue on a simulated clock gets what the
recorded service got, and every turn decided otherwise is printed, so that a
recorded dialogue is a regression test. ``--plot`` draws the recorded beliefs.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

import msgspec
import zenoh

from pepper_pomdp.cli.options import positive_float
from pepper_pomdp.cli.recording_arguments import (
    add_reading_arguments,
    quiet_turns,
    read_all,
    reading_limits,
    robot_argument,
)
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.recording import SERVICE_METADATA, Entry, Recording, RecordingError
from pepper_pomdp.runtime.zenoh_config import ZenohFlags, add_zenoh_arguments, open_session, zenoh_config
from pepper_pomdp.schemas import keys

if TYPE_CHECKING:
    from pepper_pomdp.config import ServiceConfig

__all__ = ["add_replay_command", "recorded_settings"]


def add_replay_command(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "replay",
        help="play a recording into a running service, onto the bus, or check it against a fresh service",
        description="By default, publish the recording's observations, with its bridge's liveliness and "
        "results (for the service's own commands), into a running service at the recorded pace (--speed N: N times faster; --fast: each as soon as the service has answered "
        "the ones before). --to-bus publishes every recorded message as it was, for other consumers. "
        "--check needs no bus: a fresh dialogue on a simulated clock gets what the recorded service "
        "got, and every turn whose decision differs from the recorded one is printed (exit status 1 "
        "if any), so a recorded dialogue is a regression test.",
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="MCAP files, or directories of them")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--check", action="store_true", help="compare with a fresh in-process service instead of publishing"
    )
    p.add_argument(
        "--plot",
        metavar="FILE.png|FILE.svg",
        help="also draw each robot's recorded beliefs per stratum with the actions taken (one file per "
        "robot when there are several: FILE-ROBOT.svg; needs matplotlib: the plot extra)",
    )
    mode.add_argument("--to-bus", action="store_true", help="publish every recorded message, not only observations")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument(
        "--speed", type=positive_float, default=1.0, metavar="N", help="N times the recorded pace (default 1)"
    )
    pace.add_argument("--fast", action="store_true", help="as fast as the service answers (into a service only)")
    p.add_argument("--robot", type=robot_argument, help="publish under this robot id instead of the recorded one")
    p.add_argument(
        "--config",
        metavar="FILE",
        help="--check: the service configuration (default: the one recorded with it by serve --record, else the defaults)",
    )
    p.add_argument("--model", metavar="FILE", help="--check: the model (default: the configuration's)")
    p.add_argument("--policy", metavar="FILE", help="--check: the policy (default: the configuration's)")
    add_reading_arguments(p)
    add_zenoh_arguments(p)
    p.set_defaults(handler=replay_command)


def replay_command(args: argparse.Namespace) -> int:
    recordings = read_all(
        args.files, reading_limits(args), notes=False
    )  # said with the outcome: a replay of nothing fails
    entries = [e for r in recordings for e in r.entries]
    if args.plot:
        _plot_recorded_beliefs(entries, args.plot)
    if args.check:
        return _check(args, recordings, recorded_settings(recordings))
    if args.fast and args.to_bus:
        raise ConfigError("--fast paces observations by the service's answers; with --to-bus use --speed")
    if not entries or (not args.to_bus and not any("/obs/" in e.key for e in entries)):
        what = "no message" if not entries else "no observation"
        cut = "".join(f"; {r.path}: {r.problem}" for r in recordings if r.problem)
        raise RecordingError(f"nothing to replay: {_files(recordings)} held {what}{cut}")
    for r in recordings:
        if r.problem:
            print(f"note: {r.path}: {r.problem} ({len(r.entries)} messages)", file=sys.stderr)
    if args.robot:
        recorded = sorted({keys.robot_of(e.key) for e in entries if "/obs/" in e.key})
        if len(recorded) > 1:
            # Several dialogues played as one robot would interleave into a dialogue nobody had.
            shown = ", ".join(recorded[:5]) + (f" and {len(recorded) - 5} more" if len(recorded) > 5 else "")
            raise ConfigError(
                f"--robot plays one recorded robot as another, but the recording holds {len(recorded)} "
                f"({shown}): record one robot (record ROBOT), or replay without --robot"
            )
    session = _session(args)
    try:
        from pepper_pomdp.runtime.replayer import (
            NOTICE_AFTER,
            SERVICE_KEY,
            NoAnswer,
            play_into_service,
            play_to_bus,
            service_on_bus,
        )

        if args.to_bus:
            report = play_to_bus(session, entries, speed=args.speed, robot=args.robot)
            print(f"published {report.published} messages of {', '.join(sorted(report.robots)) or 'no robot'}")
        else:
            if not service_on_bus(session, NOTICE_AFTER):
                raise NoAnswer(
                    f"no service on the bus: no {SERVICE_KEY} liveliness token within {NOTICE_AFTER:g} s "
                    "(is `pepper-pomdp serve` running, and reachable with these zenoh settings?)"
                )
            report = play_into_service(
                session,
                entries,
                speed=None if args.fast else args.speed,
                robot=args.robot,
                notice=lambda text: print(f"note: {text}", file=sys.stderr, flush=True),
            )
            late = f"; {report.timeouts} sent without waiting for an answer" if report.timeouts else ""
            unmatched = (
                f"; {report.unmatched} results not passed on (the service sent no command in their place)"
                if report.unmatched
                else ""
            )
            print(
                f"published {report.published} observations and {report.results} results of "
                f"{', '.join(sorted(report.robots)) or 'no robot'}; "
                f"the service answered with {report.answered} belief snapshots{late}{unmatched}"
            )
            if report.published and not report.answered:
                raise NoAnswer(
                    f"the service never answered: no belief snapshot of "
                    f"{', '.join(sorted(report.robots))} for {report.published} observations"
                )
    except KeyboardInterrupt:
        return 130
    finally:
        session.close()
    return 0


def _session(args: argparse.Namespace) -> zenoh.Session:
    return open_session(zenoh_config("connect", None, ZenohFlags.from_arguments(args)))


def _check(args: argparse.Namespace, recordings: list[Recording], recorded: ServiceConfig | None) -> int:
    from pepper_pomdp.brain import load_brain
    from pepper_pomdp.config import load_config
    from pepper_pomdp.dialogue.replay_check import check

    quiet_turns(args)
    if args.config or recorded is None:
        config = load_config(args.config)
    else:  # the settings the recorded service ran with (serve --record keeps them)
        config = recorded
        print(f"using the service configuration recorded with it ({recorded.source})", file=sys.stderr)
    if args.model:
        config.model = args.model
    if args.policy:
        config.policy = args.policy
    model, policy = load_brain(config)
    entries = [e for r in recordings for e in r.entries]
    report = check([(e.log_time, e.key, e.payload) for e in entries], config, model, policy)
    turns = sum(report.turns.values())
    cut = [f"{r.path}: {r.problem} ({len(r.entries)} messages)" for r in recordings if r.problem]
    if not turns:
        # A check that compared nothing is no regression test: said, and a failure.
        what = (
            "no message"
            if not entries
            else f"{len(entries)} messages but no turn of a robot (no belief snapshot nor command recorded)"
        )
        raise RecordingError(
            f"checked no turn: {_files(recordings)} held {what}" + (f"; {'; '.join(cut)}" if cut else "")
        )
    for note in cut:
        print(f"note: {note}", file=sys.stderr)
    for difference in report.differences:
        print(difference.describe())
    robots = len(report.turns)
    verdict = "no difference" if not report.differences else f"{len(report.differences)} differing turns"
    print(
        f"checked {turns} turns of {robots} robot{'s' if robots != 1 else ''} against the recorded "
        f"{report.compared}: {verdict}"
    )
    if report.skipped:
        print(f"note: {report.skipped} recorded messages were not valid and were skipped", file=sys.stderr)
    return 1 if report.differences else 0


def _files(recordings: list[Recording]) -> str:
    return str(recordings[0].path) if len(recordings) == 1 else f"the {len(recordings)} recordings"


def _plot_recorded_beliefs(entries: list[Entry], path: str) -> None:
    """The recorded belief snapshots of each robot, drawn turn by turn."""
    from pepper_pomdp.plots import belief_trajectories, check_plot_path, require_matplotlib

    require_matplotlib()
    target = check_plot_path(path)
    # Drawn from any JSON of a snapshot's shape (older recordings, simulate --json objects),
    # as belief_trajectories takes them.
    by_robot: dict[str, list[object]] = {}
    for e in sorted(entries, key=lambda e: e.log_time):
        try:
            parsed = keys.parse(e.key)
            if (parsed.channel, parsed.name) == ("state", "belief"):
                by_robot.setdefault(parsed.robot, []).append(msgspec.json.decode(e.payload))
        except (ValueError, msgspec.DecodeError):
            continue  # not a snapshot, or an invalid one: not drawn; --check reports what it skips
    if not by_robot:
        raise ConfigError(f"{target}: the recording holds no belief snapshot to plot")
    for robot, snapshots in sorted(by_robot.items()):
        out = target if len(by_robot) == 1 else target.with_name(f"{target.stem}-{robot}{target.suffix}")
        written = belief_trajectories(snapshots, out, title=f"{robot}: {len(snapshots)} recorded turns")
        print(f"wrote {written}", file=sys.stderr)


def recorded_settings(recordings: list[Recording]) -> ServiceConfig | None:
    """The service configuration recorded with the files (the first file that has one)."""
    from pepper_pomdp.config import ServiceConfig

    for recording in recordings:
        meta = recording.metadata.get(SERVICE_METADATA)
        if meta and "config" in meta:
            try:
                return msgspec.json.decode(meta["config"], type=ServiceConfig)
            except msgspec.ValidationError as exc:
                raise ConfigError(
                    f"{recording.path}: the service configuration recorded with it is not valid: {exc}"
                ) from None
    return None
