"""Turn alignment: from timestamped readings to turns of evidence (service/turns.py)."""

from __future__ import annotations

from collections.abc import Hashable, Iterable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pepper_pomdp.dialogue.turns import Kind, Reading, Turn, TurnAligner

KINDS: dict[str, Kind] = {"distance": "state", "emotion": "state", "speech": "event", "touch": "event"}
DIALOGUE = {"speech", "emotion", "touch"}  # holdable: the dialogue stratum's modalities
WINDOW = 0.5


def make_aligner(
    *, window: float = WINDOW, max_age: dict[str, float] | None = None, duplicate_memory: int = 256
) -> TurnAligner:
    return TurnAligner(
        KINDS,
        window=window,
        max_age={"emotion": 5.0} if max_age is None else max_age,
        holdable=DIALOGUE,
        duplicate_memory=duplicate_memory,
    )


def reading(modality: str, label: str, stamp: float, key: Hashable | None = None) -> Reading:
    """A reading whose evidence is its label; by default keyed by its content, like the service does."""
    return Reading(modality, label, label, stamp, ("content", stamp, label) if key is None else key)


def drain(aligner: TurnAligner, now: float, expected: Iterable[str] = ("speech", "emotion", "touch")) -> list[Turn]:
    turns = []
    while (turn := aligner.next_turn(now, expected)) is not None:
        turns.append(turn)
    return turns


def labels(turn: Turn) -> dict[str, str]:
    return {m: r.label for m, r in turn.readings.items()}


# -- opening turns ---------------------------------------------------------------


def test_an_event_reading_opens_a_turn_whose_window_starts_now() -> None:
    aligner = make_aligner()
    assert aligner.deadline() is None
    assert aligner.offer(reading("speech", "greet", 10.0), now=100.0) == "opened"
    assert aligner.deadline() == pytest.approx(100.0 + WINDOW)


def test_every_event_reading_opens_a_turn_even_with_the_same_value() -> None:
    aligner = make_aligner()
    assert aligner.offer(reading("touch", "head", 10.0), now=0.0) == "opened"
    assert len(drain(aligner, now=1.0)) == 1
    assert aligner.offer(reading("touch", "head", 11.0), now=1.0) == "opened"
    assert len(drain(aligner, now=2.0)) == 1


def test_a_state_reading_opens_a_turn_only_when_its_value_changes() -> None:
    aligner = make_aligner()
    assert aligner.offer(reading("distance", "far", 10.0), now=0.0) == "opened"
    assert [labels(t) for t in drain(aligner, now=1.0)] == [{"distance": "far"}]

    assert aligner.offer(reading("distance", "far", 11.0), now=1.0) == "stored"
    assert aligner.deadline() is None
    assert drain(aligner, now=5.0) == []

    assert aligner.offer(reading("distance", "near", 12.0), now=5.0) == "opened"
    assert [labels(t) for t in drain(aligner, now=6.0)] == [{"distance": "near"}]
    assert aligner.counts["turns"] == 2


def test_readings_of_other_modalities_join_the_open_turn() -> None:
    aligner = make_aligner()
    assert aligner.offer(reading("speech", "happy", 10.0), now=0.0) == "opened"
    assert aligner.offer(reading("touch", "head", 10.1), now=0.1) == "joined"
    assert aligner.offer(reading("distance", "near", 10.2), now=0.2) == "joined"
    (turn,) = drain(aligner, now=1.0, expected=["distance", "speech", "touch", "emotion"])
    assert turn.cause == "speech"
    assert turn.opened == 10.0
    assert labels(turn) == {"speech": "happy", "touch": "head", "distance": "near"}


def test_a_second_reading_of_an_event_modality_closes_the_open_turn_and_opens_the_next() -> None:
    aligner = make_aligner()
    aligner.offer(reading("speech", "greet", 10.0), now=0.0)
    aligner.offer(reading("touch", "hand", 10.1), now=0.1)
    assert aligner.offer(reading("speech", "sad", 10.2), now=0.2) == "opened"

    # The first turn is ready at once, well before its window would have closed it.
    first = aligner.next_turn(0.2, expected=["speech", "emotion", "touch"])
    assert first is not None and labels(first) == {"speech": "greet", "touch": "hand"}
    # The second is open, with its own window.
    assert aligner.deadline() == pytest.approx(0.2 + WINDOW)
    assert aligner.next_turn(0.3, expected=["speech", "emotion", "touch"]) is None
    (second,) = drain(aligner, now=0.2 + WINDOW)
    assert labels(second) == {"speech": "sad"}
    assert second.opened == 10.2


