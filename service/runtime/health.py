"""What the service reports about itself beyond the bus: a status line and a snapshot.

- The messages on the bus (``RobotHealth`` on ``pepper/{robot}/state/health``,
  ``ServiceHealth`` on ``pepper/@service/{zenoh id}/health``) are in
  ``schemas``, with the other messages; the fleet (``dialogue.fleet``)
  decides when they are sent.
- The systemd status line (``STATUS=``) sums the counters over all robots.
- ``Snapshot`` is an immutable copy of every counter, made on the event loop
  and read from another thread (the Prometheus endpoint) without a lock.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from pepper_pomdp.schemas import RobotHealth, keys

__all__ = ["CapSnapshot", "RobotHealth", "RobotSnapshot", "Snapshot", "health_key", "status_line"]

#: Where a robot's ``RobotHealth`` goes (kept here for callers of the older name).
health_key = keys.health


@dataclass(frozen=True, slots=True)
class RobotSnapshot:
    robot: str
    dropped: Mapping[str, int]
    observations: int
    commands: int
    lost: int


@dataclass(frozen=True, slots=True)
class CapSnapshot:
    """The robot cap: robots served (listed, with a bridge up), the cap, those waiting, those let go."""

    served: int = 0
    listed: int = 0
    bridged: int = 0
    cap: int = 0
    waiting: int = 0
    evicted: int = 0


@dataclass(frozen=True, slots=True)
class Snapshot:
    robots: tuple[RobotSnapshot, ...] = ()
    #: Inputs refused before any robot took them: invalid_key, robot_cap, not_served, overflow.
    refused: Mapping[str, int] = field(default_factory=dict)
    expired: int = 0
    fleet: CapSnapshot = field(default_factory=CapSnapshot)


def status_line(served: int, dropped: Mapping[str, int], refused: Mapping[str, int], waiting: int = 0) -> str:
    """``serving 3 robots; dropped 12 (late 10, overflow 2); refused 4 (invalid_key 4)``.

    With robots waiting for room: ``serving 1000 robots, 412 waiting; ...``.
    """

    def part(label: str, counts: Mapping[str, int]) -> str:
        total = sum(counts.values())
        detail = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
        return f"{label} {total}" + (f" ({detail})" if detail else "")

    robots = f"serving {served} robot{'s' if served != 1 else ''}" + (f", {waiting} waiting" if waiting else "")
    return f"{robots}; {part('dropped', dropped)}; {part('refused', refused)}"
