"""The point-based solver on the standard benchmarks: bounds over time and simulated return, printed.

Run: .venv/bin/python benchmarks/solver.py [--time-limit 60] [--episodes 2000] [NAME ...]

For each model (tiger-grid, hallway, hallway2, Tag, RockSample_7_8 from
../shared/data/pomdp; a missing file is skipped with a note) it solves with
the time limit, prints the bounds at b0 reached at 10, 30 and 60 s, then
simulates the policy and a uniformly random policy (2,000 episodes of 100
steps, as SARSOP's pomdpsim counts) and prints the mean discounted return
with its 95% CI, and (policy − random) / (SARSOP − random) against SARSOP's
figures measured with 60 s on this kind of machine. The machine is shared:
times and so the bounds reached are noisy; compare figures from one run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from pepper_pomdp.errors import PepperPomdpError
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.simulate import evaluate
from pepper_pomdp.pomdp.solvers import PointBased, Progress

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "pomdp"
#: File, and SARSOP's simulated return with 60 s (mean discounted return over 2,000 episodes).
MODELS = {
    "tiger-grid": ("tiger-grid.POMDP", 2.32),
    "hallway": ("hallway.POMDP", 1.01),
    "hallway2": ("hallway2.POMDP", 0.51),
    "Tag": ("TagAvoid.pomdp", -5.80),
    "RockSample_7_8": ("pomdpx/RockSample_7_8.pomdpx", 21.5),
}
MARKS = (10.0, 30.0, 60.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(MODELS), metavar="NAME")
    parser.add_argument("--time-limit", type=float, default=60.0)
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--horizon", type=int, default=100)
    args = parser.parse_args()
    marks = [m for m in MARKS if m <= args.time_limit] or [args.time_limit]
    print(f"time limit {args.time_limit:g} s; {args.episodes} episodes of {args.horizon} steps; seed 0")
    print(
        f"{'model':<15} {'bounds at ' + ', '.join(f'{m:g}' for m in marks) + ' s':<60} "
        f"{'policy':>16} {'random':>16} {'SARSOP':>7} {'ratio':>6}"
    )
    for name in args.names:
        filename, sarsop = MODELS[name]
        path = SHARED / filename
        if not path.is_file():
            print(f"{name:<15} skipped: {path} is absent")
            continue
        try:
            model = load_model(path, normalise=True, max_states=20000)
        except PepperPomdpError as exc:
            print(f"{name:<15} cannot load: {exc}")
            continue
        stratum = model.top
        seen: dict[float, Progress] = {}
        last: list[Progress] = []

        def record(p: Progress, seen: dict[float, Progress] = seen, last: list[Progress] = last) -> None:
            last[:] = [p]
            for m in marks:
                if p.elapsed >= m - 0.5 and m not in seen:
                    seen[m] = p

        started = time.monotonic()
        policy = PointBased(time_limit=args.time_limit).solve(stratum, progress=record)
        solve_time = time.monotonic() - started
        for m in marks:  # stopped early (precision reached): the last bounds stand
            seen.setdefault(m, last[0])
        bounds = "  ".join(f"[{seen[m].lower:.3f}, {seen[m].upper:.3f}]" for m in marks)
        mine = evaluate(stratum, policy, episodes=args.episodes, horizon=args.horizon, seed=0)
        random = evaluate(stratum, None, episodes=args.episodes, horizon=args.horizon, seed=0)
        ratio = (mine.mean - random.mean) / (sarsop - random.mean)
        print(
            f"{name:<15} {bounds:<60} {mine.mean:>8.3f} ± {mine.ci95:<5.3f} {random.mean:>8.3f} ± {random.ci95:<5.3f}"
            f" {sarsop:>7.2f} {ratio:>6.3f}   ({solve_time:.0f} s, {len(policy.vectors)} vectors)",
            flush=True,
        )


if __name__ == "__main__":
    main()
