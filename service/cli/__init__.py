"""The ``pepper-pomdp`` command line: one entry point, one subcommand per job.

Every expected failure is a ``PepperPomdpError``: its message is printed on
stderr and the exit status is 1, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from importlib import import_module

from pepper_pomdp import __version__
from pepper_pomdp.runtime.exit_status import complete_if_asked, report_errors

__all__ = ["main"]

Handler = Callable[[argparse.Namespace], int]


#: The module of ``pepper_pomdp.cli`` that adds each subcommand. A command line that
#: names one imports only that module (``serve`` does not pay for the offline tools'
#: imports, nor for the bridge's plugins); ``--help`` and unknown names import all.
#: A unit test checks this table against what the modules add.
COMMAND_MODULES = {
    "trace": "offline",
    "simulate": "offline",
    "train": "offline",
    "solve": "solver",
    "evaluate": "solver",
    "serve": "bus",
    "inject": "bus",
    "watch": "bus",
    "bench": "bench",
    "record": "data",
    "replay": "data",
    "learn": "data",
    "simulate-users": "data",
    "view": "view",
    "ros2": "ros2",
    "router": "router",
    "init": "init",
}
_GLOBAL_OPTIONS_WITH_VALUES = ("--log-format", "--log-level")


def _named_command(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names (its first positional argument), if any."""
    args = iter(argv)
    for arg in args:
        if arg in _GLOBAL_OPTIONS_WITH_VALUES:
            next(args, None)
        elif not arg.startswith("-"):
            return arg
    return None


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser; given ``argv``, only with the subcommands that ``argv`` can need."""
    parser = argparse.ArgumentParser(
        prog="pepper-pomdp",
        description="Multimodal POMDP dialogue manager for the Pepper robot.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    _add_log_flags(parser, default="auto")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # Each module of pepper_pomdp.cli adds its own subcommands; a new command
    # goes into the module of its kind, or a new module listed in COMMAND_MODULES.
    named = _named_command(argv) if argv is not None else None
    module = COMMAND_MODULES.get(named) if named is not None else None
    if module is not None:
        import_module(f"pepper_pomdp.cli.{module}").add_commands(sub)
    else:
        for module in dict.fromkeys(COMMAND_MODULES.values()):
            import_module(f"pepper_pomdp.cli.{module}").add_commands(sub)
        _add_plugins(sub)
    # The log flags are global, and also accepted after the subcommand
    # (`pepper-pomdp serve --log-format json`), where they win.
    for command in sub.choices.values():
        _add_log_flags(command, default=argparse.SUPPRESS)
    return parser


def _add_log_flags(parser: argparse.ArgumentParser, *, default: str | None) -> None:
    parser.add_argument(
        "--log-format",
        choices=("auto", "console", "json"),
        default=default,
        help="log lines on stderr: console on a terminal, JSON otherwise (default auto)",
    )
    parser.add_argument(
        "--log-level",
        choices=("debug", "info", "warning", "error"),
        default=None if default == "auto" else default,
        help="least severe log level shown (default info, or the configuration's)",
    )


def _add_plugins(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Subcommands registered by other parts of the distribution (the bridge's demo and
    virtual Pepper) in the entry-point group ``pepper_pomdp.commands``."""
    from importlib.metadata import entry_points

    for entry in sorted(entry_points(group="pepper_pomdp.commands"), key=lambda e: e.name):
        entry.load()(sub)


def main(argv: Sequence[str] | None = None) -> int:
    complete_if_asked(build_parser)  # the shell's completion (every subcommand's parser), then exit
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    from pepper_pomdp.runtime.logs import configure_logging

    args.log_level_given = args.log_level is not None
    args.log_level = args.log_level or "info"
    configure_logging(args.log_format, args.log_level)
    handler: Handler = args.handler
    return report_errors(f"pepper-pomdp {args.command}", lambda: handler(args))


if __name__ == "__main__":
    sys.exit(main())
