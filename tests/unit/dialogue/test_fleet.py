"""The fleet without a bus, on a simulated clock: admission, the cap, expiry, health."""

from __future__ import annotations

import json

import pytest

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.fleet import Action, Expect, Fleet, Hold, Publish, Release
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.schemas import RobotHealth, ServiceHealth, decoder_for, keys
from tests.support.samples import STAMP0, Item


def obs(robot: str, body: dict[str, object] | None = None, modality: str = "distance") -> Item:
    payload = json.dumps(body or {"band": "far"}).encode()
    return Item("obs", keys.observation(robot, modality), payload, size=len(payload))


def bridge(robot: str, alive: bool = True) -> Item:
    return Item("alive", keys.alive(robot, "bridge"), alive=alive)


@pytest.fixture(scope="module")
def brain():
    config = parse_config(b'robots = ["*"]\n', "test.toml")
    return load_brain(config)[0:2]


def fleet_of(brain, robots: str = '["*"]', limits: str = "") -> Fleet:
    config = parse_config(f"robots = {robots}\n[limits]\n{limits}\n".encode(), "test.toml")
    model, policy = brain
    return Fleet(
        config,
        model,
        policy,
        robots=config.robots,
        clock=lambda: STAMP0,
        new_id=CommandIds("t"),
        limits=config.limits,
    )


def actions(out: list[Action]) -> list[str]:
    """Publications as "put robot/channel/name", the rest as "hold key" / "expect n" / "release robot"."""
    said = []
    for a in out:
        if isinstance(a, Publish):
            said.append("put " + a.key.removeprefix("pepper/"))
        elif isinstance(a, Hold):
            said.append("hold " + a.key.removeprefix("pepper/"))
        elif isinstance(a, Expect):
            said.append(f"expect {keys.robot_of(a.keys[0])}")
        elif isinstance(a, Release):
            said.append(f"release {keys.robot_of(a.keys[0])}")
    return said


def commands(out: list[Action]) -> list[str]:
    return [json.loads(a.payload)["action"] for a in out if isinstance(a, Publish) and a.key.endswith("/cmd/action")]


def test_a_robot_is_served_on_its_first_input_with_its_token_and_keys_and_a_call(brain) -> None:
    fleet = fleet_of(brain)
    out = fleet.handle([obs("r1")], now=10.0)
    assert actions(out)[:2] == ["hold r1/alive/service", "expect r1"]
    assert commands(out) == ["Call"]
    assert actions(fleet.handle([obs("r1", {"band": "none"})], now=10.5))[0] == "put r1/cmd/action"  # no second hold


def test_a_flood_of_made_up_ids_fills_the_cap_but_never_keeps_out_a_robot_with_a_bridge(
    brain,
) -> None:
    fleet = fleet_of(brain, limits="robots = 3\nlog_interval = 60")
    fleet.start(0.0, service_id="abc")
    for n in range(10):
        fleet.handle([obs(f"made-up-{n}")], now=1.0 + n)
    assert sorted(fleet.robots) == ["made-up-0", "made-up-1", "made-up-2"]
    assert fleet.refused["robot_cap"] == 7 and fleet.waiting == 7
    # Observations of the real robot before its bridge is up: refused like the flood's, counted.
    assert fleet.handle([obs("real")], now=20.0) == []
    assert fleet.refused["robot_cap"] == 8
    fleet.handle([obs("made-up-0", {"band": "none"})], now=21.0)  # heard again: made-up-1 is now the oldest
    out = fleet.handle([bridge("real")], now=22.0)
    assert actions(out) == ["release made-up-1", "hold real/alive/service", "expect real"]
    assert "real" in fleet.robots and fleet.robots["real"].bridge_alive and fleet.evicted == 1
    assert commands(fleet.handle([obs("real")], now=23.0)) == ["Call"]
    # The made-up id let go waits with the others; it cannot come back while the flood holds the room.
    assert fleet.handle([obs("made-up-1")], now=24.0) == [] and "made-up-1" not in fleet.robots
    health = [a for a in fleet.housekeep(25.0) if isinstance(a, Publish) and a.key == keys.service_health("abc")]
    (state,) = [decoder_for(ServiceHealth).decode(a.payload) for a in health]
    assert (state.served, state.bridged, state.cap, state.evicted) == (3, 1, 3, 1)
    assert state.waiting == 8 and state.refused["robot_cap"] == 9


