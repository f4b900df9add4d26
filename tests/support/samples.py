"""Samples as the bus hands them to the fleet, for tests that drive it without a bus."""

from __future__ import annotations

from dataclasses import dataclass

STAMP0 = 1_700_000_000.0


@dataclass(frozen=True)
class Item:
    """A sample as the bus hands it over (``runtime.bus.Inbound`` is one)."""

    kind: str
    key: str
    payload: bytes = b""
    bus_stamp: float | None = None
    arrival: float = STAMP0
    alive: bool = True
    size: int = 0
