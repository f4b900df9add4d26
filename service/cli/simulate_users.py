"""The ``simulate-users`` subcommand: recordings of synthetic users drawn from a model, with their true states."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pepper_pomdp.cli.options import positive_int
from pepper_pomdp.cli.recording_arguments import quiet_turns
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.recording import Entry, RecordingWriter

__all__ = ["add_simulate_users_command"]


def add_simulate_users_command(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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


def simulate_users_command(args: argparse.Namespace) -> int:
    from pepper_pomdp.brain import load_brain
    from pepper_pomdp.cli.progress import Progress
    from pepper_pomdp.config import load_config
    from pepper_pomdp.dialogue.sessions import write_labels
    from pepper_pomdp.dialogue.users import simulate

    quiet_turns(args)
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
