"""A policy written over a full disk: the old file stays whole, in a child process with a file-size limit."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pepper_pomdp.pomdp.io.cassandra import parse_cassandra
from pepper_pomdp.pomdp.io.policy_file import load_policy, save_policy
from pepper_pomdp.pomdp.solvers import QMDP, solve_model
from tests.support.paths import REPO
from tests.unit.pomdp.test_pointbased import TIGER


@pytest.fixture
def tiger():
    return parse_cassandra(TIGER, "tiger.pomdp")


def test_a_write_that_fails_half_way_leaves_the_old_policy_whole(tiger, tmp_path) -> None:
    """A full disk, in a child process: its files may grow to half the new policy's size."""
    path = tmp_path / "tiger.policy"
    save_policy(solve_model(tiger, QMDP()), path)
    before = path.read_bytes()
    child = f"""
import resource, signal, sys
from pepper_pomdp.errors import PolicyError
from pepper_pomdp.pomdp.io.cassandra import parse_cassandra
from pepper_pomdp.pomdp.io.policy_file import save_policy
from pepper_pomdp.pomdp.solvers import PointBased, solve_model
from tests.unit.pomdp.test_pointbased import TIGER
policy = solve_model(parse_cassandra(TIGER, "tiger.pomdp"), PointBased(time_limit=5, max_trials=20))
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write over the limit fails (EFBIG) instead of killing
resource.setrlimit(resource.RLIMIT_FSIZE, ({len(before) // 2}, resource.RLIM_INFINITY))
try:
    save_policy(policy, {str(path)!r})
except PolicyError as exc:
    print(exc)
    sys.exit(3)
"""
    done = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert done.returncode == 3, done.stderr[-2000:]
    assert "cannot write the policy" in done.stdout
    assert path.read_bytes() == before and load_policy(path, tiger).method == "qmdp"
    assert [p.name for p in tmp_path.iterdir()] == ["tiger.policy"]  # nothing left beside it
