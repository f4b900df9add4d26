"""The ROS 2 message types the adapter speaks, their type hashes, and CDR in and out.

The standard types (``std_msgs``, ``sensor_msgs``, ``diagnostic_msgs``, …) come
with rosbags (its Jazzy store: the type hashes of Iron and later); the others
are the ``.msg`` files shipped in ``msg/`` (their sources in ``msg/README.md``),
registered after the standard ones, since a type's hash covers the types it
nests (REP-2011's RIHS01).

CDR is decoded by rosbags only after the payload's size is checked against a
cap: a sequence's declared length is then bounded by the bytes that follow
it, and any failure to decode (a cut payload, a length that runs past the end,
text that is not UTF-8) is a ``CdrError`` saying which type it was meant to be.
"""

from __future__ import annotations

import functools
from importlib import resources
from typing import Any

from pepper_pomdp.errors import PepperPomdpError

__all__ = [
    "SHIPPED",
    "CdrError",
    "UnknownTypeError",
    "dds_type_name",
    "decode",
    "encode",
    "message",
    "msgdef",
    "type_hash",
    "typestore",
]

#: The types defined by the ``.msg`` files in ``msg/``, in the order they are registered.
SHIPPED = (
    "hri_msgs/msg/Expression",
    "hri_msgs/msg/LiveSpeech",
    "hri_msgs/msg/EngagementLevel",
    "hri_msgs/msg/IdsList",
    "naoqi_bridge_msgs/msg/HeadTouch",
    "naoqi_bridge_msgs/msg/HandTouch",
    "pepper_pomdp_msgs/msg/StratumBelief",
    "pepper_pomdp_msgs/msg/ActionCommand",
    "pepper_pomdp_msgs/msg/ActionResult",
    "pepper_pomdp_msgs/msg/BeliefSnapshot",
)
_INSTALL = "the rosbags package is needed for ROS 2: pip install 'pepper-pomdp[ros2]'"


class CdrError(PepperPomdpError):
    """Raised when a payload is not the CDR of the message type it should be."""


class UnknownTypeError(PepperPomdpError):
    """Raised when a ROS 2 type is neither a standard one rosbags knows nor a shipped one."""


def msg_text(name: str) -> str:
    """The shipped ``.msg`` text of ``name`` (``pkg/msg/Type``)."""
    package, _, short = name.split("/")
    return (resources.files("pepper_pomdp.ros2") / "msg" / package / "msg" / f"{short}.msg").read_text("utf-8")


@functools.cache
def typestore() -> Any:
    """rosbags' Jazzy typestore, with the shipped types registered (built once)."""
    try:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        raise PepperPomdpError(_INSTALL) from None
    store = get_typestore(Stores.ROS2_JAZZY)
    for name in SHIPPED:
        store.register(get_types_from_msg(msg_text(name), name))
    return store


def _known(name: str) -> None:
    if name not in typestore().fielddefs:
        raise UnknownTypeError(
            f"{name!r} is not a ROS 2 message type known here (the standard ones and {', '.join(SHIPPED)})"
        )


@functools.cache
def type_hash(name: str) -> str:
    """The RIHS01 type hash of ``name``, e.g. ``RIHS01_df668c74…`` for ``std_msgs/msg/String``."""
    _known(name)
    return str(typestore().hash_rihs01(name))


@functools.cache
def msgdef(name: str) -> str:
    """The ``ros2msg`` definition of ``name`` with the types it nests, as rosbag2 and MCAP store it."""
    _known(name)
    return str(typestore().generate_msgdef(name, ros_version=2)[0])


def dds_type_name(name: str) -> str:
    """The type's name as DDS (and so rmw_zenoh) spells it: ``std_msgs::msg::dds_::String_``."""
    package, kind, short = name.split("/")
    return f"{package}::{kind}::dds_::{short}_"


def message(type_name: str, /, **fields: Any) -> Any:
    """A message of type ``type_name``; fields not given take their type's zero value."""
    _known(type_name)
    store = typestore()
    cls = store.types[type_name]
    values: dict[str, Any] = {}
    for field, (kind, spec) in store.fielddefs[type_name][1]:
        if field in fields:
            values[field] = fields.pop(field)
        else:
            values[field] = _zero(kind, spec)
    if fields:
        raise TypeError(f"{type_name} has no field {', '.join(fields)}")
    return cls(**values)


def _zero(kind: Any, spec: Any) -> Any:
    import numpy as np
    from rosbags.typesys.base import Nodetype

    if kind == Nodetype.BASE:
        base = spec[0]
        if base == "string" or base == "wstring":
            return ""
        if base == "bool":
            return False
        return 0.0 if base.startswith("float") else 0
    if kind == Nodetype.NAME:
        return message(spec)
    if kind == Nodetype.SEQUENCE:
        sub_kind, sub_spec = spec[0]
        if sub_kind == Nodetype.BASE and sub_spec[0] not in ("string", "wstring"):
            return np.array([], dtype=_numpy_kind(sub_spec[0]))
        return []
    raise TypeError(f"no zero value for a field of kind {kind}")


def _numpy_kind(base: str) -> str:
    return {"bool": "bool", "byte": "uint8", "char": "uint8", "octet": "uint8"}.get(base, base)


def encode(msg: Any, name: str) -> bytes:
    """The CDR bytes of ``msg`` (little-endian, with its encapsulation header)."""
    _known(name)
    return bytes(typestore().serialize_cdr(msg, name))


def decode(payload: bytes, name: str, *, max_bytes: int) -> Any:
    """The message of type ``name`` in ``payload``; ``CdrError`` for anything else."""
    _known(name)
    if len(payload) > max_bytes:
        raise CdrError(f"{len(payload)} bytes, more than the {max_bytes} allowed for a {name}")
    if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1):
        raise CdrError(f"not CDR: no CDR encapsulation header (a {name} was expected)")
    try:
        return typestore().deserialize_cdr(payload, name)
    except Exception as exc:  # rosbags fails in struct, numpy, its own checks or the UTF-8 codec
        raise CdrError(f"not the CDR of a {name}: {type(exc).__name__}: {exc}") from None
