"""The recorder on a real zenoh bus: what the service heard and said, into MCAP, and back."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import Counter
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import zenoh

from pepper_pomdp.app import DialogueService
from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import ServiceConfig, parse_config
from pepper_pomdp.dialogue.replay_check import check
from pepper_pomdp.runtime.recorder import BackgroundRecorder, Recorder, service_recorder_config
from pepper_pomdp.runtime.recording import RecordingWriter, read_recording
from pepper_pomdp.runtime.zenoh_config import zenoh_config
from tests.integration.service.test_service_bus import PAPER_ACTIONS, play_paper
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.asyncio


@contextlib.asynccontextmanager
async def service(config: ServiceConfig, zconf: zenoh.Config) -> AsyncIterator[None]:
    task = asyncio.create_task(DialogueService(config, zconf, *load_brain(config)).run())
    try:
        yield
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def linked(a: zenoh.Session, b: zenoh.Session, timeout: float = 10.0) -> None:
    """Until ``a`` has a direct link to ``b`` (peers find each other through the service's gossip)."""
    for _ in range(int(timeout / 0.05)):
        if b.zid() in list(a.info.peers_zid()):
            await asyncio.sleep(0.2)  # and the subscriptions have crossed it
            return
        await asyncio.sleep(0.05)
    raise TimeoutError("the two sessions never linked")


def client_config(endpoint: str) -> zenoh.Config:
    config = zenoh.Config()
    for key, value in {
        "mode": '"client"',
        "scouting/multicast/enabled": "false",
        "connect/endpoints": json.dumps([endpoint]),
    }.items():
        config.insert_json5(key, value)
    return config


def settings(endpoint: str, robots: str = '["r1", "r2"]') -> ServiceConfig:
    return parse_config(f'robots = {robots}\n[zenoh]\nlisten = ["{endpoint}"]\n[turns]\nwindow = 0.3\n', "test.toml")


async def test_one_robots_dialogue_is_recorded_with_bus_times_and_replays_without_difference(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = settings(endpoint)
    async with service(config, zenoh_config("listen", config.zenoh)):
        # As `pepper-pomdp record` does: a zenoh client of the service, which passes it what its
        # peers (here the probe, standing for the bridge) publish to it.
        probe = Probe(endpoint)
        await probe.wait_connected("r1")
        recorder = Recorder.open(client_config(endpoint), RecordingWriter(tmp_path, flush_every=0.2), robot="r1")
        try:
            await asyncio.sleep(0.3)  # the recorder's subscriptions reach the service
            probe.bridge("r1", answer="done")
            await asyncio.sleep(0.2)
            probe.put("r2", "distance", {"band": "far"})  # another robot: not this recording's
            await play_paper(probe, "r1")
            await probe.wait_for("r1", "cmd", 6)
            await asyncio.sleep(0.3)
        finally:
            probe.close()
            recorder.stop()
            stopped = time.time()
    (path,) = recorder.writer.files
    recording = read_recording(path)
    assert recording.complete
    kinds = Counter(e.key for e in recording.entries)
    assert {k.split("/")[1] for k in kinds} == {"r1"}
    assert kinds["pepper/r1/cmd/action"] == 6 and kinds["pepper/r1/state/belief"] >= 6
    assert kinds["pepper/r1/evt/action"] == 6 and kinds["pepper/r1/obs/touch"] == 1
    assert kinds["pepper/r1/alive/bridge"] >= 1 and kinds["pepper/r1/alive/service"] >= 1
    for e in recording.entries:
        assert abs(e.log_time - stopped) < 30.0  # zenoh's timestamps: the bus's clock
        stamp = json.loads(e.payload).get("stamp")
        assert e.publish_time == (e.log_time if stamp is None else stamp)  # the sender's stamp
    commands = [json.loads(e.payload) for e in recording.entries if e.key.endswith("/cmd/action")]
    assert [c["action"] for c in commands] == PAPER_ACTIONS
    report = check(list(recording.messages()), config, *load_brain(config))
    assert report.differences == [] and report.turns["r1"] >= 6


async def test_the_services_own_recorder_waits_for_it_and_costs_its_peers_no_link(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = settings(endpoint, '["*"]')
    zconf = zenoh_config("listen", config.zenoh)
    recorder = BackgroundRecorder(service_recorder_config(zconf), RecordingWriter(tmp_path))  # before the service
    try:
        async with service(config, zconf):
            assert await asyncio.to_thread(recorder.wait_started, 10.0)
            probe = Probe(endpoint)
            try:
                await asyncio.sleep(0.5)
                probe.put("r9", "distance", {"band": "far"})  # the service's first robot
                await probe.wait_for("r9", "cmd", 1)
                await asyncio.sleep(0.3)
                # The probe (a bridge) talks to the service only: the recorder is the service's client.
                assert list(probe.session.info.peers_zid()) and recorder.recorder is not None
                assert recorder.recorder.session.zid() not in list(probe.session.info.peers_zid())
            finally:
                probe.close()
    finally:
        recorder.stop()
    entries = read_recording(recorder.writer.files[0]).entries
    keys = [e.key for e in entries]
    assert keys.index("pepper/r9/obs/distance") < keys.index("pepper/r9/cmd/action")
    assert "pepper/r9/state/belief" in keys and "pepper/r9/alive/service" in keys
