"""Who the view says serves each robot, and how many robots each service serves: without sockets."""

from __future__ import annotations

import json

from pepper_pomdp.schemas import ActionCommand, Handover, encode, keys
from pepper_pomdp.schemas.ownership import HANDOVER_WAIT, owner
from pepper_pomdp.view.fleet import Fleet
from pepper_pomdp.view.owners import MAX_SERVICE_ID, MAX_SERVICES, short_id

A, B = "a1b2c3d4e5f60718293a4b5c6d7e8f90", "0f1e2d3c4b5a69788796a5b4c3d2e1f0"


def command(robot: str, cid: str, service: str | None) -> bytes:
    return encode(ActionCommand(id=cid, robot=robot, turn=1, stratum="distance", action="Call", service=service))


def serving(fleet: Fleet, *robots: str) -> None:
    for robot in robots:
        fleet.on_alive(keys.alive(robot, "service"), True, now=1.0)


def test_with_sharing_services_each_robot_has_the_owner_rendezvous_hashing_gives_it() -> None:
    fleet = Fleet()
    robots = [f"r{i}" for i in range(20)]
    serving(fleet, *robots)
    assert fleet.on_member(keys.service_member(A), True, now=1.0)
    assert fleet.on_member(keys.service_member(B), True, now=1.0)
    summaries = {s["robot"]: s for s in fleet.summaries(robots, now=2.0)}
    for robot in robots:
        assert summaries[robot]["owner"] == owner(robot, [A, B])
        assert fleet.detail(fleet.robots[robot])["owner_from"] == "shared"
    counts = {s["service"]: s["robots"] for s in fleet.services()}
    assert counts == {x: sum(owner(r, [A, B]) == x for r in robots) for x in (A, B)}
    assert sum(counts.values()) == 20 and min(counts.values()) > 0
    assert {s["short"] for s in fleet.services()} == {A[:8], B[:8]} and short_id(A) == A[:8]


def test_when_a_sharing_service_goes_its_robots_show_the_one_left_and_their_summaries_change() -> None:
    fleet = Fleet()
    serving(fleet, "r1", "r2", "r3", "r4")
    fleet.on_member(keys.service_member(A), True, now=1.0)
    fleet.on_member(keys.service_member(B), True, now=1.0)
    before = {r: fleet.robots[r].summary_json(2.0, fleet.owner(fleet.robots[r])[0]) for r in fleet.robots}
    assert fleet.on_member(keys.service_member(B), False, now=1.0)
    assert not fleet.on_member(keys.service_member(B), False, now=1.0)  # already gone: nothing changed
    for robot in fleet.robots:
        assert json.loads(fleet.summaries_json([robot], 3.0))[0]["owner"] == A
        if owner(robot, [A, B]) == B:
            assert fleet.summaries_json([robot], 3.0) != b"[" + before[robot] + b"]"
    assert fleet.services() == [{"service": A, "short": A[:8], "robots": 4, "shared": True, "leaving": False}]


def test_without_sharing_tokens_the_owner_is_the_sender_of_the_last_command() -> None:
    fleet = Fleet()
    serving(fleet, "r1")
    assert fleet.owner(fleet.robots["r1"]) == (None, None)  # a single service that names itself nowhere
    fleet.on_sample(keys.command("r1"), command("r1", "c1", A), now=2.0)
    assert fleet.owner(fleet.robots["r1"]) == (A, "command")
    fleet.on_sample(keys.command("r1"), command("r1", "c2", B), now=3.0)
    assert fleet.summaries(["r1"], 3.0)[0]["owner"] == B
    assert fleet.services() == [{"service": B, "short": B[:8], "robots": 1, "shared": False, "leaving": False}]


def test_a_command_from_another_service_than_the_owner_shows_in_the_detail() -> None:
    fleet = Fleet()
    serving(fleet, "r1")
    fleet.on_member(keys.service_member(A), True, now=1.0)
    fleet.on_sample(keys.command("r1"), command("r1", "c1", B), now=2.0)
    detail = fleet.detail(fleet.robots["r1"])
    assert detail["owner"] == A and detail["owner_from"] == "shared" and detail["commanded_by"] == B


def test_a_robot_whose_service_token_went_is_served_by_nobody() -> None:
    fleet = Fleet()
    serving(fleet, "r1")
    fleet.on_member(keys.service_member(A), True, now=1.0)
    fleet.on_alive(keys.alive("r1", "service"), False, now=2.0)
    assert fleet.owner(fleet.robots["r1"]) == (None, None)
    assert fleet.services() == [{"service": A, "short": A[:8], "robots": 0, "shared": True, "leaving": False}]
    fleet.on_alive(keys.alive("r1", "service"), True, now=3.0)
    assert fleet.owner(fleet.robots["r1"]) == (A, "shared")
    assert fleet.services()[0]["robots"] == 1


