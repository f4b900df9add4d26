"""rmw_zenoh's wire rules, sans I/O: key expressions, liveliness tokens, attachments, QoS.

Each rule follows a section of rmw_zenoh's ``docs/design.md`` (ros2/rmw_zenoh,
commit 2feea92b2e423b74ae2a4c0171c56ac851db45af), named where it is used:

- "Topic and Service name mapping to Zenoh key expressions":
  ``<domain_id>/<fully_qualified_name>/<type_name>/<type_hash>`` (``topic_key``);
- "Graph Cache": the liveliness tokens of a node and of its publishers and
  subscriptions, under the hermetic prefix ``@ros2_lv`` (``node_token``,
  ``endpoint_token``), with names mangled (``/`` becomes ``%``, an empty
  name is ``%``) and the QoS in the compact form of ``qos_to_keyexpr``;
- "Publishers": the attachment of every sample: the sequence number and the
  source timestamp (nanoseconds since the Unix epoch) as little-endian int64,
  then the GID's length (one byte, 16) and the 16 bytes of the GID
  (``Attachment``);
- "Quality of Service": rmw_zenoh's defaults (reliable, volatile, keep last,
  depth 42), from which ``qos_to_keyexpr`` writes only what differs.

A GID need only be unique per entity: rmw_zenoh hashes the entity's liveliness
key expression with XXH3-128; here it is BLAKE2b-128 of the same key
expression (``gid``), which the standard library has.
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass
from typing import Literal

from pepper_pomdp.ros2.types import dds_type_name, type_hash

__all__ = [
    "ADMIN_SPACE",
    "DEFAULT_QOS",
    "Attachment",
    "AttachmentError",
    "EndpointToken",
    "QoS",
    "endpoint_token",
    "gid",
    "mangle",
    "namespace_for",
    "node_token",
    "parse_endpoint_token",
    "qualify",
    "topic_key",
]

ADMIN_SPACE = "@ros2_lv"
EntityKind = Literal["NN", "MP", "MS", "SS", "SC"]

# rmw's enums (rmw/types.h), as rmw_zenoh writes them in tokens.
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2


@dataclass(frozen=True, slots=True)
class QoS:
    """The QoS settings a token carries; the defaults are rmw_zenoh's own (design.md, "Quality of Service")."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42

    def keyexpr(self) -> str:
        """``qos_to_keyexpr``: each setting only where it differs from rmw_zenoh's default;
        deadline, lifespan and liveliness are left at their defaults (infinite, automatic)."""
        base = QoS()

        def part(value: int, default: int) -> str:
            return "" if value == default else str(value)

        return (
            f"{part(self.reliability, base.reliability)}:{part(self.durability, base.durability)}:"
            f"{part(self.history, base.history)},{part(self.depth, base.depth)}:,:,:,,"
        )


#: A publisher's or subscription's QoS here: rclcpp's default profile (reliable, volatile, depth 10).
DEFAULT_QOS = QoS(depth=10)

#: A ROS 2 name: chunks of letters, digits and '_', none starting with a digit (design.ros2.org,
#: "Topic and Service name mapping"), which also keeps '*', '$' and '%' out of key expressions.
_NAME = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+")
_NODE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def qualify(name: str, namespace: str = "") -> str:
    """The fully qualified ROS name of ``name`` (relative names go under ``namespace``).

    ``*`` stands for one chunk (a ROS4HRI id) in the adapter's input patterns, so
    it is allowed as a whole chunk; ValueError for anything ROS would refuse.
    """
    full = name if name.startswith("/") else f"{namespace.rstrip('/')}/{name}"
    check = "/".join("x" if chunk == "*" else chunk for chunk in full.split("/"))
    if _NAME.fullmatch(check) is None:
        raise ValueError(
            f"{name!r} is not a ROS 2 topic name (chunks of letters, digits and '_', "
            "none starting with a digit; '*' for one chunk in an input pattern)"
        )
    return full


def check_namespace(namespace: str) -> str:
    if namespace in ("", "/"):
        return ""
    if _NAME.fullmatch(namespace) is None:
        raise ValueError(f"{namespace!r} is not a ROS 2 namespace (e.g. /pepper1)")
    return namespace


