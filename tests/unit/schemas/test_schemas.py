"""The bus message Structs and their generated JSON Schema files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import msgspec
import pytest

from pepper_pomdp.schemas import (
    ActionCommand,
    ActionResult,
    ActionSpec,
    BeliefSnapshot,
    BridgeHealth,
    DistanceObservation,
    EmotionObservation,
    ExpressionScores,
    Handover,
    Liveliness,
    RobotHealth,
    ServiceHealth,
    SpeechObservation,
    StratumBelief,
    TouchObservation,
    decode_observation,
    decoder_for,
    encode,
    generate,
    keys,
    make_catalogue,
)

MODALITY_FILES = {
    "distance": "distance-observation.schema.json",
    "emotion": "emotion-observation.schema.json",
    "touch": "touch-observation.schema.json",
    "speech": "speech-observation.schema.json",
}

# (id, modality, payload): the smallest payloads a person would type.
GOOD = [
    ("distance-band", "distance", '{"band": "far"}'),
    ("distance-metres", "distance", '{"metres": 1.2}'),
    ("distance-null-metres", "distance", '{"metres": null, "band": "near"}'),
    ("emotion-label", "emotion", '{"label": "sad"}'),
    ("emotion-scores", "emotion", '{"scores": {"sad": 0.8, "neutral": 0.2}}'),
    ("touch", "touch", '{"part": "head"}'),
    ("speech", "speech", '{"text": "hello"}'),
    ("speech-confidence", "speech", '{"text": "thank you", "confidence": 0.7}'),
]

# (id, modality, payload, what msgspec's message must contain).
BAD = [
    ("wrong-type", "distance", '{"metres": "far"}', "$.metres"),
    ("unknown-field", "distance", '{"band": "far", "colour": 1}', "colour"),
    ("metres-and-band", "distance", '{"metres": 1.2, "band": "far"}', "exactly one"),
    ("neither-metres-nor-band", "distance", "{}", "exactly one"),
    ("negative-metres", "distance", '{"metres": -1}', "$.metres"),
    ("empty-band", "distance", '{"band": ""}', "$.band"),
    ("label-and-scores", "emotion", '{"label": "sad", "scores": {"sad": 1}}', "exactly one"),
    ("scores-all-zero", "emotion", '{"scores": {}}', "all zero"),
    ("score-above-one", "emotion", '{"scores": {"sad": 2}}', "$.scores.sad"),
    ("unknown-expression", "emotion", '{"scores": {"bored": 1}}', "bored"),
    ("touch-without-part", "touch", '{"pressed": true}', "part"),
    ("confidence-above-one", "speech", '{"text": "hello", "confidence": 1.5}', "$.confidence"),
    ("empty-text", "speech", '{"text": ""}', "$.text"),
    ("not-json", "speech", "hello", "malformed"),
    ("json-array", "speech", '["hello"]', "array"),
]


def _ids(cases: list[tuple[Any, ...]]) -> list[str]:
    return [case[0] for case in cases]


# --- the committed files ----------------------------------------------------


def test_render_covers_every_message_type() -> None:
    assert set(generate.render()) == {
        *MODALITY_FILES.values(),
        "action-command.schema.json",
        "action-result.schema.json",
        "belief-snapshot.schema.json",
        "bridge-health.schema.json",
        "catalogue.schema.json",
        "handover.schema.json",
        "liveliness.schema.json",
        "robot-health.schema.json",
        "service-health.schema.json",
    }


@pytest.mark.parametrize("name", list(generate.render()))
def test_committed_schema_is_up_to_date(name: str) -> None:
    path = generate.SCHEMA_DIR / name
    assert path.is_file(), f"{name} is missing: run `python -m pepper_pomdp.schemas.generate`"
    assert path.read_text(encoding="utf-8") == generate.render()[name], (
        f"{name} is out of date: run `python -m pepper_pomdp.schemas.generate`"
    )


def test_no_stale_schema_files() -> None:
    assert generate.check() == [], "run `python -m pepper_pomdp.schemas.generate`"


@pytest.mark.parametrize("spec", generate.MESSAGES, ids=lambda spec: spec.name)
def test_schema_header(spec: generate.MessageSpec) -> None:
    schema = json.loads(generate.render()[spec.file_name])
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["$id"].endswith(spec.name)
    assert schema["title"] == spec.kind.__name__
    assert spec.kind.__doc__ is not None
    assert schema["description"].startswith(spec.kind.__doc__.strip().splitlines()[0])
    for key in spec.keys:
        assert f"`{key}`" in schema["description"]
    assert schema["additionalProperties"] is False


def test_output_is_canonical() -> None:
    for name, text in generate.render().items():
        assert text.endswith("}\n") and not text.endswith("\n\n"), name
        assert text == json.dumps(json.loads(text), indent=2, sort_keys=True, ensure_ascii=False) + "\n"
    assert generate.render() == generate.render()


def test_check_and_write(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert generate.main(["--check", "--dir", str(tmp_path)]) == 1
    assert "distance-observation.schema.json" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [], "--check must not write"

    assert generate.main(["--dir", str(tmp_path)]) == 0
    assert generate.main(["--check", "--dir", str(tmp_path)]) == 0

    (tmp_path / "speech-observation.schema.json").write_text("{}\n", encoding="utf-8")
    (tmp_path / "old-message.schema.json").write_text("{}\n", encoding="utf-8")
    capsys.readouterr()
    assert generate.main(["--check", "--dir", str(tmp_path)]) == 1
    listed = capsys.readouterr().err
    assert "speech-observation.schema.json" in listed
    assert "old-message.schema.json" in listed
    assert "touch-observation.schema.json" not in listed

    assert generate.main(["--dir", str(tmp_path)]) == 0
    assert not (tmp_path / "old-message.schema.json").exists()
    assert generate.check(tmp_path) == []


EXAMPLES = [
    pytest.param(spec, example, id=f"{spec.name}-{i}")
    for spec in generate.MESSAGES
    for i, example in enumerate(spec.examples, 1)
]


@pytest.mark.parametrize(("spec", "example"), EXAMPLES)
def test_schema_examples_decode(spec: generate.MessageSpec, example: dict[str, Any]) -> None:
    decoder_for(spec.kind).decode(json.dumps(example))


# --- decoding ---------------------------------------------------------------


@pytest.mark.parametrize(("case", "modality", "payload"), GOOD, ids=_ids(GOOD))
def test_good_payload_decodes(case: str, modality: str, payload: str) -> None:
    message = decode_observation(modality, payload)
    assert type(message).__name__.lower().startswith(modality)
    assert decode_observation(modality, payload.encode()) == message


def test_decoded_values() -> None:
    assert decode_observation("distance", '{"band": "far"}') == DistanceObservation(band="far")
    distance = decode_observation("distance", '{"metres": 1.2}')
    assert isinstance(distance, DistanceObservation) and distance.metres == 1.2
    emotion = decode_observation("emotion", '{"scores": {"sad": 0.8, "neutral": 0.2}}')
    assert emotion == EmotionObservation(scores=ExpressionScores(sad=0.8, neutral=0.2))
    assert decode_observation("touch", '{"part": "head"}') == TouchObservation(part="head", pressed=True)
    speech = decode_observation("speech", '{"text": "thank you", "confidence": 0.7}')
    assert speech == SpeechObservation(text="thank you", confidence=0.7)


@pytest.mark.parametrize(("case", "modality", "payload", "where"), BAD, ids=_ids(BAD))
def test_bad_payload_is_refused(case: str, modality: str, payload: str, where: str) -> None:
    with pytest.raises(msgspec.DecodeError) as error:
        decode_observation(modality, payload)
    assert where in str(error.value)


def test_unknown_modality() -> None:
    with pytest.raises(KeyError):
        decode_observation("smell", "{}")


# --- encoding ---------------------------------------------------------------

ROUND_TRIP = [
    ("liveliness", Liveliness(alive=True)),
    ("handover-minimal", Handover(robot="r1", service="b", previous="a", turn=0)),
    (
        "handover-full",
        Handover(
            robot="r1",
            service="b",
            previous="a",
            turn=4,
            snapshot=BeliefSnapshot(robot="r1", turn=4, strata=[StratumBelief(name="distance", belief={"Near": 1.0})]),
            taken_until=1.7e9,
            stamp=1.7e9,
        ),
    ),
    ("distance-band", DistanceObservation(band="far")),
    ("distance-full", DistanceObservation(metres=0.8, sensor="sonar", seq=4, stamp=1.7e9)),
    ("emotion-label", EmotionObservation(label="sad", confidence=0.6, person=2)),
    ("emotion-scores", EmotionObservation(scores=ExpressionScores(happy=0.9, sad=0.1), seq=1)),
    ("touch", TouchObservation(part="left_hand", pressed=False, sensor="LHand/Touch/Back")),
    ("speech", SpeechObservation(text="thank you", confidence=0.7, seq=9, stamp=12.5)),
    ("action-command-minimal", ActionCommand(id="c1", robot="pepper", turn=0, stratum="distance", action="approach")),
    (
        "action-command-full",
        ActionCommand(
            id="c2",
            robot="pepper",
            turn=3,
            stratum="dialogue",
            action="comfort",
            say="I am sorry.",
            animation="animations/Stand/Gestures/Hey_1",
            posture="Stand",
            timeout=5.0,
            stamp=1.0,
        ),
    ),
    ("action-result", ActionResult(id="c2", status="failed", reason="timeout", action="comfort")),
    (
        "belief-snapshot",
        BeliefSnapshot(
            robot="pepper",
            turn=3,
            strata=[
                StratumBelief(name="distance", belief={"near": 0.9, "far": 0.1}, updated=True),
                StratumBelief(
                    name="dialogue",
                    belief={"Sad": 0.7, "Happy": 0.3},
                    action="comfort",
                    value=1.5,
                    active=False,
                    impossible=True,
                ),
            ],
            action="comfort",
            acting_stratum="dialogue",
            value=1.5,
            command_id="c2",
            evidence={"speech": "sad", "emotion": {"sad": 0.8, "neutral": 0.2}},
        ),
    ),
    ("belief-snapshot-empty", BeliefSnapshot(robot="pepper", turn=0, strata=[])),
    (
        "bridge-health",
        BridgeHealth(
            robot="pepper",
            asr="deaf",
            reason="empty vocabulary",
            missing_intents=["greet"],
            refused={"Dance": "animation 'x' is not allowed"},
        ),
    ),
    (
        "robot-health",
        RobotHealth(
            robot="pepper", dropped={"late": 2}, observations=40, commands=9, lost=1, bridge_alive=True, stamp=1.7e9
        ),
    ),
    (
        "service-health",
        ServiceHealth(
            service="4f1c",
            served=1000,
            listed=1,
            bridged=3,
            cap=1000,
            waiting=412,
            refused={"robot_cap": 9310},
            evicted=3,
            expired=0,
        ),
    ),
    (
        "catalogue",
        make_catalogue(
            {"hello": "greet"},
            ["greet", "happy"],
            {
                "Greet": ActionSpec(say="Hello.", animation="animations/Stand/Gestures/Hey_1"),
                "None": ActionSpec(send=False),
            },
        ),
    ),
]


@pytest.mark.parametrize(("case", "message"), ROUND_TRIP, ids=_ids(ROUND_TRIP))
def test_round_trip(case: str, message: msgspec.Struct) -> None:
    assert decoder_for(type(message)).decode(encode(message)) == message


def test_every_message_type_is_round_tripped() -> None:
    kinds = {type(message) for _, message in ROUND_TRIP}
    assert {spec.kind for spec in generate.MESSAGES} <= kinds


@pytest.mark.parametrize(
    ("message", "expected"),
    [
        (DistanceObservation(band="far"), b'{"band":"far"}'),
        (DistanceObservation(metres=1.2), b'{"metres":1.2}'),
        (EmotionObservation(label="sad"), b'{"label":"sad"}'),
        (TouchObservation(part="head"), b'{"part":"head"}'),
        (SpeechObservation(text="hello"), b'{"text":"hello"}'),
        (ActionResult(id="c1", status="done"), b'{"id":"c1","status":"done"}'),
        (BeliefSnapshot(robot="pepper", turn=0, strata=[]), b'{"robot":"pepper","turn":0,"strata":[]}'),
    ],
    ids=["distance", "distance-metres", "emotion", "touch", "speech", "action-result", "belief-snapshot"],
)
def test_encode_omits_defaults(message: msgspec.Struct, expected: bytes) -> None:
    assert encode(message) == expected


# --- the schemas, checked by an independent validator (when installed) -------


@pytest.fixture(scope="module")
def validators() -> dict[str, Any]:
    jsonschema = pytest.importorskip("jsonschema")
    found = {}
    for name, text in generate.render().items():
        schema = json.loads(text)
        jsonschema.Draft202012Validator.check_schema(schema)
        found[name] = jsonschema.Draft202012Validator(schema)
    return found


@pytest.mark.parametrize(("case", "modality", "payload"), GOOD, ids=_ids(GOOD))
def test_schema_accepts_good_payload(validators: dict[str, Any], case: str, modality: str, payload: str) -> None:
    validators[MODALITY_FILES[modality]].validate(json.loads(payload))


@pytest.mark.parametrize(
    ("case", "modality", "payload", "where"),
    [case for case in BAD if case[0] != "not-json"],
    ids=[case[0] for case in BAD if case[0] != "not-json"],
)
def test_schema_rejects_bad_payload(
    validators: dict[str, Any], case: str, modality: str, payload: str, where: str
) -> None:
    assert not validators[MODALITY_FILES[modality]].is_valid(json.loads(payload))


@pytest.mark.parametrize(("case", "message"), ROUND_TRIP, ids=_ids(ROUND_TRIP))
def test_schema_accepts_encoded_messages(validators: dict[str, Any], case: str, message: msgspec.Struct) -> None:
    spec = next(spec for spec in generate.MESSAGES if spec.kind is type(message))
    validators[spec.file_name].validate(json.loads(encode(message)))


@pytest.mark.parametrize("spec", generate.MESSAGES, ids=lambda spec: spec.name)
def test_schema_examples_are_valid(validators: dict[str, Any], spec: generate.MessageSpec) -> None:
    for example in spec.examples:
        validators[spec.file_name].validate(example)


@pytest.mark.parametrize("bad", ["", "*", "**", "$*", "a/b", "r 1", "r?", "é", "x" * 65])
def test_robot_ids_that_are_not_one_plain_chunk_are_refused(bad: str) -> None:
    assert not keys.is_robot_id(bad)
    with pytest.raises(ValueError, match="is not a robot id"):
        keys.check_robot_id(bad)
    with pytest.raises(ValueError):
        keys.parse(f"pepper/{bad}/obs/distance")


def test_bus_keys_are_taken_apart_into_robot_channel_and_name() -> None:
    assert keys.parse(keys.observation("r-1_A", "speech")) == ("r-1_A", "obs", "speech")
    assert keys.parse(keys.alive("r1", "bridge")).name == "bridge"
    for bad in ("pepper/r1/obs", "pepper/r1/obs/speech/x", "other/r1/obs/speech"):
        with pytest.raises(ValueError, match="is not a pepper/"):
            keys.parse(bad)


def test_liveliness_reads_what_the_recorder_writes_and_refuses_anything_else() -> None:
    decode = decoder_for(Liveliness).decode
    assert decode(b'{"alive": true}') == Liveliness(alive=True)
    assert decode(b'{"alive": false}') == Liveliness(alive=False)
    assert encode(Liveliness(alive=True)) == b'{"alive":true}'
    for bad in (b"{}", b'{"alive": 1}', b'{"alive": true, "who": "bridge"}', b"[true]", b"alive"):
        with pytest.raises(msgspec.DecodeError):
            decode(bad)
