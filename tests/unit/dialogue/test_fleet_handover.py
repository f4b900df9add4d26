"""Robots changing hands between sharing services at a turn boundary, without a bus.

Two fleets see the same inputs, as two services on one bus do; what one publishes
(snapshots, hand-overs) is given to the other as the bus would.
"""

from __future__ import annotations

import json

import pytest

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.fleet import Fleet, Hold, Publish
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.schemas import encode, keys
from pepper_pomdp.schemas.ownership import ALONE_GRACE, HAND_OVER_BY, HANDOVER_WAIT, owner
from tests.unit.dialogue.test_fleet import STAMP0, Item

A, B = "a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0", "b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1b1"
ROBOTS = [f"r{i}" for i in range(1, 13)]
MOVING = next(r for r in ROBOTS if owner(r, (A, B)) == B)  # A's alone, B's once B shares


@pytest.fixture(scope="module")
def brain():
    return load_brain(parse_config(b'robots = ["*"]\n', "test.toml"))


def fleet(brain, zid: str, members: tuple[str, ...] | None = ()) -> Fleet:
    config = parse_config(f"robots = {json.dumps(ROBOTS)}\n[fleet]\nshare = true\n".encode(), "test.toml")
    f = Fleet(config, brain[0], brain[1], robots=config.robots, clock=lambda: STAMP0, new_id=CommandIds(zid[:4]),
              limits=config.limits, share=True)  # fmt: skip
    f.start(0.0, service_id=zid, members=members)
    return f


def reading(robot: str, modality: str, body: dict[str, object], stamp: float, seq: int) -> Item:
    payload = json.dumps({**body, "stamp": stamp, "seq": seq}).encode()
    return Item("obs", keys.observation(robot, modality), payload, arrival=stamp, size=len(payload))


def member(zid: str, kind: str = "shared", alive: bool = True) -> Item:
    key = keys.service_member(zid) if kind == "shared" else keys.service_leaving(zid)
    return Item("alive", key, alive=alive)


def bus(out: list) -> list[Item]:
    """What the other service receives of ``out``: snapshots and hand-overs."""
    kinds = {"belief": "belief", "owner": "handover"}
    return [
        Item(kinds[p.key.rsplit("/", 1)[1]], p.key, p.payload, size=len(p.payload))
        for p in out
        if isinstance(p, Publish) and p.key.rsplit("/", 1)[1] in kinds
    ]


def commands(out: list, robot: str) -> list[dict]:
    return [json.loads(p.payload) for p in out if isinstance(p, Publish) and p.key == keys.command(robot)]


def test_a_robot_mid_act_changes_hands_once_its_turn_is_over_and_no_reading_is_lost_or_weighed_twice(brain) -> None:
    a = fleet(brain, A)
    assert MOVING in a.robots
    t = STAMP0
    a_out = a.handle([reading(MOVING, "distance", {"band": "near"}, t, 1)], 1.0)  # Speak to
    # "Hello." opens a turn; B starts sharing while A has not yet decided it.
    a_out += a.handle([reading(MOVING, "speech", {"text": "hello"}, t + 1.0, 2)], 2.0)
    b = fleet(brain, B, members=(A,))
    a_out += a.handle([member(B)], 2.1)
    assert MOVING in a.robots and MOVING not in b.robots  # A finishes the act first
    # a pat 0.5 s after the words joins A's act; B keeps it, not knowing yet whose it is
    pat = reading(MOVING, "touch", {"part": "head"}, t + 1.5, 3)
    a_out += a.handle([pat], 2.5)
    b_out = b.handle([pat], 2.5)
    assert commands(b_out, MOVING) == [] and b.refused["not_served"] == 0
    a_out += a.tick(2.6)  # decided (Greet ...), then committed once nothing can join
    a_out += a.tick(5.0)
    handover = next(json.loads(p.payload) for p in a_out if isinstance(p, Publish) and p.key == keys.handover(MOVING))
    assert handover["service"] == B and handover["previous"] == A and handover["taken_until"] == t + 1.5
    assert MOVING not in a.robots and a.handed_over == sum(1 for r in ROBOTS if owner(r, (A, B)) == B)
    said_by_a = commands(a_out, MOVING)
    # a face after the hand-over reaches both: only B answers it, from A's last belief
    face = reading(MOVING, "emotion", {"label": "sad"}, t + 4.0, 4)
    b_out = b.handle(bus(a_out), 5.1) + b.handle([face], 5.2)
    assert a.handle([face], 5.2) == [] and a.refused["not_served"] == 1
    b_out += b.tick(6.0) + b.tick(9.0)
    assert MOVING in b.robots and b.taken_over == a.handed_over
    said_by_b = commands(b_out, MOVING)
    assert [c["action"] for c in said_by_a] == ["Speak to", "Greet"]
    # the pat joined A's act after its decision: weighed into the snapshot B continues from
    assert "touch" in handover["snapshot"]["evidence"]
    assert [c["action"] for c in said_by_b] == ["Cheer"]
    assert said_by_b[0]["turn"] == said_by_a[-1]["turn"] + 1 and said_by_b[0]["service"] == B


