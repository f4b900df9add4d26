"""What the live view makes of the bus's messages: the fleet's state, without sockets."""

from __future__ import annotations

import json

import pytest

from pepper_pomdp.schemas import (
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    StratumBelief,
    encode,
    keys,
)
from pepper_pomdp.view.fleet import TROUBLE_MEMORY, Fleet, health_counters


def snapshot(robot: str, turn: int, action: str | None = "Call", command: str | None = None) -> bytes:
    return encode(
        BeliefSnapshot(
            robot=robot,
            turn=turn,
            action=action,
            acting_stratum="distance",
            value=44.9,
            command_id=command,
            strata=[
                StratumBelief(
                    name="distance",
                    belief={"None": 0.2, "Far": 0.7, "Near": 0.1},
                    updated=True,
                    action=action,
                    value=44.9,
                    runner_up="None",
                    runner_up_value=44.0,
                )
            ],
            evidence={"distance": "far", "emotion": {"sad": 0.8, "neutral": 0.2}},
            stamp=1.0,
        )
    )


def command(robot: str, cid: str, turn: int = 1, timeout: float | None = 5.0) -> bytes:
    return encode(ActionCommand(id=cid, robot=robot, turn=turn, stratum="distance", action="Call", timeout=timeout))


def result(cid: str, status: str, reason: str = "") -> bytes:
    return encode(ActionResult(id=cid, status=status, reason=reason))  # type: ignore[arg-type]


def test_a_turn_is_kept_whole_with_its_evidence_and_runner_up() -> None:
    fleet = Fleet()
    assert fleet.on_sample(keys.belief("r1"), snapshot("r1", 1), now=10.0) == "r1"
    [event] = fleet.robots["r1"].events
    assert event["kind"] == "turn" and event["turn"] == 1 and event["action"] == "Call"
    assert event["evidence"] == {"distance": "far", "emotion": {"sad": 0.8, "neutral": 0.2}}
    assert event["strata"][0]["runner_up"] == "None" and event["strata"][0]["runner_up_value"] == 44.0
    summary = fleet.robots["r1"].summary(10.0)
    assert (summary["turn"], summary["action"], summary["status"]) == (1, "Call", "ok")


def test_a_commands_statuses_follow_its_results_and_an_unanswered_one_is_lost() -> None:
    fleet = Fleet()
    fleet.on_sample(keys.command("r1"), command("r1", "c1", timeout=5.0), now=100.0)
    assert fleet.robots["r1"].status(100.0) == "acting"
    fleet.on_sample(keys.result("r1"), result("c1", "started"), now=100.5)
    fleet.on_sample(keys.result("r1"), result("c1", "done"), now=101.0)
    assert fleet.robots["r1"].status(101.0) == "ok"
    fleet.on_sample(keys.command("r1"), command("r1", "c2", turn=2, timeout=5.0), now=102.0)
    assert fleet.tick(106.9) == []  # not yet past its timeout
    assert fleet.tick(107.1) == ["r1"]
    statuses = [(e["id"], e["status"]) for e in fleet.robots["r1"].events if e["kind"] == "status"]
    assert statuses == [("c1", "started"), ("c1", "done"), ("c2", "lost")]
    assert fleet.robots["r1"].status(107.1) == "trouble"
    assert fleet.tick(107.1 + TROUBLE_MEMORY - 1) == []
    assert fleet.tick(107.1 + TROUBLE_MEMORY + 1) == ["r1"]  # its trouble is forgotten: the list is told
    assert fleet.robots["r1"].status(107.1 + TROUBLE_MEMORY + 1) == "ok"
    assert fleet.tick(200.0) == []  # lost once


def test_a_late_result_after_lost_still_shows_but_a_finished_command_does_not_change() -> None:
    fleet = Fleet()
    fleet.on_sample(keys.command("r1"), command("r1", "c1", timeout=1.0), now=0.0)
    fleet.tick(2.0)
    fleet.on_sample(keys.result("r1"), result("c1", "done"), now=3.0)
    fleet.on_sample(keys.result("r1"), result("c1", "failed", "again"), now=4.0)
    statuses = [e["status"] for e in fleet.robots["r1"].events if e["kind"] == "status"]
    assert statuses == ["lost", "done"]


def test_liveliness_changes_are_events_and_a_gone_bridge_is_down() -> None:
    fleet = Fleet()
    assert fleet.on_alive(keys.alive("r1", "service"), True, 1.0) == "r1"
    assert fleet.on_alive(keys.alive("r1", "service"), True, 1.5) is None  # no change
    fleet.on_alive(keys.alive("r1", "bridge"), True, 2.0)
    assert fleet.robots["r1"].status(2.0) == "ok"
    fleet.on_alive(keys.alive("r1", "bridge"), False, 3.0)
    assert fleet.robots["r1"].status(3.0) == "down"
    assert [(e["who"], e["up"]) for e in fleet.robots["r1"].events] == [
        ("service", True),
        ("bridge", True),
        ("bridge", False),
    ]


