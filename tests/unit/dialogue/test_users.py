"""Synthetic users talking to the real dialogue, and a recorded dialogue checked by replaying it."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.replay_check import check
from pepper_pomdp.dialogue.users import SyntheticSession, simulate
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.pomdp.policy import Policy, QTablePolicy
from pepper_pomdp.schemas import keys


@pytest.fixture(scope="module")
def brain():
    config = parse_config(b"", "test.toml")
    return config, *load_brain(config)


@pytest.fixture(scope="module")
def sessions(brain) -> list[SyntheticSession]:
    return list(simulate(*brain, sessions=40, seed=5))


def entries(sessions: list[SyntheticSession]) -> list[tuple[float, str, bytes]]:
    return [m for s in sessions for m in s.messages]


def test_every_user_turn_is_one_service_turn_and_every_step_is_labelled(sessions: list[SyntheticSession]) -> None:
    assert sum(s.mismatches for s in sessions) == 0
    for s in sessions:
        snapshots = [json.loads(p) for _, k, p in s.messages if k == keys.belief(s.robot)]
        assert len(snapshots) == s.turns
        stepped = {(b["turn"], x["name"]) for b in snapshots for x in b["strata"] if x.get("updated")}
        assert {(turn, stratum) for turn, stratum, _ in s.labels} == stepped


def test_sessions_look_like_a_robot_and_its_users(sessions: list[SyntheticSession]) -> None:
    robots = {s.robot for s in sessions}
    assert len(robots) == len(sessions)
    dialogue_turns = 0
    for s in sessions:
        times = [t for t, _, _ in s.messages]
        assert times == sorted(times)
        kinds = [keys.parse(k).channel for _, k, _ in s.messages]
        assert kinds[0] == "alive" and "cmd" in kinds and "evt" in kinds
        commands = {json.loads(p)["id"]: t for t, k, p in s.messages if k.endswith("/cmd/action")}
        for t, k, p in s.messages:
            if k.endswith("/evt/action") and json.loads(p)["status"] == "done":
                took = t - commands[json.loads(p)["id"]]
                assert 0.3 <= took <= 10.0  # as long as the line and the animation take
        dialogue_turns += sum(1 for _, stratum, _ in s.labels if stratum == "dialogue")
    assert dialogue_turns > len(sessions)  # users get into conversations


def test_the_same_seed_makes_the_same_users(brain) -> None:
    a = [(s.labels, [(k, p) for _, k, p in s.messages if "/obs/" in k]) for s in simulate(*brain, sessions=3, seed=9)]
    b = [(s.labels, [(k, p) for _, k, p in s.messages if "/obs/" in k]) for s in simulate(*brain, sessions=3, seed=9)]
    assert a == b


def test_replaying_a_dialogue_with_the_same_policy_differs_nowhere(brain, sessions: list[SyntheticSession]) -> None:
    report = check(entries(sessions), *brain)
    assert report.differences == [] and report.compared == "belief snapshots"
    assert sum(report.turns.values()) == sum(s.turns for s in sessions)


def test_the_robots_health_in_a_recording_is_neither_a_snapshot_nor_invalid(
    brain, sessions: list[SyntheticSession]
) -> None:
    recorded = entries(sessions[:3])
    health = (
        b'{"robot": "sim-0001", "dropped": {"late": 1}, "observations": 3, "commands": 1, "lost": 0, '
        b'"bridge_alive": true, "stamp": 1800000000.5}'
    )
    with_health = [*recorded[:5], (recorded[4][0], "pepper/sim-0001/state/health", health), *recorded[5:]]
    report = check(with_health, *brain)
    assert report.skipped == 0 and report.differences == []
    assert report.turns == check(recorded, *brain).turns


def swapped(policy: Policy, stratum: str, a: str, b: str) -> Policy:
    sp = policy[stratum]
    assert isinstance(sp, QTablePolicy)
    Q = sp.Q.copy()
    i, j = sp.actions.index(a), sp.actions.index(b)
    Q[:, [i, j]] = Q[:, [j, i]]
    return replace(policy, strata={**policy.strata, stratum: QTablePolicy(sp.stratum, sp.states, sp.actions, Q)})


def test_a_changed_policy_shows_the_turns_that_differ(brain, sessions: list[SyntheticSession]) -> None:
    config, model, policy = brain
    report = check(entries(sessions[:10]), config, model, swapped(policy, "dialogue", "Cheer", "Shy"))
    assert report.differences
    first = report.differences[0]
    assert first.recorded is not None and first.replayed is not None
    assert {first.recorded.action, first.replayed.action} <= {"Cheer", "Shy", None} | set(
        model.stratum("dialogue").actions
    )
    assert "recorded" in first.describe() and f"robot {first.robot}, turn {first.recorded.turn}" in first.describe()


def test_commands_alone_are_compared_when_no_snapshot_was_recorded(brain, sessions: list[SyntheticSession]) -> None:
    without = [e for e in entries(sessions[:10]) if not e[1].endswith("/state/belief")]
    report = check(without, *brain)
    assert report.compared == "commands" and report.differences == []
    assert sum(report.turns.values()) > 0


def test_a_model_value_no_payload_can_show_is_refused(brain) -> None:
    config, model, policy = brain
    config = parse_config(b'[observations.touch]\nparts = { head = "head" }\n', "t.toml")
    with pytest.raises(ConfigError, match="no touch part maps to 'hand'"):
        next(simulate(config, model, policy, sessions=1))


def test_a_service_that_restarted_in_the_recording_restarts_in_the_replay(
    brain, sessions: list[SyntheticSession]
) -> None:
    # Two sessions of one robot id, with the service's token going and coming back between them.
    first, second = sessions[0], sessions[1]
    rename = second.robot, first.robot
    joined = list(first.messages)
    end = joined[-1][0]
    joined.append((end + 1, keys.alive(first.robot, "service"), b'{"alive": false}'))
    joined.append((end + 2, keys.alive(first.robot, "service"), b'{"alive": true}'))
    offset = end + 3 - second.messages[0][0]
    for t, k, p in second.messages:
        joined.append((t + offset, k.replace(*rename), p.replace(rename[0].encode(), rename[1].encode())))
    report = check(joined, *brain)
    assert report.differences == [] and report.turns[first.robot] == first.turns + second.turns
    turns = [d.turn for d in report.replayed[first.robot]]
    assert turns == [d.turn for d in report.recorded[first.robot]]
    assert turns == [*range(1, first.turns + 1), *range(1, second.turns + 1)]  # numbered afresh after the restart


def test_recorded_liveliness_that_is_not_valid_is_skipped_not_taken(brain, sessions: list[SyntheticSession]) -> None:
    session = sessions[0]
    end = session.messages[-1][0]
    bad = [
        (end + 1, keys.alive(session.robot, "service"), b'{"alive": "no"}'),
        (end + 2, keys.alive(session.robot, "bridge"), b"[true]"),
        (end + 3, keys.alive(session.robot, "bridge"), b"{}"),
    ]
    report = check([*session.messages, *bad], *brain)
    assert report.skipped == len(bad) and report.differences == []
