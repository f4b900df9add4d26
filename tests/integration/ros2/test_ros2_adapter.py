"""The ROS 2 adapter between a ROS 2 node (as rmw_zenoh makes one) and the dialogue service, on loopback.

The ROS 2 side is ``tests.support.ros2_peer``: rosbags' CDR and zenoh, with
rmw_zenoh's keys, tokens and attachment spelt out from its design document.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest
from structlog.testing import capture_logs

from pepper_pomdp.app import DialogueService
from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.ros2 import Adapter, BagWriter, load_ros2_config
from pepper_pomdp.runtime.zenoh_config import ZenohSpec, zenoh_config
from tests.support.paper import PAPER_ACTIONS
from tests.support.ros2_peer import STORE, RosPeer, header
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.asyncio

SERVICE = """
robots = ["r1"]
[zenoh]
listen = ["{endpoint}"]
[turns]
window = 0.3
command_timeout = 5.0
"""
T = {  # the types the peer publishes and subscribes to
    "expression": "hri_msgs/msg/Expression",
    "speech": "hri_msgs/msg/LiveSpeech",
    "engagement": "hri_msgs/msg/EngagementLevel",
    "tracked": "hri_msgs/msg/IdsList",
    "range": "sensor_msgs/msg/Range",
    "head": "naoqi_bridge_msgs/msg/HeadTouch",
    "command": "pepper_pomdp_msgs/msg/ActionCommand",
    "result": "pepper_pomdp_msgs/msg/ActionResult",
    "belief": "pepper_pomdp_msgs/msg/BeliefSnapshot",
    "decision": "std_msgs/msg/String",
}


def msg(name: str, **fields: Any) -> Any:
    cls = STORE.types[T[name]]
    if "header" in cls.__dataclass_fields__:
        fields.setdefault("header", header())
    return cls(**fields)


@contextlib.contextmanager
def adapter(endpoint: str, bag: BagWriter | None = None) -> Iterator[Adapter]:
    """The adapter with the default mapping, as its command line makes it (listening on loopback, so
    that the other peers reach it directly, as rmw_zenoh's sessions reach each other), joined to ``endpoint``."""
    with Adapter(load_ros2_config(None), zenoh_config("connect", ZenohSpec(connect=[endpoint])), bag=bag) as a:
        yield a


@contextlib.asynccontextmanager
async def system(bag: BagWriter | None = None) -> AsyncIterator[tuple[Adapter, RosPeer, Probe]]:
    """The service (with a bridge answering every command), the adapter and a ROS 2 peer."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = parse_config(SERVICE.format(endpoint=endpoint), "test.toml")
    service = DialogueService(config, zenoh_config("listen", config.zenoh), *load_brain(config))
    task = asyncio.create_task(service.run())
    probe = Probe(endpoint)
    peer = None
    try:
        await probe.wait_connected("r1")
        probe.bridge("r1", answer="done")
        with adapter(endpoint, bag) as a:
            peer = RosPeer(endpoint)
            for name, topic in (
                ("command", "/pepper/action"),
                ("result", "/pepper/action_result"),
                ("belief", "/pepper/belief"),
                ("decision", "/pepper/decision"),
            ):
                peer.subscribe(topic, T[name])
            await asyncio.sleep(0.3)
            yield a, peer, probe
    finally:
        if peer is not None:
            peer.close()
        probe.close()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def play_paper_through_ros(peer: RosPeer, pause: float = 0.45) -> None:
    """The paper's scenario, said by ROS4HRI and naoqi_driver2 topics."""
    peer.publish("/humans/persons/tracked", T["tracked"], msg("tracked", ids=["p1"]))  # somebody is there
    peer.publish("/humans/persons/p1/engagement_status", T["engagement"], msg("engagement", level=1))  # far
    await asyncio.sleep(pause)
    peer.publish(
        "/sonar/front",
        T["range"],
        msg("range", radiation_type=0, field_of_view=0.5, min_range=0.25, max_range=2.55, range=0.8, variance=0.0),
    )  # near
    await asyncio.sleep(pause)
    peer.publish(
        "/humans/voices/v1/speech",
        T["speech"],
        msg("speech", incremental="", final="Hello.", confidence=0.9, language="en-GB"),
    )
    await asyncio.sleep(pause)
    peer.publish(
        "/humans/faces/f1/expression",
        T["expression"],
        msg("expression", expression="sad", valence=-0.5, arousal=0.0, confidence=0.8),
    )
    await asyncio.sleep(pause)
    peer.publish(
        "/humans/voices/v1/speech",
        T["speech"],
        msg("speech", incremental="", final="thank you", confidence=1.0, language="en-GB"),
    )
    await asyncio.sleep(0.1)
    peer.publish("/head_touch", T["head"], msg("head", button=1, state=1))
    await asyncio.sleep(pause)
    peer.publish("/humans/persons/tracked", T["tracked"], msg("tracked", ids=[]))  # nobody any more
    await asyncio.sleep(pause)


async def test_the_papers_scenario_through_ros_topics_gives_the_six_actions_as_ros_messages(tmp_path: Path) -> None:
    bag = BagWriter(tmp_path / "bag")
    async with system(bag) as (a, peer, probe):
        await play_paper_through_ros(peer)
        await probe.wait_for("r1", "cmd", 6)
        peer.wait(lambda: len(peer.received["/pepper/action"]) >= 6 and len(peer.received["/pepper/belief"]) >= 6)
        peer.wait(lambda: len(peer.received["/pepper/action_result"]) >= 6)
        assert probe.actions("r1") == PAPER_ACTIONS
        commands = peer.received["/pepper/action"]
        assert [m.action for m, _, _ in commands] == PAPER_ACTIONS
        assert [m.data for m, _, _ in peer.received["/pepper/decision"]] == PAPER_ACTIONS
        assert commands[2][0].say == "Hello." and commands[0][0].robot == "r1"
        assert {m.id for m, _, _ in commands} == {c["id"] for c in probe.of("r1", "cmd")}
        # The observations the service took: those the ROS topics made.
        assert a.sent == {"distance": 3, "speech": 2, "emotion": 1, "touch": 1}
        assert sum(a.counts.values()) == 0
        # Each sample: rmw_zenoh's key and attachment (seq from 1, a recent timestamp, one GID per publisher).
        keys = {k for _, _, k in commands}
        assert keys == {
            "0/pepper/action/pepper_pomdp_msgs::msg::dds_::ActionCommand_/"
            "RIHS01_2b4d2d59bc2c46298075ad22ac1113b4f0248dd1efe1118c3c6308ae4cbe40fb"
        }
        attachments = [struct.unpack("<qqB16s", att) for _, att, _ in commands if att is not None]
        assert len(attachments) == 6
        assert [seq for seq, _, _, _ in attachments] == [1, 2, 3, 4, 5, 6]
        assert all(abs(stamp / 1e9 - time.time()) < 30 and length == 16 for _, stamp, length, _ in attachments)
        assert len({gid for *_, gid in attachments}) == 1
        belief_attachment = peer.received["/pepper/belief"][0][1]
        assert belief_attachment is not None
        other = struct.unpack("<qqB16s", belief_attachment)[3]
        assert other != attachments[0][3]
        shy = next(m for m, _, _ in peer.received["/pepper/belief"] if m.action == "Shy")
        assert {e.key for e in shy.evidence} >= {"speech", "touch"}
        assert [m.status for m, _, _ in peer.received["/pepper/action_result"]][:6] == ["done"] * 6
        # The graph: the node, a publisher per output, a subscription per concrete input topic.
        zid = a.zid
        graph = {k for k in peer.graph if f"/{zid}/" in k}
        assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/pepper_pomdp" in graph
        publishers = sorted(k.split("/")[9] for k in graph if "/MP/" in k)
        assert publishers == ["%pepper%action", "%pepper%action_result", "%pepper%belief", "%pepper%decision"]
        subscriptions = {k.split("/")[9]: k for k in graph if "/MS/" in k}
        assert set(subscriptions) >= {
            "%humans%faces%f1%expression",
            "%humans%voices%v1%speech",
            "%humans%persons%p1%engagement_status",
            "%humans%persons%tracked",
            "%sonar%front",
            "%head_touch",
            "%hand_touch",
        }
        face = subscriptions["%humans%faces%f1%expression"].split("/")
        assert face[10:] == [
            "hri_msgs::msg::dds_::Expression_",
            "RIHS01_411b88e0604397d44775d8ec6a4bc69398fb0dfbfe864c33a40fa99ee85f1b00",
            "::,10:,:,:,,",
        ]
    # The peer gone, the adapter closed: its recording is a rosbag2 folder ROS 2 reads.
    bag.close()
    check_recording(tmp_path / "bag")


def check_recording(folder: Path) -> None:
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    with AnyReader([folder], default_typestore=STORE) as reader:
        by_topic: dict[str, list[Any]] = {}
        for connection, _, raw in reader.messages():
            by_topic.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
        types = {c.topic: c.msgtype for c in reader.connections}
    assert [m.action for m in by_topic["/pepper/action"]] == PAPER_ACTIONS
    assert [m.final for m in by_topic["/humans/voices/v1/speech"]] == ["Hello.", "thank you"]
    assert types["/humans/faces/f1/expression"] == "hri_msgs/msg/Expression"
    assert types["/pepper/belief"] == "pepper_pomdp_msgs/msg/BeliefSnapshot"
    # ... and its MCAP file says so: the ros2 profile, ros2msg schemas, CDR messages.
    (mcap_file,) = folder.glob("*.mcap")
    with open(mcap_file, "rb") as f:
        mcap = make_reader(f)
        summary = mcap.get_summary()
        assert mcap.get_header().profile == "ros2"
    assert summary is not None
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    schema = next(s for s in summary.schemas.values() if s.name == "pepper_pomdp_msgs/msg/BeliefSnapshot")
    assert b"MSG: pepper_pomdp_msgs/StratumBelief" in schema.data and b"MSG: diagnostic_msgs/KeyValue" in schema.data


async def test_malformed_cdr_unknown_types_and_bad_attachments_are_counted_and_refused() -> None:
    async with system() as (a, peer, probe):
        topic = "/humans/faces/f1/expression"
        good = bytes(
            STORE.serialize_cdr(
                msg("expression", expression="happy", valence=0.0, arousal=0.0, confidence=0.9), T["expression"]
            )
        )
        dds, rihs = "hri_msgs::msg::dds_::Expression_", STORE.hash_rihs01(T["expression"])
        att = struct.pack("<qqB", 1, time.time_ns(), 16) + bytes(16)
        with capture_logs() as logs:
            for payload in (b"\x00\x01\x00\x00" + b"\xff" * 40, good[:-5], b"", b"\x00\x01\x00\x00"):
                for _ in range(3):
                    peer.raw(topic, dds, rihs, payload, att)
            peer.raw(topic, "std_msgs::msg::dds_::String_", STORE.hash_rihs01("std_msgs/msg/String"), good, att)
            peer.raw(topic, dds, "RIHS01_" + "0" * 64, good, att)  # another definition of Expression
            peer.raw(topic, dds, rihs, good, None)
            peer.raw(topic, dds, rihs, good, att[:20])
            peer.raw(topic, dds, rihs, b"\x00\x01\x00\x00" + b"\x00" * 70_000, att)
            bad = bytes(
                STORE.serialize_cdr(
                    msg("expression", expression="sad", valence=0.0, arousal=0.0, confidence=7.0), T["expression"]
                )
            )
            peer.raw(topic, dds, rihs, bad, att)
            probe.session.put("pepper/r1/cmd/action", b"not json")  # the service's side is checked too
            await asyncio.sleep(0.5)
            # Still taking good input: the next good message is an observation, and a turn.
            peer.publish("/humans/persons/p1/engagement_status", T["engagement"], msg("engagement", level=3))
            await probe.wait_for("r1", "cmd", 1)
            expected = {
                "over_cap": 1,
                "attachment": 2,
                "unknown_type": 2,
                "malformed": 12,
                "invalid": 1,
                "too_many_topics": 0,
                "overflow": 0,
                "service_invalid": 1,
            }
            # zenoh keeps no order across keys: the 70 kB sample may come after the good one
            for _ in range(200):  # 10 s at most
                if a.counts == expected:
                    break
                await asyncio.sleep(0.05)
        assert probe.actions("r1") == ["Speak to"]
        assert a.counts == expected
        assert a.sent == {"distance": 1}
        # One line per cause (a minute has not passed), each naming the key and the fault.
        lines = [e for e in logs if e["event"] == "ros2 input refused"]
        assert sorted(e["cause"] for e in lines) == [
            "attachment",
            "invalid",
            "malformed",
            "over_cap",
            "service_invalid",
            "unknown_type",
        ]
        malformed = next(e for e in lines if e["cause"] == "malformed")
        assert malformed["key"].startswith("0/humans/faces/f1/expression/") and "Expression" in malformed["error"]
        unknown = next(e for e in lines if e["cause"] == "unknown_type")
        assert "std_msgs::msg::dds_::String_" in unknown["error"]
