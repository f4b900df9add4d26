"""The bridge's subcommands of ``pepper-pomdp``: ``demo`` and ``virtual-pepper``.

They reach ``pepper-pomdp`` through the entry-point group
``pepper_pomdp.commands`` (see ``pyproject.toml``), so that the service's
command line lists them without importing the bridge.
"""

from __future__ import annotations

import argparse
import re

from pepper_pomdp.runtime.exit_status import leave_without_finalising

__all__ = ["add_demo", "add_virtual_pepper"]

SubParsers = argparse._SubParsersAction  # argparse's type for what add_subparsers() returns


def add_virtual_pepper(sub: SubParsers) -> None:
    from .virtual import cli as virtual

    p = sub.add_parser(
        "virtual-pepper",
        help="run a virtual Pepper (NAOqi services on a local qi session) with a scripted user",
        description=virtual.DESCRIPTION + " Prints 'ready URL' once it listens, then what the robot "
        "is asked to do and what the user does. Listens on loopback only unless told otherwise.",
    )
    virtual.add_arguments(p)
    p.set_defaults(handler=_run_virtual_pepper)


def add_demo(sub: SubParsers) -> None:
    from . import demo

    p = sub.add_parser(
        "demo",
        help="the whole robot loop on one machine: virtual Pepper, bridge and service, the paper's scenario",
        # The module's docstring is reStructuredText: ``name`` reads as 'name' in a terminal.
        description=re.sub(r"``([^`]+)``", r"'\1'", (demo.__doc__ or "").split("\n\n")[1].replace("\n", " ")),
    )
    demo.add_arguments(p)
    p.set_defaults(handler=_run_demo)


def _run_demo(args: argparse.Namespace) -> int:
    from . import demo
    from .config import require_qi

    require_qi("the demo's virtual Pepper")
    leave_without_finalising(demo.run(args))
    return 0  # not reached


def _run_virtual_pepper(args: argparse.Namespace) -> int:
    from .config import require_qi
    from .virtual import cli as virtual

    require_qi("the virtual Pepper")
    leave_without_finalising(virtual.run(args))
    return 0  # not reached