# -- closing turns ---------------------------------------------------------------


def test_a_turn_closes_when_its_window_has_passed() -> None:
    aligner = make_aligner()
    aligner.offer(reading("speech", "greet", 10.0), now=100.0)
    assert aligner.next_turn(100.0 + WINDOW - 0.01, expected=["speech", "touch"]) is None
    turn = aligner.next_turn(100.0 + WINDOW, expected=["speech", "touch"])
    assert turn is not None and labels(turn) == {"speech": "greet"}
    assert aligner.deadline() is None
    assert aligner.counts["turns"] == 1


def test_a_turn_closes_as_soon_as_every_expected_modality_has_reported() -> None:
    aligner = make_aligner()
    aligner.offer(reading("speech", "greet", 10.0), now=0.0)
    assert aligner.next_turn(0.05, expected=["speech", "touch"]) is None
    aligner.offer(reading("touch", "hand", 10.1), now=0.1)
    turn = aligner.next_turn(0.1, expected=["speech", "touch"])
    assert turn is not None and labels(turn) == {"speech": "greet", "touch": "hand"}


def test_a_carried_fresh_state_value_counts_towards_a_complete_turn() -> None:
    aligner = make_aligner()
    aligner.offer(reading("emotion", "sad", 8.0), now=0.0)
    drain(aligner, now=1.0)
    aligner.offer(reading("speech", "greet", 10.0), now=2.0)
    turn = aligner.next_turn(2.0, expected=["speech", "emotion"])
    assert turn is not None, "the emotion seen 2 s ago is fresh (max_age 5 s): nothing more to wait for"
    assert labels(turn) == {"speech": "greet"}
    assert aligner.evidence(turn) == {"speech": "greet", "emotion": "sad"}


def test_a_stale_state_value_neither_completes_a_turn_nor_gives_evidence() -> None:
    aligner = make_aligner()
    aligner.offer(reading("emotion", "sad", 0.0), now=0.0)
    drain(aligner, now=1.0)
    aligner.offer(reading("speech", "greet", 10.0), now=10.0)
    assert aligner.next_turn(10.0, expected=["speech", "emotion"]) is None
    turn = aligner.next_turn(10.0 + WINDOW, expected=["speech", "emotion"])
    assert turn is not None
    assert aligner.evidence(turn) == {"speech": "greet"}


@pytest.mark.parametrize(
    ("turn_stamp", "carried"),
    [(4.99, True), (5.0, True), (5.01, False)],
    ids=["younger-than-max-age", "exactly-max-age", "older-than-max-age"],
)
def test_a_state_value_is_fresh_for_max_age_seconds_before_the_turn_opened(turn_stamp: float, carried: bool) -> None:
    aligner = make_aligner(max_age={"emotion": 5.0})
    aligner.offer(reading("emotion", "happy", 0.0), now=0.0)
    drain(aligner, now=1.0)
    aligner.offer(reading("touch", "head", turn_stamp), now=2.0)
    (turn,) = drain(aligner, now=3.0)
    assert ("emotion" in aligner.evidence(turn)) is carried


def test_a_state_value_with_max_age_zero_is_carried_for_ever() -> None:
    aligner = make_aligner(max_age={"distance": 0.0, "emotion": 5.0})
    aligner.offer(reading("distance", "near", 0.0), now=0.0)
    drain(aligner, now=1.0)
    aligner.offer(reading("speech", "greet", 100_000.0), now=2.0)
    (turn,) = drain(aligner, now=3.0)
    assert aligner.evidence(turn) == {"speech": "greet", "distance": "near"}


