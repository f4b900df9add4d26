"""The data subcommands: ``record``, ``replay``, ``learn`` and ``simulate-users``.

Sessions are kept as MCAP files (``record``, or ``serve --record DIR``),
played again into a service or checked against a fresh one (``replay``),
used to learn the model's tables (``learn``), and made up from a model for
tests and training (``simulate-users``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Literal

import msgspec
import zenoh

from pepper_pomdp.cli.options import positive_float, positive_int
from pepper_pomdp.errors import ConfigError, ModelError
from pepper_pomdp.runtime.logs import configure_logging
from pepper_pomdp.runtime.recorder import BackgroundRecorder, Recorder, service_recorder_config
from pepper_pomdp.runtime.recording import (
    BYTES_PER_RECORD,
    MAX_ROBOTS,
    MIN_RECORDS,
    SERVICE_METADATA,
    Entry,
    ReadLimits,
    Recording,
    RecordingError,
    RecordingWriter,
    read_recording,
    recording_files,
)
from pepper_pomdp.runtime.zenoh_config import add_zenoh_arguments, open_session, zenoh_config
from pepper_pomdp.schemas import keys

if TYPE_CHECKING:
    from pepper_pomdp.config import ServiceConfig
    from pepper_pomdp.pomdp.learn import Learned
    from pepper_pomdp.pomdp.model import Model

__all__ = ["add_commands", "start_service_recorder"]

MEGABYTE = 1024 * 1024
DEFAULT_MAX_SIZE = 256  # MB per file
DEFAULT_MAX_DURATION = 3600.0  # seconds per file


def _robot(text: str) -> str:
    if text == "*":
        return text
    try:
        return keys.check_robot_id(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_rotation_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--max-size",
        type=positive_float,
        default=DEFAULT_MAX_SIZE,
        metavar="MB",
        help=f"start a new file when this one reaches this many megabytes (default {DEFAULT_MAX_SIZE})",
    )
    p.add_argument(
        "--max-duration",
        type=positive_float,
        default=DEFAULT_MAX_DURATION,
        metavar="SECONDS",
        help=f"start a new file after this many seconds (default {DEFAULT_MAX_DURATION:g})",
    )
    p.add_argument(
        "--flush",
        type=positive_float,
        default=1.0,
        metavar="SECONDS",
        help="write what was received to disk at least this often: the most a crash can lose (default 1)",
    )


def _writer(directory: str, args: argparse.Namespace, prefix: str = "pepper") -> RecordingWriter:
    return RecordingWriter(
        directory,
        prefix=prefix,
        max_bytes=int(args.max_size * MEGABYTE),
        max_seconds=args.max_duration,
        flush_every=args.flush,
    )


def add_reading_arguments(p: argparse.ArgumentParser) -> None:
    """The bounds on what one recording file may hold (a made-up file must not keep a command busy)."""
    p.add_argument(
        "--max-robots",
        type=positive_int,
        default=MAX_ROBOTS,
        metavar="N",
        help=f"refuse a recording file of more robots than this (default {MAX_ROBOTS})",
    )
    p.add_argument(
        "--max-messages",
        type=positive_int,
        default=None,
        metavar="N",
        help=f"refuse a recording file of more records than this (default {MIN_RECORDS}, or one "
        f"per {BYTES_PER_RECORD} bytes of a larger file)",
    )


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "record",
        help="record one robot's or every robot's bus traffic into MCAP files",
        description="Subscribe to pepper/ROBOT/** (observations, commands, results, beliefs) and the "
        "liveliness tokens, and write every message with its receipt time, its bus time (zenoh's "
        "timestamp) and its payload (with the sender's stamp) into MCAP files in DIR, one JSON Schema "
        "per channel. Files rotate by size and age; a recorder killed outright leaves a file readable "
        "up to its last flush. Stops on Ctrl-C or SIGTERM. By default connects to the service on "
        "tcp/127.0.0.1:7447.",
    )
    p.add_argument("robot", nargs="?", default="*", type=_robot, help="robot id (default: every robot)")
    p.add_argument(
        "-o", "--output", default="recordings", metavar="DIR", help="directory of the files (default ./recordings)"
    )
    add_rotation_arguments(p)
    p.add_argument(
        "--duration", type=positive_float, metavar="SECONDS", help="stop after this long (default: until stopped)"
    )
    add_zenoh_arguments(p)
    p.set_defaults(handler=record_command)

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
    p.add_argument("--robot", type=_robot, help="publish under this robot id instead of the recorded one")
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

    p = sub.add_parser(
        "learn",
        help="learn a model's transition and observation tables from recordings",
        description="Read the turns of the recordings (their belief snapshots: evidence, actions) and "
        "learn each stratum's T and Z, starting from the hand-set model. With --labels (the user's "
        "true state per turn): counts with a Dirichlet prior whose mean is the hand-set model and "
        "whose weight is --strength. Without: expectation-maximisation over the hidden states "
        "(Baum-Welch with the actions known), from the hand-set model and --restarts - 1 perturbed "
        "starts, stopped on the held-out log-likelihood. Writes a model file in the same TOML format "
        "and prints what changed and the held-out log-likelihood of both models.",
    )
    p.add_argument("recordings", nargs="+", metavar="RECORDING", help="MCAP files, or directories of them")
    p.add_argument("--model", default="paper", help="the hand-set model to start from (default: the paper's)")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="where to write the learned model (TOML)")
    p.add_argument("--labels", metavar="CSV", help="annotations: robot,turn,stratum,state (header line first)")
    p.add_argument(
        "--strength",
        type=float,
        default=10.0,
        help="weight of the hand-set model, in pseudo-counts per row (default 10)",
    )
    p.add_argument("--restarts", type=int, default=3, help="EM starts, the hand-set model first (default 3)")
    p.add_argument(
        "--held-out",
        type=float,
        default=0.2,
        metavar="FRACTION",
        help="episodes kept aside to stop EM and compare the models (default 0.2)",
    )
    p.add_argument("--max-iterations", type=int, default=200, help="EM iterations per start at most (default 200)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--show", type=int, default=3, metavar="N", help="changes shown per table (default 3)")
    p.add_argument(
        "--turn-timing",
        metavar="FILE",
        help="also fit the turn timing (how long after an act its other modalities still join it, "
        "[turns.join]) to the users recorded, and write it to FILE for the service's configuration",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="--turn-timing: the service configuration the recordings were made with (vocabulary, timing)",
    )
    p.add_argument(
        "--keep-worse",
        action="store_true",
        help="write the learned tables of a stratum even when they fit the held-out episodes worse than "
        "the starting model's (default: keep the starting tables, with a warning)",
    )
    add_reading_arguments(p)
    p.set_defaults(handler=learn_command)

    p = sub.add_parser(
        "simulate-users",
        help="make recordings of synthetic users drawn from a model",
        description="Users with hidden states that move and show themselves as the model says (T, Z), "
        "talking to the real dialogue on a simulated clock with realistic timing (a bridge that takes "
        "as long as the line and the animation, users who think before they answer). Writes one MCAP "
        "file of every session (each its own robot id) and labels.csv with the true states, in DIR.",
    )
    p.add_argument("--model", default="paper", help="the users' model (default: the paper's)")
    p.add_argument("--sessions", type=positive_int, default=100, help="how many sessions (default 100)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="directory for the recording and labels.csv")
    p.add_argument("--config", metavar="FILE", help="the service configuration (vocabulary, window, actions)")
    p.add_argument("--policy", metavar="FILE", help="the robot's policy (default: Q-learning on the model, seed 0)")
    p.add_argument("--max-turns", type=positive_int, default=30, help="turns per session at most (default 30)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(handler=simulate_users_command)


# --- record -------------------------------------------------------------------


class _Stop(Exception):
    pass


def _raise_stop(signum: int, frame: FrameType | None) -> None:
    raise _Stop


def record_command(args: argparse.Namespace) -> int:
    writer = _writer(args.output, args)
    recorder = Recorder.open(_recorder_config(args), writer, robot=args.robot)
    previous = signal.signal(signal.SIGTERM, _raise_stop)
    print(f"recording {keys.PREFIX}/{args.robot}/** into {args.output} (Ctrl-C to stop)", file=sys.stderr)
    try:
        deadline = time.monotonic() + args.duration if args.duration else None
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic())))
    except (KeyboardInterrupt, _Stop):
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        recorder.stop()
    files = ", ".join(str(f) for f in writer.files) or "no file (nothing heard)"
    print(f"recorded {writer.messages} messages: {files}")
    if recorder.error is not None:
        print(
            f"pepper-pomdp record: error: writing failed ({recorder.error}); {recorder.lost} messages received "
            "after it were not written",
            file=sys.stderr,
        )
    return 1 if recorder.error else 0


def _recorder_config(args: argparse.Namespace) -> zenoh.Config:
    """A zenoh client by default: the peer it connects to (the service, a router) serves it everything
    that passes through it, and no other peer needs a link to the recorder."""
    config = zenoh_config("connect", None, args)
    if not args.mode and not args.zenoh_config:
        config.insert_json5("mode", '"client"')
    return config


def start_service_recorder(
    directory: str, service_config: zenoh.Config, settings: ServiceConfig | None = None
) -> BackgroundRecorder:
    """``serve --record DIR``: a recorder of every robot in the service's process, a zenoh client of the service.

    With ``settings``, every file also keeps the service's configuration, which ``replay --check`` uses.
    """
    defaults = argparse.Namespace(max_size=DEFAULT_MAX_SIZE, max_duration=DEFAULT_MAX_DURATION, flush=1.0)
    writer = _writer(directory, defaults)
    if settings is not None:
        writer.metadata[SERVICE_METADATA] = {
            "config": msgspec.json.encode(settings).decode(),
            "source": settings.source,
        }
    return BackgroundRecorder(service_recorder_config(service_config), writer)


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


def _recorded_settings(recordings: list[Recording]) -> ServiceConfig | None:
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


# --- replay -------------------------------------------------------------------


def _read_all(paths: list[str], args: argparse.Namespace | None = None, *, notes: bool = True) -> list[Recording]:
    """Every recording named; ``notes``: say at once which ones were cut short."""
    limits = ReadLimits(robots=getattr(args, "max_robots", MAX_ROBOTS), records=getattr(args, "max_messages", None))
    recordings = []
    for path in recording_files(paths):
        recording = read_recording(path, limits)
        if recording.problem and notes:
            print(f"note: {path}: {recording.problem} ({len(recording.entries)} messages)", file=sys.stderr)
        recordings.append(recording)
    return recordings


def replay_command(args: argparse.Namespace) -> int:
    recordings = _read_all(args.files, args, notes=False)  # said with the outcome: a replay of nothing fails
    entries = [e for r in recordings for e in r.entries]
    if args.plot:
        _plot_recorded_beliefs(entries, args.plot)
    if args.check:
        return _check(args, recordings, _recorded_settings(recordings))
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
    return open_session(zenoh_config("connect", None, args))


def _check(args: argparse.Namespace, recordings: list[Recording], recorded: ServiceConfig | None) -> int:
    from pepper_pomdp.app import load_brain
    from pepper_pomdp.config import load_config
    from pepper_pomdp.dialogue.replay_check import check

    _quiet(args)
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


def _quiet(args: argparse.Namespace) -> None:
    """Replays and simulations run thousands of turns: the dialogue's per-turn log only on request."""
    if not args.log_level_given:
        configure_logging(args.log_format, "warning")


