"""The start-up, recording and learning benchmarks run here at a small scale and print what they measure."""

from __future__ import annotations

import re

from tests.support.browser import chromium_path
from tests.system.benchmarks.test_cpu_scripts import run


def test_startup_measures_each_path() -> None:
    out = run("startup.py", "--runs", "1", timeout=120.0)
    paths = re.findall(
        r"^\s+(--help|serve, policy file|serve, cached policy|serve, cold cache|raw zenoh token)\s+\d+ ms", out, re.M
    )
    assert sorted(paths) == sorted(
        ["--help", "serve, policy file", "serve, cached policy", "serve, cold cache", "raw zenoh token"]
    ), out


def test_recording_overhead_compares_each_set_up_with_none() -> None:
    out = run("recording_overhead.py", "--samples", "20", "--rounds", "1", timeout=120.0)
    ratios = dict(re.findall(r"^\s+(.+?)\s+median\s+\d+ µs\s+p99\s+\d+ µs\s+ratio ([\d.]+)", out, re.M))
    assert ratios.get("no recording") == "1.000" and len(ratios) >= 3, out
    assert re.search(r"recordings written: \d+ KiB", out), out


def test_learning_accuracy_learns_both_ways() -> None:
    out = run("learning_accuracy.py", "--sessions", "8", "--restarts", "1", timeout=120.0)
    assert re.search(r"^8 synthetic sessions", out, re.M), out
    for method in ("labelled", "unlabelled"):
        assert re.search(rf"^\s+{method}\s+in\s+[\d.]+ s: MAE T [\d.]+, Z [\d.]+, both [\d.]+$", out, re.M), (
            method,
            out,
        )


def test_belief_update_measures_each_stratum_and_way() -> None:
    out = run("belief_update.py", "--rounds", "1", "--batch", "20")
    assert re.search(r"^numpy [\d.]+; 1 batches of 20 updates each$", out, re.M), out
    for label in ("paper: distance (1 modality)", "paper: dialogue (speech + touch)", "paper: dialogue (soft emotion)"):
        for kind in ("pre-resolved", "with names"):
            assert re.search(rf"^{re.escape(label)}\s+\d+ states\s+{kind}\s+median\s+[\d.]+ µs", out, re.M), (
                label,
                out,
            )
    for way in ("plain floats", "numpy per robot", "numpy, all rows at once"):
        assert re.search(
            rf"^paper: distance\s+3 states\s+{re.escape(way)}\s+median\s+[\d.]+ µs per robot$", out, re.M
        ), out
    assert len(re.findall(r"^paper: controller turn .* µs per turn$", out, re.M)) == 2, out


def test_wildcard_routes_measures_each_path_and_every_sample_is_answered() -> None:
    out = run("wildcard_routes.py", "--robots", "20", "--rates", "200", "--seconds", "0.5", timeout=120.0)
    rows = re.findall(
        r"^\s+(direct|router)\s+(wildcard only|declared \(expect\))\s+200\s+(\d+)\s+[\d.]+\s+(\S+)$", out, re.M
    )
    assert len(rows) == 4, out
    # A light load is taken whole (counted as the sender ends: the last few may come after the count).
    assert all(int(received) >= 180 for _, _, received, _ in rows), out
    assert [router for path, _, _, router in rows if path == "direct"] == ["-", "-"], out


def test_view_latency_measures_its_three_parts_in_a_browser() -> None:
    out = run(
        "view_latency.py",
        *("--samples", "20", "--robots", "5", "--rate", "2", "--seconds", "1", "--pages", "3"),
        *("--chromium", chromium_path()),
        timeout=180.0,
    )
    assert re.search(r"^1\. bus -> page DOM, one robot, 20 turns/s: median [\d.]+ ms", out, re.M), out
    assert re.search(r"^2\. fleet: 5 robots x 2 turns/s", out, re.M), out
    assert re.search(r"the view received \d+ bus messages in all, 0 undecodable, 0 dropped", out), out
    assert re.search(r"^3\. beside the service: observation -> command, quiet: median [\d.]+ ms", out, re.M), out
    assert "400 forged 1 MB snapshots: 400 refused unread" in out, out