def test_evidence_is_the_turns_readings_plus_the_fresh_latest_state_values() -> None:
    aligner = make_aligner()
    aligner.offer(reading("distance", "far", 1.0), now=0.0)
    aligner.offer(reading("emotion", "neutral", 1.1), now=0.1)
    drain(aligner, now=1.0)
    aligner.offer(reading("distance", "near", 2.0), now=1.0)
    aligner.offer(reading("emotion", "neutral", 2.1), now=1.1)  # joins: the latest value, unchanged
    drain(aligner, now=2.0)
    aligner.offer(reading("speech", "happy", 3.0), now=2.0)
    aligner.offer(reading("touch", "head", 3.1), now=2.1)
    (turn,) = drain(aligner, now=3.0)
    assert labels(turn) == {"speech": "happy", "touch": "head"}
    assert aligner.evidence(turn) == {"speech": "happy", "touch": "head", "distance": "near", "emotion": "neutral"}


# -- duplicates ------------------------------------------------------------------


def test_a_reading_with_a_key_already_seen_is_dropped_and_counted() -> None:
    aligner = make_aligner()
    assert aligner.offer(reading("speech", "greet", 10.0, key=("seq", 7)), now=0.0) == "opened"
    drain(aligner, now=1.0)
    # Same modality and sequence number: a duplicate, whatever its stamp or content.
    assert aligner.offer(reading("speech", "sad", 11.0, key=("seq", 7)), now=1.0) == "duplicate"
    assert aligner.counts["duplicate"] == 1
    assert aligner.deadline() is None
    assert drain(aligner, now=5.0) == []
    assert aligner.counts["turns"] == 1


def test_a_duplicate_does_not_close_the_open_turn() -> None:
    aligner = make_aligner()
    first = reading("speech", "greet", 10.0)
    aligner.offer(first, now=0.0)
    assert aligner.offer(first, now=0.1) == "duplicate"
    assert aligner.next_turn(0.1, expected=["speech", "touch"]) is None
    (turn,) = drain(aligner, now=1.0)
    assert labels(turn) == {"speech": "greet"}


def test_the_same_key_in_another_modality_is_not_a_duplicate() -> None:
    aligner = make_aligner()
    assert aligner.offer(reading("speech", "greet", 10.0, key=("seq", 1)), now=0.0) == "opened"
    assert aligner.offer(reading("touch", "head", 10.1, key=("seq", 1)), now=0.1) == "joined"
    assert aligner.counts["duplicate"] == 0


def test_duplicate_memory_is_bounded_per_modality() -> None:
    aligner = make_aligner(duplicate_memory=2)
    for i, stamp in enumerate([1.0, 2.0, 3.0]):
        aligner.offer(reading("speech", "greet", stamp, key=("seq", i)), now=stamp)
    assert aligner.offer(reading("speech", "greet", 4.0, key=("seq", 2)), now=4.0) == "duplicate"
    # seq 0 has been forgotten (only the last two keys are remembered).
    assert aligner.offer(reading("speech", "greet", 5.0, key=("seq", 0)), now=5.0) == "opened"


# -- late readings ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("modality", "label", "stamp", "outcome"),
    [
        ("touch", "head", 9.99, "late"),
        ("speech", "sad", 9.0, "late"),
        ("emotion", "angry", 9.99, "late"),
        ("touch", "head", 10.0, "opened"),
        ("speech", "sad", 10.5, "opened"),
    ],
    ids=["event-just-before", "event-long-before", "state-before", "event-same-stamp", "event-after"],
)
def test_after_a_turn_closed_readings_stamped_before_it_opened_are_late(
    modality: str, label: str, stamp: float, outcome: str
) -> None:
    aligner = make_aligner()
    aligner.offer(reading("speech", "greet", 10.0), now=0.0)
    drain(aligner, now=1.0)
    assert aligner.offer(reading(modality, label, stamp), now=1.0) == outcome
    assert aligner.counts["late"] == (1 if outcome == "late" else 0)
    if outcome == "late":
        assert aligner.deadline() is None
        aligner.offer(reading("touch", "hand", 11.0, key="next"), now=2.0)
        (turn,) = drain(aligner, now=3.0)
        assert aligner.evidence(turn) == {"touch": "hand"}, "the late reading left no trace"


