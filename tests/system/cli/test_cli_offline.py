"""The offline command line as a user runs it: real processes, exit codes, output."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.paths import shared_pomdp_dir

SCENARIO = ["distance=far", "distance=near", "speech=greet", "emotion=sad", "speech=happy+touch=head", "distance=none"]


def run(*args: str, ok: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [sys.executable, "-m", "pepper_pomdp", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    if ok:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_simulate_the_papers_scenario() -> None:
    proc = run("simulate", "--json", *SCENARIO)
    turns = [json.loads(line) for line in proc.stdout.splitlines()]
    assert [t["action"] for t in turns] == ["Call", "Speak to", "Greet", "Cheer", "Shy", "End"]
    fourth = turns[3]
    assert [s["name"] for s in fourth["strata"]] == ["distance", "dialogue"]
    assert max(fourth["strata"][1]["belief"], key=fourth["strata"][1]["belief"].get) == "Sad"


def test_simulate_prints_a_table_like_the_papers() -> None:
    out = run("simulate", *SCENARIO).stdout
    assert "-> Call" in out and "-> Cheer" in out and "Greet 0." in out
    assert out.index("-> Call") < out.index("-> Speak to") < out.index("-> Greet") < out.index("-> End")


def test_train_then_simulate_with_the_policy(tmp_path: Path) -> None:
    policy = tmp_path / "policy.json"
    run("train", "--method", "qmdp", "-o", str(policy))
    assert json.loads(policy.read_text())["model_hash"].startswith("sha256:")
    proc = run("simulate", "--json", "--policy", str(policy), *SCENARIO)
    assert [json.loads(x)["action"] for x in proc.stdout.splitlines()][-1] == "End"


def test_a_policy_for_another_model_is_refused_cleanly(tmp_path: Path) -> None:
    model = tmp_path / "one.toml"
    model.write_text(
        '[strata.s]\nstates = ["a", "b"]\nactions = ["x"]\nT = [[1, 0], [0, 1]]\nR = [[0], [1]]\n'
        '[strata.s.modalities.m]\nvalues = ["a", "b"]\naccuracy = 0.9\n'
    )
    policy = tmp_path / "p.json"
    run("train", "--model", str(model), "--episodes", "10", "-o", str(policy))
    proc = run("simulate", "--policy", str(policy), "distance=far", ok=False)
    assert proc.returncode == 1
    assert "trained for another model" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["simulate", "distance=faraway"], "unknown value 'faraway'"),
        (["simulate", "smell=roses"], "no stratum has modality 'smell'"),
        (["simulate", "distance"], "is not modality=value"),
        (["simulate", "--model", "/nonexistent.toml", "distance=far"], "cannot read the model file"),
        (["trace", "paper", "None:far"], "has 2 strata"),
        (["trace", "paper", "--stratum", "distance", "Dance:far"], "unknown action 'Dance'"),
    ],
)
def test_errors_are_one_line_and_exit_non_zero(args: list[str], message: str) -> None:
    proc = run(*args, ok=False)
    assert proc.returncode == 1
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr


def test_trace_voicemail_as_json() -> None:
    path = shared_pomdp_dir() / "py-pomdp" / "voicemail.pomdp"
    proc = run("trace", str(path), "--belief", "0.65,0.35", "--json", "ask:hearDelete", "ask:hearSave", "ask:hearSave")
    steps = [json.loads(line) for line in proc.stdout.splitlines()]
    assert [s["step"] for s in steps] == [1, 2, 3]
    assert steps[0]["action"] == "ask" and steps[0]["observation"] == "hearDelete"
    assert steps[-1]["belief"]["save"] == pytest.approx(0.790, abs=5e-4)


def test_trace_table_of_a_paper_stratum() -> None:
    out = run("trace", "paper", "--stratum", "distance", "Call:far", "Call:near").stdout.splitlines()
    assert out[0].split()[-3:] == ["None", "Far", "Near"]
    assert len(out) == 4


def test_help_on_every_subcommand() -> None:
    for command in ("trace", "simulate", "train", "serve", "inject", "watch", "virtual-pepper", "demo"):
        assert "usage: pepper-pomdp " + command in run(command, "--help").stdout


@pytest.mark.parametrize(
    ("code", "message"),
    [
        ("from service.cli import main; sys.exit(main(['virtual-pepper']))", "the virtual Pepper needs the qi package"),
        ("from service.cli import main; sys.exit(main(['demo']))", "the demo's virtual Pepper needs the qi package"),
        ("from bridge_naoqi.cli import main; sys.exit(main([]))", "needs the qi package"),
    ],
)
def test_without_libqi_the_robot_commands_say_what_to_install(code: str, message: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", f"import sys; sys.modules['qi'] = None\n{code}"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 1
    assert message in proc.stderr and "pepper-pomdp[robot]" in proc.stderr and "Traceback" not in proc.stderr
