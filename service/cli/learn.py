"""The ``learn`` subcommand: the tables of a model (T, Z) and the turn timing, learned from recordings."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from pepper_pomdp.cli.recording_arguments import add_reading_arguments, read_all, reading_limits
from pepper_pomdp.errors import ModelError

if TYPE_CHECKING:
    from pepper_pomdp.pomdp.learn import Learned
    from pepper_pomdp.pomdp.model import Model

__all__ = ["add_learn_command"]


def add_learn_command(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
    recordings = read_all(args.recordings, reading_limits(args))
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