def test_a_robot_changes_hands_at_once_between_turns_and_by_force_when_its_turn_does_not_end(brain) -> None:
    a = fleet(brain, A)
    out = a.handle([member(B)], 1.0)
    assert MOVING not in a.robots and a.handed_over == len([r for r in ROBOTS if owner(r, (A, B)) == B])
    assert any(isinstance(p, Publish) and p.key == keys.handover(MOVING) for p in out)
    # back to A alone (B died), then B again while a command is under way: let go by force
    a.handle([member(B, alive=False)], 2.0)
    assert MOVING in a.robots
    a.handle([Item("alive", keys.alive(MOVING, "bridge"))], 2.0)
    a.handle([reading(MOVING, "distance", {"band": "far"}, STAMP0 + 3.0, 1)], 3.0)  # Call, no result comes
    a.handle([member(B)], 3.0)
    assert MOVING in a.robots
    deadline = a.next_deadline()
    assert deadline is not None and deadline <= 3.0 + HAND_OVER_BY  # (the tokens of those handed over go before)
    a.tick(3.0 + HAND_OVER_BY / 2)
    assert MOVING in a.robots
    assert a.next_deadline() == pytest.approx(3.0 + HAND_OVER_BY)
    a.tick(3.0 + HAND_OVER_BY)
    assert MOVING not in a.robots


def test_a_service_that_stops_hands_everything_over_and_the_other_takes_each_robot_once(brain) -> None:
    a = fleet(brain, A)
    b = fleet(brain, B, members=(A,))
    b.handle(bus(a.handle([member(B)], 0.5)), 0.6)
    mine = sorted(b.robots)
    assert mine and not set(mine) & a.robots.keys()
    out = b.leave(1.0)
    assert Hold(keys.service_leaving(B)) in out and b.gone
    a.handle([member(B, "leaving")], 1.01)
    assert not set(mine) & a.robots.keys()  # B still serves them until it says so
    a.handle(bus(out), 1.02)
    a.handle([member(B, "leaving", alive=False), member(B, alive=False)], 1.05)  # B's session closes
    assert sorted(a.robots) == sorted(ROBOTS) and a.taken_over == len(mine)


def test_the_last_service_to_share_that_stops_lets_its_robots_go_and_takes_none_back(brain) -> None:
    """A stops with nobody else sharing (a service starting beside it not seen yet): it lets every
    robot go, and a robot's next reading does not make it serve that robot again while its tokens
    stand, so it is gone at once (it used to serve and command robots it had let go, against a bridge
    that obeys the next service, and stay for the hand-over wait)."""
    a = fleet(brain, A)
    out = a.leave(1.0)
    assert Hold(keys.service_leaving(A)) in out and a.gone
    out = a.handle([reading(MOVING, "distance", {"band": "far"}, STAMP0 + 1.1, 1)], 1.1)
    assert a.gone and MOVING not in a.robots and commands(out, MOVING) == []


