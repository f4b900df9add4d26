"""Rendezvous hashing: who serves a robot when several services share the robots."""

from __future__ import annotations

from collections import Counter

from pepper_pomdp.schemas.ownership import owner, weight

ROBOTS = [f"r{i}" for i in range(3000)]
INSTANCES = ["7a1f0c9e2b3d4f56", "0c4d9e8f7a6b5c41", "e3f2a1b0c9d8e7f6"]


def split(instances: list[str]) -> dict[str, str | None]:
    return {r: owner(r, instances) for r in ROBOTS}


def test_every_process_computes_the_same_owner_whatever_the_order() -> None:
    assert weight("a", "r1") == 0x6DB31DE7507D4484  # a fixed hash, not Python's salted hash()
    assert split(INSTANCES) == split(list(reversed(INSTANCES)))
    assert owner("r1", []) is None
    assert owner("r1", ["only"]) == "only"


def test_the_robots_are_split_evenly() -> None:
    counts = Counter(split(INSTANCES).values())
    assert set(counts) == set(INSTANCES)
    share = len(ROBOTS) / len(INSTANCES)
    assert all(abs(n - share) < 0.1 * share for n in counts.values()), counts


def test_an_instance_leaving_moves_only_its_own_robots() -> None:
    before = split(INSTANCES)
    after = split(INSTANCES[:2])
    moved = [r for r in ROBOTS if before[r] != after[r]]
    assert moved and all(before[r] == INSTANCES[2] for r in moved)
    assert len(moved) == sum(1 for o in before.values() if o == INSTANCES[2])


def test_an_instance_joining_takes_about_its_share_and_nothing_else_moves() -> None:
    before = split(INSTANCES[:2])
    after = split(INSTANCES)
    moved = [r for r in ROBOTS if before[r] != after[r]]
    assert all(after[r] == INSTANCES[2] for r in moved)
    assert abs(len(moved) - len(ROBOTS) / 3) < 0.1 * len(ROBOTS) / 3
