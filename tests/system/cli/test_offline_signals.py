"""Ctrl-C (SIGINT) or SIGTERM in ``solve`` and ``train``: the best policy so far is written, said, and the exit is 128 + N."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.io.policy_file import load_policy
from pepper_pomdp.pomdp.policy import AlphaVectorPolicy
from tests.support.processes import ENV

CLI = [sys.executable, "-m", "pepper_pomdp"]
#: Seconds the command runs before it is signalled: past loading, well into solving.
RUNNING = 4.0


def _random_pomdp(path: Path, states: int = 80, actions: int = 4, observations: int = 8, seed: int = 0) -> None:
    """A random model that the point-based solver does not finish in minutes."""
    rng = np.random.default_rng(seed)
    lines = [f"discount: 0.95\nvalues: reward\nstates: {states}\nactions: {actions}\nobservations: {observations}\n"]
    for a in range(actions):
        lines.append(
            f"T: {a}\n"
            + "\n".join(" ".join(f"{p:.8f}" for p in row / row.sum()) for row in rng.random((states, states)) ** 4)
            + "\n"
        )
        lines.append(
            f"O: {a}\n"
            + "\n".join(
                " ".join(f"{p:.8f}" for p in row / row.sum()) for row in rng.random((states, observations)) ** 4
            )
            + "\n"
        )
        lines.extend(f"R: {a} : {s} : * : * {rng.normal():.4f}\n" for s in range(states))
    path.write_text("".join(lines))


def _signalled(args: list[str], signum: signal.Signals) -> subprocess.CompletedProcess[str]:
    proc = subprocess.Popen([*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    time.sleep(RUNNING)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_solve_writes_the_best_policy_so_far_when_signalled(tmp_path: Path, signum: signal.Signals) -> None:
    model_path = tmp_path / "random.pomdp"
    _random_pomdp(model_path)
    policy_path = tmp_path / "policy.xml"
    done = _signalled(["solve", str(model_path), "-o", str(policy_path), "--time-limit", "600", "--quiet"], signum)
    assert done.returncode == 128 + signum, done.stderr
    assert f"stopped by {signum.name}: wrote the best policy found so far to {policy_path}" in done.stderr
    assert "Traceback" not in done.stderr
    policy = load_policy(policy_path, load_model(model_path))
    assert policy.settings["stopped_by"] == signum.name
    stratum = policy["random"]
    assert isinstance(stratum, AlphaVectorPolicy) and len(stratum.vectors) >= 1


@pytest.mark.timeout(120)
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_train_writes_the_q_tables_learnt_so_far_when_signalled(tmp_path: Path, signum: signal.Signals) -> None:
    policy_path = tmp_path / "q.json"
    done = _signalled(["train", "--episodes", "5000000", "-o", str(policy_path)], signum)
    assert done.returncode == 128 + signum, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"stopped by {signum.name} after ") and f"to {policy_path} (qlearning)" in last, last
    assert "Traceback" not in done.stderr
    policy = load_policy(policy_path, load_model("paper"))
    assert policy.settings["stopped_by"] == signum.name
    assert set(policy.strata) == {"distance", "dialogue"}
