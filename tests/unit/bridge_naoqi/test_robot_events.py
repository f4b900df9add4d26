"""The robot side's pure parts: NAOqi payload conversions, the ordering queue, settings, the line codec."""

from __future__ import annotations

import json
import threading

import pytest

from pepper_pomdp.bridge_naoqi.robot import events
from pepper_pomdp.bridge_naoqi.robot.config import RobotConfig
from pepper_pomdp.bridge_naoqi.robot.obsqueue import ObservationQueue
from pepper_pomdp.bridge_naoqi.robot.session import error_text, is_connection_error
from pepper_pomdp.bridge_naoqi.robot.wire import decode_line, encode_line, parse_address

# --- pure conversions ---------------------------------------------------------------


class TestPeopleAndSonar:
    def test_nearest_person(self):
        value = [[1700000000, 5], [[7, 2.4, 0.1, 0.2], [9, 1.1, 0.0, -0.3]], [], []]
        payload, people = events.people_detected(value)
        assert payload == {"metres": 1.1, "sensor": "people"}
        assert people == [9, 7]

    @pytest.mark.parametrize("value", [[[1, 2], []], [[1, 2]], [], [[1, 2], [[3, -1.0, 0, 0]]]])
    def test_nobody(self, value):
        assert events.people_detected(value) == ({"band": "none", "sensor": "people"}, [])

    def test_junk_entries_are_skipped_and_junk_values_ignored(self):
        value = [[0, 0], [[1, float("nan"), 0, 0], "x", [2], [3, 0.5, 0, 0]]]
        assert events.people_detected(value) == ({"metres": 0.5, "sensor": "people"}, [3])
        assert events.people_detected(None) == (None, [])
        assert events.people_detected(3.0) == (None, [])

    def test_sonar(self):
        assert events.sonar_value(0.75) == {"metres": 0.75, "sensor": "sonar"}
        assert events.sonar_value(2) == {"metres": 2.0, "sensor": "sonar"}
        assert events.sonar_value(5.0) == {"band": "none", "sensor": "sonar"}  # nothing in range
        assert events.sonar_value(7.0, nothing_m=0) == {"metres": 7.0, "sensor": "sonar"}
        for bad in (-0.1, float("inf"), None, "1.0", True):
            assert events.sonar_value(bad) is None


class TestEmotion:
    def test_scores(self):
        payload = events.expression_properties([0.1, 0.6, 0.1, 0.1, 0.1], 42)
        assert payload == {
            "scores": {"neutral": 0.1, "happy": 0.6, "surprised": 0.1, "angry": 0.1, "sad": 0.1},
            "person": 42,
        }

    def test_clamped_and_key(self):
        payload = events.expression_properties([1.2, 0, 0, 0, -0.1])
        assert payload == {"scores": {"neutral": 1.0, "happy": 0.0, "surprised": 0.0, "angry": 0.0, "sad": 0.0}}
        assert events.expression_key(5) == "PeoplePerception/Person/5/ExpressionProperties"

    @pytest.mark.parametrize("value", [[0, 0, 0, 0, 0], [0.5, 0.5], [], None, [0.1, "x", 0, 0, 0]])
    def test_unusable(self, value):
        assert events.expression_properties(value, 1) is None


class TestTouch:
    def test_touch_changed_one_press_per_group_most_specific_sensor(self):
        value = [
            ["Head", True],
            ["Head/Touch/Middle", True],
            ["RHand/Touch/Back", True],
            ["LHand/Touch/Back", False],
            ["ChestBoard/Button", True],
        ]
        assert events.touch_changed(value) == [
            ("head", {"part": "head", "sensor": "Head/Touch/Middle"}),
            ("hand/right", {"part": "hand", "sensor": "RHand/Touch/Back"}),
        ]

    def test_releases_are_ignored(self):
        assert events.touch_changed([["Head/Touch/Front", False]]) == []
        assert events.tactile_event("FrontTactilTouched", 0.0) is None
        assert events.tactile_event("HandLeftBackTouched", False) is None

    def test_tactile_events(self):
        for name in ("FrontTactilTouched", "MiddleTactilTouched", "RearTactilTouched"):
            assert events.tactile_event(name, 1.0) == ("head", {"part": "head", "sensor": name})
        assert events.tactile_event("HandLeftBackTouched", 1.0) == (
            "hand/left",
            {"part": "hand", "sensor": "HandLeftBackTouched"},
        )
        assert events.tactile_event("HandRightBackTouched", True)[1]["part"] == "hand"

    def test_bytes_as_on_python2(self):
        assert events.touch_changed([[b"Head/Touch/Rear", True]]) == [
            ("head", {"part": "head", "sensor": "Head/Touch/Rear"})
        ]
        assert events.tactile_event(b"MiddleTactilTouched", 1.0)[1]["sensor"] == "MiddleTactilTouched"

    def test_one_pat_seen_twice_is_one_touch(self):
        merger = events.TouchMerger(0.5)
        ((group, _payload),) = events.touch_changed([["Head/Touch/Middle", True]])
        assert merger.accept(group, 10.0)
        assert not merger.accept(events.tactile_event("MiddleTactilTouched", 1.0)[0], 10.1)
        assert not merger.accept("head", 10.45)  # still the same pat
        assert merger.accept("hand/left", 10.2)  # another part is another touch
        assert merger.accept("head", 10.6)  # a later pat