# --- learn --------------------------------------------------------------------


def learn_command(args: argparse.Namespace) -> int:
    from pepper_pomdp.cli.progress import Progress
    from pepper_pomdp.dialogue.sessions import episodes_of, read_labels
    from pepper_pomdp.pomdp.io.model_file import load_model
    from pepper_pomdp.pomdp.io.model_writer import write_model
    from pepper_pomdp.pomdp.learn import learn
    from pepper_pomdp.pomdp.model import Model

    if args.restarts < 1:
        raise ModelError(f"--restarts must be 1 or more, got {args.restarts}")
    model = load_model(args.model)
    labels = read_labels(args.labels) if args.labels else None
    recordings = _read_all(args.recordings, args)
    # One stream in time order: a session that runs over a file rotation stays one session.
    messages = sorted((m for r in recordings for m in r.messages()), key=lambda m: m[0])
    source = str(recordings[0].path) if len(recordings) == 1 else f"{len(recordings)} recordings"
    episodes = episodes_of(model, messages, source, labels)
    if not episodes:
        raise ModelError("no turn in the recordings: were the belief snapshots (pepper/*/state/belief) recorded?")
    if labels is not None and not any(s.state is not None for e in episodes for s in e.steps):
        raise ModelError(f"{args.labels}: no annotation matches a recorded turn (by robot and turn)")
    method: Literal["labelled", "unlabelled"] = "labelled" if labels is not None else "unlabelled"
    starts = len(model.strata) * (1 if method == "labelled" else args.restarts)
    with Progress("learn", starts, "starts" if method == "unlabelled" else "strata") as bar:

        def progress(stratum: str, start: int, iteration: int) -> None:
            if iteration == 0:  # a start (or, with labels, a stratum) is done
                bar.update(1)
            else:
                bar.update(0, f"stratum {stratum}, start {start + 1}/{args.restarts}, EM iteration {iteration}")

        learned = learn(
            model,
            episodes,
            method=method,
            strength=args.strength,
            held_out=args.held_out,
            restarts=args.restarts,
            max_iterations=args.max_iterations,
            seed=args.seed,
            progress=progress,
        )
    how = (
        f"counts with a Dirichlet prior of strength {args.strength:g}"
        if method == "labelled"
        else f"EM (Baum-Welch), {args.restarts} starts, prior strength {args.strength:g}"
    )
    notes = {
        r.stratum: f"T and Z learned from {r.steps} steps in {r.episodes} episodes; R and b0 as in {model.source}."
        for r in learned.strata
    }
    worse = _worse_on_held_out(learned, args.keep_worse)
    written = learned.model
    if worse and not args.keep_worse:
        written = Model(
            strata=tuple(model.stratum(s.name) if s.name in worse else s for s in learned.model.strata),
            source=learned.model.source,
        )
        notes |= dict.fromkeys(
            worse, f"T and Z as in {model.source}: the learned ones fit the held-out episodes worse."
        )
    write_model(
        args.output,
        written,
        notes=notes,
        description=f"{model.source} with T and Z learned from {len(recordings)} recordings",
        comment=f"Learned by pepper-pomdp learn ({how}) from {len(recordings)} recordings,\n"
        f"starting from {model.source}.",
    )
    print(f"wrote {args.output}: {model.source} with T and Z learned {'with' if labels else 'without'} labels ({how})")
    for r in learned.strata:
        print(
            f"\nstratum {r.stratum}: {r.steps} steps in {r.episodes} episodes"
            + (
                f", EM stopped after {r.iterations} iterations (start {r.restart + 1} won)"
                if method == "unlabelled" and r.steps
                else ""
            )
        )
        if not r.steps:
            print("  no data: kept as it was")
            continue
        if r.held_out_episodes:
            print(
                f"  held-out log-likelihood ({r.held_out_episodes} episodes): hand-set {r.held_out_before:.2f}, "
                f"learned {r.held_out_after:.2f} ({r.held_out_after - r.held_out_before:+.2f})"
            )
        if r.stratum in worse:
            print(
                "  the learned tables fit the held-out episodes worse: "
                + ("written anyway (--keep-worse)" if args.keep_worse else "the hand-set tables were written")
            )
        for table in sorted({c.table for c in r.changes}, key=lambda t: (t != "T", t)):
            shown = [c for c in r.changes if c.table == table][: args.show]
            for c in shown:
                where = f"{c.row} -> {c.column}" if table == "T" else f"{c.row}: {c.column}"
                action = f" after {c.action}" if c.action else ""
                unit = "transitions" if table == "T" else "observations"
                print(f"  {table}[{where}]{action}: {c.before:.3f} -> {c.after:.3f} (row seen in {c.count:.0f} {unit})")
    if args.turn_timing:
        _fit_turn_timing(args, messages, model)
    return 0


