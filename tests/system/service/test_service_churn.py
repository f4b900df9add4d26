"""Sharing services come and go while 100 robots play the paper's dialogue: no turn lost, none twice.

Three `serve` processes share the robots: the first serves them all, a second and
a third start while the people talk (each takes its share, at a turn boundary of
each robot), and the first stops cleanly (it hands its robots over). The people
act at human pace, each on a schedule of their own: 0.8 to 1.6 s between acts, a
pat 0.1 to 0.6 s after "thank you", as the bridge sends them (stamped and
numbered). Any dialogue that differs from the paper's fails it.
"""

from __future__ import annotations

import heapq
import random
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from tests.integration.service.test_service_bus import PAPER_ACTIONS, PAPER_TURNS
from tests.support.processes import Process
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.timeout(180)

ROBOTS = [f"p{i:03d}" for i in range(100)]
IDS = ("a0" * 16, "b1" * 16, "c2" * 16)


def serve(tmp_path: Path, zid: str, port: int, connect: list[int]) -> Process:
    config = tmp_path / f"{zid[:2]}.toml"
    config.write_text(
        "robots = [" + ", ".join(f'"{r}"' for r in ROBOTS) + "]\n"
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n'
        "connect = [" + ", ".join(f'"tcp/127.0.0.1:{c}"' for c in connect) + "]\n"
        '[fleet]\nshare = true\n[log]\nformat = "json"\n'
    )
    return Process(
        [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(config), "--cfg", f'id:"{zid}"'],
        ready="service ready",
    )


def schedule(seed: int) -> list[tuple[float, str, str, dict[str, Any]]]:
    """Every robot's acts: (seconds from the start, robot, modality, body)."""
    draw = random.Random(seed)
    acts: list[tuple[float, str, str, dict[str, Any]]] = []
    for robot in ROBOTS:
        t = draw.uniform(0.0, 1.5)
        for modality, body in PAPER_TURNS:
            acts.append((t, robot, modality, body))
            if modality == "speech" and body["text"] == "thank you":
                acts.append((t + draw.uniform(0.1, 0.6), robot, "touch", {"part": "head"}))
            t += draw.uniform(0.8, 1.6)
    return sorted(acts, key=lambda a: a[0])


def play(bus: Probe, acts: list[tuple[float, str, str, dict[str, Any]]], start: float) -> None:
    seq = dict.fromkeys(ROBOTS, 0)
    queue = list(acts)
    heapq.heapify(queue)
    while queue:
        at, robot, modality, body = heapq.heappop(queue)
        time.sleep(max(0.0, start + at - time.monotonic()))
        seq[robot] += 1
        bus.put(robot, modality, {**body, "stamp": time.time(), "seq": seq[robot]})


def test_services_that_start_and_stop_mid_dialogue_lose_no_turn_and_repeat_none(tmp_path: Path) -> None:
    probe_at = free_port()
    bus = Probe.listening(f"tcp/127.0.0.1:{probe_at}")
    ports = [free_port() for _ in IDS]
    services: list[Process] = []
    try:
        for robot in ROBOTS:
            bus.bridge(robot, answer="done")
        services.append(serve(tmp_path, IDS[0], ports[0], [probe_at]))
        time.sleep(1.0)  # its subscriptions reach the probe
        acts = schedule(seed=23)
        start = time.monotonic()
        player = threading.Thread(target=play, args=(bus, acts, start), daemon=True)
        player.start()
        # While they talk: a second service, a third, then the first one stops.
        services.append(serve(tmp_path, IDS[1], ports[1], [probe_at, ports[0]]))
        services.append(serve(tmp_path, IDS[2], ports[2], [probe_at, ports[0], ports[1]]))
        joined = time.monotonic() - start
        first = services[0]
        first.proc.terminate()
        assert first.proc.wait(10) == 0
        stopped = time.monotonic() - start
        last_act = acts[-1][0]
        assert stopped < last_act, f"the first service stopped after the dialogues ({stopped:.1f} s, {last_act:.1f} s)"
        player.join(timeout=30)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not all(len(bus.of(r, "cmd")) >= len(PAPER_ACTIONS) for r in ROBOTS):
            time.sleep(0.1)
        time.sleep(1.0)  # nothing more comes: a command sent twice would show now
        wrong = {r: bus.actions(r) for r in ROBOTS if bus.actions(r) != PAPER_ACTIONS}
        if wrong:
            robot = next(iter(wrong))
            said = [f"{IDS.index(s.args[-1].split(':')[1].strip(chr(34)))}: {line}" for s in services
                    for line in s.lines if f'"{robot}"' in line]  # fmt: skip
            raise AssertionError(
                f"{len(wrong)} dialogues went wrong (services joined by {joined:.1f} s), e.g. {robot}: "
                f"{wrong[robot]}; acts {[(round(a[0], 2), a[2]) for a in acts if a[1] == robot]}; "
                f"what the services said of it:\n" + "\n".join(said)
            )
        by = {IDS.index(c["service"]) for r in ROBOTS for c in bus.of(r, "cmd")}
        assert by == {0, 1, 2}
        moved = [r for r in ROBOTS if len({c["service"] for c in bus.of(r, "cmd")}) > 1]
        assert len(moved) > 50  # most robots changed hands mid-dialogue, some twice
        for robot in ROBOTS:
            commands = bus.of(robot, "cmd")
            turns = [c["turn"] for c in commands]
            assert turns == sorted(set(turns)), (robot, turns)  # each turn once, in order, across services
            assert len({c["id"] for c in commands}) == len(commands)
        handed = [line for line in first.lines if "robots handed over" in line]
        assert handed and '"left": 0' in handed[-1], first.lines[-5:]
    finally:
        for service in reversed(services):
            service.stop()
        bus.close()