def test_a_robot_seen_only_by_its_bridges_report_has_no_owner_however_many_share() -> None:
    """Waiting for room, say: the rule would give it an owner, but nobody serves it yet. Once a command
    is sent to it, someone does, token seen or not."""
    fleet = Fleet()
    fleet.on_member(keys.service_member(A), True, now=1.0)
    assert fleet.on_sample(keys.bridge_state("r1"), b'{"robot": "r1", "asr": "listening"}', now=1.0) == "r1"
    assert fleet.robots["r1"].service is None and fleet.owner(fleet.robots["r1"]) == (None, None)
    fleet.on_sample(keys.command("r1"), command("r1", "c1", A), now=2.0)
    assert fleet.owner(fleet.robots["r1"]) == (A, "shared")


def test_a_flood_of_forged_service_ids_is_bounded() -> None:
    fleet = Fleet(max_robots=50)
    for i in range(10 * MAX_SERVICES):
        fleet.on_member(keys.service_member(f"{i:032x}"), True, now=1.0)
    fleet.on_member(keys.service_member("f" * (MAX_SERVICE_ID + 1)), True, now=1.0)
    assert len(fleet.owners.sharing) == MAX_SERVICES
    assert fleet.counters["services_refused"] == 9 * MAX_SERVICES + 1
    fleet.on_member("pepper/@service/x/other", True, now=1.0)
    assert fleet.counters["unexpected_keys"] == 1
    # A sender per robot, each cut to its length: a command flood names no more services than robots.
    for i in range(200):
        robot = f"r{i % 60}"
        fleet.on_sample(keys.command(robot), command(robot, f"c{i}", f"{i:x}" * 100), now=2.0)
    assert len(fleet.robots) == 50
    assert all(len(v.commanded_by or "") <= MAX_SERVICE_ID for v in fleet.robots.values())
    assert len(fleet.services()) <= MAX_SERVICES


# --- hand-overs: the service finishing a turn keeps the robot until its Handover ---------------


def changing_hands(going: str, coming: str) -> str:
    """A robot that ``going`` serves alone and ``coming`` gets once it shares too."""
    return next(r for r in (f"r{i}" for i in range(100)) if owner(r, [going, coming]) == coming)


def handover(robot: str, previous: str, service: str) -> bytes:
    return encode(Handover(robot=robot, service=service, previous=previous, turn=4))


def test_a_robot_changing_hands_shows_its_old_owner_until_the_handover_comes_then_the_new_one() -> None:
    fleet = Fleet()
    robot = changing_hands(B, A)
    serving(fleet, robot)
    fleet.on_member(keys.service_member(B), True, now=1.0)
    fleet.on_sample(keys.command(robot), command(robot, "c1", B), now=2.0)  # its bridge obeys B
    view = fleet.robots[robot]
    assert fleet.owner(view) == (B, "shared")
    assert fleet.on_member(keys.service_member(A), True, now=3.0)  # A gets it, once B finished its turn
    assert fleet.summaries([robot], 3.1)[0]["owner"] == B
    detail = fleet.detail(view)
    assert (detail["owner"], detail["owner_from"], detail["handing_over"]) == (B, "shared", A)
    assert {s["service"]: s["robots"] for s in fleet.services()} == {A: 0, B: 1}
    before = fleet.summaries_json([robot], 3.2)
    assert fleet.on_sample(keys.handover(robot), handover(robot, B, A), now=3.5) == robot
    assert json.loads(fleet.summaries_json([robot], 3.5))[0]["owner"] == A
    assert fleet.summaries_json([robot], 3.5) != before
    assert fleet.detail(view)["owner"] == A and fleet.detail(view)["handing_over"] is None
    assert view.events[-1] | {"at": 0} == {
        "seq": view.events[-1]["seq"],
        "kind": "handover",
        "at": 0,
        "previous": B,
        "service": A,
        "turn": 4,
    }
    assert {s["service"]: s["robots"] for s in fleet.services()} == {A: 1, B: 0}
    assert fleet.counters["unexpected_keys"] == 0 and fleet.counters["undecodable"] == 0


def test_a_hand_over_nobody_finishes_ends_after_the_wait_and_the_view_is_told() -> None:
    fleet = Fleet()
    robot = changing_hands(B, A)
    serving(fleet, robot)
    fleet.on_member(keys.service_member(B), True, now=1.0)
    fleet.on_sample(keys.command(robot), command(robot, "c1", B), now=2.0)
    fleet.on_member(keys.service_member(A), True, now=10.0)
    assert fleet.tick(10.0 + HANDOVER_WAIT - 0.5) == []
    assert fleet.owner(fleet.robots[robot])[0] == B
    assert robot in fleet.tick(10.0 + HANDOVER_WAIT + 0.1)  # no message on the bus: the wait is over
    assert fleet.owner(fleet.robots[robot])[0] == A
    assert fleet.tick(10.0 + HANDOVER_WAIT + 1) == []  # told once


