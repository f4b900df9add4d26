"""Turn timing fitted from recordings: how long after one act of a person the rest of it comes.

The aligner's pair windows (``[turns.join]``, see ``dialogue.turns``) say how
long after a reading of one modality a reading of another is still part of
the same act. People differ from lab to lab (a culture that pats sooner, a
recogniser that reports later), so ``pepper-pomdp learn`` fits them from
what was recorded:

- The acts are the readings that would open or join a turn: every speech and
  touch reading that maps to evidence, and each *change* of a state
  modality's value (a new band, a new dominant expression); a face read
  again and again is one act.
- For each ordered pair (A, B), the gap from each reading of A to the first
  reading of B after it, within ``horizon`` seconds and before A's next
  reading, is one sample.
- Gaps of acts that belong together are short and close; gaps between
  distinct acts are longer and spread. When the samples fall in two clear
  groups (the best two-class split of the sorted gaps, Otsu's criterion,
  leaves at least ``min_gap`` seconds between them), the window is the middle
  of that gap. When they form one group, it is "together" if its median is
  within the current window (the window becomes its 95th percentile plus
  ``margin``) and "apart" otherwise (the window stays below the group's 5th
  percentile less ``margin``, and never grows). Pairs with fewer than
  ``min_samples`` samples keep their window.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import msgspec
import numpy as np

from pepper_pomdp.dialogue.evidence import EvidenceMapper, Mapped
from pepper_pomdp.dialogue.settings import DialogueSettings
from pepper_pomdp.dialogue.turns import TurnAligner
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.schemas import decode_observation, keys

__all__ = ["Act", "PairFit", "TimingFit", "acts_of", "fit_turn_timing"]


@dataclass(frozen=True, slots=True)
class Act:
    stamp: float
    modality: str
    label: str


@dataclass(frozen=True, slots=True)
class PairFit:
    opener: str
    joiner: str
    samples: int
    before: float
    after: float
    #: "split" (two groups), "together", "apart", or "kept" (too few samples).
    how: str


@dataclass(frozen=True, slots=True)
class TimingFit:
    pairs: tuple[PairFit, ...]
    acts: int

    def join_table(self, current: Mapping[str, Mapping[str, float]]) -> dict[str, dict[str, float]]:
        """``current`` with every fitted pair set explicitly."""
        table = {row: dict(columns) for row, columns in current.items()}
        for p in self.pairs:
            if p.how != "kept":
                table.setdefault(p.opener, {})[p.joiner] = round(p.after, 2)
        return table

    def toml(self, current: Mapping[str, Mapping[str, float]]) -> str:
        """The ``[turns.join]`` section of a service configuration, with what it rests on."""
        lines = [f"# Fitted by pepper-pomdp learn from {self.acts} acts of the users recorded.", "[turns.join]"]
        for row, columns in self.join_table(current).items():
            lines.append(
                f"{_toml_key(row)} = {{ " + ", ".join(f"{_toml_key(c)} = {w:g}" for c, w in columns.items()) + " }"
            )
        return "\n".join(lines) + "\n"


def _toml_key(name: str) -> str:
    return name if name.replace("_", "").replace("-", "").isalnum() else f'"{name}"'


def acts_of(
    messages: Iterable[tuple[float, str, bytes]], config: DialogueSettings, model: Model
) -> dict[str, list[Act]]:
    """Each robot's acts, in stamp order, from the recorded observations (bus time, key, payload)."""
    readings: dict[str, list[tuple[float, str, Mapped]]] = defaultdict(list)
    mappers: dict[str, EvidenceMapper] = {}
    for bus_time, key, payload in messages:
        try:
            parsed = keys.parse(key)
        except ValueError:
            continue
        if parsed.channel != "obs":
            continue
        try:
            obs = decode_observation(parsed.name, payload)
        except (KeyError, msgspec.DecodeError):
            continue  # the service refused it too
        mapper = mappers.get(parsed.robot)
        if mapper is None:
            mapper = mappers[parsed.robot] = EvidenceMapper(config, model)
        mapped = mapper.map(parsed.name, obs)
        if not isinstance(mapped, Mapped):
            continue
        mapper.commit(mapped)
        stamp = obs.stamp if obs.stamp is not None else bus_time
        readings[parsed.robot].append((stamp, mapped.modality, mapped))
    kinds = config.observations.kinds()
    out: dict[str, list[Act]] = {}
    for robot, items in readings.items():
        items.sort(key=lambda r: r[0])
        last: dict[str, str] = {}
        acts = []
        for stamp, modality, mapped in items:
            if kinds.get(modality, "event") != "event":
                if last.get(modality) == mapped.label:
                    continue  # the same value read again: not a new act
                last[modality] = mapped.label
            acts.append(Act(stamp, modality, mapped.label))
        out[robot] = acts
    return out


def _gaps(acts_by_robot: Mapping[str, list[Act]], horizon: float) -> dict[tuple[str, str], list[float]]:
    gaps: dict[tuple[str, str], list[float]] = defaultdict(list)
    for acts in acts_by_robot.values():
        for i, a in enumerate(acts):
            seen: set[str] = set()
            for b in acts[i + 1 :]:
                if b.stamp - a.stamp > horizon or b.modality == a.modality:
                    break  # too far, or A's next act: later readings follow that one
                if b.modality not in seen:
                    seen.add(b.modality)
                    gaps[(a.modality, b.modality)].append(b.stamp - a.stamp)
    return gaps


def _split(gaps: np.ndarray) -> int | None:
    """Index of the best two-class split of sorted ``gaps`` (Otsu), None for fewer than 2 values."""
    n = len(gaps)
    if n < 2:
        return None
    best, best_k = -1.0, None
    total = gaps.sum()
    left = 0.0
    for k in range(1, n):
        left += gaps[k - 1]
        w0, w1 = k / n, (n - k) / n
        between = w0 * w1 * (left / k - (total - left) / (n - k)) ** 2
        if between > best:
            best, best_k = between, k
    return best_k


def fit_turn_timing(
    acts_by_robot: Mapping[str, list[Act]],
    aligner: TurnAligner,
    *,
    horizon: float = 3.0,
    min_samples: int = 10,
    min_gap: float = 0.2,
    margin: float = 0.1,
) -> TimingFit:
    """Fit the pair windows of ``aligner`` (its current ones are the starting point) to the acts recorded."""
    pairs = []
    for (opener, joiner), values in sorted(_gaps(acts_by_robot, horizon).items()):
        before = aligner.join_of(opener, joiner)
        gaps = np.sort(np.asarray(values, dtype=np.float64))
        if len(gaps) < min_samples:
            pairs.append(PairFit(opener, joiner, len(gaps), before, before, "kept"))
            continue
        k = _split(gaps)
        if k is not None and k >= 3 and len(gaps) - k >= 3 and gaps[k] - gaps[k - 1] >= min_gap:
            after, how = float(gaps[k - 1] + gaps[k]) / 2.0, "split"
        elif float(np.median(gaps)) <= before:
            after, how = float(np.percentile(gaps, 95)) + margin, "together"
        else:
            after, how = max(0.0, min(before, float(np.percentile(gaps, 5)) - margin)), "apart"
        pairs.append(PairFit(opener, joiner, len(gaps), before, after, how))
    return TimingFit(tuple(pairs), sum(len(a) for a in acts_by_robot.values()))
