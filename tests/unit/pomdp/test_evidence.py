"""From raw observations to the model's evidence (service/evidence.py)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pepper_pomdp.config import ServiceConfig, parse_config
from pepper_pomdp.dialogue.evidence import EvidenceMapper, Mapped, Unmapped, check_against_model
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.schemas import (
    DistanceObservation,
    EmotionObservation,
    ExpressionScores,
    SpeechObservation,
    TouchObservation,
)

SPEECH_VALUES = ("greet", "sad", "fun", "happy", "unhappy")
MODEL = load_model()  # the paper's model


@pytest.fixture
def model() -> Model:
    return MODEL


@pytest.fixture
def mapper(model: Model) -> EvidenceMapper:
    return EvidenceMapper(ServiceConfig(), model)


def mapper_for(toml: str, model: Model) -> EvidenceMapper:
    config = parse_config(toml, "robot.toml")
    check_against_model(config, model)
    return EvidenceMapper(config, model)


def distance_bands(mapper: EvidenceMapper, metres: list[float]) -> list[str]:
    """Bands of successive readings, each taken (committed) as the service does."""
    out = []
    for m in metres:
        mapped = mapper.map("distance", DistanceObservation(metres=m))
        assert isinstance(mapped, Mapped)
        assert mapped.modality == "distance"
        assert mapped.value == mapped.label
        mapper.commit(mapped)
        out.append(mapped.label)
    return out


# -- distance --------------------------------------------------------------------

# Default bands: near below 1.5 m, far below 4.0 m, none beyond; hysteresis 0.2 m.
HYSTERESIS_CASES = [
    pytest.param([3.0, 1.45, 1.25, 1.6, 1.8], ["far", "far", "near", "near", "far"], id="near-far-border-both-ways"),
    pytest.param([3.0, 4.1, 4.3, 3.9, 3.7], ["far", "far", "none", "none", "far"], id="far-none-border-both-ways"),
    pytest.param([1.45, 1.55, 1.45, 1.55], ["near", "near", "near", "near"], id="standing-on-the-border-does-not-flap"),
    pytest.param([1.45], ["near"], id="first-reading-near-no-hysteresis"),
    pytest.param([1.55], ["far"], id="first-reading-far-no-hysteresis"),
    pytest.param([1.0, 5.0], ["near", "none"], id="near-straight-to-none"),
    pytest.param([6.0, 0.5], ["none", "near"], id="none-straight-to-near"),
    pytest.param([1.0, 4.1], ["near", "far"], id="near-to-just-past-the-far-border-is-far"),
    pytest.param([6.0, 1.4], ["none", "far"], id="none-to-just-inside-near-is-far"),
]


@pytest.mark.parametrize(("metres", "bands"), HYSTERESIS_CASES)
def test_distance_in_metres_maps_to_a_band_with_hysteresis(
    mapper: EvidenceMapper, metres: list[float], bands: list[str]
) -> None:
    assert distance_bands(mapper, metres) == bands


@pytest.mark.parametrize(
    ("metres", "bands"),
    [
        pytest.param([2.0, 0.8, 0.4, 1.4, 1.6], ["far", "far", "near", "near", "far"], id="wide-hysteresis"),
        pytest.param([3.5, 2.9, 2.4, 3.1], ["none", "none", "far", "far"], id="custom-far-none-border"),
    ],
)
def test_configured_bands_and_hysteresis_are_used(model: Model, metres: list[float], bands: list[str]) -> None:
    mapper = mapper_for(
        """
        [observations.distance]
        hysteresis = 0.5
        bands = [{ value = "near", below = 1.0 }, { value = "far", below = 3.0 }, { value = "none" }]
        """,
        model,
    )
    assert distance_bands(mapper, metres) == bands


def test_without_hysteresis_the_band_follows_every_border_crossing(model: Model) -> None:
    mapper = mapper_for("[observations.distance]\nhysteresis = 0.0\n", model)
    assert distance_bands(mapper, [1.45, 1.55, 1.45, 4.05]) == ["near", "far", "near", "none"]


def test_hysteresis_is_per_mapper(model: Model) -> None:
    r1, r2 = EvidenceMapper(ServiceConfig(), model), EvidenceMapper(ServiceConfig(), model)
    assert distance_bands(r1, [3.0, 1.45]) == ["far", "far"]
    assert distance_bands(r2, [1.45]) == ["near"]


@pytest.mark.parametrize(
    ("band", "expected"), [("far", "far"), ("NEAR", "near"), ("None", "none")], ids=["lower", "upper", "mixed"]
)
def test_a_band_given_by_name_passes_through(mapper: EvidenceMapper, band: str, expected: str) -> None:
    assert mapper.map("distance", DistanceObservation(band=band)) == Mapped("distance", expected, expected)


def test_a_band_given_by_name_becomes_the_current_band_for_hysteresis(mapper: EvidenceMapper) -> None:
    mapped = mapper.map("distance", DistanceObservation(band="near"))
    assert isinstance(mapped, Mapped)
    mapper.commit(mapped)
    assert distance_bands(mapper, [1.6, 1.8]) == ["near", "far"]


def test_a_reading_not_taken_does_not_move_the_hysteresis(mapper: EvidenceMapper) -> None:
    assert distance_bands(mapper, [1.0]) == ["near"]
    mapper.map("distance", DistanceObservation(metres=3.0))  # mapped, then dropped as late: no commit
    assert distance_bands(mapper, [1.4]) == ["near"]


def test_an_unknown_band_name_gives_no_evidence(mapper: EvidenceMapper) -> None:
    mapped = mapper.map("distance", DistanceObservation(band="close"))
    assert isinstance(mapped, Unmapped)
    assert "'close'" in mapped.reason and "near, far, none" in mapped.reason
    # ... and does not disturb the current band.
    assert distance_bands(mapper, [3.0, 1.45]) == ["far", "far"]


# -- speech ----------------------------------------------------------------------

VOCABULARY_CASES = [
    pytest.param("hello", "greet", id="exact-phrase"),
    pytest.param("nice to meet you", "greet", id="exact-long-phrase"),
    pytest.param("i am sad", "sad", id="exact-phrase-with-a-shorter-one-inside"),
    pytest.param("Good Morning", "greet", id="case-insensitive"),
    pytest.param("well hi there", "greet", id="phrase-among-other-words"),
    pytest.param("hello i am sad", "sad", id="longest-phrase-wins-over-earlier-shorter"),
    pytest.param("thank you now go away", "happy", id="longest-phrase-wins-over-later-shorter"),
    pytest.param("stop that's fun", "fun", id="longest-phrase-with-apostrophe-wins"),
    pytest.param("let's play a game", "fun", id="phrase-at-the-start"),
    pytest.param("this is nice", None, id="phrase-inside-a-word-is-not-a-match"),
    pytest.param("stopwatch", None, id="word-prefix-is-not-a-match"),
    pytest.param("sadness", None, id="word-suffix-is-not-a-match"),
    pytest.param("what is the weather", None, id="no-phrase-at-all"),
]


@pytest.mark.parametrize(("text", "intent"), VOCABULARY_CASES)
def test_speech_maps_to_the_intent_of_the_vocabulary_phrase(
    mapper: EvidenceMapper, text: str, intent: str | None
) -> None:
    assert mapper.intent_of(text) == intent


PUNCTUATION_CASES = [
    pytest.param("Hello!", "greet", id="exclamation"),
    pytest.param("hello?!", "greet", id="several-marks"),
    pytest.param("Thank you.", "happy", id="full-stop"),
    pytest.param("Hi, there", "greet", id="comma"),
    pytest.param("good-morning", "greet", id="hyphen-separates-words"),
    pytest.param("  HELLO   ", "greet", id="surrounding-spaces"),
    pytest.param("I don't like it...", "unhappy", id="apostrophe-inside-a-word-kept"),
    pytest.param("let's play!", "fun", id="apostrophe-and-exclamation"),
    pytest.param("<...> dance <...>", "fun", id="word-spotting-markers"),
    pytest.param("<garbage> go away", "unhappy", id="word-spotting-marker-with-text"),
    pytest.param("...", None, id="only-punctuation"),
    pytest.param("<...>", None, id="only-a-marker"),
    pytest.param(
        "'hello'",
        "greet",
        id="single-quoted",
    ),
    pytest.param(
        "that\u2019s fun",
        "fun",
        id="typographic-apostrophe",
    ),
]


@pytest.mark.parametrize(("text", "intent"), PUNCTUATION_CASES)
def test_punctuation_and_word_spotting_markers_are_ignored(
    mapper: EvidenceMapper, text: str, intent: str | None
) -> None:
    assert mapper.intent_of(text) == intent


def test_configured_vocabulary_phrases_are_normalised_like_the_recognised_text(model: Model) -> None:
    mapper = mapper_for(
        '[observations.speech]\nvocabulary = { "Hello there!" = "greet", "Let\'s DANCE" = "fun" }\n', model
    )
    assert mapper.intent_of("hello there") == "greet"
    assert mapper.intent_of("HELLO, THERE") == "greet"
    assert mapper.intent_of("ok let's dance now") == "fun"


UNCALIBRATED = "[observations.speech]\ncalibration = []\n"


def test_uncalibrated_confident_speech_is_hard_evidence_for_its_intent(model: Model) -> None:
    mapper = mapper_for(UNCALIBRATED, model)
    assert mapper.map("speech", SpeechObservation(text="Hello", confidence=1.0)) == Mapped("speech", "greet", "greet")


def test_uncalibrated_confidence_becomes_soft_evidence_spread_evenly_over_the_other_intents(model: Model) -> None:
    mapped = mapper_for(UNCALIBRATED, model).map("speech", SpeechObservation(text="thank you", confidence=0.6))
    assert isinstance(mapped, Mapped)
    assert mapped.label == "happy"
    assert isinstance(mapped.value, dict)
    assert set(mapped.value) == set(SPEECH_VALUES)
    assert mapped.value == pytest.approx({"greet": 0.1, "sad": 0.1, "fun": 0.1, "happy": 0.6, "unhappy": 0.1})


@pytest.mark.parametrize(
    ("confidence", "probability"),
    [(0.2, 0.2 + 0.25 * 0.2 / 0.3), (0.45, 0.8), (0.5, 0.825), (0.65, 0.9), (1.0, 0.95)],
)
def test_word_spotting_confidences_are_calibrated_by_default(
    mapper: EvidenceMapper, confidence: float, probability: float
) -> None:
    mapped = mapper.map("speech", SpeechObservation(text="<...> hello <...>", confidence=confidence))
    assert isinstance(mapped, Mapped) and isinstance(mapped.value, dict)
    assert mapped.value["greet"] == pytest.approx(probability)
    assert sum(mapped.value.values()) == pytest.approx(1.0)


def test_a_configured_calibration_table_is_read_by_straight_lines_and_flat_beyond_its_ends(model: Model) -> None:
    mapper = mapper_for("[observations.speech]\ncalibration = [[0.2, 0.3], [0.6, 0.7]]\n", model)

    def greet(confidence: float) -> float:
        mapped = mapper.map("speech", SpeechObservation(text="hello", confidence=confidence))
        assert isinstance(mapped, Mapped) and isinstance(mapped.value, dict)
        return mapped.value["greet"]

    assert greet(0.2) == pytest.approx(0.3)
    assert greet(0.4) == pytest.approx(0.5)
    assert greet(0.9) == pytest.approx(0.7)


def test_a_turn_window_for_an_unknown_modality_is_refused(model: Model) -> None:
    with pytest.raises(ConfigError, match=r"robot.toml: turns.window: 'speach' is neither \"default\" nor a modality"):
        mapper_for("[turns]\nwindow = { default = 0.5, speach = 1.5 }\n", model)
    mapper_for("[turns]\nwindow = { default = 0.5, speech = 1.5, touch = 1.0 }\n", model)


def test_a_calibration_whose_confidences_do_not_increase_is_refused(model: Model) -> None:
    with pytest.raises(ConfigError, match=r"robot.toml: observations.speech.calibration: .*must increase"):
        mapper_for("[observations.speech]\ncalibration = [[0.5, 0.3], [0.4, 0.7]]\n", model)
    with pytest.raises(ConfigError, match="calibration"):
        mapper_for("[observations.speech]\ncalibration = [[0.5, 1.3]]\n", model)


@pytest.mark.parametrize(
    ("confidence", "mapped"),
    [(0.0, False), (0.19, False), (0.2, True), (0.9, True)],
    ids=["zero", "just-below", "at-min-confidence", "above"],
)
def test_speech_below_min_confidence_gives_no_evidence(mapper: EvidenceMapper, confidence: float, mapped: bool) -> None:
    result = mapper.map("speech", SpeechObservation(text="hello", confidence=confidence))
    assert isinstance(result, Mapped) is mapped
    if not mapped:
        assert isinstance(result, Unmapped) and "min_confidence" in result.reason


def test_configured_min_confidence_is_used(model: Model) -> None:
    mapper = mapper_for("[observations.speech]\nmin_confidence = 0.5\n", model)
    assert isinstance(mapper.map("speech", SpeechObservation(text="hello", confidence=0.45)), Unmapped)
    assert isinstance(mapper.map("speech", SpeechObservation(text="hello", confidence=0.5)), Mapped)


def test_unknown_words_give_no_evidence(mapper: EvidenceMapper) -> None:
    result = mapper.map("speech", SpeechObservation(text="Where is the station?"))
    assert isinstance(result, Unmapped)
    assert "Where is the station?" in result.reason


@settings(max_examples=200, deadline=None)
@given(text=st.text(min_size=1, max_size=40), confidence=st.floats(0.0, 1.0))
def test_any_speech_observation_maps_or_says_why_not(text: str, confidence: float) -> None:
    mapper = EvidenceMapper(ServiceConfig(), MODEL)
    result = mapper.map("speech", SpeechObservation(text=text, confidence=confidence))
    assert isinstance(result, (Mapped, Unmapped))
    if isinstance(result, Mapped):
        assert result.label in SPEECH_VALUES


# -- emotion ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("label", "value"), [("sad", "sad"), ("Happy", "happy"), ("ANGRY", "angry")], ids=["lower", "capitalised", "upper"]
)
def test_an_emotion_label_maps_to_the_models_value(mapper: EvidenceMapper, label: str, value: str) -> None:
    assert mapper.map("emotion", EmotionObservation(label=label)) == Mapped("emotion", value, value)


def test_an_emotion_labels_confidence_becomes_soft_evidence(mapper: EvidenceMapper) -> None:
    mapped = mapper.map("emotion", EmotionObservation(label="happy", confidence=0.8))
    assert isinstance(mapped, Mapped) and mapped.label == "happy"
    assert mapped.value == pytest.approx({"neutral": 0.05, "happy": 0.8, "surprised": 0.05, "angry": 0.05, "sad": 0.05})


def test_an_unknown_emotion_label_gives_no_evidence(mapper: EvidenceMapper) -> None:
    result = mapper.map("emotion", EmotionObservation(label="disgusted"))
    assert isinstance(result, Unmapped) and "'disgusted'" in result.reason


def test_configured_emotion_labels_are_used(model: Model) -> None:
    mapper = mapper_for('[observations.emotion]\nlabels = { joy = "happy" }\n', model)
    assert mapper.map("emotion", EmotionObservation(label="joy")) == Mapped("emotion", "happy", "happy")


def test_configured_emotion_labels_ignore_case_like_the_model_values(model: Model) -> None:
    mapper = mapper_for('[observations.emotion]\nlabels = { joy = "happy" }\n', model)
    assert mapper.map("emotion", EmotionObservation(label="Joy")) == Mapped("emotion", "happy", "happy")


def test_expression_scores_are_soft_evidence_as_they_are(mapper: EvidenceMapper) -> None:
    scores = ExpressionScores(neutral=0.1, happy=0.2, surprised=0.05, angry=0.05, sad=0.5)
    mapped = mapper.map("emotion", EmotionObservation(scores=scores))
    assert mapped == Mapped(
        "emotion", {"neutral": 0.1, "happy": 0.2, "surprised": 0.05, "angry": 0.05, "sad": 0.5}, "sad"
    )


def test_expression_scores_mapped_to_the_same_value_add_up(model: Model) -> None:
    mapper = mapper_for('[observations.emotion]\nlabels = { surprised = "happy" }\n', model)
    scores = ExpressionScores(happy=0.3, surprised=0.35, sad=0.35)
    mapped = mapper.map("emotion", EmotionObservation(scores=scores))
    assert isinstance(mapped, Mapped)
    assert mapped.value == pytest.approx({"neutral": 0.0, "happy": 0.65, "angry": 0.0, "sad": 0.35})
    assert mapped.label == "happy"


# -- touch -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("part", "value"),
    [("head", "head"), ("hand", "hand"), ("left_hand", "hand"), ("right_hand", "hand"), ("HEAD", "head")],
    ids=["head", "hand", "left-hand", "right-hand", "upper-case"],
)
def test_a_touched_part_maps_to_the_touch_value(mapper: EvidenceMapper, part: str, value: str) -> None:
    assert mapper.map("touch", TouchObservation(part=part)) == Mapped("touch", value, value)


@pytest.mark.parametrize("part", ["head", "hand"])
def test_a_release_gives_no_evidence(mapper: EvidenceMapper, part: str) -> None:
    result = mapper.map("touch", TouchObservation(part=part, pressed=False))
    assert isinstance(result, Unmapped) and "release" in result.reason


def test_a_part_that_is_not_mapped_gives_no_evidence(mapper: EvidenceMapper) -> None:
    result = mapper.map("touch", TouchObservation(part="bumper"))
    assert isinstance(result, Unmapped)
    assert "'bumper'" in result.reason and "left_hand" in result.reason


def test_configured_touch_parts_are_used(model: Model) -> None:
    mapper = mapper_for('[observations.touch]\nparts = { bumper = "hand", head = "head" }\n', model)
    assert mapper.map("touch", TouchObservation(part="bumper")) == Mapped("touch", "hand", "hand")
    assert isinstance(mapper.map("touch", TouchObservation(part="left_hand")), Unmapped)


def test_a_touch_part_configured_with_capitals_still_matches(model: Model) -> None:
    mapper = mapper_for('[observations.touch]\nparts = { Bumper = "hand" }\n', model)
    assert mapper.map("touch", TouchObservation(part="Bumper")) == Mapped("touch", "hand", "hand")


# -- the start-up check ------------------------------------------------------------


def test_the_default_configuration_fits_the_papers_model(model: Model) -> None:
    check_against_model(ServiceConfig(), model)


BAD_CONFIGS = [
    pytest.param(
        '[observations.speech]\nvocabulary = { "yo" = "bored" }\n', "observations.speech", "'bored'", id="speech-intent"
    ),
    pytest.param(
        '[observations.distance]\nbands = [{ value = "close", below = 1.5 }, { value = "none" }]\n',
        "observations.distance",
        "'close'",
        id="distance-band",
    ),
    pytest.param(
        '[observations.emotion]\nlabels = { joy = "joyful" }\n', "observations.emotion", "'joyful'", id="emotion-label"
    ),
    pytest.param('[observations.touch]\nparts = { foot = "foot" }\n', "observations.touch", "'foot'", id="touch-part"),
    pytest.param(
        '[observations.touch]\nmodality = "tactile"\n',
        "observations.touch.modality",
        "'tactile'",
        id="unknown-modality",
    ),
]


@pytest.mark.parametrize(("toml", "key", "target"), BAD_CONFIGS)
def test_a_mapping_to_a_value_the_model_lacks_is_refused_naming_file_and_key(
    model: Model, toml: str, key: str, target: str
) -> None:
    config = parse_config(toml, "conf/robot.toml")
    with pytest.raises(ConfigError) as raised:
        check_against_model(config, model)
    message = str(raised.value)
    assert message.startswith("conf/robot.toml: ")
    assert key in message
    assert target in message


@pytest.mark.parametrize(
    ("toml", "key", "entry"),
    [
        pytest.param(
            '[observations.speech]\nvocabulary = { "yo" = "bored" }\n',
            "observations.speech.vocabulary",
            "'yo'",
            id="vocabulary",
        ),
        pytest.param(
            '[observations.emotion]\nlabels = { joy = "joyful" }\n', "observations.emotion.labels", "'joy'", id="labels"
        ),
        pytest.param(
            '[observations.touch]\nparts = { bumper = "foot" }\n', "observations.touch.parts", "'bumper'", id="parts"
        ),
    ],
)
def test_the_refusal_names_the_exact_key_of_the_bad_mapping(model: Model, toml: str, key: str, entry: str) -> None:
    config = parse_config(toml, "robot.toml")
    with pytest.raises(ConfigError) as raised:
        check_against_model(config, model)
    assert key in str(raised.value)
    assert entry in str(raised.value)
