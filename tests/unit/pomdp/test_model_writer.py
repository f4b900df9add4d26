"""Writing a model as a TOML model file, and reading it back."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pepper_pomdp.dialogue.sessions import read_labels, write_labels
from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.io.model_file import load_model, parse_model
from pepper_pomdp.pomdp.io.model_writer import dump_model
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.transitions import dense


def test_per_action_tables_and_names_with_spaces_survive_the_round_trip() -> None:
    paper = load_model("paper")
    dialogue = paper.stratum("dialogue")
    T = dense(dialogue.T).copy()
    T[dialogue.action_index("Get down")] = np.full((5, 5), 0.2)  # one action unlike the others
    Z = dialogue.modalities["touch"].Z.copy()
    Z[0] = [[1 / 3, 2 / 3]] * 5  # thirds: rounded, and each row still sums to 1
    modalities = {**dialogue.modalities, "touch": replace(dialogue.modalities["touch"], Z=Z)}
    model = Model((paper.strata[0], replace(dialogue, T=T, modalities=modalities, notes=())), source="x")
    text = dump_model(model, description='with "quotes"', notes={"dialogue": "a note\nover two lines"})
    assert "[strata.dialogue.T]\nNone = [" in text and '\n"Get down" = [' in text
    assert "[strata.dialogue.modalities.touch.Z]" in text
    again = parse_model(text, "again.toml")
    assert np.allclose(dense(again.stratum("dialogue").T), T, atol=1e-6)
    assert np.allclose(again.stratum("dialogue").modalities["touch"].Z, Z, atol=1e-6)
    assert again.stratum("distance").enter is None and again.stratum("dialogue").enter == "Speak to"


def test_annotations_are_read_by_robot_and_turn_and_bad_ones_say_where(tmp_path: Path) -> None:
    good = tmp_path / "labels.csv"
    write_labels(good, [("r1", 3, "dialogue", "Sad"), ("r1", 3, "distance", "Near")])
    assert read_labels(good) == {("r1", 3): {"dialogue": "Sad", "distance": "Near"}}
    bad = tmp_path / "bad.csv"
    bad.write_text("robot,turn,stratum,state\nr1,three,dialogue,Sad\n")
    with pytest.raises(ModelError, match=r"bad.csv, line 2: turn 'three' is not a whole number"):
        read_labels(bad)
    bad.write_text("robot,turn,state\nr1,3,Sad\n")
    with pytest.raises(ModelError, match=r"bad.csv: no column 'stratum'"):
        read_labels(bad)
