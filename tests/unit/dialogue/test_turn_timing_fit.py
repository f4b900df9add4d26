"""Pair windows fitted from recorded acts (``dialogue/timing.py``)."""

from __future__ import annotations

import json
from collections.abc import Mapping

import numpy as np
import pytest

from pepper_pomdp.brain import load_brain
from pepper_pomdp.config import parse_config
from pepper_pomdp.dialogue.timing import Act, acts_of, fit_turn_timing
from pepper_pomdp.dialogue.turns import Kind, TurnAligner
from pepper_pomdp.schemas import keys

KINDS: dict[str, Kind] = {"distance": "state", "emotion": "change", "speech": "event", "touch": "event"}


def aligner() -> TurnAligner:
    config = parse_config(b"", "default.toml")
    return TurnAligner(KINDS, window=config.turns.window, respond=config.turns.respond, join=config.turns.join)


def sessions(rng: np.random.Generator, n: int, pat: tuple[float, float]) -> dict[str, list[Act]]:
    """People who say hello, look sad 0.8-3 s later, say thank you and pat the robot ``pat`` s after."""
    out = {}
    for i in range(n):
        t = 10.0
        acts = [Act(t, "speech", "greet")]
        t += rng.uniform(0.8, 3.0)
        acts.append(Act(t, "emotion", "sad"))
        t += rng.uniform(0.8, 3.0)
        acts.append(Act(t, "speech", "happy"))
        acts.append(Act(t + rng.uniform(*pat), "touch", "head"))
        out[f"r{i}"] = acts
    return out


def test_a_pat_that_comes_sooner_than_the_window_shrinks_it_and_distinct_acts_stay_apart() -> None:
    fit = fit_turn_timing(sessions(np.random.default_rng(0), 60, (0.1, 0.6)), aligner())
    pairs = {(p.opener, p.joiner): p for p in fit.pairs}
    pat = pairs[("speech", "touch")]
    assert pat.how == "together" and pat.before == 1.5
    assert 0.55 < pat.after < 0.75  # the 95th percentile of 0.1-0.6 s, plus the margin
    face = pairs[("speech", "emotion")]
    assert face.how == "apart" and face.after == pytest.approx(0.5)  # 0.8-3 s: never merged, never grown
    table = fit.join_table(parse_config(b"", "default.toml").turns.join)
    assert table["speech"]["touch"] == pytest.approx(pat.after, abs=0.01)
    text = fit.toml(parse_config(b"", "default.toml").turns.join)
    assert text.splitlines()[1] == "[turns.join]"
    assert (
        parse_config(f"[turns]\nrespond = 0.5\n{text.split(chr(10), 1)[1]}".encode(), "fitted.toml").turns.join == table
    )


def test_two_groups_of_gaps_are_split_between_them() -> None:
    rng = np.random.default_rng(1)
    acts = {}
    for i in range(40):  # words 0.2-0.6 s after a pat half the time, 2-3 s after it otherwise
        gap = rng.uniform(0.2, 0.6) if i % 2 else rng.uniform(2.0, 2.9)
        acts[f"r{i}"] = [Act(0.0, "touch", "head"), Act(gap, "speech", "happy")]
    (pair,) = fit_turn_timing(acts, aligner()).pairs
    assert pair.how == "split" and 0.6 < pair.after < 2.0


def test_too_few_samples_keep_the_window() -> None:
    (pair,) = fit_turn_timing({"r1": [Act(0.0, "speech", "happy"), Act(0.3, "touch", "head")]}, aligner()).pairs
    assert pair.how == "kept" and pair.after == pair.before == 1.5


def test_acts_come_from_recorded_observations_and_a_face_read_again_is_one_act() -> None:
    config = parse_config(b"", "default.toml")
    model, _policy = load_brain(config)

    def obs(t: float, modality: str, body: Mapping[str, object]) -> tuple[float, str, bytes]:
        return t, keys.observation("r1", modality), json.dumps({**body, "stamp": t}).encode()

    sad = {"scores": {"neutral": 0.05, "happy": 0.02, "surprised": 0.03, "angry": 0.05, "sad": 0.85}}
    messages = [
        obs(1.0, "speech", {"text": "hello", "confidence": 0.5}),
        obs(2.0, "emotion", sad),
        obs(2.2, "emotion", sad),
        obs(2.4, "emotion", sad),
        obs(3.0, "speech", {"text": "xyzzy"}),
        obs(4.0, "speech", {"text": "thank you", "confidence": 0.6}),
        obs(4.5, "touch", {"part": "head"}),
        (5.0, keys.observation("r1", "touch"), b"not json"),
    ]
    acts = acts_of(messages, config, model)
    assert [(a.stamp, a.modality, a.label) for a in acts["r1"]] == [
        (1.0, "speech", "greet"),
        (2.0, "emotion", "sad"),
        (4.0, "speech", "happy"),
        (4.5, "touch", "head"),
    ]