def test_robots_a_hung_service_never_hands_over_are_taken_when_the_wait_is_over(brain) -> None:
    b = fleet(brain, B)
    assert sorted(b.robots) == sorted(ROBOTS)
    a = fleet(brain, A, members=(B,))  # starts beside B, which will hand nothing over
    assert not a.robots
    mine = sorted(r for r in ROBOTS if owner(r, (A, B)) == A)
    robot = mine[0]
    a.handle([reading(robot, "distance", {"band": "far"}, STAMP0 + 0.2, 1)], 0.2)  # kept meanwhile
    assert a.next_deadline() == pytest.approx(HANDOVER_WAIT)
    out = a.tick(HANDOVER_WAIT)
    assert sorted(a.robots) == mine
    assert [c["action"] for c in commands(out, robot)] == ["Call"]  # the reading kept is answered


@pytest.mark.parametrize("timer_first", [True, False], ids=["the timer first", "a reading first"])
def test_what_was_kept_for_a_robot_is_weighed_however_its_wait_ends(brain, timer_first: bool) -> None:
    """The wait for a hung service's hand-over ends with the timer or with the robot's next reading,
    whichever the loop runs first: either way the reading kept meanwhile is answered."""
    a = fleet(brain, A, members=(B,))  # B serves every robot, hangs, and hands nothing over
    robot = sorted(r for r in ROBOTS if owner(r, (A, B)) == A)[0]
    a.handle([reading(robot, "distance", {"band": "far"}, STAMP0 + 0.2, 1)], 0.2)  # kept meanwhile
    out = a.tick(HANDOVER_WAIT) if timer_first else []
    out += a.handle([reading(robot, "distance", {"metres": 0.8}, STAMP0 + HANDOVER_WAIT, 2)], HANDOVER_WAIT)
    out += a.tick(HANDOVER_WAIT + 0.1)
    assert [c["action"] for c in commands(out, robot)] == ["Call", "Speak to"]


def test_a_snapshot_carries_the_last_action_of_a_stratum_that_did_not_act_on_its_turn(brain) -> None:
    """The person steps back while the dialogue runs: that turn gives no action, and the snapshot the
    service publishes keeps each stratum's last action (Greet, Speak to) for a service that takes over."""
    a = fleet(brain, A)
    t = STAMP0
    out = a.handle([reading(MOVING, "distance", {"band": "far"}, t, 1)], 1.0)
    out += a.handle([reading(MOVING, "distance", {"band": "near"}, t + 1.0, 2)], 2.0)
    out += a.handle([reading(MOVING, "speech", {"text": "hello"}, t + 2.0, 3)], 3.0)
    out += a.tick(5.0)
    out += a.handle([reading(MOVING, "distance", {"band": "far"}, t + 5.0, 4)], 6.0)
    out += a.tick(9.0)
    snapshots = [json.loads(p.payload) for p in out if isinstance(p, Publish) and p.key == keys.belief(MOVING)]
    assert [c["action"] for c in commands(out, MOVING)] == ["Call", "Speak to", "Greet"]
    last = snapshots[-1]
    assert last.get("action") is None
    assert {s["name"]: s.get("last_action") for s in last["strata"]} == {"distance": "Speak to", "dialogue": "Greet"}


@pytest.mark.parametrize("fetched", [True, False], ids=["snapshots fetched on joining", "none fetched"])
def test_a_robot_of_a_service_that_dies_just_after_another_joins_continues_from_its_belief(
    brain, fetched: bool
) -> None:
    """B joins; A dies before its robot has another turn, so B never heard that robot's snapshot.
    With the snapshots A gave when B joined, B continues the dialogue; without, it starts from b0."""
    staying = next(r for r in ROBOTS if owner(r, (A, B)) == A)  # A's before and after B joins
    a = fleet(brain, A)
    t = STAMP0
    a.handle([reading(staying, "distance", {"band": "far"}, t, 1)], 1.0)
    out = a.handle([reading(staying, "distance", {"band": "near"}, t + 1.0, 2)], 2.0)
    assert [c["action"] for c in commands(out, staying)] == ["Speak to"]
    config = parse_config(f"robots = {json.dumps(ROBOTS)}\n[fleet]\nshare = true\n".encode(), "test.toml")
    b = Fleet(config, brain[0], brain[1], robots=config.robots, clock=lambda: STAMP0, new_id=CommandIds(B[:4]),
              limits=config.limits, share=True)  # fmt: skip
    if fetched:
        replies = [(keys.belief(s.robot), encode(s), A) for s in a.served_snapshots()]
        assert b.keep_fetched([*replies, ("pepper/not a robot/state/belief", b"{}", A)]) == len(replies)
    b.start(3.0, service_id=B, members=(A,))
    b.handle(bus(a.handle([member(B)], 3.1)), 3.2)  # A hands over what B gets now; it keeps ``staying``
    assert staying not in b.robots
    b.handle([member(A, alive=False)], 3.5)  # A is killed, within B's joining wait
    if fetched:  # A answered for it: B knows it was A's, and adopts it at once
        assert staying in b.robots
    else:  # nobody said whose it was: B waits until none of those it joined is left
        assert staying not in b.robots and b.next_deadline() == pytest.approx(3.5 + ALONE_GRACE)
        b.tick(3.5 + ALONE_GRACE)
        assert staying in b.robots  # taken: nobody else is left to serve it
    out = b.handle([reading(staying, "speech", {"text": "hello"}, t + 4.0, 3)], 4.0)
    out += b.tick(6.0)
    if fetched:
        assert b.robots[staying].controller.turn == 3
        assert [c["action"] for c in commands(out, staying)] == ["Greet"]
    else:  # from b0, turn 1: only the distance stratum listens, and words are not its evidence
        assert b.robots[staying].controller.turn == 1
        assert commands(out, staying) == []


