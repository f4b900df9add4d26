"""The solver subcommands: ``solve`` (a point-based policy) and ``evaluate`` (its simulated return)."""

from __future__ import annotations

import argparse
import sys
from types import TracebackType

import msgspec
from tqdm import tqdm

from pepper_pomdp.cli.offline import check_output_path, load_model_args, model_strata
from pepper_pomdp.cli.options import (
    add_model_loading,
    model_limits,
    non_negative_int,
    positive_float,
    positive_int,
)
from pepper_pomdp.cli.stopping import stop_on_signals
from pepper_pomdp.errors import PolicyError
from pepper_pomdp.pomdp.io.policy_file import load_policy, save_policy
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.pomdp.simulate import evaluate, trace_episode
from pepper_pomdp.pomdp.solvers import QMDP, PointBased, Progress, solve_model

__all__ = ["add_commands", "evaluate_command", "solve_command"]


#: Steps of the first episode that evaluate --plot draws.
PLOTTED_STEPS = 50


def solve_command(args: argparse.Namespace) -> int:
    model = load_model_args(args)
    strata = model_strata(model, args.stratum)
    check_output_path(args.output)
    if args.plot:  # before the run, not after it
        from pepper_pomdp.plots import check_plot_path, require_matplotlib

        require_matplotlib()
        check_plot_path(args.plot)
    solver = PointBased(time_limit=args.time_limit, precision=args.precision, max_trials=args.max_trials)
    with stop_on_signals() as stop, _Display(args.quiet) as display:
        # The time limit is for the whole model: solve_model shares it among the strata.
        policy = solve_model(model, solver, strata=strata, time_limit=args.time_limit, progress=display.show, stop=stop)
        save_policy(policy, args.output)
    solved = policy.strata
    if stop():
        print(
            f"stopped by {stop.name}: wrote the best policy found so far to {args.output} "
            f"({solver.name}, {', '.join(solved)})",
            file=sys.stderr,
        )
        return stop.exit_status
    print(
        f"wrote {args.output}: {solver.name} policy for {model.source} "
        f"({', '.join(solved)}; model {policy.model_hash[:19]}…)"
    )
    if args.plot:
        from pepper_pomdp.plots import solver_bounds

        print(f"wrote {solver_bounds(display.bounds, args.plot, title=f'{model.source}: bounds at b0')}")
    return 0


