"""The strata controller: runs a stratified model turn by turn.

Rules, for any tree of strata (the paper's two are one instance):

- A stratum steps (predict with its last executed action, then weigh in the
  turn's evidence for its modalities) only on turns that carry evidence for
  it; on other turns its belief and last decision stand.
- The top stratum always takes part. A stratum with an active child hands
  control down unless it chooses the child's ``exit`` action: then the child
  (and everything under it) is left, and the exit action is what the robot
  does. A stratum without an active child acts itself; when its action is a
  child's ``enter`` action, that child becomes active with its initial belief
  and drives the following turns.
- Only a stratum that stepped this turn acts: a turn with no evidence for the
  acting stratum yields no action.
- A stratum's first step (after the start or after being entered) follows
  the model's ``first_step``: predict with the named action (``None`` in the
  paper's model), with the action the policy takes at b0 (Cassandra files,
  as SARSOP's simulator does), or weigh the evidence against b0 itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import msgspec
import numpy as np

from pepper_pomdp.errors import EvidenceError, PolicyError
from pepper_pomdp.pomdp.belief import EvidenceValue, Resolved, resolve_evidence, soft_list
from pepper_pomdp.pomdp.model import FIRST_BY_POLICY, FIRST_OBSERVE, FloatArray, Model, Stratum
from pepper_pomdp.pomdp.policy import Policy, StratumPolicy
from pepper_pomdp.pomdp.updaters import Updater, update, updater_for

__all__ = ["SnapshotLike", "StrataController", "StratumReport", "TurnOutcome"]


class StratumReport(msgspec.Struct, frozen=True):
    """One stratum's part in a turn."""

    stratum: str
    #: The belief in state order: a tuple of floats for a small stratum (an array is made only for
    #: whoever asks for ``belief``), else a read-only array; neither can be written.
    values: Sequence[float] | FloatArray
    states: tuple[str, ...]
    updated: bool
    action: str | None
    value: float | None
    impossible: bool = False
    #: The next best action of this stratum under its belief, and its value (None with one action).
    runner_up: str | None = None
    runner_up_value: float | None = None

    @property
    def belief(self) -> FloatArray:
        """The belief as a read-only array, in state order."""
        values = self.values
        if isinstance(values, np.ndarray):
            return values
        return _read_only(np.array(values, dtype=np.float64))

    def belief_dict(self) -> dict[str, float]:
        values = self.values
        return dict(zip(self.states, values.tolist() if isinstance(values, np.ndarray) else values, strict=True))


class TurnOutcome(msgspec.Struct, frozen=True):
    """What a turn did: every active stratum's report and the action to carry out."""

    turn: int
    reports: tuple[StratumReport, ...]
    action: str | None
    stratum: str | None
    value: float | None
    ignored: tuple[str, ...] = ()
    #: Some stratum's evidence was impossible under the model (its predicted belief was kept).
    impossible: bool = False
    #: A stratum was left this turn (its parent chose its exit action).
    left: bool = False


class _StratumLike(Protocol):
    @property
    def name(self) -> str: ...
    @property
    def belief(self) -> Mapping[str, float]: ...
    @property
    def last_action(self) -> str | None: ...


class SnapshotLike(Protocol):
    """What ``restore`` reads of a turn's snapshot (``schemas.BeliefSnapshot`` is one)."""

    @property
    def turn(self) -> int: ...
    @property
    def strata(self) -> Sequence[_StratumLike]: ...
    @property
    def action(self) -> str | None: ...
    @property
    def acting_stratum(self) -> str | None: ...


def _read_only(array: FloatArray) -> FloatArray:
    array.flags.writeable = False
    return array


class _Node:
    """Mutable per-stratum state: belief, last executed action, active child.

    ``state`` is the belief as the stratum's updater keeps it, ``belief`` the
    same as a read-only array, made when asked for. A belief is replaced on
    every update, never written in place, so reports share it rather than copy it.
    """

    __slots__ = ("_belief", "active_child", "last_action", "modalities", "state", "stratum", "updater")
    _belief: FloatArray | None
    state: Any

    def __init__(self, stratum: Stratum, updater: Updater[Any]) -> None:
        self.stratum = stratum
        self.updater = updater
        self.modalities = frozenset(stratum.modalities)
        self.last_action: int | None = None  # None until the stratum's first step
        self.active_child: _Node | None = None
        self.reset()

    def reset(self) -> None:
        self.set(self.updater.initial())
        self.last_action = None
        self.active_child = None

    def set(self, state: Any) -> None:
        self.state, self._belief = state, None

    @property
    def belief(self) -> FloatArray:
        belief = self._belief
        if belief is None:
            belief = self._belief = self.updater.array(self.state)
        return belief