@pytest.mark.parametrize(
    ("stamp", "outcome"),
    [(9.4, "late"), (9.5, "joined"), (9.9, "joined"), (10.2, "joined")],
    ids=["before-window-start", "at-window-start", "inside-window-before-opening", "after-opening"],
)
def test_while_a_turn_is_open_only_readings_stamped_before_its_window_start_are_late(
    stamp: float, outcome: str
) -> None:
    aligner = make_aligner(window=0.5)
    aligner.offer(reading("speech", "greet", 10.0), now=0.0)
    assert aligner.offer(reading("touch", "head", stamp), now=0.1) == outcome
    assert aligner.counts["late"] == (1 if outcome == "late" else 0)
    (turn,) = drain(aligner, now=1.0)
    assert ("touch" in turn.readings) is (outcome == "joined")


def test_an_older_state_value_never_replaces_a_newer_one() -> None:
    aligner = make_aligner()
    aligner.offer(reading("distance", "far", 10.0), now=0.0)
    drain(aligner, now=1.0)
    assert aligner.offer(reading("distance", "far", 12.0), now=1.0) == "stored"
    # Not before the latest turn, but older than the value already known.
    assert aligner.offer(reading("distance", "near", 11.0), now=1.1) == "late"
    assert aligner.counts["late"] == 1
    assert aligner.deadline() is None
    aligner.offer(reading("speech", "greet", 13.0), now=2.0)
    (turn,) = drain(aligner, now=3.0)
    assert aligner.evidence(turn)["distance"] == "far"


def test_an_older_state_value_does_not_replace_a_newer_one_in_the_open_turn() -> None:
    aligner = make_aligner()
    aligner.offer(reading("speech", "greet", 10.0), now=0.0)
    assert aligner.offer(reading("distance", "far", 10.3), now=0.1) == "joined"
    assert aligner.offer(reading("distance", "near", 10.2), now=0.2) == "late"
    (turn,) = drain(aligner, now=1.0)
    assert aligner.evidence(turn) == {"speech": "greet", "distance": "far"}


def test_a_reading_offered_after_the_window_has_passed_opens_a_new_turn() -> None:
    aligner = make_aligner(window=0.5)
    aligner.offer(reading("speech", "greet", 10.0), now=0.0)
    # The user touches the robot two seconds later; the loop has not polled in between.
    assert aligner.offer(reading("touch", "head", 12.0), now=2.0) == "opened"
    turns = drain(aligner, now=3.0)
    assert [labels(t) for t in turns] == [{"speech": "greet"}, {"touch": "head"}]


# -- held readings ---------------------------------------------------------------


def test_holdable_readings_wait_while_the_robot_is_busy() -> None:
    aligner = make_aligner()
    assert aligner.offer(reading("speech", "greet", 10.0), now=0.0, hold=True) == "held"
    assert aligner.offer(reading("emotion", "happy", 10.1), now=0.1, hold=True) == "held"
    assert aligner.held == 2
    assert aligner.counts["held"] == 2
    assert aligner.deadline() is None
    assert drain(aligner, now=5.0) == []


def test_a_modality_that_is_not_holdable_is_never_held() -> None:
    aligner = make_aligner()
    assert aligner.offer(reading("distance", "none", 10.0), now=0.0, hold=True) == "opened"
    assert aligner.held == 0
    (turn,) = drain(aligner, now=1.0)
    assert labels(turn) == {"distance": "none"}


def test_a_pat_just_as_the_user_steps_away_joins_that_act_though_the_robot_is_busy() -> None:
    """Pepper still answers an earlier act when the user steps away and pats its head 20 ms
    later: the pat belongs to the stepping away, which is never held, so it joins that turn
    instead of waiting to be answered on its own (a second goodbye)."""
    aligner = make_aligner()
    assert aligner.offer(reading("distance", "none", 10.0), now=0.0, hold=True) == "opened"
    assert aligner.offer(reading("touch", "head", 10.02), now=0.02, hold=True) == "joined"
    assert aligner.held == 0
    (turn,) = drain(aligner, now=1.0)
    assert labels(turn) == {"distance": "none", "touch": "head"}
    # One beyond that act's window still waits for the robot.
    assert aligner.offer(reading("touch", "head", 11.5), now=1.5, hold=True) == "held"


