"""What every command of the project does at its edge: one-line errors, exit codes.

A ``PepperPomdpError`` (every expected failure) is printed as one line on
stderr, ``PROG: error: MESSAGE``, with exit status 1; Ctrl-C is 130; anything
else is a bug and keeps its traceback.

This is the one place an exception group is taken apart: the long-lived
commands (``serve``, ``view``, ``record``, the bridge) let the groups of
their task groups come up to here as they are.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from pepper_pomdp.errors import PepperPomdpError

__all__ = ["complete_if_asked", "leave_without_finalising", "report_errors"]


def complete_if_asked(parser: Callable[[], argparse.ArgumentParser]) -> None:
    """Answer the shell's completion request and exit, when it is one (argcomplete sets
    ``$_ARGCOMPLETE``; ``eval "$(register-python-argcomplete pepper-pomdp)"`` makes bash or zsh
    ask); return at once otherwise. ``parser`` builds the whole parser, only when needed."""
    if "_ARGCOMPLETE" not in os.environ:
        return
    try:
        import argcomplete
    except ImportError:  # completion is a convenience: without it the command still runs
        return
    argcomplete.autocomplete(parser())


def report_errors(prog: str, run: Callable[[], int]) -> int:
    """``run()``'s exit status; an expected failure becomes one line on stderr and status 1.

    An expected failure inside a task group reaches here wrapped in an
    exception group (with the cancellations it caused); it is unwrapped, so
    that a session that cannot open is one line whichever task met it.
    """
    try:
        return run()
    except PepperPomdpError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BaseException as exc:
        expected = _expected_in_group(exc)
        if expected is None:
            raise
        if isinstance(expected, KeyboardInterrupt):
            return 130
        print(f"{prog}: error: {expected}", file=sys.stderr)
        return 1


def _leaves(exc: BaseException) -> list[BaseException]:
    nested = getattr(exc, "exceptions", None)  # BaseExceptionGroup (built in from 3.11, a backport before)
    if not isinstance(nested, tuple):
        return [exc]
    return [leaf for inner in nested for leaf in _leaves(inner)]


def _expected_in_group(exc: BaseException) -> BaseException | None:
    """The first expected failure (or Ctrl-C) of an exception group made only of those; None otherwise."""
    if getattr(exc, "exceptions", None) is None:
        return None
    leaves = _leaves(exc)
    expected = [e for e in leaves if isinstance(e, PepperPomdpError | KeyboardInterrupt)]
    if not expected or len(expected) != len(leaves):
        return None  # a bug among them: keep the whole traceback
    return expected[0]


def leave_without_finalising(code: int) -> None:
    """Exit now, skipping interpreter finalisation.

    libqi can abort during finalisation when a qi client made calls such as
    goToPosture, or when Python-implemented services still hold futures
    ("InterpreterFinalizingException"). Everything has been stopped and
    flushed by the time a command calls this.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