def _fit_turn_timing(args: argparse.Namespace, messages: list[tuple[float, str, bytes]], model: Model) -> None:
    from pepper_pomdp.config import load_config
    from pepper_pomdp.dialogue.timing import acts_of, fit_turn_timing
    from pepper_pomdp.dialogue.turns import TurnAligner

    config = load_config(args.config)
    fit = fit_turn_timing(
        acts_of(messages, config, model),
        TurnAligner(
            config.observations.kinds(),
            window=config.turns.window,
            respond=config.turns.respond,
            join=config.turns.join,
        ),
    )
    Path(args.turn_timing).write_text(fit.toml(config.turns.join), encoding="utf-8")
    print(f"\nturn timing from {fit.acts} acts, written to {args.turn_timing} ([turns.join]):")
    for p in fit.pairs:
        print(f"  {p.opener} -> {p.joiner}: {p.before:g} s -> {p.after:.2f} s ({p.how}, {p.samples} gaps)")


def _worse_on_held_out(learned: Learned, keep: bool) -> set[str]:
    """The strata whose learned tables fit the held-out episodes worse than the starting ones, each warned about."""
    worse = set()
    for r in learned.strata:
        if r.steps and r.held_out_episodes and r.held_out_after < r.held_out_before:
            worse.add(r.stratum)
            kept = (
                "writing them anyway (--keep-worse)"
                if keep
                else "keeping the starting tables (--keep-worse writes the learned ones)"
            )
            print(
                f"warning: stratum {r.stratum}: the learned T and Z fit the {r.held_out_episodes} held-out episodes "
                f"worse than the starting model's (log-likelihood {r.held_out_after:.2f} < {r.held_out_before:.2f}); "
                f"{kept}",
                file=sys.stderr,
            )
    return worse