def test_released_readings_are_answered_act_by_act_oldest_first() -> None:
    aligner = make_aligner()
    aligner.offer(reading("speech", "sad", 10.2), now=0.0, hold=True)
    aligner.offer(reading("touch", "hand", 10.1), now=0.0, hold=True)
    aligner.offer(reading("speech", "greet", 10.0), now=0.0, hold=True)
    assert aligner.release_held(now=3.0) == 3
    assert aligner.held_acts == 1 and aligner.held == 1
    (turn,) = drain(aligner, now=3.0)  # decided at once: the person has waited already
    # "Hello" and the handshake with it are one act; the words after them are the next.
    assert labels(turn) == {"speech": "greet", "touch": "hand"}
    assert turn.opened == 10.0 and turn.opened_at == 3.0
    assert aligner.release_held(now=5.0) == 0  # the robot is free again: the next act
    (turn,) = drain(aligner, now=5.0)
    assert labels(turn) == {"speech": "sad"} and aligner.held == 0


def test_at_most_a_few_acts_wait_for_the_robot() -> None:
    aligner = make_aligner()
    for i in range(6):
        aligner.offer(reading("speech", "greet", 10.0 + i), now=0.0, hold=True)
    aligner.release_held(now=3.0)
    assert [labels(t) for t in drain(aligner, now=3.0)] == [{"speech": "greet"}]
    assert aligner.held_acts == 2 and aligner.counts["held_dropped"] == 3
    assert drain(aligner, now=3.0) == []  # the robot is answering that one
    aligner.release_held(now=4.0)
    (turn,) = drain(aligner, now=4.0)
    assert turn.opened == 14.0  # the newest acts were kept


def test_a_flickering_face_while_the_robot_acts_is_one_turn_not_many() -> None:
    aligner = make_aligner()
    for i in range(10):
        aligner.offer(reading("emotion", "sad" if i % 2 else "neutral", 10.0 + 0.2 * i), now=0.0, hold=True)
    aligner.release_held(now=3.0)
    (turn,) = drain(aligner, now=3.0 + WINDOW)
    assert labels(turn) == {"emotion": "sad"}


def test_a_restarted_sender_may_reuse_its_sequence_numbers_and_older_clock() -> None:
    aligner = make_aligner()
    aligner.offer(Reading("speech", "greet", "greet", 100.0, ("seq", 1)), now=0.0)
    drain(aligner, now=1.0)
    assert aligner.offer(Reading("speech", "sad", "sad", 90.0, ("seq", 1)), now=2.0) == "duplicate"
    aligner.new_source()
    assert aligner.offer(Reading("speech", "sad", "sad", 90.0, ("seq", 1)), now=2.0) == "opened"


def test_drop_held_forgets_the_held_readings() -> None:
    aligner = make_aligner()
    aligner.offer(reading("speech", "greet", 10.0), now=0.0, hold=True)
    aligner.offer(reading("touch", "head", 10.1), now=0.0, hold=True)
    assert aligner.drop_held() == 2
    assert aligner.held == 0
    assert aligner.release_held(now=1.0) == 0
    assert drain(aligner, now=5.0) == []


def test_a_held_reading_offered_again_is_a_duplicate() -> None:
    aligner = make_aligner()
    held = reading("speech", "greet", 10.0)
    aligner.offer(held, now=0.0, hold=True)
    assert aligner.offer(held, now=0.1, hold=True) == "duplicate"
    assert aligner.release_held(now=1.0) == 1


def test_a_late_reading_is_dropped_rather_than_held() -> None:
    aligner = make_aligner()
    aligner.offer(reading("speech", "greet", 10.0), now=0.0)
    drain(aligner, now=1.0)
    assert aligner.offer(reading("speech", "sad", 9.0), now=1.0, hold=True) == "late"
    assert aligner.held == 0


# -- properties ------------------------------------------------------------------

LABELS = {
    "distance": ["none", "far", "near"],
    "emotion": ["neutral", "sad"],
    "speech": ["greet", "fun"],
    "touch": ["head"],
}


