"""The bus's key expressions, in one place for the service, the bridge and the tools.

| key | direction | payload |
|---|---|---|
| ``pepper/{robot}/obs/{modality}`` | bridge → service | an observation of that modality |
| ``pepper/{robot}/cmd/action`` | service → bridge | ``ActionCommand`` |
| ``pepper/{robot}/evt/action`` | bridge → service | ``ActionResult`` |
| ``pepper/{robot}/state/belief`` | service → anyone | ``BeliefSnapshot`` |
| ``pepper/{robot}/state/bridge`` | bridge → anyone | ``BridgeHealth`` |
| ``pepper/{robot}/state/health`` | service → anyone | ``RobotHealth`` |
| ``pepper/{robot}/cfg/catalogue`` | service → bridge | ``Catalogue`` (a queryable, and a put at start) |
| ``pepper/{robot}/alive/service``, ``…/alive/bridge`` | both | liveliness tokens |
| ``pepper/@service/{zenoh id}`` | service | its own liveliness token |
| ``pepper/@service/{zenoh id}/health`` | service → anyone | ``ServiceHealth`` |
| ``pepper/@service/{zenoh id}/shared`` | service | liveliness token: it shares the robots (``[fleet] share``) |

``@service`` is a verbatim chunk: no wildcard matches it (``pepper/**`` does
not), and no robot id can be it.
"""

from __future__ import annotations

import re
from typing import NamedTuple

__all__ = [
    "MAX_ROBOT_ID",
    "PREFIX",
    "BusKey",
    "alive",
    "belief",
    "bridge_state",
    "catalogue",
    "check_robot_id",
    "command",
    "health",
    "is_robot_id",
    "observation",
    "parse",
    "result",
    "robot_of",
    "service",
    "service_health",
    "handover",
    "service_leaving",
    "service_member",
    "service_member_id",
    "service_token",
]

PREFIX = "pepper"
#: A robot id: letters, digits, '_' and '-', at most this long. Nothing else can
#: become a key chunk, so no id is a wildcard ('*', '**'), a verbatim chunk ('$*')
#: or more than one chunk ('a/b').
MAX_ROBOT_ID = 64
_ROBOT_ID = re.compile(rf"[A-Za-z0-9_-]{{1,{MAX_ROBOT_ID}}}")


def is_robot_id(text: str) -> bool:
    return _ROBOT_ID.fullmatch(text) is not None


def check_robot_id(text: str) -> str:
    """``text`` if it is a robot id; ValueError saying what a robot id is otherwise."""
    if not is_robot_id(text):
        shown = text if len(text) <= 80 else text[:77] + "..."
        raise ValueError(f"{shown!r} is not a robot id (1 to {MAX_ROBOT_ID} letters, digits, '_' or '-')")
    return text


class BusKey(NamedTuple):
    """A key of this bus taken apart: ``pepper/{robot}/{channel}/{name}``."""

    robot: str
    channel: str  # obs, cmd, evt, state, cfg, alive
    name: str  # the modality, "action", "belief", "bridge", "catalogue", or who is alive

    def key(self) -> str:
        """The key again (with another robot: ``parse(key)._replace(robot=...).key()``)."""
        return f"{PREFIX}/{self.robot}/{self.channel}/{self.name}"


def parse(key: str) -> BusKey:
    """``key`` taken apart; ValueError if it is not ``pepper/{robot id}/{channel}/{name}``."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != PREFIX:
        raise ValueError(f"{key!r} is not a {PREFIX}/<robot>/<channel>/<name> key")
    check_robot_id(parts[1])
    return BusKey(parts[1], parts[2], parts[3])


def observation(robot: str, modality: str) -> str:
    return f"{PREFIX}/{robot}/obs/{modality}"


def command(robot: str) -> str:
    return f"{PREFIX}/{robot}/cmd/action"


def result(robot: str) -> str:
    return f"{PREFIX}/{robot}/evt/action"


def belief(robot: str) -> str:
    return f"{PREFIX}/{robot}/state/belief"


def bridge_state(robot: str) -> str:
    """The bridge's own health (``BridgeHealth``) for ``robot``."""
    return f"{PREFIX}/{robot}/state/bridge"


def health(robot: str) -> str:
    """The service's counters for ``robot`` (``RobotHealth``)."""
    return f"{PREFIX}/{robot}/state/health"


def service(zid: str) -> str:
    """The liveliness token of the service whose zenoh session id is ``zid``."""
    return f"{PREFIX}/@service/{zid}"


def service_health(zid: str) -> str:
    """The fleet's state as that service sees it (``ServiceHealth``)."""
    return f"{service(zid)}/health"


def service_member(zid: str) -> str:
    """The liveliness token of a service that shares the robots with the others holding one."""
    return f"{service(zid)}/shared"


def service_leaving(zid: str) -> str:
    """The liveliness token of a sharing service that is stopping: it hands its robots over,
    each at a turn boundary, and takes none (``schemas.ownership``)."""
    return f"{service(zid)}/leaving"


def service_token(key: str) -> tuple[str, str] | None:
    """(zenoh id, "shared" or "leaving") for a ``service_member`` or ``service_leaving`` key; None otherwise."""
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == PREFIX and parts[1] == "@service" and parts[3] in ("shared", "leaving"):
        if parts[2]:
            return parts[2], parts[3]
    return None


def service_member_id(key: str) -> str | None:
    """The zenoh id in a ``service_member`` key; None if ``key`` is not one."""
    token = service_token(key)
    return token[0] if token is not None and token[1] == "shared" else None


def handover(robot: str) -> str:
    """Where a sharing service says it has handed ``robot`` to another (``Handover``)."""
    return f"{PREFIX}/{robot}/state/owner"


def catalogue(robot: str) -> str:
    """The service's catalogue (``Catalogue``) for ``robot``: queried by its bridge."""
    return f"{PREFIX}/{robot}/cfg/catalogue"


def alive(robot: str, who: str) -> str:
    """Liveliness token of ``who`` ("service" or "bridge") for ``robot``."""
    return f"{PREFIX}/{robot}/alive/{who}"


def robot_of(key: str) -> str:
    """The robot id in a key of this bus (its second chunk)."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX:
        raise ValueError(f"{key!r} is not a {PREFIX}/<robot>/... key")
    return parts[1]