def test_health_reports_are_read_leniently_as_counters() -> None:
    payload = json.dumps(
        {"dropped": 3, "lost": 1, "queues": {"obs_dropped": 2, "depth": 7}, "note": "x", "ok": True, "list": [1, 2]}
    ).encode()
    assert health_counters(payload) == {"dropped": 3, "lost": 1, "queues.obs_dropped": 2, "queues.depth": 7}
    fleet = Fleet()
    fleet.on_sample("pepper/r1/state/health", payload, now=1.0)
    view = fleet.robots["r1"]
    assert view.health["dropped"] == 3 and view.drops() == 6  # dropped + lost + queues.obs_dropped
    assert view.summary(1.0)["drops"] == 6
    with pytest.raises(ValueError, match="JSON object"):
        health_counters(b"[1, 2]")


@pytest.mark.parametrize(
    "key, payload",
    [
        (keys.belief("r1"), b'{"robot": "r1"}'),  # missing fields
        (keys.belief("r1"), b"not json"),
        (keys.result("r1"), b'{"id": "c1", "status": "exploded"}'),
        ("pepper/r1/state/health", b'"a string"'),
    ],
)
def test_a_bad_payload_is_counted_and_changes_nothing(key: str, payload: bytes) -> None:
    fleet = Fleet()
    assert fleet.on_sample(key, payload, now=1.0) is None
    assert fleet.counters["undecodable"] == 1
    assert fleet.last_error is not None and key in fleet.last_error
    assert not fleet.robots["r1"].events


def test_keys_outside_the_bus_layout_are_counted() -> None:
    fleet = Fleet()
    assert fleet.on_sample("pepper/bad id/state/belief", snapshot("x", 1), now=1.0) is None
    assert fleet.on_sample("pepper/r1/state/somethingelse", b"{}", now=1.0) is None
    assert fleet.counters["unexpected_keys"] == 2


def turns_of(events: list[tuple[int, bytes]]) -> list[int]:
    return [json.loads(e)["turn"] for _, e in events]


def test_a_page_gets_every_event_after_its_cursor_or_the_whole_log_when_it_fell_behind() -> None:
    fleet = Fleet(max_events=5)
    for turn in range(1, 4):
        fleet.on_sample(keys.belief("r1"), snapshot("r1", turn), now=float(turn))
    view = fleet.robots["r1"]
    reset, events = view.since(0)
    assert not reset and [json.loads(e) for _, e in events] == view.events and [s for s, _ in events] == [1, 2, 3]
    reset, events = view.since(2)
    assert not reset and turns_of(events) == [3]
    assert view.since(3) == (False, [])
    for turn in range(4, 10):
        fleet.on_sample(keys.belief("r1"), snapshot("r1", turn), now=float(turn))
    reset, events = view.since(2)  # events 3 and 4 are gone
    assert reset and turns_of(events) == [5, 6, 7, 8, 9]


def test_the_number_of_robots_is_bounded() -> None:
    fleet = Fleet(max_robots=2)
    for robot in ("a", "b", "c"):
        fleet.on_sample(keys.belief(robot), snapshot(robot, 1), now=1.0)
    assert sorted(fleet.robots) == ["a", "b"]
    assert fleet.counters["robots_refused"] == 1


def test_a_command_known_only_from_its_snapshot_still_gets_its_statuses_and_can_be_lost() -> None:
    fleet = Fleet()
    fleet.on_sample(keys.belief("r1"), snapshot("r1", 1, command="c9"), now=0.0)
    assert fleet.robots["r1"].status(0.0) == "acting"
    fleet.on_sample(keys.result("r1"), result("c9", "started"), now=0.5)
    assert [e["action"] for e in fleet.robots["r1"].events if e["kind"] == "status"] == ["Call"]
    fleet.on_sample(keys.command("r1"), command("r1", "c9"), now=0.6)  # arriving late: shown, its status kept
    assert [e["id"] for e in fleet.robots["r1"].events if e["kind"] == "command"] == ["c9"]
    assert fleet.robots["r1"].status(0.6) == "acting"
    fleet.on_sample(keys.command("r1"), command("r1", "c9"), now=0.7)  # once
    assert [e["id"] for e in fleet.robots["r1"].events if e["kind"] == "command"] == ["c9"]
    assert fleet.tick(16.0) == ["r1"]
    assert [e["status"] for e in fleet.robots["r1"].events if e["kind"] == "status"] == ["started", "lost"]


def test_a_command_that_comes_after_its_results_is_still_shown_and_stays_done() -> None:
    # Each key expression reaches the view on a thread of its own, so a command and its
    # results, sent a moment apart, may be taken in either order.
    fleet = Fleet()
    fleet.on_sample(keys.result("r1"), result("c3", "started"), now=1.0)
    fleet.on_sample(keys.result("r1"), result("c3", "done"), now=1.0)
    fleet.on_sample(keys.command("r1"), command("r1", "c3", turn=4), now=1.0)
    [shown] = [e for e in fleet.robots["r1"].events if e["kind"] == "command"]
    assert (shown["id"], shown["action"], shown["turn"]) == ("c3", "Call", 4)
    assert fleet.robots["r1"].status(1.0) == "ok" and fleet.tick(100.0) == []  # done, never lost