class StrataController:
    """Keeps one belief per stratum and decides each turn's action.

    Each stratum's belief is updated, and its policy consulted, by the updater
    ``updater(stratum, its policy)`` returns, chosen once here: by default
    plain floats for small strata with Q tables, numpy for the others
    (``pomdp.updaters``).
    """

    def __init__(
        self, model: Model, policy: Policy, *, updater: Callable[[Stratum, StratumPolicy], Updater[Any]] = updater_for
    ) -> None:
        missing = [s.name for s in model.strata if s.name not in policy.strata]
        if missing:
            raise PolicyError(f"the policy has nothing for stratum {missing[0]!r} (solve or train every stratum)")
        self.model = model
        self.policy = policy
        self._nodes = {s.name: _Node(s, updater(s, policy.strata[s.name])) for s in model.strata}
        self._top = self._nodes[model.top.name]
        self._listening_now: frozenset[str] | None = None
        #: The child a stratum's action enters, by action name (the first child that names it).
        self._entered: dict[str, dict[str, str]] = {}
        for s in model.strata:
            entered: dict[str, str] = {}
            for c in model.children(s.name):
                if c.enter is not None:
                    entered.setdefault(c.enter, c.name)
            self._entered[s.name] = entered
        self._modalities = frozenset(m for s in model.strata for m in s.modalities)
        #: (modality, value name) → value index, per stratum: hard evidence without a search.
        self._hard = {
            s.name: {(m, v): i for m, mod in s.modalities.items() for i, v in enumerate(mod.values)}
            for s in model.strata
        }
        #: Strata whose updater keeps beliefs in plain floats: soft evidence for them is a list too.
        self._plain = frozenset(name for name, node in self._nodes.items() if isinstance(node.state, list))
        self.turn = 0
        #: The strata that weighed evidence on the last turn, with the action whose Z they
        #: used: what ``amend`` weighs late evidence with.
        self._weighed: dict[str, tuple[_Node, int]] = {}

    def reset(self) -> None:
        """Forget everything: every stratum back to b0, only the top active."""
        for node in self._nodes.values():
            node.reset()
        self.turn = 0
        self._listening_now = None
        self._weighed = {}

    def restore(self, snapshot: SnapshotLike) -> None:
        """Continue from a turn's snapshot (``schemas.BeliefSnapshot``) instead of b0.

        Takes the chain of strata it lists (top first) with their beliefs, the
        stratum that acted and its action (entering a child, as the turn did), and
        the turn number. A stratum's ``last_action``, when the snapshot gives it,
        is the action it predicts from next; without it, a stratum with an active
        child is taken to have last done the child's ``enter`` action, and one
        that did not act on that turn starts as if on its first step. Late evidence for that turn cannot be
        weighed in after it. Checked before anything changes: a snapshot that does
        not fit the model raises ``EvidenceError`` and leaves everything as it was.
        """
        listed = list(snapshot.strata)
        if not listed or listed[0].name != self.model.top.name:
            raise EvidenceError(f"a snapshot starts with the top stratum {self.model.top.name!r}")
        beliefs: list[tuple[_Node, list[float]]] = []
        parent: _Node | None = None
        for entry in listed:
            node = self._nodes.get(entry.name)
            if node is None or (parent is not None and node.stratum.parent != parent.stratum.name):
                raise EvidenceError(f"stratum {entry.name!r} of the snapshot is not in the model's chain")
            states = node.stratum.states
            if set(entry.belief) != set(states):
                raise EvidenceError(f"the belief of stratum {entry.name!r} does not name its states {list(states)}")
            values = [float(entry.belief[s]) for s in states]
            total = sum(values)
            if not all(math.isfinite(v) and v >= 0.0 for v in values) or not total > 0.0:
                raise EvidenceError(f"the belief of stratum {entry.name!r} is not a distribution")
            beliefs.append((node, [v / total for v in values]))
            parent = node
        last = beliefs[-1][0]
        acted: int | None = None
        if snapshot.action is not None and snapshot.acting_stratum == last.stratum.name:
            if snapshot.action not in last.stratum.actions:
                raise EvidenceError(f"stratum {last.stratum.name!r} has no action {snapshot.action!r}")
            acted = last.stratum.action_index(snapshot.action)
        self.reset()
        for (node, values), child in zip(beliefs, [*(n for n, _ in beliefs[1:]), None], strict=True):
            plain = isinstance(node.updater.initial(), list)
            node.set(values if plain else _read_only(np.array(values, dtype=np.float64)))
            if child is not None:
                node.active_child = child
                enter = child.stratum.enter
                node.last_action = node.stratum.action_index(enter) if enter in node.stratum.actions else None
        last.last_action = acted
        for (node, _values), entry in zip(beliefs, listed, strict=True):
            if entry.last_action is not None and entry.last_action in node.stratum.actions:
                node.last_action = node.stratum.action_index(entry.last_action)  # said outright: it stands
        if acted is not None:
            entered = self._entered[last.stratum.name].get(last.stratum.actions[acted])
            if entered is not None:
                last.active_child = self._nodes[entered]
        self.turn = snapshot.turn

    def active_strata(self) -> list[Stratum]:
        """The chain of active strata, top first."""
        chain = []
        node: _Node | None = self._nodes[self.model.top.name]
        while node is not None:
            chain.append(node.stratum)
            node = node.active_child
        return chain

    def listening_modalities(self) -> set[str]:
        """The modalities the active strata take evidence from."""
        return set(self._listening())

    def _listening(self) -> frozenset[str]:
        """``listening_modalities``, kept until the chain of active strata changes."""
        if self._listening_now is None:
            self._listening_now = frozenset(m for s in self.active_strata() for m in s.modalities)
        return self._listening_now

    def acting_modalities(self) -> frozenset[str]:
        """The modalities of the lowest active stratum: the one that acts on the next turn."""
        node = self._top
        while node.active_child is not None:
            node = node.active_child
        return node.modalities

    def last_action(self, stratum: str) -> str | None:
        """The last action ``stratum`` took (None before its first step)."""
        node = self._nodes[stratum]
        return None if node.last_action is None else node.stratum.actions[node.last_action]

    def belief(self, stratum: str) -> FloatArray:
        return self._nodes[stratum].belief.copy()  # writeable, the caller's own

    def _resolve(self, stratum: Stratum, evidence: Mapping[str, EvidenceValue]) -> Resolved:
        """``resolve_evidence`` for this stratum's part of ``evidence``; hard values by a table."""
        hard = self._hard[stratum.name]
        plain = stratum.name in self._plain
        out: list[tuple[str, int | FloatArray | list[float]]] = []
        for name, value in evidence.items():  # in the evidence's order, as resolve_evidence takes it
            if name not in stratum.modalities:
                continue
            found: int | list[float] | None
            if isinstance(value, str):
                found = hard.get((name, value))
            elif plain and isinstance(value, Mapping):  # a recogniser's confidence: no array made
                found = soft_list(stratum.modalities[name].values, value)
            else:
                found = None
            if found is None:
                return resolve_evidence(stratum, {m: v for m, v in evidence.items() if m in stratum.modalities})
            out.append((name, found))
        return out

    def step(self, evidence: Mapping[str, EvidenceValue]) -> TurnOutcome:
        """Run one turn on ``evidence`` (modality name → hard or soft evidence).

        Evidence is checked before anything changes: a bad value raises
        ``EvidenceError`` and leaves every belief as it was.
        """
        if not self._modalities.issuperset(evidence):
            unknown = [m for m in evidence if m not in self._modalities]
            raise EvidenceError(
                f"no stratum has modality {unknown[0]!r} (modalities: {', '.join(sorted(self._modalities))})"
            )
        listening = self._listening()
        resolved: dict[str, Resolved] = {}
        node: _Node | None = self._top
        while node is not None:
            resolved[node.stratum.name] = self._resolve(node.stratum, evidence)
            node = node.active_child
        self.turn += 1
        self._weighed = {}
        reports: list[StratumReport] = []
        action = stratum_name = None
        value: float | None = None
        any_impossible = left = False
        node = self._top
        while node is not None:
            stratum = node.stratum
            ev = resolved.get(stratum.name, ())
            impossible = False
            chosen = second = None
            if ev:
                impossible = self._update(node, ev)
                best, best_value, values = node.updater.choose(node.state)
                chosen = (best, best_value)
                second = _runner_up(values, best)
                any_impossible = any_impossible or impossible
            child = node.active_child
            reports.append(
                StratumReport(
                    stratum.name,
                    _frozen(node.state),
                    stratum.states,
                    bool(ev),
                    stratum.actions[chosen[0]] if chosen else None,
                    chosen[1] if chosen else None,
                    impossible,
                    stratum.actions[second[0]] if second else None,
                    second[1] if second else None,
                )
            )
            if child is not None:
                if chosen is not None and stratum.actions[chosen[0]] == child.stratum.exit:
                    self._leave(child)
                    node.active_child = None
                    self._listening_now = None
                    left = True
                    node.last_action = chosen[0]
                    action, stratum_name, value = stratum.actions[chosen[0]], stratum.name, chosen[1]
                    break
                node = child
                continue
            if chosen is not None:
                node.last_action = chosen[0]
                action, stratum_name, value = stratum.actions[chosen[0]], stratum.name, chosen[1]
                entered = self._entered[stratum.name].get(action)
                if entered is not None:
                    child_node = self._nodes[entered]
                    child_node.reset()
                    node.active_child = child_node
                    self._listening_now = None
            break
        ignored = () if listening.issuperset(evidence) else tuple(m for m in evidence if m not in listening)
        return TurnOutcome(self.turn, tuple(reports), action, stratum_name, value, ignored, any_impossible, left)

    def _update(self, node: _Node, evidence: Resolved) -> bool:
        """Equation (1) for ``node``'s stratum: predict with the action before, weigh ``evidence`` in;
        True when the evidence was impossible (the predicted belief is kept)."""
        updater = node.updater
        action = self._action_before(node)
        if action is None:  # weighed against the belief as it is, with action 0's Z (no action yet)
            state, impossible = updater.weigh(node.state, 0, evidence)
        else:
            state, impossible = update(updater, node.state, action, evidence)
        node.set(state)
        self._weighed[node.stratum.name] = (node, 0 if action is None else action)
        return impossible

    @staticmethod
    def _action_before(node: _Node) -> int | None:
        """The action to predict with before this step's evidence; None: weigh it against the belief as is.

        The last action taken, or on a stratum's first step what ``first_step`` says
        (for ``FIRST_BY_POLICY``, the policy's action at the belief).
        """
        stratum = node.stratum
        if node.last_action is not None:
            return node.last_action
        if stratum.first_step == FIRST_OBSERVE:
            return None
        if stratum.first_step == FIRST_BY_POLICY:
            return node.updater.choose(node.state)[0]
        return stratum.action_index(stratum.first_step)

    def weighed_modalities(self) -> frozenset[str]:
        """The modalities of the strata that weighed evidence on the last turn: what ``amend`` can take."""
        weighed = self._weighed
        if len(weighed) == 1:  # the usual turn: one stratum stepped, its set as it is
            return next(iter(weighed.values()))[0].modalities
        return frozenset(m for node, _a in weighed.values() for m in node.modalities)

    def amend(self, outcome: TurnOutcome, evidence: Mapping[str, EvidenceValue]) -> TurnOutcome:
        """Weigh evidence that came after the last turn was decided into that turn's beliefs.

        Modalities are independent given the state, so weighing the rest of a
        turn's evidence afterwards gives the belief that weighing it all at
        once would have: Pepper's answer stands, and the next turn starts from
        the belief of the whole act. Only strata that weighed evidence on that
        turn (and have not been left or entered since) take it; the evidence of
        any other stratum is ignored, as ``ignored`` says. Checked before
        anything changes, as ``step``.
        """
        if outcome.turn != self.turn:
            raise EvidenceError(f"turn {outcome.turn} is not the last turn ({self.turn}): it cannot be amended")
        targets: list[tuple[_Node, int, Resolved]] = []
        ignored = [m for m in evidence if not any(m in node.modalities for node, _a in self._weighed.values())]
        for node, action in self._weighed.values():
            resolved = self._resolve(node.stratum, evidence)
            if resolved:
                targets.append((node, action, resolved))
        amended: dict[str, tuple[Sequence[float] | FloatArray, bool]] = {}
        for node, action, resolved in targets:
            state, impossible = node.updater.weigh(node.state, action, resolved)
            node.set(state)
            amended[node.stratum.name] = (_frozen(node.state), impossible)
        if not amended:
            return msgspec.structs.replace(outcome, ignored=(*outcome.ignored, *ignored))
        reports = tuple(
            msgspec.structs.replace(r, values=amended[r.stratum][0], impossible=r.impossible or amended[r.stratum][1])
            if r.stratum in amended
            else r
            for r in outcome.reports
        )
        return msgspec.structs.replace(
            outcome,
            reports=reports,
            ignored=(*outcome.ignored, *ignored),
            impossible=outcome.impossible or any(i for _b, i in amended.values()),
        )

    @staticmethod
    def _leave(node: _Node) -> None:
        """Deactivate ``node`` and every stratum under it."""
        current: _Node | None = node
        while current is not None:
            child = current.active_child
            current.reset()
            current = child


def _frozen(state: Any) -> Sequence[float] | FloatArray:
    """A belief as a report may hold it: a small stratum's floats as a tuple (the controller's own
    list is never handed out), an array as it is (read-only already)."""
    return tuple(state) if type(state) is list else state


def _runner_up(values: list[float], best: int) -> tuple[int, float] | None:
    """The action of highest value but ``best`` (the first on ties), or None when there is no other."""
    second = -1
    for i, v in enumerate(values):
        if i != best and (second < 0 or v > values[second]):
            second = i
    return None if second < 0 else (second, values[second])
