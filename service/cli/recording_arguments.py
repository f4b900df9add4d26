"""What the data subcommands share: the robot id argument, the bounds on a recording file, and reading the files named.

Also the quiet per-turn log of the commands that run thousands of turns (``replay --check``, ``simulate-users``).
"""

from __future__ import annotations

import argparse
import sys

from pepper_pomdp.cli.options import positive_int
from pepper_pomdp.runtime.logs import configure_logging
from pepper_pomdp.runtime.recording import (
    BYTES_PER_RECORD,
    MAX_ROBOTS,
    MIN_RECORDS,
    ReadLimits,
    Recording,
    read_recording,
    recording_files,
)
from pepper_pomdp.schemas import keys

__all__ = ["add_reading_arguments", "quiet_turns", "read_all", "reading_limits", "robot_argument"]


def robot_argument(text: str) -> str:
    """A robot id, or ``*`` for every robot (an argparse ``type``)."""
    if text == "*":
        return text
    try:
        return keys.check_robot_id(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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


def reading_limits(args: argparse.Namespace) -> ReadLimits:
    """The bounds ``add_reading_arguments`` asked for."""
    return ReadLimits(robots=args.max_robots, records=args.max_messages)


def read_all(paths: list[str], limits: ReadLimits, *, notes: bool = True) -> list[Recording]:
    """Every recording named; ``notes``: say at once which ones were cut short."""
    recordings = []
    for path in recording_files(paths):
        recording = read_recording(path, limits)
        if recording.problem and notes:
            print(f"note: {path}: {recording.problem} ({len(recording.entries)} messages)", file=sys.stderr)
        recordings.append(recording)
    return recordings


def quiet_turns(args: argparse.Namespace) -> None:
    """Replays and simulations run thousands of turns: the dialogue's per-turn log only on request."""
    if not args.log_level_given:
        configure_logging(args.log_format, "warning")