def check_node_name(name: str) -> str:
    if _NODE.fullmatch(name) is None:
        raise ValueError(f"{name!r} is not a ROS 2 node name (letters, digits and '_')")
    return name


def namespace_for(robot: str) -> str:
    """A ROS namespace for a robot id: ``/`` and the id, with what ROS names refuse ('-') made '_'."""
    chunk = re.sub(r"[^A-Za-z0-9_]", "_", robot)
    return f"/{chunk if not chunk[:1].isdigit() else 'r' + chunk}"


def mangle(name: str) -> str:
    """A name in a token: each ``/`` replaced by ``%``; an empty name (or ``/``) is ``%`` (design.md, "Graph Cache")."""
    return name.replace("/", "%") if name not in ("", "/") else "%"


def topic_key(domain: int, topic: str, type_name: str) -> str:
    """The key expression of a topic's samples (design.md, "Topic and Service name mapping to
    Zenoh key expressions"): the topic without its leading slash, the DDS type name, the hash."""
    return f"{domain}/{topic.strip('/')}/{dds_type_name(type_name)}/{type_hash(type_name)}"


def node_token(domain: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "") -> str:
    """``@ros2_lv/<domain_id>/<session_id>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node_name>``."""
    return f"{ADMIN_SPACE}/{domain}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/{mangle(namespace)}/{node}"


def endpoint_token(
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: EntityKind,
    namespace: str,
    node: str,
    topic: str,
    type_name: str,
    qos: QoS = DEFAULT_QOS,
    enclave: str = "",
) -> str:
    """``@ros2_lv/<domain_id>/<session_id>/<node_id>/<entity_id>/<kind>/<enclave>/<namespace>/<node_name>/
    <topic>/<type_name>/<type_hash>/<qos>`` for a publisher (MP) or subscription (MS)."""
    return (
        f"{ADMIN_SPACE}/{domain}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/{mangle(namespace)}/"
        f"{node}/{mangle(topic)}/{dds_type_name(type_name)}/{type_hash(type_name)}/{qos.keyexpr()}"
    )


@dataclass(frozen=True, slots=True)
class EndpointToken:
    """A publisher's or subscription's token taken apart."""

    domain: int
    zid: str
    kind: str
    namespace: str
    node: str
    topic: str
    dds_type: str
    type_hash: str


def parse_endpoint_token(key: str) -> EndpointToken | None:
    """The parts of an MP/MS token; None for any other token (a node's, a service's, a malformed one)."""
    parts = key.split("/")
    if len(parts) != 13 or parts[0] != ADMIN_SPACE or parts[5] not in ("MP", "MS"):
        return None
    try:
        domain = int(parts[1])
    except ValueError:
        return None
    unmangle = lambda s: "" if s == "%" else s.replace("%", "/")  # noqa: E731
    return EndpointToken(
        domain, parts[2], parts[5], unmangle(parts[7]), parts[8], unmangle(parts[9]), parts[10], parts[11]
    )


def gid(token: str) -> bytes:
    """The entity's 16-byte GID: a hash of its liveliness key expression."""
    return hashlib.blake2b(token.encode(), digest_size=16).digest()


class AttachmentError(ValueError):
    """Raised when a sample's attachment is not rmw_zenoh's."""


_ATTACHMENT = struct.Struct("<qqB16s")


@dataclass(frozen=True, slots=True)
class Attachment:
    """A sample's attachment (design.md, "Publishers"): 8 + 8 + 1 + 16 = 33 bytes."""

    sequence_number: int
    source_timestamp: int  # nanoseconds since the Unix epoch
    gid: bytes

    def encode(self) -> bytes:
        return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp, len(self.gid), self.gid)

    @classmethod
    def decode(cls, data: bytes | None) -> Attachment:
        if data is None:
            raise AttachmentError("no attachment (rmw_zenoh attaches a sequence number, a timestamp and a GID)")
        if len(data) != _ATTACHMENT.size:
            raise AttachmentError(f"an attachment of {len(data)} bytes, not rmw_zenoh's {_ATTACHMENT.size}")
        seq, stamp, length, raw = _ATTACHMENT.unpack(data)
        if length != 16:
            raise AttachmentError(f"a GID of {length} bytes in the attachment, not 16")
        return cls(seq, stamp, raw)