def test_a_snapshot_heard_by_another_continues_a_robot_whose_service_died_before_it_could_answer(brain) -> None:
    """A served a robot and died as C joined beside B; B only heard that robot's snapshots. Given
    them (marked heard: they say nothing of who serves it), C continues the robot's dialogue from
    the latest, not from b0; a snapshot from the robot's own service would win over them."""
    c_id = "c2" * 16
    staying = next(r for r in ROBOTS if owner(r, (A, B)) == A and owner(r, (B, c_id)) == c_id)
    a = fleet(brain, A)
    t = STAMP0
    a.handle([reading(staying, "distance", {"band": "far"}, t, 1)], 1.0)
    out = a.handle([reading(staying, "distance", {"band": "near"}, t + 1.0, 2)], 2.0)
    b = fleet(brain, B, members=(A,))
    b.handle(bus(out), 2.1)
    assert [r for r, _ in b.heard_snapshots()] == [staying]
    (latest,) = [payload for _, payload in b.heard_snapshots()]
    stale = json.loads(latest)
    stale.update(turn=1, stamp=stale["stamp"] - 5.0)
    config = parse_config(f"robots = {json.dumps(ROBOTS)}\n[fleet]\nshare = true\n".encode(), "test.toml")
    c = Fleet(config, brain[0], brain[1], robots=config.robots, clock=lambda: STAMP0, new_id=CommandIds("c2c2"),
              limits=config.limits, share=True)  # fmt: skip
    key = keys.belief(staying)
    assert c.keep_fetched([(key, latest, None), (key, json.dumps(stale).encode(), None)]) == 1
    c.start(3.0, service_id=c_id, members=(B,))
    c.handle([member(A, alive=False)], 3.1)
    assert staying not in c.robots  # nobody said A served it: C waits out its joining wait
    c.tick(3.0 + HANDOVER_WAIT)
    assert c.robots[staying].controller.turn == 2  # continued from the latest heard, not from b0
    # A snapshot from the robot's service wins over what was heard, whatever the order.
    d = Fleet(config, brain[0], brain[1], robots=config.robots, clock=lambda: STAMP0, new_id=CommandIds("d3d3"),
              limits=config.limits, share=True)  # fmt: skip
    assert d.keep_fetched([(key, latest, None), (key, json.dumps(stale).encode(), A)]) == 1
    assert json.loads(d._fetched[staying])["turn"] == 1


def test_a_service_that_cannot_tell_whom_it_joined_serves_only_what_it_is_handed(brain) -> None:
    """Its query for the members went unanswered: the others' tokens are yet to be read, and it
    takes nothing before their hand-overs or the end of its wait."""
    a = fleet(brain, A)
    b = fleet(brain, B, members=None)
    assert sorted(a.robots) == sorted(ROBOTS) and not b.robots
    b.handle([member(A)], 0.1)
    b.handle(bus(a.handle([member(B)], 0.2)), 0.3)
    assert sorted(b.robots) == sorted(r for r in ROBOTS if owner(r, (A, B)) == B)