def test_a_leaving_service_keeps_its_robot_until_it_hands_it_over() -> None:
    fleet = Fleet()
    robot = next(r for r in (f"r{i}" for i in range(100)) if owner(r, [A, B]) == B)
    serving(fleet, robot)
    fleet.on_member(keys.service_member(A), True, now=1.0)
    fleet.on_member(keys.service_member(B), True, now=1.0)
    fleet.on_sample(keys.command(robot), command(robot, "c1", B), now=2.0)
    assert fleet.on_member(keys.service_leaving(B), True, now=5.0)
    assert fleet.detail(fleet.robots[robot])["owner"] == B
    assert fleet.detail(fleet.robots[robot])["handing_over"] == A
    assert [s for s in fleet.services() if s["service"] == B][0]["leaving"] is True
    fleet.on_sample(keys.handover(robot), handover(robot, B, A), now=5.5)
    assert fleet.owner(fleet.robots[robot]) == (A, "shared")
    fleet.on_member(keys.service_member(B), False, now=6.0)  # gone, its leaving token with it
    assert fleet.owners.leaving == set() and fleet.owners.sharing == {A}


def test_a_command_from_a_service_that_does_not_serve_the_robot_hands_nothing_over() -> None:
    """As its bridge drops such a command, the view does not take it for the owner."""
    fleet = Fleet()
    robot = changing_hands(B, A)
    serving(fleet, robot)
    fleet.on_member(keys.service_member(B), True, now=1.0)
    fleet.on_sample(keys.command(robot), command(robot, "c1", B), now=2.0)
    fleet.on_member(keys.service_member(A), True, now=3.0)
    fleet.on_sample(keys.command(robot), command(robot, "c2", A), now=3.1)  # too early: not obeyed
    assert fleet.detail(fleet.robots[robot])["owner"] == B and fleet.detail(fleet.robots[robot])["commanded_by"] == A
    # A hand-over from a service that did not serve it is no hand-over either.
    fleet.on_sample(keys.handover(robot), handover(robot, "c0ffee", A), now=3.2)
    assert fleet.owner(fleet.robots[robot])[0] == B


def test_a_bad_hand_over_is_counted_and_refused() -> None:
    fleet = Fleet()
    robot = changing_hands(B, A)
    serving(fleet, robot)
    fleet.on_member(keys.service_member(B), True, now=1.0)
    fleet.on_sample(keys.command(robot), command(robot, "c1", B), now=2.0)
    fleet.on_member(keys.service_member(A), True, now=3.0)
    assert fleet.on_sample(keys.handover(robot), b"not json", now=3.1) is None
    assert fleet.on_sample(keys.handover(robot), b'{"robot": "' + robot.encode() + b'"}', now=3.2) is None
    assert fleet.on_sample(keys.handover(robot), handover("other", B, A), now=3.3) is None  # not this robot's
    assert fleet.counters["undecodable"] == 3 and fleet.counters["unexpected_keys"] == 0
    assert "other" not in fleet.robots and fleet.owner(fleet.robots[robot])[0] == B


def test_a_flood_of_forged_leaving_tokens_is_bounded() -> None:
    fleet = Fleet()
    fleet.on_member(keys.service_member(A), True, now=1.0)
    for i in range(3 * MAX_SERVICES):
        fleet.on_member(keys.service_leaving(f"{i:032x}"), True, now=2.0)
    assert len(fleet.owners.leaving) == MAX_SERVICES
    assert fleet.counters["services_refused"] == 2 * MAX_SERVICES
    for i in range(3 * MAX_SERVICES):
        fleet.on_member(keys.service_leaving(f"{i:032x}"), False, now=3.0)
    assert fleet.owners.leaving == set() and fleet.owners.rule.members == {A}


def test_a_command_that_overtakes_its_senders_token_still_tells_who_serves_the_robot() -> None:
    """zenoh hands each key expression to a thread of its own: B's first command may come before B's token."""
    fleet = Fleet()
    robot = changing_hands(B, A)
    serving(fleet, robot)
    fleet.on_sample(keys.command(robot), command(robot, "c1", B), now=1.0)
    fleet.on_member(keys.service_member(B), True, now=1.1)
    fleet.on_member(keys.service_member(A), True, now=2.0)
    assert fleet.detail(fleet.robots[robot])["owner"] == B  # finishing its turn


def test_a_view_that_found_the_sharing_services_shows_a_robot_with_its_service_while_another_joins() -> None:
    """Asked on starting which services share (as a bridge asks), the view knows whom a robot is
    with before it has seen a command for it: when another service joins, the robot is shown with
    the one finishing its turn until that one hands it over, as the bridge obeys them."""
    robot = next(f"r{i}" for i in range(100) if owner(f"r{i}", [A]) == A and owner(f"r{i}", [A, B]) == B)
    fleet = Fleet()
    serving(fleet, robot)
    fleet.found_members([keys.service_member(A), "pepper/@service/x/elsewhere"])
    assert fleet.counters["unexpected_keys"] == 1
    assert not fleet.on_member(keys.service_member(A), True, now=1.0)  # the token found, arriving now
    assert fleet.on_member(keys.service_member(B), True, now=2.0)
    assert fleet.summaries([robot], now=2.5)[0]["owner"] == A
    fleet.on_sample(keys.handover(robot), encode(Handover(robot=robot, service=B, previous=A, turn=1)), now=2.6)
    assert fleet.summaries([robot], now=2.7)[0]["owner"] == B
