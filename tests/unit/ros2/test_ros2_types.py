"""The ROS 2 side without a bus: type hashes, rmw_zenoh's keys, tokens and attachment, the mapping."""

from __future__ import annotations

import math
import struct
from pathlib import Path
from types import SimpleNamespace

import msgspec
import pytest

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.ros2 import rmw, types
from pepper_pomdp.ros2.mapping import (
    DEFAULT_CONFIG,
    Converter,
    Input,
    Skip,
    convert,
    load_ros2_config,
    to_ros,
)
from pepper_pomdp.schemas import ActionCommand, BeliefSnapshot, StratumBelief

#: The RIHS01 hash of every shipped type, pinned: a changed .msg file (or a nested type
#: registered in the wrong order) changes its hash and every key expression of its topic.
PINNED = {
    "hri_msgs/msg/Expression": "RIHS01_411b88e0604397d44775d8ec6a4bc69398fb0dfbfe864c33a40fa99ee85f1b00",
    "hri_msgs/msg/LiveSpeech": "RIHS01_de61fbbcc7ef8727328315f4600d9e7cdab1b4e71e718f45e7a1eeb2d5d58080",
    "hri_msgs/msg/EngagementLevel": "RIHS01_275391f46d2e6cc0d21085f8e02dce6a8150baa57539ec99bd9f4e0321443788",
    "hri_msgs/msg/IdsList": "RIHS01_7e0812d1ac945c98fd3e393568d581ad0ab567f37b24eff633eab778c1bfe62d",
    "naoqi_bridge_msgs/msg/HeadTouch": "RIHS01_03974d3aabda4c9345944606f840515887e3b1f68d08381ce5a1393f3bcc1a2e",
    "naoqi_bridge_msgs/msg/HandTouch": "RIHS01_7b8b83b9924f2684ca5d1bfa47ed060efbf2b48869640d02c9355f56faab31b7",
    "pepper_pomdp_msgs/msg/ActionCommand": "RIHS01_2b4d2d59bc2c46298075ad22ac1113b4f0248dd1efe1118c3c6308ae4cbe40fb",
    "pepper_pomdp_msgs/msg/ActionResult": "RIHS01_988896641fa1d92a7f03afb07cec5078fc400c41d0c825790f07d8bdbb28316e",
    "pepper_pomdp_msgs/msg/BeliefSnapshot": "RIHS01_75e58473f32209098ba1d073d668196e4d1126b24ea115957e5c7947037b533f",
    # Standard types, as rmw_zenoh's design.md and Jazzy's sensor_msgs (with `variance`) have them.
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "sensor_msgs/msg/Range": "RIHS01_b42b62562e93cbfe9d42b82fe5994dfa3d63d7d5c90a317981703f7388adff3a",
}


@pytest.mark.parametrize("name", list(PINNED))
def test_type_hashes_are_pinned(name: str) -> None:
    assert types.type_hash(name) == PINNED[name]


def test_every_shipped_type_is_pinned() -> None:
    assert set(types.SHIPPED) - {"pepper_pomdp_msgs/msg/StratumBelief"} <= set(PINNED)


def test_an_unknown_type_is_refused_by_name() -> None:
    with pytest.raises(types.UnknownTypeError, match="no_msgs/msg/Nothing"):
        types.type_hash("no_msgs/msg/Nothing")


# --- rmw_zenoh's rules, field by field (docs/design.md) -----------------------------------------

ZID = "aac3178e146ba6f1fc6e6a4085e77f21"


