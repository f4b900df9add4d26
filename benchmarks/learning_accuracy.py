"""How well `learn` recovers a known model from synthetic sessions, and how long it takes.

Run: .venv/bin/python benchmarks/learning_accuracy.py [--sessions N] [--restarts R]

The known model has the paper's structure and other numbers (users who tend
to stay, sensors of other accuracies: ``tests/support/models.py``). Its
synthetic users talk to the real dialogue; ``learn`` starts from the
paper's model. Printed: the mean absolute error of T and of Z against the
truth (the paper's, then the learned), per stratum and overall, the held-out
log-likelihood of the paper's and the learned model, and the times.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

import structlog

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from pepper_pomdp.config import parse_config  # noqa: E402
from pepper_pomdp.dialogue.sessions import episodes_of  # noqa: E402
from pepper_pomdp.dialogue.users import simulate  # noqa: E402
from pepper_pomdp.pomdp.io.model_file import load_model  # noqa: E402
from pepper_pomdp.pomdp.learn import Episode, learn, mean_absolute_error  # noqa: E402
from pepper_pomdp.pomdp.model import Model  # noqa: E402
from pepper_pomdp.pomdp.solvers import train  # noqa: E402
from tests.support.models import known_model  # noqa: E402


def one(model: Model, name: str) -> Model:
    return Model((model.stratum(name),))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sessions", type=int, default=500)
    parser.add_argument("--restarts", type=int, default=3)
    parser.add_argument("--strength", type=float, default=2.0)
    args = parser.parse_args()
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))

    config = parse_config(b"", "bench.toml")
    paper = load_model("paper")
    truth = known_model(paper)
    t0 = time.perf_counter()
    sessions = list(simulate(config, truth, train(truth, "qlearning", seed=0), sessions=args.sessions, seed=3))
    simulated = time.perf_counter() - t0
    labels: dict[tuple[str, int], dict[str, str]] = {}
    for s in sessions:
        for turn, stratum, state in s.labels:
            labels.setdefault((s.robot, turn), {})[stratum] = state
    episodes = [e for s in sessions for e in episodes_of(paper, s.messages, s.robot, labels)]
    unlabelled = [Episode(e.stratum, tuple(replace(s, state=None) for s in e.steps), e.source) for e in episodes]
    steps = {st.name: sum(len(e.steps) for e in episodes if e.stratum == st.name) for st in paper.strata}
    print(
        f"{args.sessions} synthetic sessions ({sum(s.turns for s in sessions)} turns; steps per stratum: "
        f"{', '.join(f'{k} {v}' for k, v in steps.items())}) simulated in {simulated:.1f} s"
    )
    print(
        f"  paper's model vs the truth: MAE T {mean_absolute_error(paper, truth, ('T',)):.3f}, "
        f"Z {mean_absolute_error(paper, truth, ('Z',)):.3f}, both {mean_absolute_error(paper, truth):.3f}"
    )
    for method, data in (("labelled", episodes), ("unlabelled", unlabelled)):
        t0 = time.perf_counter()
        learned = learn(paper, data, method=method, strength=args.strength, restarts=args.restarts)  # type: ignore[arg-type]
        took = time.perf_counter() - t0
        m = learned.model
        print(
            f"  {method:<10} in {took:5.1f} s: MAE T {mean_absolute_error(m, truth, ('T',)):.3f}, "
            f"Z {mean_absolute_error(m, truth, ('Z',)):.3f}, both {mean_absolute_error(m, truth):.3f}"
        )
        for r in learned.strata:
            print(
                f"      {r.stratum:<9} T {mean_absolute_error(one(m, r.stratum), one(truth, r.stratum), ('T',)):.3f} "
                f"Z {mean_absolute_error(one(m, r.stratum), one(truth, r.stratum), ('Z',)):.3f}   held-out "
                f"log-likelihood paper {r.held_out_before:9.1f}, learned {r.held_out_after:9.1f}"
                + (f"   ({r.iterations} iterations, start {r.restart + 1})" if method == "unlabelled" else "")
            )


if __name__ == "__main__":
    main()
