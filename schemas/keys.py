"""The bus's key expressions, in one place for the service, the bridge and the tools.

| key | direction | payload |
|---|---|---|
| ``pepper/{robot}/obs/{modality}`` | bridge → service | an observation of that modality |
| ``pepper/{robot}/cmd/action`` | service → bridge | ``ActionCommand`` |
| ``pepper/{robot}/evt/action`` | bridge → service | ``ActionResult`` |
| ``pepper/{robot}/state/belief`` | service → anyone | ``BeliefSnapshot`` |
| ``pepper/{robot}/alive/service``, ``…/alive/bridge`` | both | liveliness tokens |
"""

from __future__ import annotations

__all__ = [
    "PREFIX",
    "alive",
    "belief",
    "command",
    "observation",
    "result",
    "robot_of",
]

PREFIX = "pepper"


def observation(robot: str, modality: str) -> str:
    return f"{PREFIX}/{robot}/obs/{modality}"


def command(robot: str) -> str:
    return f"{PREFIX}/{robot}/cmd/action"


def result(robot: str) -> str:
    return f"{PREFIX}/{robot}/evt/action"


def belief(robot: str) -> str:
    return f"{PREFIX}/{robot}/state/belief"


def alive(robot: str, who: str) -> str:
    """Liveliness token of ``who`` ("service" or "bridge") for ``robot``."""
    return f"{PREFIX}/{robot}/alive/{who}"


def robot_of(key: str) -> str:
    """The robot id in a key of this bus (its second chunk)."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX:
        raise ValueError(f"{key!r} is not a {PREFIX}/<robot>/... key")
    return parts[1]
