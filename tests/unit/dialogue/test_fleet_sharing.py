"""Services sharing the robots, without a bus: who serves what, hand-over, and taking over a belief."""

from __future__ import annotations

import json

import pytest

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.fleet import Fleet, Hold, Publish, Release
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.sharing import TOKEN_LINGER
from pepper_pomdp.schemas import keys
from pepper_pomdp.schemas.ownership import HANDOVER_WAIT, owner
from tests.unit.dialogue.test_fleet import STAMP0, Item, bridge, obs

ROBOTS = [f"r{i}" for i in range(1, 9)]
A, B = "a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0", "b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1"


@pytest.fixture(scope="module")
def brain():
    return load_brain(parse_config(b'robots = ["*"]\n', "test.toml"))


def member(zid: str, alive: bool = True) -> Item:
    return Item("alive", keys.service_member(zid), alive=alive)


def sharing(brain, zid: str, robots: list[str] | str, members: tuple[str, ...] = ()) -> tuple[Fleet, list]:
    listed = json.dumps(robots) if isinstance(robots, list) else robots
    config = parse_config(f"robots = {listed}\n[fleet]\nshare = true\n".encode(), "test.toml")
    fleet = Fleet(
        config,
        brain[0],
        brain[1],
        robots=config.robots,
        clock=lambda: STAMP0,
        new_id=CommandIds(zid[:4]),
        limits=config.limits,
        share=True,
    )
    # Started beside the others 10 s ago: those robots nobody handed over it took when the wait ended.
    out = fleet.start(-10.0, service_id=zid, members=members)
    return fleet, out + fleet.tick(-10.0 + HANDOVER_WAIT)


def test_listed_robots_are_split_and_the_others_inputs_refused(brain) -> None:
    a, _ = sharing(brain, A, ROBOTS, (B,))
    b, _ = sharing(brain, B, ROBOTS, (A,))
    assert sorted(a.robots) == [r for r in ROBOTS if owner(r, (A, B)) == A]
    assert sorted(b.robots) == [r for r in ROBOTS if owner(r, (A, B)) == B]
    assert a.robots.keys().isdisjoint(b.robots.keys())
    theirs = next(iter(b.robots))
    a.handle([obs(theirs)], 1.0)
    assert a.refused["not_served"] == 1 and theirs not in a.robots


def test_a_service_leaving_hands_its_robots_over_with_their_last_belief(brain) -> None:
    a, _ = sharing(brain, A, ROBOTS, (B,))
    b, _ = sharing(brain, B, ROBOTS, (A,))
    robot = next(iter(b.robots))
    b.handle([bridge(robot)], 0.5)
    out = b.handle([obs(robot, {"band": "far"})], 1.0) + b.tick(5.0)
    command = next(json.loads(p.payload) for p in out if isinstance(p, Publish) and p.key == keys.command(robot))
    assert command["service"] == B
    snapshot = next(p.payload for p in out if isinstance(p, Publish) and p.key == keys.belief(robot))
    a.handle([Item("belief", keys.belief(robot), snapshot, size=len(snapshot)), bridge(robot)], 5.5)
    assert robot not in a.robots  # kept, not served
    out = a.handle([member(B, alive=False)], 6.0)
    assert sorted(a.robots) == ROBOTS and a.restored == 1
    assert Hold(keys.alive(robot, "service")) in out
    assert a.robots[robot].controller.turn == json.loads(snapshot)["turn"]
    assert a.robots[robot].bridge_alive  # its bridge was seen while another served it
    # and when b is back, it gets its robots again: a lets them go
    out = a.handle([member(B)], 7.0)
    assert robot not in a.robots and a.handed_over == len(b.robots)

    # its service token is held a moment longer, until the next service surely holds its own
    def token_released(actions: list) -> bool:
        return any(isinstance(x, Release) and keys.alive(robot, "service") in x.keys for x in actions)

    assert not token_released(out)
    assert not token_released(a.tick(7.0 + TOKEN_LINGER / 2)) and token_released(a.tick(7.0 + TOKEN_LINGER))


def test_robots_taken_on_the_fly_are_shared_too(brain) -> None:
    a, _ = sharing(brain, A, '["*"]', (B,))
    ours = next(r for r in ROBOTS if owner(r, (A, B)) == A)
    theirs = next(r for r in ROBOTS if owner(r, (A, B)) == B)
    a.handle([obs(ours), obs(theirs), bridge(theirs)], 1.0)
    assert list(a.robots) == [ours]
    a.handle([member(B, alive=False)], 2.0)
    assert sorted(a.robots) == sorted([ours, theirs])  # its bridge is up: taken at once
