"""Write the JSON Schema files of the bus messages, one per message type.

    python -m pepper_pomdp.schemas.generate            # (re)write schemas/*.schema.json
    python -m pepper_pomdp.schemas.generate --check    # exit 1, listing the files that are out of date

The schemas come from the msgspec Structs in ``schemas.messages`` and ``schemas.catalogue`` (via
``msgspec.json.schema_components``), so the Structs stay the single source;
the files are for people and for tools in other languages. Two rules that the
Structs check in ``__post_init__`` (exactly one of ``metres``/``band`` and of
``label``/``scores``; the scores are not all zero) are added here by hand, so
a JSON Schema validator refuses the same payloads the decoder does.

Output is deterministic (sorted keys, 2-space indent, a trailing newline), so
the files diff cleanly and ``--check`` can be run by the tests and CI.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgspec

from . import catalogue as c
from . import keys
from . import messages as m

__all__ = ["DRAFT", "MESSAGES", "SCHEMA_DIR", "MessageSpec", "check", "main", "render", "write"]

DRAFT = "https://json-schema.org/draft/2020-12/schema"
ID_PREFIX = "urn:pepper-pomdp:schema:"
SCHEMA_DIR = Path(__file__).resolve().parent
SUFFIX = ".schema.json"

Schema = dict[str, Any]


class MessageSpec(msgspec.Struct, frozen=True):
    """One schema file: its name (without the suffix), the Struct, and its bus key expressions."""

    name: str
    kind: type[msgspec.Struct]
    keys: tuple[str, ...]
    examples: tuple[Schema, ...] = ()

    @property
    def file_name(self) -> str:
        return self.name + SUFFIX


def _exactly_one(*branches: tuple[str, Schema]) -> Schema:
    """``oneOf``: exactly one of the named fields is present and not null."""
    return {"oneOf": [{"required": [field], "properties": {field: schema}} for field, schema in branches]}


def _distance_rules(schema: Schema) -> None:
    schema.update(_exactly_one(("metres", {"type": "number"}), ("band", {"type": "string"})))


def _emotion_rules(schema: Schema) -> None:
    not_all_zero = {
        "type": "object",
        "anyOf": [
            {"required": [name], "properties": {name: {"exclusiveMinimum": 0}}}
            for name in m.ExpressionScores.__struct_fields__
        ],
    }
    schema.update(_exactly_one(("label", {"type": "string"}), ("scores", not_all_zero)))


# Rules the Structs enforce in ``__post_init__``, which msgspec cannot see.
_EXTRA_RULES: dict[type[msgspec.Struct], Callable[[Schema], None]] = {
    m.DistanceObservation: _distance_rules,
    m.EmotionObservation: _emotion_rules,
}

MESSAGES: tuple[MessageSpec, ...] = (
    MessageSpec(
        "distance-observation",
        m.DistanceObservation,
        (keys.observation("{robot}", "distance"),),
        ({"band": "far"}, {"metres": 1.2, "sensor": "sonar"}),
    ),
    MessageSpec(
        "emotion-observation",
        m.EmotionObservation,
        (keys.observation("{robot}", "emotion"),),
        ({"label": "sad"}, {"scores": {"sad": 0.8, "neutral": 0.2}}),
    ),
    MessageSpec(
        "touch-observation",
        m.TouchObservation,
        (keys.observation("{robot}", "touch"),),
        ({"part": "head"},),
    ),
    MessageSpec(
        "speech-observation",
        m.SpeechObservation,
        (keys.observation("{robot}", "speech"),),
        ({"text": "hello"}, {"text": "thank you", "confidence": 0.7}),
    ),
    MessageSpec(
        "action-command",
        m.ActionCommand,
        (keys.command("{robot}"),),
        (
            {
                "id": "c-1",
                "robot": "pepper",
                "turn": 3,
                "stratum": "dialogue",
                "action": "Greet",
                "say": "Hello.",
            },
        ),
    ),
    MessageSpec(
        "action-result",
        m.ActionResult,
        (keys.result("{robot}"),),
        ({"id": "c-1", "status": "done"},),
    ),
    MessageSpec(
        "belief-snapshot",
        m.BeliefSnapshot,
        (keys.belief("{robot}"),),
        (
            {
                "robot": "pepper",
                "turn": 3,
                "strata": [
                    {"name": "dialogue", "belief": {"Sad": 0.7, "Happy": 0.3}, "action": "Cheer", "value": 46.2}
                ],
                "action": "Cheer",
            },
        ),
    ),
    MessageSpec(
        "bridge-health",
        m.BridgeHealth,
        (keys.bridge_state("{robot}"),),
        (
            {"robot": "pepper", "asr": "listening", "words": 23, "catalogue": "5f0c2a1d9e8b7a61"},
            {
                "robot": "pepper",
                "asr": "deaf",
                "reason": "empty vocabulary",
                "words": 0,
                "missing_intents": ["greet", "happy"],
            },
        ),
    ),
    MessageSpec(
        "robot-health",
        m.RobotHealth,
        (keys.health("{robot}"),),
        (
            {
                "robot": "pepper",
                "dropped": {"late": 2, "invalid": 0},
                "observations": 41,
                "commands": 9,
                "lost": 0,
                "bridge_alive": True,
                "stamp": 1700000000.0,
            },
        ),
    ),
    MessageSpec(
        "service-health",
        m.ServiceHealth,
        (keys.service_health("{zid}"),),
        (
            {
                "service": "4f1c9e0a",
                "served": 1000,
                "listed": 0,
                "bridged": 3,
                "cap": 1000,
                "waiting": 412,
                "refused": {"invalid_key": 0, "robot_cap": 9310, "not_served": 0, "overflow": 0},
                "evicted": 3,
                "expired": 0,
                "stamp": 1700000000.0,
            },
        ),
    ),
    MessageSpec(
        "handover",
        m.Handover,
        (keys.handover("{robot}"),),
        (
            {
                "robot": "r1",
                "service": "8d2f0c7a1b3e4d5f",
                "previous": "1c9e8b7a6d5f4e3d",
                "turn": 4,
                "taken_until": 1700000003.25,
                "stamp": 1700000003.4,
            },
        ),
    ),
    MessageSpec(
        "liveliness",
        m.Liveliness,
        (keys.alive("{robot}", "service"), keys.alive("{robot}", "bridge")),
        ({"alive": True}, {"alive": False}),
    ),
    MessageSpec(
        "catalogue",
        c.Catalogue,
        (keys.catalogue("{robot}"),),
        (
            {
                "version": "5f0c2a1d9e8b7a61",
                "vocabulary": {"hello": "greet", "thank you": "happy"},
                "intents": ["greet", "happy"],
                "actions": {
                    "Greet": {"say": "Hello.", "animation": "animations/Stand/Gestures/Hey_1"},
                    "None": {"send": False},
                },
            },
        ),
    ),
)


def _describe(spec: MessageSpec, docstring: str) -> str:
    label = "Bus key expression" if len(spec.keys) == 1 else "Bus key expressions"
    keys = ", ".join(f"`{key}`" for key in spec.keys)
    names = " (`{robot}` is the robot's name)" if "{robot}" in keys else " (`{zid}` is the service's zenoh id)"
    return f"{docstring}\n\n{label}: {keys}{names}."


def schema_for(spec: MessageSpec) -> Schema:
    """The self-contained JSON Schema of one message type (its own types under ``$defs``)."""
    (ref,), components = msgspec.json.schema_components([spec.kind], ref_template="#/$defs/{name}")
    root_name = ref["$ref"].rsplit("/", 1)[-1]
    root = dict(components.pop(root_name))
    _EXTRA_RULES.get(spec.kind, lambda _schema: None)(root)
    docstring = root.get("description") or inspect.getdoc(spec.kind) or ""
    root.update(
        {
            "$schema": DRAFT,
            "$id": ID_PREFIX + spec.name,
            "title": spec.kind.__name__,
            "description": _describe(spec, docstring),
        }
    )
    if spec.examples:
        root["examples"] = list(spec.examples)
    if components:
        root["$defs"] = components
    return root


def dumps(schema: Schema) -> str:
    """The canonical text of a schema file."""
    return json.dumps(schema, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def render() -> dict[str, str]:
    """Every schema file's name and text, in ``MESSAGES`` order."""
    return {spec.file_name: dumps(schema_for(spec)) for spec in MESSAGES}


