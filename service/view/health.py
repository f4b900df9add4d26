"""A robot's health report as the view reads it: leniently, as counters, and never recursing without end."""

from __future__ import annotations

import math
import re
from typing import Any

import msgspec

__all__ = ["MAX_COUNTERS", "MAX_NESTING", "health_counters", "nesting_within"]

#: Arrays and objects in a health report may nest this deep (its decoder would recurse without end).
MAX_NESTING = 16
_STRINGS = re.compile(rb'"(?:[^"\\]|\\.)*"')
_PAIRS = re.compile(rb"\[\]|\{\}")
_NOT_BRACKETS = bytes(c for c in range(256) if c not in b"[]{}")


def nesting_within(payload: bytes, limit: int) -> bool:
    """Whether the JSON's arrays and objects nest at most ``limit`` deep (False when they do not balance).

    Without recursion, in a handful of passes at C speed: strings out, every other
    character but brackets out, then the innermost pairs out, once per level.
    """
    brackets = _STRINGS.sub(b"", payload).translate(None, _NOT_BRACKETS)
    for _ in range(limit):
        if not brackets:
            return True
        brackets, removed = _PAIRS.subn(b"", brackets)
        if not removed:
            return False
    return not brackets


#: Counters of a health report the view keeps (the first ones; the service publishes about twenty).
MAX_COUNTERS = 128


def health_counters(payload: bytes) -> dict[str, float]:
    """The numbers in a health report: a JSON object of counters, nested objects flattened
    with dots (``{"drops": {"obs": 3}}`` → ``{"drops.obs": 3}``); anything else is ignored,
    and so are counters beyond the first ``MAX_COUNTERS`` and names over 100 characters.

    Raises ValueError when the payload is not a JSON object, or nests deeper than ``MAX_NESTING``.
    """
    if not nesting_within(payload, MAX_NESTING):
        raise ValueError(f"nested deeper than {MAX_NESTING} levels (or unbalanced)")
    try:
        data = msgspec.json.decode(payload)
    except msgspec.DecodeError as exc:
        raise ValueError(f"not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"expected a JSON object of counters, got {type(data).__name__}")
    out: dict[str, float] = {}

    def walk(prefix: str, obj: dict[str, Any], depth: int) -> None:
        for name, value in obj.items():
            path = f"{prefix}{name}"
            if isinstance(value, bool) or len(path) > 100 or len(out) >= MAX_COUNTERS:
                continue
            if isinstance(value, int | float) and math.isfinite(value):
                out[path] = value
            elif isinstance(value, dict) and depth < 3:
                walk(path + ".", value, depth + 1)

    walk("", data, 0)
    return out
