"""The ``record`` subcommand: one robot's or every robot's bus traffic into MCAP files, until stopped."""

from __future__ import annotations

import argparse
import sys

import anyio
import zenoh

from pepper_pomdp.cli.options import positive_float
from pepper_pomdp.cli.recording_arguments import robot_argument
from pepper_pomdp.runtime.lifecycle import run_until_signalled
from pepper_pomdp.runtime.recorder import Recorder
from pepper_pomdp.runtime.rotation import DEFAULT_MAX_DURATION, DEFAULT_MAX_SIZE, FileRotation
from pepper_pomdp.runtime.zenoh_config import ZenohFlags, add_zenoh_arguments, zenoh_config
from pepper_pomdp.schemas import keys

__all__ = ["add_record_command", "add_rotation_arguments", "file_rotation"]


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


def file_rotation(args: argparse.Namespace) -> FileRotation:
    """The rotation ``add_rotation_arguments`` asked for."""
    return FileRotation(max_size=args.max_size, max_duration=args.max_duration, flush=args.flush)


def add_record_command(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
    p.add_argument("robot", nargs="?", default="*", type=robot_argument, help="robot id (default: every robot)")
    p.add_argument(
        "-o", "--output", default="recordings", metavar="DIR", help="directory of the files (default ./recordings)"
    )
    add_rotation_arguments(p)
    p.add_argument(
        "--duration", type=positive_float, metavar="SECONDS", help="stop after this long (default: until stopped)"
    )
    add_zenoh_arguments(p)
    p.set_defaults(handler=record_command)


def record_command(args: argparse.Namespace) -> int:
    writer = file_rotation(args).writer(args.output)
    recorder = Recorder.open(_recorder_config(args), writer, robot=args.robot)
    duration: float | None = args.duration

    async def record_until_stopped() -> None:
        # Said once SIGINT and SIGTERM are caught (run_until_signalled): from here, either stops cleanly.
        print(f"recording {keys.PREFIX}/{args.robot}/** into {args.output} (Ctrl-C to stop)", file=sys.stderr)
        if duration is None:
            await anyio.sleep_forever()
        else:
            await anyio.sleep(duration)

    try:
        anyio.run(run_until_signalled, record_until_stopped)
    finally:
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
    config = zenoh_config("connect", None, ZenohFlags.from_arguments(args))
    if not args.mode and not args.zenoh_config:
        config.insert_json5("mode", '"client"')
    return config
