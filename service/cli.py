"""The ``pepper-pomdp`` command line: one entry point, one subcommand per job.

Every expected failure is a ``PepperPomdpError``: its message is printed on
stderr and the exit status is 1, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

from .errors import PepperPomdpError

__all__ = ["main"]

Handler = Callable[[argparse.Namespace], int]


def _add_offline(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from . import cli_offline as off

    p = sub.add_parser(
        "trace",
        help="belief after each action:observation step of a single-stratum model",
        description="Print the belief after each ACTION:OBSERVATION step of a single-stratum model "
        "(a Cassandra .pomdp file or a one-stratum TOML model). An OBSERVATION is a value of the "
        "model's only modality, or modality=value items joined by '+'.",
    )
    p.add_argument("model", help="model file (.pomdp or .toml), or 'paper'")
    p.add_argument("steps", nargs="+", metavar="ACTION:OBSERVATION")
    p.add_argument("--belief", help="initial belief P1,P2,... in state order (default: the model's b0)")
    p.add_argument("--stratum", help="which stratum of a TOML model (default: the only one)")
    p.add_argument("--normalise", action="store_true", help="rescale probability rows of a .pomdp file that do not sum to 1")
    p.add_argument("--json", action="store_true", help="one JSON object per step")
    p.set_defaults(handler=off.trace)

    p = sub.add_parser(
        "simulate",
        help="run a stratified model turn by turn, like the paper's Table 6",
        description="Run the strata controller on the given turns and print, per turn, the beliefs of "
        "the active strata, the chosen action and its value. Each TURN is modality=value items joined "
        "by '+', e.g. distance=far, speech=greet+touch=head; a soft value is value:p/value:p, e.g. "
        "emotion=sad:0.8/neutral:0.2.",
    )
    p.add_argument("turns", nargs="+", metavar="TURN")
    p.add_argument("--model", help="model file (default: the paper's model shipped with the package)")
    p.add_argument("--policy", help="policy file (default: Q-learning on the spot with a fixed seed)")
    p.add_argument("--json", action="store_true", help="one JSON object per turn")
    p.set_defaults(handler=off.simulate)

    p = sub.add_parser(
        "train",
        help="learn a policy for a model and save it",
        description="Learn a policy (one Q table per stratum) and write it to a JSON file that records "
        "the model's content hash.",
    )
    p.add_argument("--model", help="model file (default: the paper's model)")
    p.add_argument("--method", choices=("qlearning", "qmdp"), default="qlearning")
    p.add_argument("--episodes", type=_positive_int, default=2000, help="Q-learning episodes per stratum (default 2000)")
    p.add_argument("--steps", type=_positive_int, default=50, help="steps per episode (default 50)")
    p.add_argument("--alpha", type=float, default=0.2, help="learning rate (default 0.2, as in the paper)")
    p.add_argument("--epsilon", type=float, default=0.1, help="exploration rate of ε-greedy (default 0.1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--normalise", action="store_true", help="rescale probability rows of a .pomdp file that do not sum to 1")
    p.add_argument("-o", "--output", required=True, metavar="POLICY", help="where to write the policy")
    p.set_defaults(handler=off.train_command)


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pepper-pomdp",
        description="Multimodal POMDP dialogue manager for the Pepper robot.",
    )
    parser.add_argument("--log-format", choices=("auto", "console", "json"), default="auto",
                        help="log lines on stderr: console on a terminal, JSON otherwise (default auto)")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"),
                        help="least severe log level shown (default info, or the configuration's)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_offline(sub)
    from .cli_bus import add_bus_commands

    add_bus_commands(sub)
    _add_virtual_pepper(sub)
    return parser


def _add_virtual_pepper(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from bridge_naoqi.virtual import cli as virtual

    p = sub.add_parser(
        "virtual-pepper",
        help="run a virtual Pepper (NAOqi services on a local qi session) with a scripted user",
        description=virtual.DESCRIPTION + " Prints 'ready URL' once it listens, then what the robot "
        "is asked to do and what the user does. Listens on loopback only unless told otherwise.",
    )
    virtual.add_arguments(p)
    p.set_defaults(handler=_run_virtual_pepper)

    from bridge_naoqi import demo

    p = sub.add_parser(
        "demo",
        help="the whole robot loop on one machine: virtual Pepper, bridge and service, the paper's scenario",
        description=(demo.__doc__ or "").split("\n\n")[1].replace("\n", " "),
    )
    demo.add_arguments(p)
    p.set_defaults(handler=_run_demo)


def _run_demo(args: argparse.Namespace) -> int:
    from bridge_naoqi import demo
    from bridge_naoqi.config import require_qi

    require_qi("the demo's virtual Pepper")
    return _without_finalising(demo.run(args))


def _without_finalising(code: int) -> int:
    # libqi aborts during interpreter finalisation when Python-implemented
    # services still hold futures ("InterpreterFinalizingException"): leave
    # without finalising, everything having been stopped and flushed.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _run_virtual_pepper(args: argparse.Namespace) -> int:
    from bridge_naoqi.config import require_qi
    from bridge_naoqi.virtual import cli as virtual

    require_qi("the virtual Pepper")
    return _without_finalising(virtual.run(args))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from .logs import configure_logging

    args.log_level_given = args.log_level is not None
    args.log_level = args.log_level or "info"
    configure_logging(args.log_format, args.log_level)
    handler: Handler = args.handler
    try:
        return handler(args)
    except PepperPomdpError as exc:
        print(f"pepper-pomdp {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
