"""The catalogue: its encoding and version, the configuration's overrides, the bridge's allow-lists."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest
from structlog.testing import capture_logs

from pepper_pomdp.bridge_naoqi.catalogue import (
    Catalogues,
    animation_allowed,
    default_catalogue,
    verified,
)
from pepper_pomdp.bridge_naoqi.config import load_bridge_config
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.catalogue import catalogue_of
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.schemas import ActionSpec, Catalogue, decoder_for, encode, make_catalogue
from pepper_pomdp.schemas.catalogue import (
    MAX_PHRASES,
    catalogue_version,
    default_actions,
    default_vocabulary,
)

# --- encoding and versions ---------------------------------------------------------


def test_the_version_is_a_hash_of_the_content_whatever_the_order() -> None:
    actions = {"Greet": ActionSpec(say="Hello."), "End": ActionSpec(say="Bye.", posture="Stand")}
    one = make_catalogue({"hi": "greet", "bye": "end"}, ["greet", "end"], actions)
    two = make_catalogue({"bye": "end", "hi": "greet"}, ["end", "greet"], dict(reversed(actions.items())))
    assert one.version == two.version and len(one.version) == 16
    changed = make_catalogue(
        {"hi": "greet", "bye": "end"}, ["greet", "end"], {**actions, "Greet": ActionSpec(say="Hi there.")}
    )
    assert changed.version != one.version
    assert make_catalogue({"hi": "greet"}, ["greet", "end"], actions).version != one.version


def test_a_catalogue_encodes_small_and_decodes_to_itself() -> None:
    catalogue = make_catalogue(default_vocabulary(), ["greet"], default_actions())
    payload = encode(catalogue)
    assert decoder_for(Catalogue).decode(payload) == catalogue
    assert b'"None":{"send":false}' in payload  # defaults are left out
    assert b"null" not in payload
    assert verified(decoder_for(Catalogue).decode(payload)) == ""


def test_a_catalogue_whose_version_lies_is_seen() -> None:
    catalogue = make_catalogue({"hi": "greet"}, ["greet"], {})
    catalogue.vocabulary["stop"] = "greet"
    assert "is not the hash of its content" in verified(catalogue)


def test_a_catalogue_is_bounded() -> None:
    too_many = {f"phrase {i}": "greet" for i in range(MAX_PHRASES + 1)}
    with pytest.raises(msgspec.ValidationError, match="vocabulary"):
        decoder_for(Catalogue).decode(encode(make_catalogue(too_many, ["greet"], {})))
    long = make_catalogue({"x" * 101: "greet"}, ["greet"], {})
    with pytest.raises(msgspec.ValidationError, match="length"):
        decoder_for(Catalogue).decode(encode(long))


def test_the_service_refuses_at_start_a_catalogue_over_its_bounds() -> None:
    config = parse_config('[observations.speech]\nvocabulary = { "' + "x" * 101 + '" = "greet" }\n', "s.toml")
    with pytest.raises(ConfigError, match=r"^s\.toml: the catalogue served to the bridges: .*length"):
        catalogue_of(config, load_model("paper"))


def test_the_intents_are_the_models_speech_values() -> None:
    catalogue = catalogue_of(parse_config("", "s.toml"), load_model("paper"))
    assert catalogue.intents == ["greet", "sad", "fun", "happy", "unhappy"]
    assert catalogue.vocabulary == default_vocabulary() and catalogue.actions == default_actions()


# --- overrides change only what they name -------------------------------------------


def test_an_action_override_changes_only_the_fields_it_names() -> None:
    config = parse_config('[actions.Greet]\nsay = "Hi there."\n', "s.toml")
    assert config.actions["Greet"] == ActionSpec(say="Hi there.", animation="animations/Stand/Gestures/Hey_1")
    assert config.actions["Cheer"] == default_actions()["Cheer"]


def test_an_empty_animation_or_posture_takes_the_defaults_out() -> None:
    config = parse_config('[actions.End]\nanimation = ""\nposture = ""\n', "s.toml")
    assert config.actions["End"] == ActionSpec(say="Goodbye.")


def test_an_action_without_a_default_is_taken_as_written() -> None:
    config = parse_config('[actions.Wave]\nsay = "Bye!"\nanimation = "animations/Stand/Gestures/Hey_3"\n', "s.toml")
    assert config.actions["Wave"] == ActionSpec(say="Bye!", animation="animations/Stand/Gestures/Hey_3")
    assert set(default_actions()) < set(config.actions)


def test_a_bad_override_is_named_with_its_file_and_place() -> None:
    with pytest.raises(ConfigError, match=r"^s\.toml: Expected `str`, got `int` - at `\$\.actions\[\.\.\.\]\.say`"):
        parse_config("[actions.Greet]\nsay = 3\n", "s.toml")
    with pytest.raises(ConfigError, match=r"^s\.toml: Object contains unknown field `line`"):
        parse_config('[actions.Greet]\nline = "Hi"\n', "s.toml")


def test_a_vocabulary_adds_to_the_defaults_and_an_empty_intent_takes_one_out() -> None:
    vocabulary = parse_config(
        '[observations.speech]\nvocabulary = { howdy = "greet", hi = "" }\n', "s.toml"
    ).observations.speech.vocabulary
    assert vocabulary["howdy"] == "greet" and "hi" not in vocabulary
    assert set(vocabulary) == (set(default_vocabulary()) - {"hi"}) | {"howdy"}


def test_replace_vocabulary_gives_the_whole_vocabulary() -> None:
    config = parse_config(
        '[observations.speech]\nreplace_vocabulary = true\nvocabulary = { howdy = "greet" }\n', "s.toml"
    )
    assert config.observations.speech.vocabulary == {"howdy": "greet"}


# --- the bridge's allow-lists ----------------------------------------------------


def test_animation_patterns_match_across_folders_but_never_climb_out() -> None:
    assert animation_allowed("animations/Stand/Gestures/Hey_3", ["animations/Stand/*"])
    assert not animation_allowed("animations/Sit/Gestures/Hey_1", ["animations/Stand/*"])
    assert not animation_allowed("animations/Stand/../../my-app/behavior_1", ["animations/Stand/*"])
    assert not animation_allowed("my-app/behavior_1", ["animations/Stand/*"])


def test_the_default_allow_lists_take_a_new_stock_animation() -> None:
    config = load_bridge_config(None)
    catalogues = Catalogues(config.postures, config.animations, "r1")
    new = make_catalogue(
        default_vocabulary(),
        ["greet"],
        {**default_actions(), "Wave": ActionSpec(say="Bye!", animation="animations/Stand/Gestures/Hey_3")},
    )
    in_use = catalogues.adopt(new)
    assert "Wave" in in_use.actions and in_use.refused == {}
    assert "None" not in in_use.actions  # nothing to send


def test_an_entry_outside_the_allow_lists_is_refused_and_reported_once_by_name() -> None:
    catalogues = Catalogues(["Stand"], ["animations/Stand/Gestures/*"], "r1")
    actions = {
        "Greet": ActionSpec(say="Hello.", animation="animations/Stand/Gestures/Hey_1"),
        "Sit": ActionSpec(say="Sitting.", posture="Sit"),
        "Dance": ActionSpec(say="Look!", animation="animations/Stand/Waiting/FunnyDancer_1"),
    }
    catalogue = make_catalogue({"hello": "greet"}, ["greet"], actions)
    with capture_logs() as logs:
        first = catalogues.adopt(catalogue)
        again = catalogues.adopt(make_catalogue({"hello": "greet", "hi": "greet"}, ["greet"], actions))
    assert set(first.actions) == {"Greet"} and set(first.refused) == {"Sit", "Dance"}
    assert "posture 'Sit'" in first.refused["Sit"] and "FunnyDancer_1" in first.refused["Dance"]
    assert again.refused == first.refused
    refusals = [entry for entry in logs if "refused" in entry["event"]]
    assert sorted(entry["action"] for entry in refusals) == ["Dance", "Sit"]  # once each, not per catalogue


def test_a_line_longer_than_max_say_is_refused_too() -> None:
    catalogues = Catalogues(["Stand"], ["animations/Stand/*"], "r1", max_say=10)
    in_use = catalogues.adopt(make_catalogue({}, [], {"Talk": ActionSpec(say="x" * 11), "Hi": ActionSpec(say="Hi.")}))
    assert set(in_use.actions) == {"Hi"} and "11 characters, more than max_say (10)" in in_use.refused["Talk"]


def test_missing_intents_are_those_no_phrase_means() -> None:
    catalogues = Catalogues(["Stand"], ["animations/Stand/*"], "r1")
    in_use = catalogues.adopt(make_catalogue({"hello": "greet"}, ["greet", "sad", "fun"], {}))
    assert in_use.missing == ["sad", "fun"] and in_use.vocabulary == ["hello"]
    assert catalogues.adopt(None).version == "" and catalogues.adopt(None).missing == []
    assert default_catalogue().version == catalogue_version(
        default_vocabulary(), default_catalogue().intents, default_actions()
    )


@pytest.mark.parametrize(
    ("text", "name"),
    [
        ('known_actions = ["Greet"]\n', "known_actions"),
        ('vocabulary = ["hello"]\n', "vocabulary"),
        ('[robot_settings]\nvocabulary = ["hello"]\n', "robot_settings.vocabulary"),
    ],
)
def test_an_old_bridge_config_that_sets_what_the_service_provides_fails_in_one_line(
    tmp_path: Path, text: str, name: str
) -> None:
    path = tmp_path / "bridge.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as raised:
        load_bridge_config(path)
    message = str(raised.value)
    assert message.startswith(
        f"{path}: {name}: no longer a bridge setting (remove it): the dialogue service now provides"
    )
    assert "\n" not in message


# --- the live view ---------------------------------------------------------------


def test_the_bridges_report_of_what_the_robot_hears_is_in_the_robots_detail() -> None:
    import json

    from pepper_pomdp.schemas import keys
    from pepper_pomdp.view.fleet import Fleet

    fleet = Fleet()
    deaf = {"robot": "r1", "asr": "deaf", "reason": "empty vocabulary", "missing_intents": ["greet"], "stamp": 1.0}
    assert fleet.on_sample(keys.bridge_state("r1"), json.dumps(deaf).encode(), now=1.0) == "r1"
    hearing = fleet.robots["r1"].detail()["hearing"]
    assert hearing["asr"] == "deaf" and hearing["missing_intents"] == ["greet"] and "stamp" not in hearing
    assert fleet.on_sample(keys.bridge_state("r1"), b'{"robot": "r1", "asr": "asleep"}', now=2.0) is None
    assert fleet.counters["undecodable"] == 1
    assert fleet.robots["r1"].detail()["hearing"]["asr"] == "deaf"
