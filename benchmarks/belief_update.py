"""Per-update time of the belief update (equation 1), printed, not asserted.

Run: .venv/bin/python benchmarks/belief_update.py [--rounds N] [--batch N]
Reports the median and p99 of batches of single updates for the paper's
two strata and for hallway2.POMDP (92 states, when ../shared is present).

Then, for a fleet of 1,000 robots each taking one turn, the update and the
policy's choice per robot three ways: in plain floats (``PlainUpdater`` of
``pomdp.updaters``, the service's updater for small strata), through numpy
one robot at a time, and through numpy for all robots at once (their beliefs
as rows of one array, one call per step of the update, the work a vectorised
service would do per batch). Medians of 30 rounds, per robot.

Last, a whole turn of the strata controller on the paper's model (resolving
the evidence, the update, the choice, the reports), with each updater.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from pepper_pomdp.pomdp.belief import resolve_evidence, update, update_resolved
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.model import Model, Stratum
from pepper_pomdp.pomdp.policy import QTablePolicy
from pepper_pomdp.pomdp.solvers import default_policy
from pepper_pomdp.pomdp.strata import StrataController
from pepper_pomdp.pomdp.updaters import NumpyUpdater, PlainUpdater, updater_for

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "pomdp"
BATCH = 1000
ROUNDS = 30


def bench(label: str, stratum: Stratum, evidence: dict[str, object], rounds: int = ROUNDS, batch: int = BATCH) -> None:
    belief = stratum.b0.copy()
    resolved = resolve_evidence(stratum, evidence)  # type: ignore[arg-type]
    per_update: dict[str, list[float]] = {"pre-resolved": [], "with names": []}
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(batch):
            update_resolved(stratum, belief, 0, resolved)
        per_update["pre-resolved"].append((time.perf_counter() - t0) / batch)
        t0 = time.perf_counter()
        for _ in range(batch):
            update(stratum, belief, 0, evidence)  # type: ignore[arg-type]
        per_update["with names"].append((time.perf_counter() - t0) / batch)
    for kind, samples in per_update.items():
        samples.sort()
        median = statistics.median(samples) * 1e6
        p99 = samples[int(0.99 * (len(samples) - 1))] * 1e6
        print(
            f"{label:<34} {stratum.n_states:>4} states  {kind:<13} median {median:7.2f} µs   p99 of batch means {p99:7.2f} µs"
        )


def fleet(label: str, stratum: Stratum, modality: str, value: int, robots: int = 1000, rounds: int = ROUNDS) -> None:
    rng = np.random.default_rng(0)
    Q = rng.normal(size=(stratum.n_states, stratum.n_actions))
    policy = QTablePolicy(stratum.name, stratum.states, stratum.actions, Q)
    beliefs = rng.dirichlet(np.ones(stratum.n_states), size=robots)
    actions = rng.integers(stratum.n_actions, size=robots)
    updater = updater_for(stratum, policy)
    T, Z = np.asarray(stratum.T), stratum.modalities[modality].Z
    evidence = [(modality, value)]
    rows = [b.copy() for b in beliefs]

    def plain() -> None:
        assert isinstance(updater, PlainUpdater)
        for b, a in zip(rows, actions.tolist(), strict=True):
            post, _ = updater.weigh(updater.predict(b.tolist(), a), a, evidence)
            updater.choose(post)

    def numpy_each() -> None:
        for b, a in zip(rows, actions.tolist(), strict=True):
            policy.choose(update_resolved(stratum, b, a, evidence).belief)

    def numpy_all() -> None:
        B = np.stack(rows)  # gather the rows, as a batch would
        predicted = np.einsum("rs,rst->rt", B, T[actions])
        posterior = predicted * Z[actions, :, value]
        posterior /= posterior.sum(axis=1, keepdims=True)
        np.argmax(posterior @ Q, axis=1)
        list(posterior)  # and give each robot its row back

    ways = {"plain floats": plain, "numpy per robot": numpy_each, "numpy, all rows at once": numpy_all}
    if not isinstance(updater, PlainUpdater):
        del ways["plain floats"]
    for way, run in ways.items():
        samples = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            run()
            samples.append((time.perf_counter() - t0) / robots)
        print(
            f"{label:<34} {stratum.n_states:>4} states  {way:<24} median {statistics.median(samples) * 1e6:7.2f} µs per robot"
        )


def controller_turns(model: Model, turns: int = 2000, rounds: int = ROUNDS) -> None:
    """Whole turns of the controller on a mix of the paper's evidence, with each updater."""
    policy = default_policy(model)
    evidence: list[dict[str, object]] = [
        {"distance": "far"},
        {"distance": "near"},
        {"speech": "happy", "touch": "head"},
        {"emotion": [0.05, 0.02, 0.03, 0.05, 0.85]},
        {"speech": "greet"},
        {"distance": "near"},
    ]
    for way, updater in (("plain floats (default)", updater_for), ("numpy", NumpyUpdater)):
        samples = []
        for _ in range(rounds):
            controller = StrataController(model, policy, updater=updater)
            t0 = time.perf_counter()
            for _ in range(turns // len(evidence)):
                for ev in evidence:
                    controller.step(ev)  # type: ignore[arg-type]
            samples.append((time.perf_counter() - t0) / (turns // len(evidence) * len(evidence)))
        print(
            f"{'paper: controller turn':<34} {'':>11}  {way:<24} median {statistics.median(samples) * 1e6:7.2f} µs per turn"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=ROUNDS, help=f"rounds of each measure (default {ROUNDS})")
    parser.add_argument("--batch", type=int, default=BATCH, help=f"updates per batch (default {BATCH})")
    args = parser.parse_args()
    rounds, batch = args.rounds, args.batch
    paper = load_model()
    print(f"numpy {np.__version__}; {rounds} batches of {batch} updates each")
    bench("paper: distance (1 modality)", paper.stratum("distance"), {"distance": "far"}, rounds, batch)
    bench(
        "paper: dialogue (speech + touch)",
        paper.stratum("dialogue"),
        {"speech": "happy", "touch": "head"},
        rounds,
        batch,
    )
    bench(
        "paper: dialogue (soft emotion)",
        paper.stratum("dialogue"),
        {"emotion": [0.05, 0.02, 0.03, 0.05, 0.85]},
        rounds,
        batch,
    )
    hallway2 = SHARED / "hallway2.POMDP"
    if hallway2.exists():
        stratum = load_model(hallway2).top
        bench("hallway2.POMDP", stratum, {"obs": stratum.modalities["obs"].values[0]}, rounds, batch)
    else:
        print(f"hallway2.POMDP skipped: {hallway2} is absent")
    print("a fleet of 1,000 robots, one turn each: update and choice")
    fleet("paper: distance", paper.stratum("distance"), "distance", 0, rounds=rounds)
    fleet("paper: dialogue", paper.stratum("dialogue"), "speech", 0, rounds=rounds)
    if hallway2.exists():
        fleet("hallway2.POMDP", load_model(hallway2).top, "obs", 0, rounds=rounds)
    print("the strata controller, one turn")
    controller_turns(paper, rounds=rounds)


if __name__ == "__main__":
    main()
