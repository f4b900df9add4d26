"""From recorded messages to the turns the learner needs: one robot's belief snapshots, in order.

Every turn the service takes is published as a ``BeliefSnapshot`` that says
which strata stepped, on what evidence, and which stratum acted with what
action: exactly what ``pomdp.learn`` needs, without re-running the service.
Annotations (the user's true state per turn) join them by robot and turn.
"""

from __future__ import annotations

import csv
import os
from collections import defaultdict
from collections.abc import Iterable, Mapping

import msgspec

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.learn import Episode, TurnRecord, episodes_from_turns
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.schemas import BeliefSnapshot, decoder_for, keys

__all__ = ["LABEL_COLUMNS", "Labels", "episodes_of", "read_labels", "turns_by_robot", "write_labels"]

#: (robot, turn) -> {stratum: true state}
Labels = Mapping[tuple[str, int], Mapping[str, str]]
LABEL_COLUMNS = ("robot", "turn", "stratum", "state")


def turns_by_robot(
    messages: Iterable[tuple[float, str, bytes]], source: str, labels: Labels | None = None
) -> dict[str, list[TurnRecord]]:
    """Each robot's turns, from the belief snapshots among ``messages`` (bus time, key, payload)."""
    out: dict[str, list[TurnRecord]] = defaultdict(list)
    decoder = decoder_for(BeliefSnapshot)
    for _, key, payload in messages:
        try:
            parsed = keys.parse(key)
        except ValueError:
            continue  # not a robot's key
        if (parsed.channel, parsed.name) != ("state", "belief"):
            continue
        try:
            snapshot = decoder.decode(payload)
        except msgspec.DecodeError as exc:
            raise ModelError(f"{source}: an undecodable belief snapshot on {key}: {exc}") from None
        robot = parsed.robot
        states = (labels or {}).get((robot, snapshot.turn), {})
        out[robot].append(
            TurnRecord(
                turn=snapshot.turn,
                evidence=dict(snapshot.evidence),
                updated=frozenset(s.name for s in snapshot.strata if s.updated),
                acting=snapshot.acting_stratum,
                action=snapshot.action,
                states=states,
            )
        )
    return dict(out)


def episodes_of(
    model: Model, messages: Iterable[tuple[float, str, bytes]], source: str, labels: Labels | None = None
) -> list[Episode]:
    episodes: list[Episode] = []
    for robot, turns in turns_by_robot(messages, source, labels).items():
        episodes += episodes_from_turns(model, turns, f"{source} ({robot})")
    return episodes


def read_labels(path: str | os.PathLike[str]) -> dict[tuple[str, int], dict[str, str]]:
    """An annotation file: CSV with a header ``robot,turn,stratum,state``, one true state a line."""
    out: dict[tuple[str, int], dict[str, str]] = defaultdict(dict)
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in LABEL_COLUMNS if c not in (reader.fieldnames or ())]
            if missing:
                raise ModelError(f"{path}: no column {missing[0]!r} (the header is {','.join(LABEL_COLUMNS)})")
            for line, row in enumerate(reader, start=2):
                try:
                    turn = int(row["turn"])
                except ValueError:
                    raise ModelError(f"{path}, line {line}: turn {row['turn']!r} is not a whole number") from None
                out[(row["robot"], turn)][row["stratum"]] = row["state"]
    except OSError as exc:
        raise ModelError(f"{path}: cannot read the annotations: {exc.strerror}") from None
    return dict(out)


def write_labels(path: str | os.PathLike[str], rows: Iterable[tuple[str, int, str, str]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(LABEL_COLUMNS)
        writer.writerows(rows)
