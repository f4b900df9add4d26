"""The offline subcommands: ``trace``, ``simulate`` and ``train``."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

import msgspec
import numpy as np
import structlog
from tqdm import tqdm

from pepper_pomdp.cli.options import add_model_loading, model_limits, positive_int
from pepper_pomdp.cli.stopping import stop_on_signals
from pepper_pomdp.errors import EvidenceError, ModelError, PepperPomdpError
from pepper_pomdp.pomdp.belief import EvidenceValue, resolve_evidence, update
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.io.policy_file import load_policy, save_policy
from pepper_pomdp.pomdp.model import FloatArray, Model, Stratum
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.pomdp.solvers import QMDP, Progress, QLearning, default_policy, solve_model
from pepper_pomdp.pomdp.strata import StrataController, TurnOutcome

__all__ = ["check_output_path", "load_model_args", "model_strata", "parse_turn", "simulate", "trace", "train_command"]

#: Above this many states a table shows the most likely ones only.
WIDE = 8
SHOWN = 5


log = structlog.get_logger("pepper_pomdp.cli")


def parse_turn(text: str) -> dict[str, EvidenceValue]:
    """``speech=happy+touch=head`` → {"speech": "happy", "touch": "head"};
    ``emotion=sad:0.8/neutral:0.2`` → soft evidence {"sad": 0.8, "neutral": 0.2}."""
    evidence: dict[str, EvidenceValue] = {}
    for item in text.split("+"):
        modality, sep, value = item.partition("=")
        modality, value = modality.strip(), value.strip()
        if not sep or not modality or not value:
            raise EvidenceError(f"turn {text!r}: {item!r} is not modality=value")
        if modality in evidence:
            raise EvidenceError(f"turn {text!r}: modality {modality!r} appears twice")
        if "/" in value or ":" in value:
            soft: dict[str, float] = {}
            for part in value.split("/"):
                name, _, p = part.rpartition(":")
                try:
                    soft[name.strip()] = float(p)
                except ValueError:
                    raise EvidenceError(f"turn {text!r}: {part!r} is not value:probability") from None
            evidence[modality] = soft
        else:
            evidence[modality] = value
    return evidence


def load_model_args(args: argparse.Namespace) -> Model:
    """The model a command names, with its loading notes logged in one line.

    The shipped paper model has rows that are rescaled on every load, so every
    offline command would open with the same notes: they are shown when asked
    for (``--log-level info`` or ``debug``), and at debug level otherwise.
    """
    model = load_model(args.model, normalise=getattr(args, "normalise", False), limits=model_limits(args))
    if model.notes:
        shown = log.info if getattr(args, "log_level_given", False) else log.debug
        shown("model loaded with rescaled rows", notes=list(model.notes))
    return model


class OutputError(PepperPomdpError):
    """Raised when a command's output file cannot be written."""


