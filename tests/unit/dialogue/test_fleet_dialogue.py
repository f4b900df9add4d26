"""The service's dispatch without a bus: one robot's dialogue alone and among 1,000.

The service hands each robot only its own input, and polls only the robots
whose deadlines have come: a robot's dialogue must not depend on how many
others are served, nor on when their input arrives.
"""

from __future__ import annotations

import json
import random

import pytest
import zenoh
from structlog.testing import capture_logs

from pepper_pomdp.app import DialogueService
from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.fleet import Action, Publish
from pepper_pomdp.dialogue.simulation import Simulation, observation
from pepper_pomdp.runtime.bus import Inbound
from pepper_pomdp.schemas import keys

STAMP0 = 1_700_000_000.0
#: (seconds after the start, modality, body): the paper's scenario, paced as a user would.
SCRIPT: list[tuple[float, str, dict[str, object]]] = [
    (0.0, "distance", {"band": "far"}),
    (0.9, "distance", {"metres": 0.8}),
    (1.8, "speech", {"text": "Hello.", "confidence": 0.9}),
    (3.6, "emotion", {"label": "sad"}),  # after the words' window (1.5 s)
    (4.5, "speech", {"text": "thank you"}),
    (5.3, "touch", {"part": "head"}),  # a pat after the words: the same turn
    (6.9, "distance", {"band": "none"}),
]
OTHER: list[tuple[str, dict[str, object]]] = [  # what the other robots do, shuffled in time around it
    ("distance", {"band": "near"}),
    ("speech", {"text": "i am sad"}),
    ("emotion", {"label": "happy"}),
    ("touch", {"part": "hand"}),
    ("distance", {"band": "none"}),
    ("speech", {"text": "hello"}),
]


@pytest.fixture(scope="module")
def brain():
    config = parse_config(b'robots = ["*"]\n[limits]\nrobots = 2000\n', "test.toml")
    return config, *load_brain(config)


def simulate(brain, events: list[tuple[float, str, str, dict[str, object]]]) -> dict[str, list[tuple[str, dict]]]:
    """Feed ``events`` (time, robot, modality, body) in batches of what arrives within 5 ms, firing
    deadlines in between as the loop's timer would; every robot's publications, in order."""
    config, model, policy = brain
    service = DialogueService(config, zenoh.Config(), model, policy, clock=lambda: STAMP0)
    out: dict[str, list[tuple[str, dict]]] = {}

    def collect(action: Action) -> None:
        if isinstance(action, Publish):
            body = json.loads(action.payload)
            body.pop("id", None), body.pop("command_id", None)  # ids are unique per process, by design
            out.setdefault(keys.parse(action.key).robot, []).append((action.key, body))

    sim = Simulation(service.fleet, start=0.0, on_action=collect, batch=0.005)
    for t, robot, modality, body in events:
        payload = json.dumps({**body, "stamp": STAMP0 + t}).encode()
        sim.at(t, observation(robot, modality, payload, STAMP0 + t, arrival=STAMP0 + t))
    sim.run()
    return out


def test_each_robots_dialogue_is_the_same_alone_and_among_1000(brain) -> None:
    alone = [(t, "r0", m, b) for t, m, b in SCRIPT]
    rng = random.Random(7)
    crowd = list(alone)
    for n in range(1, 1000):
        start = rng.uniform(-1.0, 3.0)
        for k, (modality, body) in enumerate(rng.sample(OTHER, 3)):
            crowd.append((start + k * rng.uniform(0.05, 1.0), f"r{n}", modality, body))
    # Robot r7 also plays the paper's scenario, shifted: among others, it must give the same dialogue.
    crowd = [e for e in crowd if e[1] != "r7"] + [(t + 0.31, "r7", m, b) for t, m, b in SCRIPT]

    served_alone = simulate(brain, alone)["r0"]
    among = simulate(brain, crowd)
    assert len(among) == 1000
    actions = [b["action"] for k, b in served_alone if k.endswith("/cmd/action")]
    assert actions == ["Call", "Speak to", "Greet", "Cheer", "Shy", "End"]
    assert among["r0"] == served_alone

    # the same publications, but for the readings' stamps: r7's come 0.31 s later
    def unshifted(body: dict) -> dict:
        if "taken_until" in body:
            body = {**body, "taken_until": round(body["taken_until"] - 0.31, 6)}
        return {**body, "robot": "r0"}

    def rounded(body: dict) -> dict:
        return {**body, "taken_until": round(body["taken_until"], 6)} if "taken_until" in body else body

    assert [(k.replace("r7", "r0"), unshifted(b)) for k, b in among["r7"]] == [(k, rounded(b)) for k, b in served_alone]


def test_an_overflow_across_many_robots_is_counted_per_robot_and_said_once_per_interval() -> None:
    config = parse_config(b'robots = ["*"]\n[limits]\nlog_interval = 60\n', "test.toml")
    service = DialogueService(config, zenoh.Config(), *load_brain(config))
    robots = [f"r{i}" for i in range(300)]
    service.handle(
        [Inbound("obs", keys.observation(r, "distance"), b'{"band": "far"}', None, STAMP0, size=15) for r in robots],
        10.0,
    )
    with capture_logs() as logs:
        service.fleet.housekeep(10.0, dict.fromkeys(robots, 2))  # what the hand-off dropped, by robot
        service.fleet.housekeep(20.0, {"r7": 5})  # within the interval: counted, not said
        service.fleet.housekeep(71.0, {"r8": 1})
    lines = [e for e in logs if e["event"] == "input dropped: overflow"]
    assert [(e["dropped"], e["robots"]) for e in lines] == [(600, 300), (6, 2)]
    assert service.robots["r7"].drops.counts["overflow"] == 7
    assert service.robots["r8"].drops.counts["overflow"] == 3
    assert sum(r.drops.counts["overflow"] for r in service.robots.values()) == 606
