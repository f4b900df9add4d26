"""A test-side ROS 2 node as rmw_zenoh makes one: a zenoh session, liveliness tokens, CDR, attachments.

Built from rosbags (CDR) and zenoh only, following rmw_zenoh's docs/design.md
independently of the adapter's code: its key expressions and tokens are
written out here by hand, so that a test compares two spellings of the rules.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import defaultdict
from typing import Any

import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from tests.support.paths import REPO
from tests.support.zenoh_probe import peer_config

MSG_DIR = REPO / "service" / "ros2" / "msg"


def typestore() -> Any:
    store = get_typestore(Stores.ROS2_JAZZY)
    for folder in sorted(MSG_DIR.glob("*/msg")):
        package = folder.parent.name
        # StratumBelief before BeliefSnapshot, which nests it.
        for path in sorted(folder.glob("*.msg"), key=lambda p: p.stem != "StratumBelief"):
            store.register(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
    return store


STORE = typestore()


def dds(name: str) -> str:
    package, _, short = name.split("/")
    return f"{package}::msg::dds_::{short}_"


def key(domain: int, topic: str, name: str) -> str:
    return f"{domain}/{topic.lstrip('/')}/{dds(name)}/{STORE.hash_rihs01(name)}"


class RosPeer:
    """One ROS 2 context with one node (``talker``): publishers and subscriptions on demand."""

    def __init__(self, endpoint: str, *, domain: int = 0, node: str = "ros_peer") -> None:
        # As rmw_zenoh's default session configuration: a peer that connects to the router and
        # listens on loopback, so that other sessions connect to it directly (gossip scouting).
        config = peer_config(connect=endpoint)
        config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        self.session = zenoh.open(config)
        self.zid = str(self.session.zid())
        self.domain = domain
        self.node = node
        self._tokens = [self.session.liveliness().declare_token(f"@ros2_lv/{domain}/{self.zid}/0/0/NN/%/%/{node}")]
        self._publishers: dict[str, tuple[Any, int]] = {}
        self._seq: dict[str, int] = defaultdict(int)
        self.received: dict[str, list[tuple[Any, bytes | None, str]]] = defaultdict(list)
        self._cond = threading.Condition()
        self._subs: list[Any] = []
        self.graph: set[str] = set()
        self._subs.append(
            self.session.liveliness().declare_subscriber(f"@ros2_lv/{domain}/**", self._on_token, history=True)
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.graph.add(str(sample.key_expr))
            else:
                self.graph.discard(str(sample.key_expr))
            self._cond.notify_all()

    def advertise(self, topic: str, name: str) -> None:
        entity = len(self._publishers) + 10
        mangled = topic.replace("/", "%")
        self._tokens.append(
            self.session.liveliness().declare_token(
                f"@ros2_lv/{self.domain}/{self.zid}/0/{entity}/MP/%/%/{self.node}/{mangled}/{dds(name)}/"
                f"{STORE.hash_rihs01(name)}/::,10:,:,:,,"
            )
        )
        publisher = self.session.declare_publisher(key(self.domain, topic, name))
        self._publishers[topic] = (publisher, entity)

    def publish(self, topic: str, name: str, msg: Any) -> None:
        if topic not in self._publishers:
            self.advertise(topic, name)
        publisher, entity = self._publishers[topic]
        self._seq[topic] += 1
        gid = bytes(range(entity, entity + 16))
        attachment = struct.pack("<qqB", self._seq[topic], time.time_ns(), 16) + gid
        publisher.put(bytes(STORE.serialize_cdr(msg, name)), attachment=attachment)

    def raw(self, topic: str, dds_type: str, type_hash: str, payload: bytes, attachment: bytes | None) -> None:
        """A sample of anything on a topic's key: for the refusals (blocking rather than dropped when the
        link is busy: what the test sends must arrive, or its count of refusals is short)."""
        self.session.put(
            f"{self.domain}/{topic.lstrip('/')}/{dds_type}/{type_hash}",
            payload,
            attachment=attachment,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def subscribe(self, topic: str, name: str) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            att = None if sample.attachment is None else sample.attachment.to_bytes()
            msg = STORE.deserialize_cdr(sample.payload.to_bytes(), name)
            with self._cond:
                self.received[topic].append((msg, att, str(sample.key_expr)))
                self._cond.notify_all()

        self._subs.append(self.session.declare_subscriber(key(self.domain, topic, name), on_sample))

    def wait(self, predicate: Any, timeout: float = 10.0) -> None:
        with self._cond:
            if not self._cond.wait_for(predicate, timeout):
                raise AssertionError("timed out waiting on the ROS 2 peer")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for t in self._tokens:
            t.undeclare()
        self.session.close()


def header(store: Any = STORE) -> Any:
    now = time.time()
    return store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=int(now), nanosec=int((now % 1) * 1e9)), frame_id=""
    )
