"""Who the view says serves each robot, and how many robots each service serves: without sockets."""

from __future__ import annotations

import json

from pepper_pomdp.schemas import ActionCommand, encode, keys
from pepper_pomdp.schemas.ownership import owner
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
    assert fleet.on_member(keys.service_member(A), True) and fleet.on_member(keys.service_member(B), True)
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
    fleet.on_member(keys.service_member(A), True)
    fleet.on_member(keys.service_member(B), True)
    before = {r: fleet.robots[r].summary_json(2.0, fleet.owner(fleet.robots[r])[0]) for r in fleet.robots}
    assert fleet.on_member(keys.service_member(B), False)
    assert not fleet.on_member(keys.service_member(B), False)  # already gone: nothing changed
    for robot in fleet.robots:
        assert json.loads(fleet.summaries_json([robot], 3.0))[0]["owner"] == A
        if owner(robot, [A, B]) == B:
            assert fleet.summaries_json([robot], 3.0) != b"[" + before[robot] + b"]"
    assert fleet.services() == [{"service": A, "short": A[:8], "robots": 4, "shared": True}]


def test_without_sharing_tokens_the_owner_is_the_sender_of_the_last_command() -> None:
    fleet = Fleet()
    serving(fleet, "r1")
    assert fleet.owner(fleet.robots["r1"]) == (None, None)  # a single service that names itself nowhere
    fleet.on_sample(keys.command("r1"), command("r1", "c1", A), now=2.0)
    assert fleet.owner(fleet.robots["r1"]) == (A, "command")
    fleet.on_sample(keys.command("r1"), command("r1", "c2", B), now=3.0)
    assert fleet.summaries(["r1"], 3.0)[0]["owner"] == B
    assert fleet.services() == [{"service": B, "short": B[:8], "robots": 1, "shared": False}]


def test_a_command_from_another_service_than_the_owner_shows_in_the_detail() -> None:
    fleet = Fleet()
    serving(fleet, "r1")
    fleet.on_member(keys.service_member(A), True)
    fleet.on_sample(keys.command("r1"), command("r1", "c1", B), now=2.0)
    detail = fleet.detail(fleet.robots["r1"])
    assert detail["owner"] == A and detail["owner_from"] == "shared" and detail["commanded_by"] == B


def test_a_robot_whose_service_token_went_is_served_by_nobody() -> None:
    fleet = Fleet()
    serving(fleet, "r1")
    fleet.on_member(keys.service_member(A), True)
    fleet.on_alive(keys.alive("r1", "service"), False, now=2.0)
    assert fleet.owner(fleet.robots["r1"]) == (None, None)
    assert fleet.services() == [{"service": A, "short": A[:8], "robots": 0, "shared": True}]
    fleet.on_alive(keys.alive("r1", "service"), True, now=3.0)
    assert fleet.owner(fleet.robots["r1"]) == (A, "shared")
    assert fleet.services()[0]["robots"] == 1


def test_a_robot_seen_only_by_its_bridges_report_has_no_owner_however_many_share() -> None:
    """Waiting for room, say: the rule would give it an owner, but nobody serves it yet. Once a command
    is sent to it, someone does, token seen or not."""
    fleet = Fleet()
    fleet.on_member(keys.service_member(A), True)
    assert fleet.on_sample(keys.bridge_state("r1"), b'{"robot": "r1", "asr": "listening"}', now=1.0) == "r1"
    assert fleet.robots["r1"].service is None and fleet.owner(fleet.robots["r1"]) == (None, None)
    fleet.on_sample(keys.command("r1"), command("r1", "c1", A), now=2.0)
    assert fleet.owner(fleet.robots["r1"]) == (A, "shared")


def test_a_flood_of_forged_service_ids_is_bounded() -> None:
    fleet = Fleet(max_robots=50)
    for i in range(10 * MAX_SERVICES):
        fleet.on_member(keys.service_member(f"{i:032x}"), True)
    fleet.on_member(keys.service_member("f" * (MAX_SERVICE_ID + 1)), True)
    assert len(fleet.owners.sharing) == MAX_SERVICES
    assert fleet.counters["services_refused"] == 9 * MAX_SERVICES + 1
    fleet.on_member("pepper/@service/x/other", True)
    assert fleet.counters["unexpected_keys"] == 1
    # A sender per robot, each cut to its length: a command flood names no more services than robots.
    for i in range(200):
        robot = f"r{i % 60}"
        fleet.on_sample(keys.command(robot), command(robot, f"c{i}", f"{i:x}" * 100), now=2.0)
    assert len(fleet.robots) == 50
    assert all(len(v.commanded_by or "") <= MAX_SERVICE_ID for v in fleet.robots.values())
    assert len(fleet.services()) <= MAX_SERVICES
