"""solve, evaluate and train as a user calls them: one line on stderr and a non-zero exit for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pepper_pomdp.cli import main
from tests.unit.pomdp.test_pointbased import TIGER


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(["--log-level", "warning", *args])
    out, err = capsys.readouterr()
    return code, out, err


def refused(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    """The one line a refused command prints (its exit status checked non-zero)."""
    code, _, err = run(capsys, *args)
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture
def tiger(tmp_path: Path) -> Path:
    path = tmp_path / "tiger.pomdp"
    path.write_text(TIGER)
    return path


def test_solve_then_evaluate_and_compare_with_random(capsys, tiger, tmp_path) -> None:
    policy = tmp_path / "tiger.policy"
    code, out, _ = run(
        capsys, "solve", str(tiger), "-o", str(policy), "--time-limit", "10", "--precision", "0.01", "--quiet"
    )
    assert code == 0 and "value at b0 in [" in out and policy.read_text().startswith("<?xml")
    code, out, _ = run(capsys, "evaluate", str(tiger), str(policy), "--episodes", "300", "--json", "--seed", "1")
    mine = json.loads(out)["strata"][0]
    code, out, _ = run(capsys, "evaluate", str(tiger), "random", "--episodes", "300", "--json", "--seed", "1")
    random = json.loads(out)["strata"][0]
    code, out, _ = run(capsys, "evaluate", str(tiger), "qmdp", "--episodes", "300", "--json", "--seed", "1")
    assert code == 0 and json.loads(out)["policy"] == "qmdp"
    assert mine["mean"] - mine["ci95"] > random["mean"] + random["ci95"]
    assert (mine["episodes"], mine["horizon"], mine["seed"]) == (300, 100, 1)


def test_simulate_acts_on_an_alpha_vector_policy(capsys, tmp_path) -> None:
    policy = tmp_path / "asking.policy"
    assert (
        run(capsys, "solve", "asking", "-o", str(policy), "--time-limit", "30", "--max-trials", "40", "--quiet")[0] == 0
    )
    code, out, _ = run(
        capsys,
        "simulate",
        "--model",
        "asking",
        "--policy",
        str(policy),
        "--json",
        "distance=near",
        "emotion=sad",
        "speech=sad",
    )
    actions = [json.loads(line)["action"] for line in out.splitlines()]
    assert actions == ["Speak to", "Ask", "Cheer"]


def test_degenerate_models_are_refused_in_one_line(capsys, tmp_path) -> None:
    huge = tmp_path / "huge.pomdp"
    huge.write_text("discount: 0.9\nstates: 1000000\nactions: 2\nobservations: 2\n")
    assert "over the cap of 5000" in refused(capsys, "evaluate", str(huge), "random")
    seven = tmp_path / "seven.pomdp"
    seven.write_text(
        "discount: 0.9\nvalues: reward\nstates: 10000\nactions: 3\nobservations: 2\nT: * identity\nO: * uniform\n"
    )
    assert "10000 states, over the cap" in refused(capsys, "solve", str(seven), "-o", str(tmp_path / "x"))
    wide = tmp_path / "wide.pomdp"
    wide.write_text("discount: 0.9\nstates: 4000\nactions: 10\nobservations: 2\nT: * identity\nO: * uniform\n")
    assert "GiB), over the cap of 67108864 (--max-table-size lifts it" in refused(
        capsys, "evaluate", str(wide), "random"
    )
    empty = tmp_path / "empty.pomdp"
    empty.write_text("# nothing here\n")
    assert "empty" in refused(capsys, "evaluate", str(empty), "random")


def test_policies_that_do_not_fit_are_refused_in_one_line(capsys, tiger, tmp_path) -> None:
    policy = tmp_path / "q.json"
    assert run(capsys, "train", "--model", str(tiger), "--method", "qmdp", "-o", str(policy))[0] == 0
    doc = json.loads(policy.read_text())
    doc["strata"][0]["stratum"] = "nowhere"
    policy.write_text(json.dumps(doc))
    assert "stratum 'nowhere' is not in the model" in refused(capsys, "evaluate", str(tiger), str(policy))


def test_train_checks_its_output_and_settings_before_it_starts(capsys, tmp_path) -> None:
    assert "does not exist" in refused(capsys, "train", "-o", "/nonexistent/x.json")
    assert "alpha must be in (0, 1]" in refused(capsys, "train", "--alpha", "5", "-o", str(tmp_path / "p.json"))
    assert not (tmp_path / "p.json").exists()
    assert "does not exist" in refused(capsys, "solve", "paper", "-o", "/nonexistent/x.policy")
