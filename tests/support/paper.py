"""The paper's scenario as a bridge sends it, and the six actions Table 1 gives for it."""

from __future__ import annotations

from typing import Any

#: (modality, observation body) per act; a pat on the head comes just after "thank you".
PAPER_TURNS: list[tuple[str, dict[str, Any]]] = [
    ("distance", {"band": "far"}),
    ("distance", {"metres": 0.8}),
    ("speech", {"text": "Hello.", "confidence": 0.9}),
    ("emotion", {"label": "sad"}),
    ("speech", {"text": "thank you"}),  # with a pat on the head, just after
    ("distance", {"band": "none"}),
]
PAPER_ACTIONS = ["Call", "Speak to", "Greet", "Cheer", "Shy", "End"]
#: What Pepper says for each of them (the default configuration's lines).
PAPER_SAYS = [
    "Come on, here!",
    "Let's talk with me.",
    "Hello.",
    "You look so sad! I will encourage you!",
    "I am shy",
    "Goodbye.",
]
