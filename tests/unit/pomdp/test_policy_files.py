"""Policy files: SARSOP's XML format read and written, policies matched to models by names."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pepper_pomdp.errors import PolicyError
from pepper_pomdp.pomdp.io.cassandra import parse_cassandra
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.io.policy_file import load_policy, save_policy
from pepper_pomdp.pomdp.policy import AlphaVectorPolicy, Policy
from pepper_pomdp.pomdp.solvers import QMDP, PointBased, solve_model
from tests.unit.pomdp.test_pointbased import TIGER

# Five vectors in the layout SARSOP's pomdpsol writes (no names, no model hash):
# listen in the middle, open the door away from the tiger at either end.
SARSOP_TIGER = """<?xml version="1.0" encoding="ISO-8859-1"?>
<Policy version="0.1" type="value" model="tiger.pomdp" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
 xsi:noNamespaceSchemaLocation="policyx.xsd">
<AlphaVector vectorLength="2" numObsValue="1" numVectors="5">
<Vector action="1" obsValue="0">-81.5975 28.4025 </Vector>
<Vector action="0" obsValue="0">3.01448 24.6954 </Vector>
<Vector action="0" obsValue="0">19.3711 19.3711 </Vector>
<Vector action="0" obsValue="0">24.6954 3.01448 </Vector>
<Vector action="2" obsValue="0">28.4025 -81.5975 </Vector>
</AlphaVector> </Policy>
"""


@pytest.fixture(scope="module")
def tiger():
    return parse_cassandra(TIGER, "tiger.pomdp")


def test_a_policy_file_written_by_sarsop_is_read_and_acted_on(tiger, tmp_path) -> None:
    path = tmp_path / "tiger.policy"
    path.write_text(SARSOP_TIGER, encoding="latin-1")
    policy = load_policy(path, tiger)
    stratum = policy[tiger.top.name]
    assert isinstance(stratum, AlphaVectorPolicy)
    assert stratum.vectors.shape == (5, 2)
    action, value = stratum.choose(tiger.top.b0)
    assert tiger.top.actions[action] == "listen" and value == pytest.approx(19.3711)
    assert tiger.top.actions[stratum.choose(np.array([0.01, 0.99]))[0]] == "open-left"
    assert tiger.top.actions[stratum.choose(np.array([0.99, 0.01]))[0]] == "open-right"


def test_sarsop_files_that_do_not_fit_are_refused(tiger, tmp_path) -> None:
    path = tmp_path / "bad.policy"
    path.write_text(SARSOP_TIGER.replace('action="1"', 'action="7"'))
    with pytest.raises(PolicyError, match="action 7 is out of range"):
        load_policy(path, tiger)
    path.write_text(SARSOP_TIGER.replace("-81.5975 28.4025", "-81.5975"))
    with pytest.raises(PolicyError, match="expected 2 finite numbers"):
        load_policy(path, tiger)
    path.write_text("")
    with pytest.raises(PolicyError, match="empty"):
        load_policy(path, tiger)
    path.write_text("<Policy><AlphaVector")
    with pytest.raises(PolicyError, match="not a policy file"):
        load_policy(path, tiger)


def test_solver_policies_round_trip_through_the_xml_format(tiger, tmp_path) -> None:
    policy = solve_model(tiger, PointBased(time_limit=10, precision=1e-2))
    path = tmp_path / "tiger.policy"
    save_policy(policy, path)
    text = path.read_text(encoding="latin-1")
    assert text.startswith('<?xml version="1.0" encoding="ISO-8859-1"?>')
    assert '<AlphaVector vectorLength="2" numObsValue="1"' in text
    loaded = load_policy(path, tiger)
    original, back = policy[tiger.top.name], loaded[tiger.top.name]
    assert isinstance(original, AlphaVectorPolicy) and isinstance(back, AlphaVectorPolicy)
    np.testing.assert_array_equal(back.vectors, original.vectors)
    np.testing.assert_array_equal(back.vector_actions, original.vector_actions)
    assert (back.lower, back.upper) == (original.lower, original.upper)
    assert loaded.method == "point-based" and loaded.settings["precision"] == 0.01


def test_a_stratified_model_gets_one_file_with_a_section_per_stratum(tmp_path) -> None:
    paper = load_model()
    policy = solve_model(paper, PointBased(time_limit=1, precision=0.1))
    path = tmp_path / "paper.policy"
    save_policy(policy, path)
    assert path.read_text().count("<Policy ") == 2
    loaded = load_policy(path, paper)
    assert set(loaded.strata) == {"distance", "dialogue"}
    for name in loaded.strata:
        b = paper.stratum(name).b0
        assert loaded[name].choose(b) == policy[name].choose(b)


def test_policies_are_matched_by_names_not_positions(tiger, tmp_path) -> None:
    policy = solve_model(tiger, QMDP())
    path = tmp_path / "q.json"
    save_policy(policy, path)
    doc = json.loads(path.read_text())
    entry = doc["strata"][0]
    # Permute the actions and states together with their columns and rows: same policy.
    entry["actions"] = entry["actions"][::-1]
    entry["Q"] = [row[::-1] for row in entry["Q"]][::-1]
    entry["states"] = entry["states"][::-1]
    path.write_text(json.dumps(doc))
    permuted = load_policy(path, tiger)[tiger.top.name]
    for b in (np.array([0.5, 0.5]), np.array([0.03, 0.97]), np.array([0.9, 0.1])):
        assert permuted.choose(b) == pytest.approx(policy[tiger.top.name].choose(b))
    entry["actions"][0] = "jump"
    path.write_text(json.dumps(doc))
    with pytest.raises(PolicyError, match="actions do not match the model's"):
        load_policy(path, tiger)


def test_a_policy_naming_an_unknown_stratum_is_refused(tiger, tmp_path) -> None:
    policy = solve_model(tiger, QMDP())
    path = tmp_path / "q.json"
    save_policy(policy, path)
    doc = json.loads(path.read_text())
    doc["strata"][0]["stratum"] = "elsewhere"
    path.write_text(json.dumps(doc))
    with pytest.raises(PolicyError, match="stratum 'elsewhere' is not in the model"):
        load_policy(path, tiger)


def test_a_permuted_alpha_vector_policy_acts_the_same(tiger, tmp_path) -> None:
    stratum = tiger.top
    original = AlphaVectorPolicy(
        stratum.name,
        stratum.states,
        stratum.actions,
        np.array([[-81.6, 28.4], [19.37, 19.37], [28.4, -81.6]]),
        np.array([1, 0, 2]),
    )
    swapped = AlphaVectorPolicy(
        stratum.name,
        stratum.states[::-1],
        stratum.actions[::-1],
        original.vectors[:, ::-1].copy(),
        2 - original.vector_actions,
    )
    path = tmp_path / "swapped.policy"
    save_policy(Policy(tiger.content_hash(), "test", {stratum.name: swapped}), path)
    loaded = load_policy(path, tiger)[stratum.name]
    for b in (np.array([0.5, 0.5]), np.array([0.01, 0.99]), np.array([0.99, 0.01])):
        assert loaded.choose(b) == original.choose(b)


def test_a_stratum_named_with_a_double_hyphen_still_gives_a_readable_file(tmp_path) -> None:
    """A Cassandra stratum is named after its file ("tiger--v2.POMDP"); "--" may not appear in an XML comment."""
    model = parse_cassandra(TIGER, "tiger--v2.POMDP")
    policy = solve_model(model, PointBased(time_limit=5, max_trials=20))
    path = tmp_path / "t.policy"
    save_policy(policy, path)
    assert set(load_policy(path, model).strata) == {"tiger--v2"}


def test_bounds_given_as_numpy_floats_are_written_as_numbers(tiger, tmp_path) -> None:
    stratum = tiger.top
    vectors = np.array([[-81.6, 28.4], [19.37, 19.37], [28.4, -81.6]])
    policy = AlphaVectorPolicy(
        stratum.name,
        stratum.states,
        stratum.actions,
        vectors,
        np.array([1, 0, 2]),
        lower=np.float64(19.25),
        upper=np.float64(19.5),
    )
    path = tmp_path / "np.policy"
    save_policy(Policy(tiger.content_hash(), "test", {stratum.name: policy}), path)
    loaded = load_policy(path, tiger)[stratum.name]
    assert isinstance(loaded, AlphaVectorPolicy) and (loaded.lower, loaded.upper) == (19.25, 19.5)
