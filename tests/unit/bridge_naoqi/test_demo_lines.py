"""What the demo shows of the bus: payloads decoded by the schemas' types, bad ones said and survived."""

from __future__ import annotations

import threading
from typing import Any

import pytest

from pepper_pomdp.bridge_naoqi import demo
from pepper_pomdp.schemas import keys


class Sample:
    """A zenoh sample as the demo's callbacks read it: ``key_expr`` and ``payload.to_bytes()``."""

    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr = key
        self.payload = self
        self._bytes = payload

    def to_bytes(self) -> bytes:
        return self._bytes


class Session:
    """Keeps each subscriber's callback, by key."""

    def __init__(self) -> None:
        self.callbacks: dict[str, Any] = {}

    def declare_subscriber(self, key: str, callback: Any) -> str:
        self.callbacks[key] = callback
        return key


class Lines:
    def __init__(self) -> None:
        self.said: list[tuple[str, str, float | None]] = []

    def __call__(self, who: str, text: str, stamp: float | None = None) -> None:
        self.said.append((who, text, stamp))


def watching() -> tuple[Session, Lines, list[str], threading.Event]:
    session, say, end_seen = Session(), Lines(), threading.Event()
    commands: list[str] = []
    demo._watch(session, say, commands, end_seen)  # type: ignore[arg-type]
    return session, say, commands, end_seen


def deliver(session: Session, subscribed: str, key: str, payload: bytes) -> None:
    session.callbacks[subscribed](Sample(key, payload))


def test_an_observation_is_shown_with_its_own_stamp() -> None:
    key = keys.observation("pepper", "distance")
    line, stamp = demo.observation_line(key, b'{"metres": 3.0, "sensor": "people", "stamp": 12.5, "seq": 1}')
    assert (line, stamp) == ("distance 3.0 m (people)", 12.5)
    face = b'{"scores": {"neutral": 0.05, "happy": 0.02, "surprised": 0.03, "angry": 0.05, "sad": 0.85}}'
    assert demo.observation_line(keys.observation("pepper", "emotion"), face)[0].startswith("face: sad 0.85 (")
    said = demo.observation_line(keys.observation("pepper", "speech"), b'{"text": "hello", "confidence": 0.62}')
    assert said == ("speech: 'hello' (confidence 0.62)", None)
    assert demo.observation_line(keys.observation("pepper", "touch"), b'{"part": "head"}')[0] == "touch: head (?)"


@pytest.mark.parametrize(
    ("key", "payload"),
    [
        (keys.observation("pepper", "distance"), b"not json"),
        (keys.observation("pepper", "distance"), b'{"metres": "far"}'),
        (keys.observation("pepper", "distance"), b'{"metres": 1.0, "band": "near"}'),  # both: refused
        (keys.observation("pepper", "distance"), b"[1, 2]"),
        (keys.observation("pepper", "smell"), b'{"text": "roses"}'),
        (keys.command("pepper"), b'{"text": "hi"}'),
        ("elsewhere/pepper/obs/speech", b'{"text": "hi"}'),
    ],
)
def test_what_is_not_an_observation_is_refused(key: str, payload: bytes) -> None:
    with pytest.raises(ValueError):
        demo.observation_line(key, payload)


def test_the_watch_follows_commands_results_and_beliefs() -> None:
    session, say, commands, end_seen = watching()
    command = b'{"id": "c1", "robot": "pepper", "turn": 6, "stratum": "dialogue", "action": "End", "say": "Goodbye."}'
    deliver(session, keys.command("pepper"), keys.command("pepper"), command)
    deliver(session, keys.result("pepper"), keys.result("pepper"), b'{"id": "c1", "status": "started"}')
    assert commands == ["End"] and not end_seen.is_set()
    deliver(session, keys.result("pepper"), keys.result("pepper"), b'{"id": "c1", "status": "failed", "reason": "x"}')
    assert end_seen.is_set()
    belief = (
        b'{"robot": "pepper", "turn": 3, "stamp": 7.0, "action": "Greet", "value": 1.5, "strata": '
        b'[{"name": "dialogue", "belief": {"s0": 0.25, "s1": 0.75}, "updated": true}]}'
    )
    deliver(session, keys.belief("pepper"), keys.belief("pepper"), belief)
    assert say.said == [
        ("pepper", "End: failed (x)", None),
        ("turn 3", "dialogue: s0 0.25  s1 0.75   -> Greet (1.50)", 7.0),
    ]


@pytest.mark.parametrize(
    "payload",
    [b"", b"{", b"null", b'{"id": 3}', b'{"id": "c1", "status": "lost"}', b'{"id": "c1", "status": "done", "x": 1}'],
)
def test_bad_payloads_are_said_and_the_watch_goes_on(payload: bytes) -> None:
    session, say, commands, end_seen = watching()
    observation = keys.observation("pepper", "*")
    for subscribed in (observation, keys.belief("pepper"), keys.command("pepper"), keys.result("pepper")):
        key = keys.observation("pepper", "speech") if subscribed == observation else subscribed
        deliver(session, subscribed, key, payload)  # raises nothing
    assert [who for who, _text, _stamp in say.said] == ["bus"] * 4
    assert all(text.startswith("ignored on pepper/pepper/") for _who, text, _stamp in say.said)
    assert commands == [] and not end_seen.is_set()
    deliver(
        session,
        keys.command("pepper"),
        keys.command("pepper"),
        b'{"id": "c2", "robot": "pepper", "turn": 1, "stratum": "dialogue", "action": "Greet"}',
    )
    assert commands == ["Greet"]
