"""The TOML model format: the shipped paper model, compact forms, and every refusal."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

from pepper_pomdp.errors import ModelError, PepperPomdpError
from pepper_pomdp.pomdp.io.model_file import load_model, load_model_file, parse_model
from pepper_pomdp.pomdp.transitions import dense

MINIMAL = """
[strata.s]
states = ["a", "b"]
actions = ["stay", "go"]
discount = 0.9
b0 = [0.5, 0.5]
T = [[0.9, 0.1], [0.2, 0.8]]
R = [[1, 0], [0, 1]]
[strata.s.modalities.eye]
values = ["a", "b"]
accuracy = 0.75
"""


def model_text(**replace: str) -> str:
    text = MINIMAL
    for old, new in replace.items():
        text = text.replace(old.replace("_", " "), new)
    return text


def test_paper_model_has_the_papers_numbers_normalised_as_declared() -> None:
    model = load_model()
    distance, dialogue = model.strata
    assert distance.states == ("None", "Far", "Near")
    assert distance.actions == ("None", "End", "Call", "Speak to")
    # Table 2 rows (0.2, 0.15, 0.15) and (0.3, 0.2, 0.2), rescaled to sum to 1.
    np.testing.assert_allclose(dense(distance.T)[2, 0], [0.4, 0.3, 0.3])
    np.testing.assert_allclose(dense(distance.T)[0, 2], [3 / 7, 2 / 7, 2 / 7])
    np.testing.assert_allclose(distance.b0, [1 / 3] * 3)
    assert distance.R[1, 2] == 5 and distance.R[0, 0] == -1 and distance.R[2, 1] == -10
    # Voice is right with 0.8, the other senses with 0.7, the rest spread evenly.
    np.testing.assert_allclose(dialogue.modalities["speech"].Z[0, 0], [0.8, 0.05, 0.05, 0.05, 0.05])
    emotion = dialogue.modalities["emotion"]
    assert emotion.Z[0, dialogue.state_index("Sad"), emotion.value_index("sad")] == pytest.approx(0.7)
    np.testing.assert_allclose(dialogue.b0, [0.3, 0.2, 0.2, 0.15, 0.15])
    assert (dialogue.parent, dialogue.enter, dialogue.exit) == ("distance", "Speak to", "End")
    # The loader says what it rescaled, for the caller to report.
    assert len(model.notes) == 2 and distance.notes == model.notes and not dialogue.notes
    assert any("table T" in n and "rescaled" in n for n in model.notes)
    assert any("b0" in n for n in model.notes)


def test_rows_that_do_not_sum_to_one_are_refused_unless_normalisation_is_asked() -> None:
    text = model_text(**{"[0.9, 0.1]": "[0.9, 0.3]"})
    with pytest.raises(ModelError) as err:
        parse_model(text, "m.toml")
    message = str(err.value)
    for part in ("m.toml", "stratum 's'", "table T", "'a'", "1.2", "normalise"):
        assert part in message
    model = parse_model(text.replace("discount = 0.9", 'discount = 0.9\nnormalise = ["T"]'), "m.toml")
    np.testing.assert_allclose(dense(model.top.T)[0, 0], [0.75, 0.25])


def test_compact_observation_model_and_per_action_tables() -> None:
    text = textwrap.dedent("""
    [strata.s]
    states = ["a", "b", "c"]
    actions = ["x", "y"]
    R = { a = [0, 1], b = [1, 0], c = [0, 0] }
    b0 = { a = 1 }
    [strata.s.T]
    x = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    "*" = [[0, 1, 0], [0, 0, 1], [1, 0, 0]]
    [strata.s.modalities.ear]
    values = ["ha", "hm"]
    accuracy = 0.9
    indicates = { ha = "a" }
    """)
    s = parse_model(text, "m.toml").top
    np.testing.assert_array_equal(dense(s.T)[0], np.eye(3))
    np.testing.assert_array_equal(dense(s.T)[1], np.roll(np.eye(3), 1, axis=1))
    np.testing.assert_allclose(s.modalities["ear"].Z[1], [[0.9, 0.1], [0.5, 0.5], [0.5, 0.5]])
    np.testing.assert_array_equal(s.b0, [1, 0, 0])
    np.testing.assert_array_equal(s.R, [[0, 1], [1, 0], [0, 0]])


BAD_CASES = [
    ("negative", {"[0.9, 0.1]": "[1.1, -0.1]"}, ["table T", "'stay', 'a', 'b'", "-0.1 is negative"]),
    ("non-finite", {"[0.9, 0.1]": "[nan, 0.1]"}, ["table T", "not a finite number"]),
    ("b0 all zeros", {"b0 = [0.5, 0.5]": "b0 = [0, 0]"}, ["table b0", "all zeros"]),
    ("b0 shape", {"b0 = [0.5, 0.5]": "b0 = [1]"}, ["table b0", "1 numbers, expected 2"]),
    ("T shape", {"[0.2, 0.8]]": "[0.2, 0.8], [1, 0]]"}, ["table T", "3 rows, expected 2"]),
    ("T row length", {"[0.2, 0.8]]": "[0.2, 0.7, 0.1]]"}, ["table T", "row 'b'", "3 numbers, expected 2"]),
    ("R shape", {"R = [[1, 0], [0, 1]]": "R = [[1, 0, 2], [0, 1, 2]]"}, ["table R", "row 'a'"]),
    (
        "unknown action in T table",
        {"T = [[0.9, 0.1], [0.2, 0.8]]": "T = { jump = [[1, 0], [0, 1]] }"},
        ["table T", "unknown action 'jump'"],
    ),
    (
        "unknown state in R",
        {"R = [[1, 0], [0, 1]]": "R = { a = [1, 0], z = [0, 1] }"},
        ["table R", "unknown state 'z'"],
    ),
    (
        "unknown indicated state",
        {"accuracy = 0.75": 'accuracy = 0.75\nindicates = { a = "q" }'},
        ["Z.eye", "unknown state 'q'"],
    ),
    (
        "unknown indicating value",
        {"accuracy = 0.75": 'accuracy = 0.75\nindicates = { z = "a" }'},
        ["Z.eye", "unknown value 'z'"],
    ),
    ("Z row", {"accuracy = 0.75": "Z = [[0.5, 0.6], [0.5, 0.5]]"}, ["Z.eye", "row ['stay', 'a']", "1.1"]),
    ("both Z and accuracy", {"accuracy = 0.75": "accuracy = 0.75\nZ = [[1, 0], [0, 1]]"}, ["Z.eye", "either 'Z'"]),
    ("accuracy out of range", {"accuracy = 0.75": "accuracy = 1.5"}, ["accuracy", "<= 1.0"]),
    ("duplicate state", {'states = ["a", "b"]': 'states = ["a", "a"]'}, ["state 'a' is declared twice"]),
    ("unknown key", {"discount = 0.9": "discount = 0.9\ndiscuont = 0.8"}, ["unknown field `discuont`"]),
    ("bad TOML", {"discount = 0.9": "discount = = 0.9"}, ["not valid TOML"]),
    ("unknown normalise table", {"discount = 0.9": 'discount = 0.9\nnormalise = ["Q"]'}, ["normalise", "'Q'"]),
]


@pytest.mark.parametrize(("replace", "expected"), [c[1:] for c in BAD_CASES], ids=[c[0] for c in BAD_CASES])
def test_bad_models_are_refused_with_a_message_that_says_where(replace: dict[str, str], expected: list[str]) -> None:
    text = MINIMAL
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new, 1)
    with pytest.raises(ModelError) as err:
        parse_model(text, "bad.toml")
    message = str(err.value)
    assert message.startswith("bad.toml")
    for part in expected:
        assert part in message, (part, message)


CHILD = """
[strata.kid]
parent = "s"
enter = "go"
exit = "stay"
states = ["p"]
actions = ["q"]
T = [[1]]
R = [[0]]
"""

NESTING_CASES = [
    ("missing parent", {'parent = "s"': 'parent = "nobody"'}, ["parent 'nobody'"]),
    ("enter names a missing action", {'enter = "go"': 'enter = "fly"'}, ["'enter' names action 'fly'", "'stay', 'go'"]),
    ("exit names a missing action", {'exit = "stay"': 'exit = "land"'}, ["'exit' names action 'land'"]),
    ("no exit", {'exit = "stay"\n': ""}, ["needs 'exit'"]),
    ("enter is exit", {'exit = "stay"': 'exit = "go"'}, ["both 'go'"]),
]


@pytest.mark.parametrize(("replace", "expected"), [c[1:] for c in NESTING_CASES], ids=[c[0] for c in NESTING_CASES])
def test_bad_nesting_is_refused(replace: dict[str, str], expected: list[str]) -> None:
    text = MINIMAL + CHILD
    for old, new in replace.items():
        text = text.replace(old, new, 1)
    with pytest.raises(ModelError) as err:
        parse_model(text, "nest.toml")
    for part in expected:
        assert part in str(err.value), (part, str(err.value))


def test_a_valid_nesting_loads() -> None:
    model = parse_model(MINIMAL + CHILD, "nest.toml")
    assert [s.name for s in model.children("s")] == ["kid"]


def test_missing_file_is_a_model_error(tmp_path) -> None:
    with pytest.raises(ModelError, match="cannot read the model file"):
        load_model_file(tmp_path / "nope.toml")


def test_content_hash_follows_meaning_not_layout() -> None:
    a = parse_model(MINIMAL, "a.toml")
    b = parse_model(MINIMAL.replace("b0 = [0.5, 0.5]", 'b0 = "uniform"  # same thing'), "b.toml")
    c = parse_model(MINIMAL.replace("accuracy = 0.75", "accuracy = 0.7"), "c.toml")
    assert a.content_hash() == b.content_hash() != c.content_hash()


def test_one_root_exception() -> None:
    assert issubclass(ModelError, PepperPomdpError)
