"""CPU per observation in the service's own Python: ``Fleet.handle`` over 1,000 robots, no bus.

What one process spends on an observation before zenoh's share: decoding, the
turn, the belief update, the policy, the command and the snapshot (a turn), or
the refusal of another service's robot's observation and the keeping of its
snapshot (sharing). To compare two versions of the code, run it on each in
turn, several times, in one sitting; quote the medians and their ratio.

    .venv/bin/python benchmarks/turn_cpu.py            # every case, 7 rounds
    .venv/bin/python benchmarks/turn_cpu.py --rounds 3 --case turn --batch 10

Cases:

- ``turn``: a distance band that changes ("far", then "none") on each robot in
  turn, every observation a turn with its command and snapshot, in batches of
  ``--batch`` observations of as many robots (the drainer hands the fleet what
  came in one go: a batch of 1 at low rates, tens under load);
- ``dialogue``: the paper's dialogue turns (speech, then a pat joining it) on
  robots already near, each turn with its command and snapshot;
- ``refused``: observations of robots another sharing service serves;
- ``snapshot``: that service's belief snapshots, kept for failover.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import msgspec  # noqa: E402

from pepper_pomdp.brain import load_brain  # noqa: E402
from pepper_pomdp.config import ServiceConfig  # noqa: E402
from pepper_pomdp.dialogue.fleet import Fleet  # noqa: E402
from pepper_pomdp.dialogue.ids import CommandIds  # noqa: E402
from pepper_pomdp.runtime.bus import Inbound  # noqa: E402
from pepper_pomdp.runtime.logs import configure_logging  # noqa: E402
from pepper_pomdp.schemas import keys  # noqa: E402

ROBOTS = 1000
STAMP0 = 1_800_000_000.0
BANDS = (b'{"band": "far"}', b'{"band": "none"}')


class Clock:
    """A simulated monotonic clock, and Unix time that follows it."""

    def __init__(self) -> None:
        self.now = 0.0

    def unix(self) -> float:
        return STAMP0 + self.now


def fleet(clock: Clock, robots: list[str], *, share: bool = False) -> Fleet:
    config = msgspec.structs.replace(ServiceConfig(), robots=robots)
    model, policy = load_brain(config)[:2]
    return Fleet(
        config,
        model,
        policy,
        robots=config.robots,
        clock=clock.unix,
        new_id=CommandIds("bench"),
        limits=config.limits,
        share=share,
    )


def item(kind: str, key: str, payload: bytes, clock: Clock) -> Inbound:
    return Inbound(kind, key, payload, None, clock.unix(), size=len(payload))


def measure(step: Callable[[], int], seconds: float) -> tuple[float, int]:
    """µs per observation of ``step`` (it returns how many it handled) run for ``seconds``, and how many."""
    handled, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        handled += step()
    return elapsed / handled * 1e6, handled


def commands(f: Fleet) -> int:
    return sum(r.counts["commands"] for r in f.robots.values())


def case_turn(batch: int) -> tuple[Callable[[], int], Fleet]:
    clock = Clock()
    robots = [f"r{i:04d}" for i in range(ROBOTS)]
    f = fleet(clock, robots)
    f.start(clock.now)
    obs_keys = [keys.observation(r, "distance") for r in robots]
    state = {"i": 0}

    def step() -> int:
        i = state["i"]
        items = []
        for _ in range(batch):
            items.append(item("obs", obs_keys[i % ROBOTS], BANDS[(i // ROBOTS) % 2], clock))
            i += 1
        state["i"] = i
        clock.now += 0.001
        f.handle(items, clock.now)
        return batch

    return step, f


def case_dialogue(batch: int) -> tuple[Callable[[], int], Fleet]:
    """Words with a pat, robot after robot: each act a turn of the dialogue stratum."""
    clock = Clock()
    robots = [f"r{i:04d}" for i in range(ROBOTS)]
    f = fleet(clock, robots)
    f.start(clock.now)
    for r in robots:  # near: the dialogue stratum is entered
        f.handle([item("obs", keys.observation(r, "distance"), b'{"metres": 0.8}', clock)], clock.now)
    clock.now += 5.0
    f.tick(clock.now)
    speech = [keys.observation(r, "speech") for r in robots]
    touch = [keys.observation(r, "touch") for r in robots]
    words = [b'{"text": "Hello.", "confidence": 0.9}', b'{"text": "thank you", "confidence": 0.9}']
    pat = b'{"part": "head"}'
    state = {"i": 0}

    def step() -> int:
        i = state["i"]
        items = []
        for _ in range(batch):
            r = i % ROBOTS
            items.append(item("obs", speech[r], words[(i // ROBOTS) % 2], clock))
            items.append(item("obs", touch[r], pat, clock))
            i += 1
        state["i"] = i
        clock.now += 2.0  # every turn's window is over by the next
        f.handle(items, clock.now)
        f.tick(clock.now)
        return 2 * batch

    return step, f


def shared_pair() -> tuple[Fleet, Clock, list[str]]:
    """A sharing service beside another (``b…``): the robots the other serves, once split."""
    clock = Clock()
    robots = [f"r{i:04d}" for i in range(ROBOTS)]
    f = fleet(clock, robots, share=True)
    me, other = "a" * 32, "b" * 32
    f.start(clock.now, service_id=me, members=[])
    f.handle([item("alive", keys.service_member(other), b"", clock)], clock.now)
    clock.now += 10.0
    f.tick(clock.now)
    theirs = [r for r in robots if r not in f.robots]
    return f, clock, theirs


def case_refused(batch: int) -> tuple[Callable[[], int], Fleet]:
    f, clock, theirs = shared_pair()
    obs_keys = [keys.observation(r, "distance") for r in theirs]
    state = {"i": 0}

    def step() -> int:
        i = state["i"]
        items = [item("obs", obs_keys[(i + j) % len(theirs)], BANDS[j % 2], clock) for j in range(batch)]
        state["i"] = i + batch
        clock.now += 0.001
        f.handle(items, clock.now)
        return batch

    return step, f


def case_snapshot(batch: int) -> tuple[Callable[[], int], Fleet]:
    f, clock, theirs = shared_pair()
    belief_keys = [keys.belief(r) for r in theirs]
    payload = b'{"robot": "r0000", "turn": 3, "strata": []}'
    state = {"i": 0}

    def step() -> int:
        i = state["i"]
        items = [item("belief", belief_keys[(i + j) % len(theirs)], payload, clock) for j in range(batch)]
        state["i"] = i + batch
        clock.now += 0.001
        f.handle(items, clock.now)
        return batch

    return step, f


CASES = {"turn": case_turn, "dialogue": case_dialogue, "refused": case_refused, "snapshot": case_snapshot}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", choices=sorted(CASES), action="append", help="(default: every case)")
    parser.add_argument("--batch", type=int, action="append", help="observations per batch (default: 1 and 10)")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--seconds", type=float, default=0.5, help="per round")
    args = parser.parse_args()
    configure_logging("json", "warning")
    batches = args.batch or [1, 10]
    print(f"µs per observation, median of {args.rounds} rounds of {args.seconds} s, {ROBOTS} robots")
    for name in args.case or list(CASES):
        for batch in batches:
            step, f = CASES[name](batch)
            measure(step, args.seconds)  # warm: every robot made, every key parsed
            gc.collect()
            made = commands(f)
            rounds = [measure(step, args.seconds) for _ in range(args.rounds)]
            per = statistics.median(r[0] for r in rounds)
            handled = sum(r[1] for r in rounds)
            print(
                f"  {name:9s} batch {batch:3d}  {per:6.2f} µs  (min {min(r[0] for r in rounds):.2f},"
                f" max {max(r[0] for r in rounds):.2f})  commands per observation"
                f" {(commands(f) - made) / handled:.2f}"
            )


if __name__ == "__main__":
    main()