def check_output_path(path: str) -> None:
    """Refuse an output path that cannot be written, before any work is done."""
    target = os.path.abspath(path)
    folder = os.path.dirname(target)
    if os.path.isdir(target):
        raise OutputError(f"{path}: is a directory; give a file name to write the policy to")
    if not os.path.isdir(folder):
        raise OutputError(f"{path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK) or (os.path.exists(target) and not os.access(target, os.W_OK)):
        raise OutputError(f"{path}: not writable")


def model_strata(model: Model, name: str | None) -> list[Stratum]:
    """Every stratum of ``model``, or only the one named."""
    if name is None:
        return list(model.strata)
    try:
        return [model.stratum(name)]
    except KeyError:
        raise ModelError(
            f"{model.source}: no stratum {name!r} (strata: {', '.join(s.name for s in model.strata)})"
        ) from None


def _fmt_belief(states: Sequence[str], belief: FloatArray) -> str:
    if len(states) <= WIDE:
        return "  ".join(f"{s} {p:.3f}" for s, p in zip(states, belief, strict=True))
    top = np.argsort(-belief, kind="stable")[:SHOWN]
    shown = "  ".join(f"{states[i]} {belief[i]:.3f}" for i in top)
    return f"{shown}  (+{len(states) - SHOWN} more)"


def _dump(obj: object) -> None:
    sys.stdout.write(msgspec.json.encode(obj).decode() + "\n")


# --- trace ------------------------------------------------------------------


def _single_stratum(model: Model, name: str | None) -> Stratum:
    if name is not None:
        try:
            return model.stratum(name)
        except KeyError:
            raise ModelError(
                f"{model.source}: no stratum {name!r} (strata: {', '.join(s.name for s in model.strata)})"
            ) from None
    if len(model.strata) != 1:
        raise ModelError(
            f"{model.source} has {len(model.strata)} strata ({', '.join(s.name for s in model.strata)}); "
            "pick one with --stratum, or use `simulate` for the whole model"
        )
    return model.top


def _initial_belief(stratum: Stratum, text: str | None) -> FloatArray:
    if text is None:
        return stratum.b0.copy()
    try:
        b = np.array([float(x) for x in text.split(",")])
    except ValueError:
        raise EvidenceError(f"--belief {text!r}: expected comma-separated numbers") from None
    if b.shape != (stratum.n_states,):
        raise EvidenceError(f"--belief: {b.size} numbers, expected {stratum.n_states} ({', '.join(stratum.states)})")
    if not np.isfinite(b).all() or (b < 0).any() or abs(b.sum() - 1) > 1e-6:
        raise EvidenceError(f"--belief: must be non-negative numbers summing to 1, got sum {b.sum():.6g}")
    return b


def _trace_step(stratum: Stratum, text: str) -> tuple[str, str, dict[str, EvidenceValue]]:
    action, sep, observation = text.partition(":")
    if not sep or not action:
        raise EvidenceError(f"step {text!r}: expected ACTION:OBSERVATION")
    if action not in stratum.actions:
        raise EvidenceError(f"step {text!r}: unknown action {action!r} (actions: {', '.join(stratum.actions)})")
    if "=" in observation:
        return action, observation, parse_turn(observation)
    if len(stratum.modalities) != 1:
        raise EvidenceError(
            f"step {text!r}: stratum {stratum.name!r} has modalities {', '.join(stratum.modalities)}; "
            "write the observation as modality=value"
        )
    return action, observation, {next(iter(stratum.modalities)): observation}


def trace(args: argparse.Namespace) -> int:
    model = load_model_args(args)
    stratum = _single_stratum(model, args.stratum)
    belief = _initial_belief(stratum, args.belief)
    steps = [_trace_step(stratum, s) for s in args.steps]  # check them all before printing anything
    wide = stratum.n_states > WIDE
    if not args.json:
        header = "belief" if wide else "  ".join(f"{s:>8}" for s in stratum.states)
        print(f"{'step':>4}  {'action':<12} {'observation':<14} {header}")
        row = _fmt_belief(stratum.states, belief) if wide else "  ".join(f"{p:8.3f}" for p in belief)
        print(f"{0:>4}  {'-':<12} {'-':<14} {row}")
    for i, (action, observation, evidence) in enumerate(steps, start=1):
        result = update(stratum, belief, action, evidence)
        belief = result.belief
        if args.json:
            _dump(
                {
                    "step": i,
                    "action": action,
                    "observation": observation,
                    "belief": dict(zip(stratum.states, belief.tolist(), strict=True)),
                    **({"impossible": True} if result.impossible else {}),
                }
            )
        else:
            row = _fmt_belief(stratum.states, belief) if wide else "  ".join(f"{p:8.3f}" for p in belief)
            flag = "  (impossible under the model: kept the predicted belief)" if result.impossible else ""
            print(f"{i:>4}  {action:<12} {observation:<14} {row}{flag}")
    return 0


# --- simulate ---------------------------------------------------------------


def _policy(args: argparse.Namespace, model: Model) -> Policy:
    return (
        load_policy(args.policy, model, max_numbers=model_limits(args).table) if args.policy else default_policy(model)
    )


def outcome_json(text: str, outcome: TurnOutcome) -> dict[str, object]:
    return {
        "turn": outcome.turn,
        "observation": text,
        "strata": [
            {
                "name": r.stratum,
                "updated": r.updated,
                "belief": r.belief_dict(),
                "action": r.action,
                "value": r.value,
                **({"impossible": True} if r.impossible else {}),
            }
            for r in outcome.reports
        ],
        "action": outcome.action,
        "stratum": outcome.stratum,
        "value": outcome.value,
        **({"ignored": list(outcome.ignored)} if outcome.ignored else {}),
    }


def _check_turn(model: Model, number: int, text: str, evidence: dict[str, EvidenceValue]) -> None:
    """Refuse a bad turn before anything runs, naming the turn."""
    for modality, value in evidence.items():
        owners = [s for s in model.strata if modality in s.modalities]
        if not owners:
            known = sorted({m for s in model.strata for m in s.modalities})
            raise EvidenceError(
                f"turn {number} {text!r}: no stratum has modality {modality!r} (modalities: {', '.join(known)})"
            )
        for stratum in owners:
            try:
                resolve_evidence(stratum, {modality: value})
            except EvidenceError as exc:
                raise EvidenceError(f"turn {number} {text!r}: {exc}") from None


def simulate(args: argparse.Namespace) -> int:
    if args.plot:  # before the run, not after it
        from pepper_pomdp.plots import check_plot_path, require_matplotlib

        require_matplotlib()
        check_plot_path(args.plot)
    model = load_model_args(args)
    policy = _policy(args, model)
    turns = [(t, parse_turn(t)) for t in args.turns]
    for i, (text, evidence) in enumerate(turns, start=1):
        _check_turn(model, i, text, evidence)
    controller = StrataController(model, policy)
    width = max(len(t) for t, _ in turns)
    outcomes: list[dict[str, object]] = []
    if not args.json:
        print(f"{'turn':>4}  {'observation':<{width}}  {'stratum':<10} {'belief':<50} action (value)")
    for text, evidence in turns:
        outcome = controller.step(evidence)
        outcomes.append(outcome_json(text, outcome))
        if args.json:
            _dump(outcomes[-1])
            continue
        for k, r in enumerate(outcome.reports):
            lead = f"{outcome.turn:>4}  {text:<{width}}" if k == 0 else " " * (6 + width)
            belief = _fmt_belief(r.states, r.belief) if r.updated else "(no evidence this turn)"
            acts = r.stratum == outcome.stratum
            decision = f"-> {outcome.action} ({outcome.value:.3f})" if acts else ""
            flag = "  [impossible evidence: kept the predicted belief]" if r.impossible else ""
            print(f"{lead}  {r.stratum:<10} {belief:<50} {decision}{flag}".rstrip())
        if outcome.action is None:
            print(" " * (8 + width) + "(no action)")
        if outcome.ignored:
            print(" " * (8 + width) + f"(ignored, no active stratum listens to: {', '.join(outcome.ignored)})")
    if args.plot:
        from pepper_pomdp.plots import belief_trajectories

        written = belief_trajectories(outcomes, args.plot, title=f"{model.source}: {len(outcomes)} turns")
        print(f"wrote {written}", file=sys.stderr if args.json else sys.stdout)
    return 0


# --- train ------------------------------------------------------------------


def train_command(args: argparse.Namespace) -> int:
    # Settings and the output path are checked before the model is even read.
    learner = (
        QLearning(args.episodes, args.steps, args.alpha, args.epsilon, args.seed)
        if args.method == "qlearning"
        else None
    )
    check_output_path(args.output)
    model = load_model_args(args)
    with stop_on_signals() as stop:
        if learner is None:
            policy = solve_model(model, QMDP(), stop=stop)  # seconds at most
        else:
            total = args.episodes * len(model.strata)
            done = [0]  # episodes run, for the message if stopped
            counted: dict[str, int] = {}

            def count(p: Progress) -> None:
                new = p.done - counted.get(p.stratum, 0)
                counted[p.stratum] = p.done
                done[0] += new
                bar.update(new)

            with tqdm(total=total, unit="episode", disable=None if total >= 1000 else True, file=sys.stderr) as bar:
                policy = solve_model(model, learner, progress=count, stop=stop)
        save_policy(policy, args.output)  # stopped, its settings say by what
    if stop():
        after = f" after {done[0]} of {total} episodes" if learner is not None else ""
        print(
            f"stopped by {stop.name}{after}: wrote the best policy found so far to {args.output} ({args.method})",
            file=sys.stderr,
        )
        return stop.exit_status
    print(
        f"wrote {args.output}: {args.method} policy for {model.source} "
        f"({', '.join(s.name for s in model.strata)}; model {policy.model_hash[:19]}…)"
    )
    return 0


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """trace, simulate and train: the model and its policies, without a bus."""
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
    add_model_loading(p)
    p.add_argument("--json", action="store_true", help="one JSON object per step")
    p.set_defaults(handler=trace)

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
    p.add_argument(
        "--plot",
        metavar="FILE.png|FILE.svg",
        help="also draw each stratum's belief over the turns, with the actions taken "
        "(needs: pip install 'pepper-pomdp[plot]')",
    )
    p.set_defaults(handler=simulate)

    p = sub.add_parser(
        "train",
        help="learn a policy for a model and save it",
        description="Learn a policy (one Q table per stratum) and write it to a JSON file that records "
        "the model's content hash.",
    )
    p.add_argument("--model", help="model file (default: the paper's model)")
    p.add_argument("--method", choices=("qlearning", "qmdp"), default="qlearning")
    p.add_argument("--episodes", type=positive_int, default=2000, help="Q-learning episodes per stratum (default 2000)")
    p.add_argument("--steps", type=positive_int, default=50, help="steps per episode (default 50)")
    p.add_argument("--alpha", type=float, default=0.2, help="learning rate (default 0.2, as in the paper)")
    p.add_argument("--epsilon", type=float, default=0.1, help="exploration rate of ε-greedy (default 0.1)")
    p.add_argument("--seed", type=int, default=0)
    add_model_loading(p)
    p.add_argument("-o", "--output", required=True, metavar="POLICY", help="where to write the policy")
    p.set_defaults(handler=train_command)