class TestSpeech:
    def test_word_spotting_markers(self):
        assert events.clean_phrase("<...> hello <...>") == "hello"
        assert events.word_recognized(["<...> good  morning <...>", 0.61], 0.4) == {
            "text": "good morning",
            "confidence": 0.61,
        }

    def test_low_confidence_and_empty(self):
        assert events.word_recognized(["hello", 0.3], 0.4) is None
        assert events.word_recognized(["", 0.9], 0.4) is None
        assert events.word_recognized(["<...>", 0.9], 0.4) is None
        assert events.word_recognized([], 0.4) is None
        assert events.word_recognized(None, 0.4) is None

    def test_first_phrase_wins_and_bytes(self):
        value = [b"<...> happy <...>", 0.7, "sad", 0.2]
        assert events.word_recognized(value, 0.5) == {"text": "happy", "confidence": 0.7}
        assert events.word_recognized(["ok", 1.3])["confidence"] == 1.0


def test_payloads_match_the_bus_schemas():
    schemas = pytest.importorskip("pepper_pomdp.schemas.messages")
    samples = [
        ("distance", events.people_detected([[0, 0], [[1, 1.5, 0, 0]]])[0]),
        ("distance", events.people_detected([[0, 0], []])[0]),
        ("distance", events.sonar_value(0.8)),
        ("emotion", events.expression_properties([0.1, 0.6, 0.1, 0.1, 0.1], 3)),
        ("touch", events.tactile_event("FrontTactilTouched", 1.0)[1]),
        ("speech", events.word_recognized(["<...> hi <...>", 0.9])),
    ]
    q = ObservationQueue()
    for modality, payload in samples:
        obs = q.put(modality, payload)
        schemas.decode_observation(modality, json.dumps(obs["payload"]))


# --- ordering queue -----------------------------------------------------------------


def test_queue_orders_events_from_many_threads():
    q = ObservationQueue(maxsize=100000)
    barrier = threading.Barrier(8)

    def produce(n):
        barrier.wait()
        for i in range(300):
            q.put("touch", {"part": "head", "sensor": f"t{n}-{i}"})

    threads = [threading.Thread(target=produce, args=(n,)) for n in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    got = q.drain()
    assert len(got) == 2400
    seqs = [obs["payload"]["seq"] for obs in got]
    stamps = [obs["payload"]["stamp"] for obs in got]
    assert seqs == list(range(1, 2401))
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))


def test_queue_stamps_survive_a_clock_step_back_and_overflow_drops_oldest():
    times = iter([100.0, 99.0, 101.0])
    q = ObservationQueue(maxsize=2, clock=lambda: next(times))
    for _ in range(3):
        q.put("speech", {"text": "x"})
    assert q.dropped == 1
    got = [q.get(timeout=0.1)["payload"] for _ in range(2)]
    assert [(p["seq"], p["stamp"]) for p in got] == [(2, 100.0), (3, 101.0)]
    assert q.get(timeout=0.01) is None


def test_config_refuses_typos_and_line_codec():
    with pytest.raises(ValueError, match="vocabullary"):
        RobotConfig(vocabullary=["hi"])
    assert RobotConfig(vocabulary="hello, bye").vocabulary == ["hello", "bye"]
    line = encode_line({"type": "obs", "modality": "speech", "payload": {"text": "h\u00e9"}})
    assert line.endswith(b"\n") and line.isascii()
    assert decode_line(line)["payload"]["text"] == "h\u00e9"
    for bad in (b"nope\n", b"[1]\n", b'{"type": "what"}\n'):
        with pytest.raises(ValueError):
            decode_line(bad)
    assert parse_address("0.0.0.0:1234") == ("0.0.0.0", 1234)
    assert parse_address(":99") == ("127.0.0.1", 99)
    assert parse_address("") == ("127.0.0.1", 9600)
    assert error_text(RuntimeError("boom\n\nAt:\n  x.py(1): f\n")) == "boom"
    assert is_connection_error("Socket is not connected")
    assert not is_connection_error("ALAnimationPlayer: no such animation")
