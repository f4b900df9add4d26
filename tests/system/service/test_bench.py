"""`pepper-pomdp bench` as someone measuring their machine runs it, at a small scale.

Nothing here asserts on time: the figures are the user's to read. What is
checked is that every part of the measurement ran and that the load's
commands were matched to the observations they answer.
"""

from __future__ import annotations

import json
import subprocess
import sys


def test_the_bench_measures_latency_and_a_load_that_gets_every_command() -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pepper_pomdp",
            "--log-level",
            "warning",
            "bench",
            "--json",
            "--samples",
            "30",
            "--robots",
            "1",
            "20",
            "--rates",
            "200",
            "--duration",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout)
    latency = report["latency"]
    assert latency["samples"] == 30
    for path in ("raw", "callback", "loop"):
        assert latency[f"{path}_us"]["p50"] > 0
    assert latency["ratio_p50"] > 0 and report["stages_us"]
    rows = report["throughput"]
    assert [(r["robots"], r["rate"]) for r in rows] == [(1, 200), (20, 200)]
    for row in rows:
        # Each robot's commands were matched one for one to its observations, none missing.
        assert row["sent"] == 200 and row["received"] == row["sent"] and row["lost"] == 0, row
        assert row["unseen"] == 0, row  # every command the service made (its metrics) arrived
        assert row["drops"] == {} and row["p50"] is not None and row["cpu_cores"] is not None
    assert report["service_rss_mb"] > 0


def test_the_bench_runs_the_load_over_one_then_two_instances_sharing_the_robots() -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pepper_pomdp",
            "--log-level",
            "warning",
            "bench",
            "--json",
            "--instances",
            "2",
            "--robots",
            "20",
            "--rates",
            "200",
            "--duration",
            "1",
            "--skip-latency",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout)
    assert "latency" not in report and "throughput" not in report  # the sharing instances' rows only
    rows = report["fleet"]["throughput"]
    assert [(r["instances"], r["robots"], r["rate"]) for r in rows] == [(1, 20, 200), (2, 20, 200)]
    for row in rows:
        # Every robot's observations got their commands, once each, from whichever instance serves it.
        assert row["sent"] == 200 and row["received"] == row["sent"] and row["lost"] == 0, row
        assert row["duplicated"] == 0 and row["unseen"] == 0, row
        assert len(row["each"]) == row["instances"], row
        assert sum(e["robots_served"] for e in row["each"]) == 20, row
        assert all(e["robots_served"] > 0 and e["commands"] > 0 and e["rss_mb"] > 0 for e in row["each"]), row
        assert row["cpu_us_per_observation"] > 0, row
    # Two instances: each refuses the observations of the robots the other serves, and only those.
    assert "not_served" not in rows[0]["drops"] and rows[1]["drops"].get("not_served", 0) > 0, rows