# --- simulate-users -------------------------------------------------------------


def simulate_users_command(args: argparse.Namespace) -> int:
    from pepper_pomdp.app import load_brain
    from pepper_pomdp.cli.progress import Progress
    from pepper_pomdp.config import load_config
    from pepper_pomdp.dialogue.sessions import write_labels
    from pepper_pomdp.dialogue.users import simulate

    _quiet(args)
    config = load_config(args.config)
    config.model = args.model
    if args.policy:
        config.policy = args.policy
    out = Path(args.output)
    if (out / "labels.csv").exists() or any(out.glob("*.mcap")):
        # Another run's robots are numbered and timed the same: mixed in one folder, learn would
        # take its turns for this run's and pair them with this run's labels.
        raise ConfigError(
            f"{out}: already holds simulated users (labels.csv, recordings); "
            "write to another folder, or remove these first"
        )
    model, policy = load_brain(config)
    clock = [0.0]  # the sessions' simulated time, so flushing follows it
    writer = RecordingWriter(out, prefix="synthetic", flush_every=5.0, clock=lambda: clock[0])
    rows: list[tuple[str, int, str, str]] = []
    turns = mismatched = 0
    with writer, Progress("simulate-users", args.sessions, "sessions") as shown:
        for session in simulate(
            config, model, policy, sessions=args.sessions, seed=args.seed, max_turns=args.max_turns
        ):
            shown.update(1)
            for when, key, payload in session.messages:
                clock[0] = when
                writer.write(Entry(when, when, key, payload))
            rows += [(session.robot, turn, stratum, state) for turn, stratum, state in session.labels]
            turns += session.turns
            mismatched += session.mismatches
    write_labels(out / "labels.csv", rows)
    print(
        f"wrote {args.sessions} sessions ({turns} user turns) to {', '.join(str(f) for f in writer.files)} "
        f"and their true states to {out / 'labels.csv'}"
    )
    if mismatched:
        print(f"note: {mismatched} user turns did not make exactly one service turn", file=sys.stderr)
    return 0
