"""From raw observations to the model's evidence.

Each observation type has a mapping, configured in the service
configuration (``[observations.*]``) and checked against the model at
start-up:

- distance: metres to a band, with hysteresis so a user standing at a
  border does not flap between bands; a band given by name passes through;
- speech: recognised text to an intent through a vocabulary (exact phrase
  first, then the longest vocabulary phrase found as whole words); the
  recogniser's confidence c is calibrated (``calibration``: a piecewise-linear
  map, by default fitted to NAOqi's word spotting, whose confidences are low)
  into p, the probability that the intent is right, which becomes soft
  evidence (p on the intent, the rest spread evenly); unknown words give no
  evidence;
- emotion: a label (with its confidence, like speech) or Pepper's five
  expression scores, which are soft evidence as they are;
- touch: the body part to the touch value; releases give no evidence.

A mapping returns ``Mapped`` (the model modality and its evidence) or
``Unmapped`` (why there is none), never raises for a well-formed message.
``commit`` tells the mapper a reading was taken: only then does it become
the band the hysteresis starts from.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

import msgspec

from pepper_pomdp.dialogue.settings import (
    DialogueSettings,
    DistanceSpec,
    EmotionSpec,
    SpeechSpec,
    TouchSpec,
)
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.pomdp.belief import EvidenceValue
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.schemas import (
    DistanceObservation,
    EmotionObservation,
    Observation,
    SpeechObservation,
    TouchObservation,
)
from pepper_pomdp.schemas.catalogue import default_actions, default_vocabulary

__all__ = ["EvidenceMapper", "Mapped", "Unmapped", "calibrate", "check_against_model"]


class Mapped(msgspec.Struct, frozen=True):
    modality: str
    value: EvidenceValue
    #: The value for change detection (the band, the intent, the dominant emotion).
    label: str


class Unmapped(msgspec.Struct, frozen=True):
    reason: str


_MARKERS = re.compile(r"<[^>]*>")
# Punctuation, and quotes that are not an apostrophe inside a word ("let's" stays).
_PUNCTUATION = re.compile(r"[^\w\s']+|(?<!\w)'|'(?!\w)")


def normalise_text(text: str) -> str:
    """Lower case, word-spotting markers (``<...>``) and punctuation removed, spaces collapsed."""
    text = _MARKERS.sub(" ", text.lower()).replace("\u2019", "'")
    return " ".join(_PUNCTUATION.sub(" ", text).split())


def _soft(values: tuple[str, ...], value: str, confidence: float) -> EvidenceValue:
    if confidence >= 1.0 or len(values) == 1:
        return value
    rest = (1.0 - confidence) / (len(values) - 1)
    return {v: (confidence if v == value else rest) for v in values}


def calibrate(points: Sequence[tuple[float, float]], confidence: float) -> float:
    """The probability that a recognition is right, read off ``points`` ([confidence, probability],
    confidences increasing) by straight lines, flat beyond the ends; no points: ``confidence``."""
    if not points:
        return confidence
    if confidence <= points[0][0]:
        return points[0][1]
    for (c0, p0), (c1, p1) in zip(points, points[1:], strict=False):
        if confidence <= c1:
            return p0 + (p1 - p0) * (confidence - c0) / (c1 - c0)
    return points[-1][1]


class EvidenceMapper:
    """The mapping for one robot (distance hysteresis is per robot state)."""

    def __init__(self, config: DialogueSettings, model: Model) -> None:
        self._obs = config.observations
        self._values = {m: s.modalities[m].values for s in model.strata for m in s.modalities}
        self._band: str | None = None
        self._labels = {k.lower(): v for k, v in self._obs.emotion.labels.items()}
        self._parts = {k.lower(): v for k, v in self._obs.touch.parts.items()}
        vocabulary = {normalise_text(k): v for k, v in self._obs.speech.vocabulary.items()}
        self._vocabulary = vocabulary
        self._phrases = sorted(vocabulary, key=len, reverse=True)

    def map(self, modality: str, obs: Observation) -> Mapped | Unmapped:
        if isinstance(obs, DistanceObservation):
            return self._distance(self._obs.distance, obs)
        if isinstance(obs, SpeechObservation):
            return self._speech(self._obs.speech, obs)
        if isinstance(obs, EmotionObservation):
            return self._emotion(self._obs.emotion, obs)
        if isinstance(obs, TouchObservation):
            return self._touch(self._obs.touch, obs)
        return Unmapped(f"no mapping for {modality}")  # pragma: no cover - the union is exhaustive

    def commit(self, mapped: Mapped) -> None:
        """The reading was taken (not dropped as late or duplicate): it becomes the current band."""
        if mapped.modality == self._obs.distance.modality:
            self._band = mapped.label

    # -- distance --------------------------------------------------------------

    def band_of(self, metres: float) -> str:
        """The band of ``metres`` given the current band (hysteresis)."""
        spec = self._obs.distance
        bands = spec.bands
        names = [b.value for b in bands]

        def index(d: float) -> int:
            return next(i for i, b in enumerate(bands) if b.below is None or d < b.below)

        raw = index(metres)
        if self._band is None or self._band not in names:
            return names[raw]
        current = names.index(self._band)
        if raw > current:  # moving away: must pass the border by the hysteresis
            return names[max(index(metres - spec.hysteresis), current)]
        if raw < current:  # coming closer: the same, the other way
            return names[min(index(metres + spec.hysteresis), current)]
        return names[current]

    def _distance(self, spec: DistanceSpec, obs: DistanceObservation) -> Mapped | Unmapped:
        if obs.band is not None:
            band = obs.band.lower()
            known = [b.value for b in spec.bands]
            if band not in known:
                return Unmapped(f"unknown distance band {obs.band!r} (bands: {', '.join(known)})")
        else:
            assert obs.metres is not None
            band = self.band_of(obs.metres)
        return Mapped(spec.modality, band, band)

    # -- speech ----------------------------------------------------------------

    def intent_of(self, text: str) -> str | None:
        said = normalise_text(text)
        if said in self._vocabulary:
            return self._vocabulary[said]
        padded = f" {said} "
        for phrase in self._phrases:
            if f" {phrase} " in padded:
                return self._vocabulary[phrase]
        return None

    def _speech(self, spec: SpeechSpec, obs: SpeechObservation) -> Mapped | Unmapped:
        if obs.confidence < spec.min_confidence:
            return Unmapped(f"speech confidence {obs.confidence} is below min_confidence {spec.min_confidence}")
        intent = self.intent_of(obs.text)
        if intent is None:
            return Unmapped(f"no intent in the vocabulary for {obs.text!r}")
        probability = calibrate(spec.calibration, obs.confidence)
        return Mapped(spec.modality, _soft(self._values[spec.modality], intent, probability), intent)

    # -- emotion ---------------------------------------------------------------

    def _emotion(self, spec: EmotionSpec, obs: EmotionObservation) -> Mapped | Unmapped:
        values = self._values[spec.modality]
        if obs.scores is not None:
            soft: dict[str, float] = {}
            for name, p in obs.scores.as_dict().items():
                value = self._labels.get(name, name)
                if value not in values:
                    return Unmapped(f"expression {name!r} maps to {value!r}, which the model does not have")
                soft[value] = soft.get(value, 0.0) + p
            dominant = max(soft, key=soft.__getitem__)
            return Mapped(spec.modality, soft, dominant)
        assert obs.label is not None
        value = self._labels.get(obs.label.lower(), obs.label.lower())
        if value not in values:
            return Unmapped(f"unknown emotion {obs.label!r} (values: {', '.join(values)})")
        return Mapped(spec.modality, _soft(values, value, obs.confidence), value)

    # -- touch -----------------------------------------------------------------

    def _touch(self, spec: TouchSpec, obs: TouchObservation) -> Mapped | Unmapped:
        if not obs.pressed:
            return Unmapped("a release is not evidence")
        value = self._parts.get(obs.part.lower())
        if value is None:
            return Unmapped(f"touch part {obs.part!r} is not mapped (parts: {', '.join(self._parts)})")
        return Mapped(spec.modality, value, value)


def check_against_model(config: DialogueSettings, model: Model) -> None:
    """Refuse, at start-up, a mapping that names modalities or values the model lacks."""
    values = {m: s.modalities[m].values for s in model.strata for m in s.modalities}
    obs = config.observations
    where = config.source

    def need(section: str, modality: str, key: str, targets: dict[str, str]) -> None:
        if modality not in values:
            raise ConfigError(
                f"{where}: observations.{section}.modality {modality!r} is not a modality of the model "
                f"(modalities: {', '.join(sorted(values))})"
            )
        shipped = default_vocabulary() if key == "vocabulary" else {}
        for entry, target in targets.items():
            if target not in values[modality]:
                hint = (
                    "; it is a default phrase: set observations.speech.replace_vocabulary = true "
                    "to give the whole vocabulary"
                    if shipped.get(entry) == target
                    else ""
                )
                raise ConfigError(
                    f"{where}: observations.{section}.{key}: {entry!r} maps to {target!r}, which modality "
                    f"{modality!r} does not have (values: {', '.join(values[modality])}){hint}"
                )

    known = {"default", *values}

    def modality_names(setting: str, names: Iterable[str]) -> None:
        for name in names:
            if name not in known:
                raise ConfigError(
                    f'{where}: turns.{setting}: {name!r} is neither "default" nor a modality of the model '
                    f"(modalities: {', '.join(sorted(values))})"
                )

    turns = config.turns
    for setting in ("window", "respond"):
        table = getattr(turns, setting)
        if isinstance(table, dict):
            modality_names(setting, table)
    modality_names("join", turns.join)
    modality_names("barge_in", turns.barge_in)
    for opener, row in turns.join.items():
        modality_names(f"join.{opener}", row)
    confidences = [c for c, _p in obs.speech.calibration]
    if any(b <= a for a, b in zip(confidences, confidences[1:], strict=False)):
        raise ConfigError(
            f"{where}: observations.speech.calibration: the confidences {confidences} must increase "
            "from one [confidence, probability] point to the next"
        )
    # An action the configuration sets (not one of the shipped defaults left as
    # it is) must be one the model can choose: [actions.Gret] is a misspelling.
    model_actions = {a for s in model.strata for a in s.actions}
    defaults = default_actions()
    for name, spec in config.actions.items():
        if name not in model_actions and defaults.get(name) != spec:
            raise ConfigError(
                f"{where}: actions.{name}: the model has no action {name!r} "
                f"(actions: {', '.join(sorted(model_actions))})"
            )

    need(
        "distance", obs.distance.modality, "bands", {f"band {i + 1}": b.value for i, b in enumerate(obs.distance.bands)}
    )
    need("speech", obs.speech.modality, "vocabulary", obs.speech.vocabulary)
    need("emotion", obs.emotion.modality, "labels", obs.emotion.labels)
    need("touch", obs.touch.modality, "parts", obs.touch.parts)
