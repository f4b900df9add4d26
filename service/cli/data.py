"""The data subcommands: ``record``, ``replay``, ``learn`` and ``simulate-users``, one module each.

Sessions are kept as MCAP files (``record``, or ``serve --record DIR``),
played again into a service or checked against a fresh one (``replay``),
used to learn the model's tables (``learn``), and made up from a model for
tests and training (``simulate-users``).
"""

from __future__ import annotations

import argparse

from pepper_pomdp.cli.learn import add_learn_command
from pepper_pomdp.cli.record import add_record_command
from pepper_pomdp.cli.replay import add_replay_command
from pepper_pomdp.cli.simulate_users import add_simulate_users_command

__all__ = ["add_commands"]


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    add_record_command(sub)
    add_replay_command(sub)
    add_learn_command(sub)
    add_simulate_users_command(sub)
