"""A policy trained at start is cached by the model's hash in the user's cache directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pepper_pomdp import brain
from pepper_pomdp.config import ServiceConfig
from pepper_pomdp.pomdp.policy import QTablePolicy


def test_the_first_start_trains_and_caches_and_the_next_loads_the_same_policy(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    model, trained = brain.load_brain(ServiceConfig())
    cached = brain.policy_cache_path(model)
    assert cached.is_file() and cached.is_relative_to(tmp_path / "pepper-pomdp")
    assert model.content_hash()[:32] in cached.name

    def no_training(*args: object, **kwargs: object) -> None:
        raise AssertionError("trained again although a cached policy exists")

    monkeypatch.setattr(brain, "default_policy", no_training)
    _, loaded = brain.load_brain(ServiceConfig())
    for name, stratum in trained.strata.items():
        read = loaded[name]
        assert isinstance(read, QTablePolicy) and isinstance(stratum, QTablePolicy)
        np.testing.assert_array_equal(read.Q, stratum.Q)


def test_an_unusable_cached_policy_is_trained_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    model, _ = brain.load_brain(ServiceConfig())
    brain.policy_cache_path(model).write_text("{ not a policy")
    _, policy = brain.load_brain(ServiceConfig())
    assert policy.method == "qlearning"
    assert brain.policy_cache_path(model).read_text().startswith("{")
    assert "not a policy" not in brain.policy_cache_path(model).read_text()


def test_a_cache_that_cannot_be_written_does_not_stop_the_service(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Something in the cache's way: the policy is trained and served, only not kept."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    model, _ = brain.load_brain(ServiceConfig())
    cached = brain.policy_cache_path(model)
    cached.unlink()
    cached.mkdir()  # in the way: neither read as a policy nor replaced by one
    _, policy = brain.load_brain(ServiceConfig())
    assert policy.method == "qlearning" and cached.is_dir()


def test_a_full_disk_under_the_cache_does_not_stop_the_service(tmp_path: Path) -> None:
    """In a child process whose files may not grow past 1 KB: the write itself fails (EFBIG)."""
    child = """
import resource, signal
from pepper_pomdp import brain
from pepper_pomdp.config import ServiceConfig
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails instead of killing
resource.setrlimit(resource.RLIMIT_FSIZE, (1000, resource.RLIM_INFINITY))
model, policy = brain.load_brain(ServiceConfig())
print(policy.method, brain.policy_cache_path(model).exists())
"""
    done = subprocess.run(
        [sys.executable, "-c", child],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "XDG_CACHE_HOME": str(tmp_path)},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-2:] == ["qlearning", "False"]
    assert "policy not cached" in done.stdout  # said, in the service's log
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]  # nothing half-written left behind
