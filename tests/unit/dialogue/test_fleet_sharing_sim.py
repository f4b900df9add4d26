"""Sharing services come, go and die while people talk: every dialogue goes as it would on one service.

Fleets on a simulated bus (``tests.support.fleet_sim``): order kept only per
sender, receiver and key, latencies drawn, the people's acts at human pace
with the confidences they happen to be heard with. Each scenario runs over
many draws; any robot whose commands differ from those the same person gets
from one service alone (one missing: an act lost at a hand-over; one twice:
two services answered it) fails it, with the draw named.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from tests.support.fleet_sim import PAPER_ACTIONS, Sim

A, B, C = "a0" * 16, "b1" * 16, "c2" * 16
ROBOTS = [f"p{i:03d}" for i in range(40)]
DRAWS = range(30)


@pytest.fixture(scope="module")
def brain():
    return load_brain(parse_config(b'robots = ["*"]\n', "test.toml"))[:2]


def differences(sim: Sim, until: float) -> dict[str, tuple[list[str], list[str]]]:
    """The robots whose actions differ from those their person gets from one service: (shared, alone)."""
    alone = sim.alone(until)
    assert sum(a == PAPER_ACTIONS for a in alone.values()) >= len(ROBOTS) // 2  # mostly the paper's dialogue
    return {r: (sim.actions(r), alone[r]) for r in ROBOTS if sim.actions(r) != alone[r]}


Events = list[tuple[float, str, str]]


def failures(
    brain, people: tuple[float, float], until: float, events: Callable[[Sim], Events], then: Callable[[Sim], None]
) -> dict[int, dict[str, tuple[list[str], list[str]]]]:
    """Over every draw: A starts as the people start between ``people``, ``events`` (drawn after the
    people) come and go, ``then`` checks the run; the dialogues that differ from one service's, by draw."""
    failed = {}
    for draw in DRAWS:
        sim = Sim(brain, ROBOTS, draw)
        sim.people(start=people)
        sim.start(A)
        sim.run(until, events(sim))
        then(sim)
        if wrong := differences(sim, until):
            failed[draw] = wrong
    return failed


def test_two_services_join_and_the_first_leaves_mid_dialogue(brain) -> None:
    """A serves all; B and C start while the people talk, then A stops cleanly: each robot
    changes hands once or twice, at turn boundaries, some just as a reading is on its way."""

    def events(sim: Sim) -> Events:
        joined, joined_too, stops = (
            2.0 + sim.draw.uniform(0, 1),
            3.5 + sim.draw.uniform(0, 1),
            5.0 + sim.draw.uniform(0, 1.5),
        )
        return [(joined, "start", B), (joined_too, "start", C), (stops, "stop", A)]

    def handed_all_over(sim: Sim) -> None:
        assert not sim.services[A].fleet.robots

    failed = failures(brain, (0.8, 2.3), 14.0, events, handed_all_over)
    assert not failed, f"dialogues that differ from one service's, by draw: {failed}"


def test_a_service_killed_mid_dialogue_loses_no_act_and_repeats_none(brain) -> None:
    """A and B share; A dies (no hand-over, its tokens go once zenoh's lease runs out) while the
    people talk: B continues A's dialogues from their last snapshots and the readings it overheard."""

    def continued(sim: Sim) -> None:
        assert sim.services[B].fleet.restored >= 10  # A's share, continued from snapshots

    failed = failures(
        brain, (4.0, 5.5), 20.0, lambda sim: [(0.3, "start", B), (6.0 + sim.draw.uniform(0, 3), "kill", A)], continued
    )
    assert not failed, f"dialogues that differ from one service's, by draw: {failed}"


def test_a_service_killed_just_after_another_joins_loses_no_dialogue(brain) -> None:
    """A serves all while the people talk; B starts, and A dies within a second and a half of B's
    sharing token showing, before most robots have another turn: B continues each dialogue from the
    snapshots A gave it on joining, from those handed over, and from the readings it overheard."""

    def events(sim: Sim) -> Events:
        joins = 2.5 + sim.draw.uniform(0, 1)
        dies = joins + 0.5 + sim.draw.uniform(0.05, 1.5)  # its token shows half a second after it starts
        return [(joins, "start", B), (dies, "kill", A)]

    failed = failures(brain, (0.5, 2.0), 16.0, events, lambda sim: None)
    assert not failed, f"dialogues that differ from one service's, by draw: {failed}"


def test_a_service_that_joins_as_the_people_come_and_then_the_first_dies(brain) -> None:
    """B starts just before the people come, so A answers many robots' first acts while B joins
    (their bridges have obeyed nobody yet); then A dies while the people talk, some of them just
    after their words, before the pat that goes with them, or just as they step away."""

    def events(sim: Sim) -> Events:
        return [(0.3, "start", B), (5.0 + sim.draw.uniform(0, 2.0), "kill", A)]

    failed = failures(brain, (0.5, 2.0), 16.0, events, lambda sim: None)
    assert not failed, f"dialogues that differ from one service's, by draw: {failed}"


def test_a_service_that_stops_just_as_another_starts(brain) -> None:
    """B starts as the people come, and A stops cleanly before or just after B's sharing token
    reaches it: A lets go what it cannot hand over, B takes every robot, from the snapshots A
    published, once A is gone."""

    def events(sim: Sim) -> Events:
        return [(0.3, "start", B), (0.5 + sim.draw.uniform(0, 2.5), "stop", A)]

    failed = failures(brain, (0.5, 2.5), 16.0, events, lambda sim: None)
    assert not failed, f"dialogues that differ from one service's, by draw: {failed}"


def test_a_service_dies_within_the_joining_wait_of_a_third(brain) -> None:
    """A and B share; C starts while the people talk, and A dies within C's three-second joining
    wait: C knows from the snapshots it asked for which robots were A's and adopts those the rule
    gives it at once; the bridges keep each robot B adopts with B until B hands it over to C, not
    with the dead service (and so at once with C)."""

    def events(sim: Sim) -> Events:
        dies = 4.5 + sim.draw.uniform(0, 2)
        return [(0.3, "start", B), (dies - 0.6 - sim.draw.uniform(0, 2.4), "start", C), (dies, "kill", A)]

    failed = failures(brain, (0.5, 2.5), 16.0, events, lambda sim: None)
    assert not failed, f"dialogues that differ from one service's, by draw: {failed}"


def test_the_simulation_sees_a_lost_act(brain) -> None:
    """The check above can fail: a service that drops what it overhears loses acts when another dies."""
    sim = Sim(brain, ROBOTS, 0)
    sim.people(start=(4.0, 5.5))
    sim.start(A)
    sim.run(0.31, [(0.3, "start", B)])
    sim.services[B].fleet._overhear = lambda *args: None  # type: ignore[method-assign]
    sim.run(20.0, [(7.0, "kill", A)])
    lost = differences(sim, 20.0)
    # acts lost (one, or the next that made sense only after it), none answered twice
    assert lost and all(len(set(a)) == len(a) < len(alone) for a, alone in lost.values()), lost
