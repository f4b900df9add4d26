"""Argument types and options that several subcommands share."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pepper_pomdp.pomdp.io.limits import Limits

__all__ = ["add_model_loading", "model_limits", "non_negative_int", "plain_text", "positive_float", "positive_int"]


def plain_text(text: str) -> str:
    """A docstring's reStructuredText as plain text for ``--help``: ``code`` and **strong** unmarked."""
    import re

    text = re.sub(r"``([^`]+)``", r"\1", text)
    return re.sub(r"\*\*([^*]+)\*\*", r"\1", text)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def add_model_loading(parser: argparse.ArgumentParser) -> None:
    """--normalise and the caps on what a model (or policy) file may declare: how a command reads them."""
    from pepper_pomdp.pomdp.io.limits import MAX_TABLE_NUMBERS, MAX_VALUES

    parser.add_argument(
        "--normalise", action="store_true", help="rescale probability rows of a .pomdp file that do not sum to 1"
    )
    parser.add_argument(
        "--max-states",
        type=positive_int,
        default=None,
        metavar="N",
        help="refuse models with more states than this (default 5000 dense, 50000 POMDPX)",
    )
    parser.add_argument(
        "--max-values",
        type=positive_int,
        default=MAX_VALUES,
        metavar="N",
        help=f"refuse a model variable (actions, observations) with more values (default {MAX_VALUES})",
    )
    parser.add_argument(
        "--max-table-size",
        type=positive_int,
        default=MAX_TABLE_NUMBERS,
        metavar="N",
        help="refuse a model table, or a policy's alpha vectors x states, of more numbers "
        f"(default {MAX_TABLE_NUMBERS}: 512 MiB)",
    )


def model_limits(args: argparse.Namespace) -> Limits:
    """The caps a command's flags set (the defaults for a command without them)."""
    from pepper_pomdp.pomdp.io.limits import MAX_TABLE_NUMBERS, MAX_VALUES, Limits

    return Limits(
        getattr(args, "max_states", None),
        getattr(args, "max_values", MAX_VALUES),
        getattr(args, "max_table_size", MAX_TABLE_NUMBERS),
    )