@st.composite
def offers(draw: st.DrawFn) -> tuple[list[tuple[Reading, bool]], list[int]]:
    """Distinct readings (unique keys), and an order of offers in which some are offered again."""
    n = draw(st.integers(1, 12))
    originals = []
    for i in range(n):
        modality = draw(st.sampled_from(sorted(KINDS)))
        label = draw(st.sampled_from(LABELS[modality]))
        stamp = draw(st.sampled_from([0.0, 0.2, 0.4, 0.7, 1.0, 1.5, 3.0]))
        hold = draw(st.booleans())
        originals.append((Reading(modality, label, label, stamp, ("seq", i)), hold))
    extras = draw(st.lists(st.integers(0, n - 1), max_size=8))
    order = draw(st.permutations(list(range(n)) + extras))
    return originals, order


def run(
    originals: list[tuple[Reading, bool]], order: list[int], expected: frozenset[str]
) -> tuple[TurnAligner, list[str], list[tuple]]:
    """Offer in ``order`` (the clock advances on first offers only), draining turns after each."""
    aligner = make_aligner()
    outcomes: list[str] = []
    turns: list[tuple] = []

    def collect(now: float) -> None:
        for turn in drain(aligner, now, expected):
            evidence = aligner.evidence(turn)
            assert set(evidence) <= set(KINDS)
            for modality, value in evidence.items():
                assert value in LABELS[modality]
            turns.append((turn.cause, turn.opened, turn.opened_at, labels(turn), evidence))

    seen: set[int] = set()
    now = 0.0
    for i in order:
        if i not in seen:
            seen.add(i)
            now += 0.2
        reading, hold = originals[i]
        outcomes.append(aligner.offer(reading, now, hold=hold))
        collect(now)
    aligner.release_held(now + 1.0)
    collect(now + 1.0)
    collect(now + 10.0)
    return aligner, outcomes, turns


@settings(max_examples=300, deadline=None)
@given(offers(), st.sets(st.sampled_from(sorted(KINDS))).map(frozenset))
def test_duplicates_never_produce_extra_turns_and_evidence_only_holds_known_modalities(
    case: tuple[list[tuple[Reading, bool]], list[int]], expected: frozenset[str]
) -> None:
    originals, order = case
    first_offers = list(dict.fromkeys(order))
    with_duplicates, outcomes, turns = run(originals, order, expected)
    without, clean_outcomes, clean_turns = run(originals, first_offers, expected)

    assert turns == clean_turns
    assert with_duplicates.counts["turns"] == without.counts["turns"] == len(turns)
    assert with_duplicates.counts["duplicate"] == len(order) - len(first_offers)
    assert without.counts["duplicate"] == 0
    assert [o for o in outcomes if o != "duplicate"] == clean_outcomes
    assert outcomes.count("duplicate") == len(order) - len(first_offers)
    for key in ("late", "held"):
        assert with_duplicates.counts[key] == without.counts[key]


def test_a_state_value_seen_again_after_its_max_age_opens_a_turn() -> None:
    aligner = make_aligner()  # emotion: max_age 5 s
    assert aligner.offer(reading("emotion", "sad", 10.0), now=0.0) == "opened"
    drain(aligner, now=1.0)
    assert aligner.offer(reading("emotion", "sad", 12.0), now=2.0) == "stored"  # still the same face
    assert aligner.offer(reading("emotion", "sad", 30.0), now=20.0) == "opened"  # the face had gone


def test_late_readings_take_no_room_in_the_duplicate_memory() -> None:
    aligner = make_aligner(duplicate_memory=4)
    aligner.offer(reading("speech", "greet", 100.0, key=("seq", 1, 100.0)), now=0.0)
    drain(aligner, now=1.0)
    for seq in range(1, 21):  # a sender with its clock in 1970
        assert aligner.offer(reading("speech", "fun", 1.0, key=("seq", seq, 1.0)), now=1.0) == "late"
    # The real reading taken is still remembered, and a late one offered again is a repeat.
    assert aligner.offer(reading("speech", "greet", 100.0, key=("seq", 1, 100.0)), now=1.0) == "duplicate"
    assert aligner.offer(reading("speech", "fun", 1.0, key=("seq", 20, 1.0)), now=1.0) == "duplicate"
    for seq in range(2, 6):  # the real sender's next readings are neither late nor duplicates
        assert (
            aligner.offer(reading("speech", "fun", 100.0 + seq, key=("seq", seq, 100.0 + seq)), now=1.0 + seq)
            == "opened"
        )
    assert aligner.counts["duplicate"] == 2 and aligner.counts["late"] == 20