def test_robots_with_bridges_wait_when_bridges_fill_the_cap_and_come_in_as_room_frees(
    brain,
) -> None:
    fleet = fleet_of(brain, limits="robots = 2\nidle_expiry = 10")
    fleet.handle([bridge("a"), bridge("b"), bridge("c")], now=1.0)
    assert sorted(fleet.robots) == ["a", "b"] and fleet.waiting == 1 and fleet.evicted == 0
    fleet.handle([bridge("a", alive=False)], now=2.0)  # a's bridge went: a may expire now
    assert actions(fleet.housekeep(5.0)) == []
    out = fleet.housekeep(12.0)  # a idle for 10 s: forgotten, and c, waiting with its bridge up, comes in
    assert actions(out) == ["release a", "hold c/alive/service", "expect c"]
    assert sorted(fleet.robots) == ["b", "c"] and fleet.robots["c"].bridge_alive and fleet.waiting == 0
    assert fleet.expired == 1
    # A bridge that went while it waited is not admitted.
    fleet.handle([bridge("d"), bridge("d", alive=False)], now=13.0)
    fleet.handle([bridge("b", alive=False)], now=14.0)
    fleet.housekeep(30.0)
    assert sorted(fleet.robots) == ["c"]


def test_listed_robots_are_served_from_the_start_and_never_expire_nor_are_let_go(brain) -> None:
    fleet = fleet_of(brain, robots='["*", "r1"]', limits="robots = 1\nidle_expiry = 5")
    assert actions(fleet.start(0.0)) == ["hold r1/alive/service", "expect r1"]
    fleet.handle([obs("x")], now=1.0)
    fleet.handle([bridge("y")], now=1.5)  # takes x's place, not r1's
    assert sorted(fleet.robots) == ["r1", "y"] and fleet.evicted == 1
    fleet.handle([bridge("y", alive=False)], now=2.0)
    fleet.housekeep(100.0)
    assert sorted(fleet.robots) == ["r1"] and fleet.expired == 1


def test_only_listed_robots_without_the_wildcard(brain) -> None:
    fleet = fleet_of(brain, robots='["r1"]')
    fleet.start(0.0)
    assert fleet.handle([obs("r2"), bridge("r3")], now=1.0) == []
    assert sorted(fleet.robots) == ["r1"] and fleet.refused["not_served"] == 2 and fleet.waiting == 0


def test_invalid_keys_are_counted_and_never_served(brain) -> None:
    fleet = fleet_of(brain)
    out = fleet.handle(
        [
            Item("obs", "pepper/*/obs/distance", b"{}"),
            Item("alive", "pepper/a b/alive/bridge"),
            Item("result", "elsewhere"),
        ],
        now=1.0,
    )
    assert out == [] and fleet.robots == {} and fleet.refused["invalid_key"] == 3


def test_health_says_what_changed_at_most_once_per_interval(brain) -> None:
    fleet = fleet_of(brain, limits="health_interval = 1.0")
    fleet.start(0.0, service_id="zid1")
    fleet.handle([obs("r1"), obs("r1", {"band": 3})], now=1.0)  # one invalid reading
    first = fleet.housekeep(1.5)
    keys_put = sorted(a.key for a in first if isinstance(a, Publish))
    assert keys_put == [keys.service_health("zid1"), keys.health("r1")]
    (health,) = [
        decoder_for(RobotHealth).decode(a.payload)
        for a in first
        if isinstance(a, Publish) and a.key == keys.health("r1")
    ]
    assert health.dropped["invalid"] == 1 and health.observations == 1 and not health.bridge_alive
    fleet.handle([obs("r1", {"band": 4})], now=1.7)
    assert fleet.housekeep(2.0) == []  # within the interval
    assert [a.key for a in fleet.housekeep(2.6) if isinstance(a, Publish)] == [keys.health("r1")]
    assert fleet.housekeep(10.0) == []  # nothing changed


def test_deadlines_close_turns_on_a_simulated_clock(brain) -> None:
    fleet = fleet_of(brain)
    fleet.handle([obs("r1")], now=0.0)
    assert fleet.next_deadline() is None
    fleet.handle([obs("r1", {"text": "hello"}, "speech")], now=1.0)  # the words open a window
    deadline = fleet.next_deadline()
    assert deadline is not None and deadline > 1.0
    assert fleet.tick(deadline - 0.01) == []
    (closed,) = fleet.tick(deadline)  # the turn closes at its deadline: its belief snapshot
    assert isinstance(closed, Publish) and closed.key == keys.belief("r1") and json.loads(closed.payload)["turn"] == 2
    assert fleet.next_deadline() is None