def test_topic_key_is_design_mds_example() -> None:
    # "Topic and Service name mapping to Zenoh key expressions": the chatter example.
    assert rmw.topic_key(0, "/chatter", "std_msgs/msg/String") == (
        "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    assert rmw.topic_key(0, "/robot1/chatter", "std_msgs/msg/String").startswith("0/robot1/chatter/")


def test_node_token_field_by_field() -> None:
    # "Graph Cache": the listener node of the design document's example.
    token = rmw.node_token(2, ZID, 0, "", "listener")
    assert token == f"@ros2_lv/2/{ZID}/0/0/NN/%/%/listener"
    admin, domain, zid, nid, eid, kind, enclave, ns, node = token.split("/")
    assert (admin, domain, zid, nid, eid, kind, enclave, ns, node) == (
        "@ros2_lv",
        "2",
        ZID,
        "0",
        "0",
        "NN",
        "%",
        "%",
        "listener",
    )
    assert rmw.node_token(0, ZID, 0, "/pepper1", "pepper_pomdp").endswith("/NN/%/%pepper1/pepper_pomdp")


@pytest.mark.parametrize(("kind", "depth"), [("MS", 10), ("MP", 7)])
def test_endpoint_tokens_match_design_mds_examples(kind: str, depth: int) -> None:
    node = "listener" if kind == "MS" else "talker"
    token = rmw.endpoint_token(
        2,
        ZID,
        0,
        10,
        kind,  # type: ignore[arg-type]
        "",
        node,
        "/chatter",
        "std_msgs/msg/String",
        rmw.QoS(depth=depth),
    )
    assert token == (
        f"@ros2_lv/2/{ZID}/0/10/{kind}/%/%/{node}/%chatter/std_msgs::msg::dds_::String_/"
        f"RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,{depth}:,:,:,,"
    )
    parsed = rmw.parse_endpoint_token(token)
    assert parsed is not None
    assert (parsed.domain, parsed.zid, parsed.kind, parsed.namespace, parsed.node, parsed.topic) == (
        2,
        ZID,
        kind,
        "",
        node,
        "/chatter",
    )


def test_qos_writes_only_what_differs_from_rmw_zenohs_defaults() -> None:
    assert rmw.QoS().keyexpr() == "::,:,:,:,,"
    assert rmw.DEFAULT_QOS.keyexpr() == "::,10:,:,:,,"
    assert rmw.QoS(reliability=rmw.BEST_EFFORT, durability=rmw.TRANSIENT_LOCAL, depth=1).keyexpr() == "2:1:,1:,:,:,,"


def test_attachment_is_33_bytes_little_endian() -> None:
    gid = bytes(range(16))
    data = rmw.Attachment(7, 1_700_000_000_123_456_789, gid).encode()
    assert len(data) == 33
    assert data[:8] == (7).to_bytes(8, "little") and data[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert data[16] == 16 and data[17:] == gid
    assert rmw.Attachment.decode(data) == rmw.Attachment(7, 1_700_000_000_123_456_789, gid)
    for bad in (None, b"", data[:-1], data + b"x", struct.pack("<qqB16s", 1, 2, 8, gid)):
        with pytest.raises(rmw.AttachmentError):
            rmw.Attachment.decode(bad)


def test_a_gid_is_16_bytes_and_differs_per_entity() -> None:
    a, b = rmw.gid("@ros2_lv/0/x/0/1/MP/%/%/n/%a"), rmw.gid("@ros2_lv/0/x/0/2/MP/%/%/n/%a")
    assert len(a) == len(b) == 16 and a != b


@pytest.mark.parametrize("name", ["", "chatter", "/9lives", "/a//b", "/a/b*", "/a/$x", "/a/%b"])
def test_a_name_ros_would_refuse_is_refused(name: str) -> None:
    if name == "chatter":
        assert rmw.qualify(name, "/ns") == "/ns/chatter"
        return
    with pytest.raises(ValueError, match="not a ROS 2 topic name"):
        rmw.qualify(name)


# --- CDR --------------------------------------------------------------------------------------


def test_cdr_round_trip_and_refusals() -> None:
    msg = types.message("hri_msgs/msg/Expression", expression="sad", confidence=0.75)
    data = types.encode(msg, "hri_msgs/msg/Expression")
    back = types.decode(data, "hri_msgs/msg/Expression", max_bytes=1024)
    assert back.expression == "sad" and back.confidence == pytest.approx(0.75)
    for bad in (b"", b"\x00\x01", data[:-6], b"\x00\x01\x00\x00" + b"\xff" * 64, b"\x07" * 40):
        with pytest.raises(types.CdrError):
            types.decode(bad, "hri_msgs/msg/Expression", max_bytes=1024)
    with pytest.raises(types.CdrError, match="more than the 16 allowed"):
        types.decode(data, "hri_msgs/msg/Expression", max_bytes=16)


# --- the mapping ---------------------------------------------------------------------------------

CONFIG = load_ros2_config(None)


def _header() -> object:
    return types.message("std_msgs/msg/Header")


def test_the_default_mapping_parses_and_covers_rep155_and_naoqi_driver2() -> None:
    topics = {i.topic: i.type for i in CONFIG.inputs}
    assert topics["/humans/faces/*/expression"] == "hri_msgs/msg/Expression"
    assert topics["/humans/voices/*/speech"] == "hri_msgs/msg/LiveSpeech"
    assert topics["/humans/persons/*/engagement_status"] == "hri_msgs/msg/EngagementLevel"
    assert (
        topics["/head_touch"] == "naoqi_bridge_msgs/msg/HeadTouch" and topics["/sonar/front"] == "sensor_msgs/msg/Range"
    )
    assert msgspec.toml.decode(DEFAULT_CONFIG)["robot"] == "r1"


def test_messages_become_observations() -> None:
    expr = types.message("hri_msgs/msg/Expression", expression="furious", confidence=0.6)
    emotion = convert("hri_msgs/msg/Expression", expr, CONFIG)
    assert (emotion.label, emotion.confidence) == ("angry", pytest.approx(0.6))  # type: ignore[union-attr]
    speech = convert(
        "hri_msgs/msg/LiveSpeech", types.message("hri_msgs/msg/LiveSpeech", final="Hello.", confidence=0.9), CONFIG
    )
    assert (speech.text, speech.confidence) == ("Hello.", 0.9)  # type: ignore[union-attr]
    with pytest.raises(Skip):  # an incremental result only
        convert("hri_msgs/msg/LiveSpeech", types.message("hri_msgs/msg/LiveSpeech", incremental="Hel"), CONFIG)
    engaged = convert("hri_msgs/msg/EngagementLevel", types.message("hri_msgs/msg/EngagementLevel", level=3), CONFIG)
    assert engaged.band == "near"  # type: ignore[union-attr]
    with pytest.raises(Skip):
        convert("hri_msgs/msg/EngagementLevel", types.message("hri_msgs/msg/EngagementLevel", level=0), CONFIG)
    with pytest.raises(ValueError):
        convert("hri_msgs/msg/EngagementLevel", types.message("hri_msgs/msg/EngagementLevel", level=9), CONFIG)
    rng = types.message("sensor_msgs/msg/Range", range=0.8, min_range=0.25, max_range=2.55)
    assert convert("sensor_msgs/msg/Range", rng, CONFIG).metres == pytest.approx(0.8)  # type: ignore[union-attr]
    touch = convert(
        "naoqi_bridge_msgs/msg/HandTouch", types.message("naoqi_bridge_msgs/msg/HandTouch", hand=3, state=1), CONFIG
    )
    assert touch.part == "left_hand"  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="not a probability"):
        convert("hri_msgs/msg/LiveSpeech", types.message("hri_msgs/msg/LiveSpeech", final="hi", confidence=2.0), CONFIG)


def test_nobody_tracked_is_said_once_when_the_last_person_goes() -> None:
    conv = Converter(Input(topic="/humans/persons/tracked", type="hri_msgs/msg/IdsList"), CONFIG)
    said = []
    for ids in ([], ["p1"], ["p1"], [], [], ["p2"], []):
        try:
            said.append(conv.convert(SimpleNamespace(ids=ids, header=_header()), 0.0).band)  # type: ignore[union-attr]
        except Skip:
            said.append(None)
    assert said == [None, None, None, "none", None, None, "none"]


def test_min_interval_thins_a_sensor() -> None:
    conv = Converter(Input(topic="/sonar/front", type="sensor_msgs/msg/Range", min_interval=0.5), CONFIG)
    rng = types.message("sensor_msgs/msg/Range", range=1.0, min_range=0.25, max_range=2.55)
    kept = 0
    for i in range(10):  # 10 Hz for one second
        try:
            conv.convert(rng, i * 0.1)
            kept += 1
        except Skip:
            pass
    assert kept == 2


def test_service_messages_become_ros_messages() -> None:
    cmd = ActionCommand(id="c1", robot="r1", turn=3, stratum="dialogue", action="Greet", say="Hello.", stamp=12.5)
    ros = to_ros("commands", cmd, 0.0)
    assert (ros.action, ros.say, ros.turn, ros.header.stamp.sec, ros.header.stamp.nanosec) == (
        "Greet",
        "Hello.",
        3,
        12,
        500_000_000,
    )
    snap = BeliefSnapshot(
        robot="r1",
        turn=1,
        strata=[StratumBelief(name="distance", belief={"None": 0.2, "Far": 0.8})],
        evidence={"distance": "far", "emotion": {"sad": 0.9}},
    )
    ros = to_ros("beliefs", snap, 5.0)
    assert list(ros.strata[0].states) == ["None", "Far"] and list(ros.strata[0].probabilities) == [0.2, 0.8]
    assert math.isnan(ros.value) and [(e.key, e.value) for e in ros.evidence] == [
        ("distance", "far"),
        ("emotion", '{"sad":0.9}'),
    ]
    data = types.encode(ros, "pepper_pomdp_msgs/msg/BeliefSnapshot")
    assert types.decode(data, "pepper_pomdp_msgs/msg/BeliefSnapshot", max_bytes=4096).strata[0].name == "distance"


@pytest.mark.parametrize(
    ("text", "error"),
    [
        ('robot = "a b"', "not a robot id"),
        ('[[inputs]]\ntopic = "/x"\ntype = "std_msgs/msg/Bool"', "not one the adapter reads"),
        ('[[inputs]]\ntopic = "/x/**"\ntype = "hri_msgs/msg/Expression"', "not a ROS 2 topic name"),
        ('[engagement]\nVERY = "near"', "not a level"),
        ('colour = "blue"', "unknown field"),
    ],
)
def test_a_bad_mapping_is_refused_in_one_line(tmp_path: Path, text: str, error: str) -> None:
    path = tmp_path / "ros2.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=error):
        load_ros2_config(str(path))


def test_the_services_recordings_export_to_a_rosbag2_folder(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    from pepper_pomdp.ros2 import BagWriter
    from pepper_pomdp.ros2.export import export_recordings
    from pepper_pomdp.runtime.recording import Entry, RecordingWriter
    from pepper_pomdp.schemas import encode, keys

    with RecordingWriter(tmp_path / "rec", clock=lambda: 0.0) as writer:
        for i, robot in enumerate(("r1", "paper-0001-00")):
            cmd = ActionCommand(id=f"c{i}", robot=robot, turn=0, stratum="distance", action="Call")
            writer.write(Entry(10.0 + i, 10.0 + i, keys.command(robot), encode(cmd)))
            writer.write(Entry(10.5 + i, 10.5 + i, keys.result(robot), b'{"id": "c0", "status": "done"}'))
            writer.write(Entry(11.0 + i, 11.0 + i, keys.observation(robot, "distance"), b'{"band": "far"}'))
            writer.write(Entry(11.5 + i, 11.5 + i, keys.belief(robot), b"not json"))
    with BagWriter(tmp_path / "bag") as bag:
        counts = export_recordings(writer.files, bag, CONFIG)
    assert (counts.messages, counts.skipped, counts.invalid, counts.robots) == (6, 2, 2, ["paper-0001-00", "r1"])
    with AnyReader([tmp_path / "bag"], default_typestore=types.typestore()) as reader:
        got = sorted((c.topic, t) for c, t, _ in reader.messages())
    # Several robots: each under its id as a namespace, with what ROS names refuse made '_'.
    assert got == [
        ("/paper_0001_00/pepper/action", 11_000_000_000),
        ("/paper_0001_00/pepper/action_result", 11_500_000_000),
        ("/paper_0001_00/pepper/decision", 11_000_000_000),
        ("/r1/pepper/action", 10_000_000_000),
        ("/r1/pepper/action_result", 10_500_000_000),
        ("/r1/pepper/decision", 10_000_000_000),
    ]
    assert rmw.namespace_for("007") == "/r007"


def test_the_domain_comes_from_the_flag_the_configuration_or_ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> None:
    from pepper_pomdp.ros2 import domain_id

    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    assert domain_id(CONFIG) == 7 and domain_id(CONFIG, 2) == 2
    assert domain_id(msgspec.structs.replace(CONFIG, domain=4)) == 4
    monkeypatch.setenv("ROS_DOMAIN_ID", "")
    assert domain_id(CONFIG) == 0
    for bad in ("x", "300", "-1"):
        monkeypatch.setenv("ROS_DOMAIN_ID", bad)
        with pytest.raises(ConfigError, match="ROS_DOMAIN_ID"):
            domain_id(CONFIG)


def test_the_pages_table_of_hashes_is_the_computed_one() -> None:
    import re

    from tests.support.paths import REPO

    page = (REPO / "docs" / "ros2.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `([a-z_]+/msg/\w+)`[^|]*\| `([0-9a-f]{64})` \|$", page, re.M)
    assert len(rows) == len(PINNED)
    assert {name: f"RIHS01_{digest}" for name, digest in rows} == {name: types.type_hash(name) for name, _ in rows}
