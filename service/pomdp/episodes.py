"""A stratum's episodes in recorded turns: the data that ``pomdp.learn`` fits a model to.

An episode is one stratum's steps from its initial belief b0 (the start of a
session for the top stratum, entering it for a child); each step carries the
action the belief update predicted with (the stratum's last executed
action), the turn's evidence for the stratum's modalities and, when
annotated, the user's true state. ``episodes_from_turns`` cuts a robot's
turns into episodes by the strata controller's rules.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.belief import EvidenceValue, resolve_evidence
from pepper_pomdp.pomdp.model import FloatArray, Model

__all__ = ["Episode", "Step", "TurnRecord", "episodes_from_turns"]


@dataclass(frozen=True, slots=True)
class Step:
    """One step of one stratum: the action predicted with, the evidence, and the true state if known."""

    action: int
    evidence: tuple[tuple[str, int | FloatArray], ...]
    state: int | None = None


@dataclass(frozen=True, slots=True)
class Episode:
    stratum: str
    steps: tuple[Step, ...]
    source: str = ""


@dataclass(frozen=True, slots=True)
class TurnRecord:
    """What the service did in one turn, as its belief snapshot tells it.

    ``updated``: the strata that stepped; ``acting``/``action``: who acted and
    with what (the action becomes that stratum's last executed action);
    ``states``: true states by stratum, when annotated.
    """

    turn: int
    evidence: Mapping[str, EvidenceValue]
    updated: frozenset[str]
    acting: str | None
    action: str | None
    states: Mapping[str, str] = field(default_factory=dict)


def episodes_from_turns(model: Model, turns: Sequence[TurnRecord], source: str = "") -> list[Episode]:
    """The strata's episodes in one service's consecutive turns for one robot.

    Follows the strata controller's rules: a stratum's last action starts as
    its first action and changes when it acts; a child starts a new episode
    when its parent acts with its ``enter`` action and ends when the parent
    acts with its ``exit`` action; a turn number that does not increase is a
    restarted service, so everything starts again.
    """
    episodes: list[Episode] = []
    current: dict[str, list[Step]] = {}
    last_action: dict[str, int] = {}
    previous_turn = None

    def close(name: str) -> None:
        steps = current.pop(name, None)
        if steps:
            episodes.append(Episode(name, tuple(steps), source))
        last_action.pop(name, None)

    def close_below(name: str) -> None:
        for child in model.children(name):
            close_below(child.name)
            close(child.name)

    for record in turns:
        if previous_turn is not None and record.turn <= previous_turn:
            for s in model.strata:
                close(s.name)
        previous_turn = record.turn
        for name in record.updated:
            try:
                stratum = model.stratum(name)
            except KeyError:
                raise ModelError(f"{source}: turn {record.turn}: the model has no stratum {name!r}") from None
            evidence = {m: v for m, v in record.evidence.items() if m in stratum.modalities}
            if not evidence:
                continue
            try:
                resolved = tuple(resolve_evidence(stratum, evidence))
            except Exception as exc:
                raise ModelError(f"{source}: turn {record.turn}: {exc}") from None
            label = record.states.get(name)
            if label is not None and label not in stratum.states:
                raise ModelError(
                    f"{source}: turn {record.turn}: stratum {name!r} has no state {label!r} "
                    f"(states: {', '.join(stratum.states)})"
                )
            state = stratum.state_index(label) if label is not None else None
            current.setdefault(name, []).append(Step(last_action.get(name, 0), resolved, state))
        if record.acting is not None and record.action is not None:
            stratum = model.stratum(record.acting)
            if record.action not in stratum.actions:
                raise ModelError(
                    f"{source}: turn {record.turn}: stratum {stratum.name!r} has no action {record.action!r}"
                )
            for child in model.children(stratum.name):
                if record.action in (child.enter, child.exit):
                    close_below(child.name)
                    close(child.name)
            last_action[stratum.name] = stratum.action_index(record.action)
    for s in model.strata:
        close(s.name)
    return episodes