def test_the_bridges_report_of_what_the_robot_hears_is_in_the_robots_detail() -> None:
    fleet = Fleet()
    deaf = {"robot": "r1", "asr": "deaf", "reason": "empty vocabulary", "missing_intents": ["greet"], "stamp": 1.0}
    assert fleet.on_sample(keys.bridge_state("r1"), json.dumps(deaf).encode(), now=1.0) == "r1"
    hearing = fleet.robots["r1"].detail()["hearing"]
    assert hearing["asr"] == "deaf" and hearing["missing_intents"] == ["greet"] and "stamp" not in hearing
    assert fleet.on_sample(keys.bridge_state("r1"), b'{"robot": "r1", "asr": "asleep"}', now=2.0) is None
    assert fleet.counters["undecodable"] == 1
    assert fleet.robots["r1"].detail()["hearing"]["asr"] == "deaf"


def big_snapshot(robot: str, turn: int, size: int) -> bytes:
    """A valid snapshot of about ``size`` bytes: one stratum with that many states' worth of belief."""
    states = max(1, size // 24)
    return encode(
        BeliefSnapshot(
            robot=robot,
            turn=turn,
            action="Call",
            strata=[StratumBelief(name="distance", belief={f"state{i:07d}": 1.0 / states for i in range(states)})],
        )
    )


def test_a_message_over_the_payload_cap_is_refused_unread_and_counted() -> None:
    fleet = Fleet(max_payload=4096)
    assert fleet.on_sample(keys.belief("r1"), big_snapshot("r1", 1, 8000), now=1.0) is None
    assert fleet.on_sample(keys.belief("r2"), b"", now=1.0, size=1 << 20) is None  # left behind by the bus
    assert fleet.counters["oversized"] == 2 and fleet.counters["undecodable"] == 0
    assert fleet.robots == {}  # not even the robots it names
    assert fleet.last_oversized == (keys.belief("r2"), 1 << 20)
    assert fleet.on_sample(keys.belief("r1"), big_snapshot("r1", 2, 3000), now=2.0) == "r1"


def test_a_robots_log_is_bounded_in_bytes_and_keeps_its_newest_event() -> None:
    fleet = Fleet(max_payload=70_000, robot_bytes=300_000, max_events=400)
    for turn in range(1, 41):
        fleet.on_sample(keys.belief("r1"), big_snapshot("r1", turn, 60_000), now=float(turn))
    view = fleet.robots["r1"]
    assert view.log_bytes == sum(len(e) for _, e in view.log) <= 300_000
    assert [json.loads(e)["turn"] for _, e in view.log][-1] == 40 and len(view.log) < 10
    reset, events = view.since(0)  # what a page that selects it is sent: bounded too
    assert reset and sum(len(e) for _, e in events) <= 300_000


def test_every_robots_log_together_is_bounded_by_its_share_of_the_total() -> None:
    fleet = Fleet(max_payload=70_000, robot_bytes=1_000_000, max_bytes=2_000_000)
    for robot in range(20):
        for turn in range(1, 11):
            fleet.on_sample(keys.belief(f"r{robot}"), big_snapshot(f"r{robot}", turn, 20_000), now=float(turn))
    assert fleet.share() == 100_000
    assert fleet.held() <= 2_000_000
    assert all(v.log_bytes <= 100_000 for v in fleet.robots.values())


def test_commands_never_answered_are_bounded_too() -> None:
    fleet = Fleet()
    for n in range(2000):
        fleet.on_sample(keys.command("r1"), command("r1", f"c{n}", timeout=1e9), now=1.0)
        fleet.on_sample(keys.result("r1"), result(f"x{n}", "started"), now=1.0)
    assert len(fleet.robots["r1"].commands) <= 256


def test_a_health_report_nested_deep_is_refused_without_recursing() -> None:
    fleet = Fleet()
    deep = b'{"a":' * 10_000 + b"1" + b"}" * 10_000  # under the payload cap
    assert fleet.on_sample("pepper/r1/state/health", deep, now=1.0) is None
    assert fleet.counters["undecodable"] == 1 and "nested deeper" in (fleet.last_error or "")
    many = json.dumps({f"c{i}": i for i in range(1000)}).encode()
    assert fleet.on_sample("pepper/r1/state/health", many, now=2.0) == "r1"
    assert len(fleet.robots["r1"].health) == 128


def test_the_fleet_lists_summaries_are_encoded_once_per_change() -> None:
    fleet = Fleet()
    fleet.on_sample(keys.belief("r1"), snapshot("r1", 1), now=1.0)
    first = fleet.robots["r1"].summary_json(1.0)
    assert fleet.robots["r1"].summary_json(1.5) is first
    fleet.on_sample(keys.belief("r1"), snapshot("r1", 2), now=2.0)
    assert json.loads(fleet.summaries_json(["r1", "nobody"], 2.0)) == [fleet.robots["r1"].summary(2.0)]