class _Display:
    """The search as it goes: a bar per stratum on stderr, its bounds at b0 on stdout when it is done,
    and every report's bounds kept for ``--plot``."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.bounds: dict[str, list[tuple[float, float, float]]] = {}
        self._bar: tqdm | None = None

    def __enter__(self) -> _Display:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, tb: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.close()

    def show(self, p: Progress) -> None:
        self.bounds.setdefault(p.stratum, []).append((p.elapsed, p.lower, p.upper))
        if self._bar is None:
            self._bar = tqdm(
                total=round(p.time_limit, 1),
                unit="s",
                desc=p.stratum,
                file=sys.stderr,
                disable=True if self.quiet else None,
                bar_format="{desc}: {n:.1f}/{total:.1f} s |{bar:20}| {postfix}",
            )
        bar = self._bar
        bar.n = min(round(p.elapsed, 1), bar.total)
        bar.set_postfix_str(f"lower {p.lower:.5g}  upper {p.upper:.5g}  gap {p.gap:.3g}  vectors {p.vectors}")
        if p.final:
            bar.close()
            self._bar = None
            print(f"{p.stratum}: value at b0 in [{p.lower:.6g}, {p.upper:.6g}] (gap {p.gap:.3g}), {p.vectors} vectors")


def evaluate_command(args: argparse.Namespace) -> int:
    from pepper_pomdp.cli.progress import Progress

    model = load_model_args(args)
    strata = model_strata(model, args.stratum)
    if args.policy == "random":
        policy: Policy | None = None
    elif args.policy == "qmdp":
        policy = solve_model(model, QMDP())
    else:
        policy = load_policy(args.policy, model, max_numbers=model_limits(args).table)
    if args.plot:  # before the run, not after it
        from pepper_pomdp.plots import check_plot_path, require_matplotlib

        require_matplotlib()
        check_plot_path(args.plot)
    results = []
    episodes: dict[str, list[dict[str, object]]] = {}
    for stratum in strata:
        if policy is not None and stratum.name not in policy.strata:
            raise PolicyError(f"{args.policy}: no policy for stratum {stratum.name!r}")
        acting = None if policy is None else policy[stratum.name]
        with Progress(f"evaluate {stratum.name}", args.episodes, "episodes") as shown:
            result = evaluate(
                stratum, acting, episodes=args.episodes, horizon=args.horizon, seed=args.seed, progress=shown.update
            )
        if args.plot:
            episodes[stratum.name] = trace_episode(
                stratum, acting, horizon=min(args.horizon, PLOTTED_STEPS), seed=args.seed
            )
        results.append({"stratum": stratum.name, **result.as_dict()})
        if not args.json:
            print(
                f"{stratum.name}: mean discounted return {result.mean:.4f} ± {result.ci95:.4f} "
                f"(95% CI, {result.episodes} episodes of {result.horizon} steps, seed {result.seed})"
            )
    if args.json:
        sys.stdout.write(msgspec.json.encode({"policy": args.policy, "strata": results}).decode() + "\n")
    if args.plot:
        _plot_episodes(episodes, args.plot, args.policy)
    return 0


def _plot_episodes(episodes: dict[str, list[dict[str, object]]], path: str, policy: str) -> None:
    """The first simulated episode of each stratum (one file per stratum when there are several)."""
    from pepper_pomdp.plots import belief_trajectories, check_plot_path

    target = check_plot_path(path)
    for name, steps in episodes.items():
        out = target if len(episodes) == 1 else target.with_name(f"{target.stem}-{name}{target.suffix}")
        written = belief_trajectories(steps, out, title=f"{name} under {policy}: the first episode, {len(steps)} steps")
        print(f"wrote {written}", file=sys.stderr)


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """solve and evaluate: a point-based policy and the simulated return of any policy."""
    p = sub.add_parser(
        "solve",
        help="compute a point-based (SARSOP-like) policy for a model",
        description="Compute alpha-vector policies for every stratum of a model (TOML, .pomdp or .pomdpx) by "
        "point-based search between a lower and an upper bound on the value, and write them in APPL/SARSOP's "
        "XML policy format. Stops at the time limit, or when the gap at the start belief is under the precision.",
    )
    p.add_argument("model", help="model file (.toml, .pomdp, .pomdpx), or 'paper'")
    p.add_argument("-o", "--output", required=True, metavar="POLICY", help="where to write the policy (XML)")
    p.add_argument(
        "--time-limit",
        type=positive_float,
        default=60.0,
        metavar="S",
        help="seconds for the whole model, shared among its strata (default 60)",
    )
    p.add_argument(
        "--precision",
        type=positive_float,
        default=1e-3,
        metavar="E",
        help="stop when the gap at b0 is at most this (default 0.001)",
    )
    p.add_argument(
        "--max-trials",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="stop after N search trials per stratum, for runs that repeat exactly (default: no limit)",
    )
    p.add_argument("--stratum", help="solve this stratum only (default: every stratum)")
    add_model_loading(p)
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument(
        "--plot",
        metavar="FILE.png|FILE.svg",
        help="also draw each stratum's lower and upper bounds over time (needs matplotlib: the plot extra)",
    )
    p.set_defaults(handler=solve_command)

    p = sub.add_parser(
        "evaluate",
        help="simulated mean discounted return of a policy on a model, with a 95%% confidence interval",
        description="Simulate a policy (a Q-table JSON file, an alpha-vector XML file, SARSOP's own output, or "
        "'random' or 'qmdp') on each stratum of a model, each on its own from its b0, as SARSOP's pomdpsim does: act on "
        "the belief, collect the reward, move, observe (every modality), update. Prints the mean discounted "
        "return and its 95% confidence interval.",
    )
    p.add_argument("model", help="model file (.toml, .pomdp, .pomdpx), or 'paper'")
    p.add_argument(
        "policy",
        help="policy file, 'random' for a uniformly random action each step, or 'qmdp' for QMDP computed on the spot",
    )
    p.add_argument("--episodes", type=positive_int, default=2000, help="simulated episodes (default 2000)")
    p.add_argument("--horizon", type=positive_int, default=100, help="steps per episode (default 100)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stratum", help="evaluate this stratum only (default: every stratum)")
    add_model_loading(p)
    p.add_argument("--json", action="store_true", help="one JSON object with every stratum's result")
    p.add_argument(
        "--plot",
        metavar="FILE.png|FILE.svg",
        help=f"also draw the first episode's beliefs and actions (at most {PLOTTED_STEPS} steps; one file "
        "per stratum when there are several: FILE-STRATUM.svg; needs matplotlib: the plot extra)",
    )
    p.set_defaults(handler=evaluate_command)