def _stale(directory: Path, expected: dict[str, str]) -> list[Path]:
    """Schema files in ``directory`` that no message type produces any more."""
    return sorted(p for p in directory.glob("*" + SUFFIX) if p.name not in expected)


def check(directory: Path = SCHEMA_DIR) -> list[str]:
    """Names of the files that are missing, differ from ``render()`` or are stale."""
    expected = render()
    out_of_date = [
        name
        for name, text in expected.items()
        if not (directory / name).is_file() or (directory / name).read_text(encoding="utf-8") != text
    ]
    return out_of_date + [path.name for path in _stale(directory, expected)]


def write(directory: Path = SCHEMA_DIR) -> list[str]:
    """Bring ``directory`` up to date; the names of the files written or removed."""
    expected = render()
    changed = []
    directory.mkdir(parents=True, exist_ok=True)
    for name, text in expected.items():
        path = directory / name
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8", newline="\n")
            changed.append(name)
    for path in _stale(directory, expected):
        path.unlink()
        changed.append(path.name)
    return changed


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pepper_pomdp.schemas.generate",
        description="Write the JSON Schema file of each bus message type.",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="write nothing; exit 1 listing the files that are out of date",
    )
    parser.add_argument(
        "--dir",
        type=Path,
        default=SCHEMA_DIR,
        help="the folder of the schema files (default: %(default)s)",
    )
    args = parser.parse_args(argv)
    if args.check:
        out_of_date = check(args.dir)
        if out_of_date:
            sys.stderr.write(
                "out of date (run `python -m pepper_pomdp.schemas.generate`):\n"
                + "".join(f"  {name}\n" for name in out_of_date)
            )
            return 1
        sys.stdout.write(f"{len(MESSAGES)} schema files up to date\n")
        return 0
    changed = write(args.dir)
    report = (f"{'wrote' if (args.dir / name).exists() else 'removed'} {name}\n" for name in changed)
    sys.stdout.write("".join(report) or "up to date\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
