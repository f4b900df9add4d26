"""The CPU benchmarks run here at a small scale, as their docs show them, and measure what they say."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def run(script: str, *args: str, timeout: float = 90.0) -> str:
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_turn_cpu_measures_every_case_with_the_turns_it_says() -> None:
    out = run("turn_cpu.py", "--rounds", "1", "--seconds", "0.05", "--batch", "1")
    rows = {
        m[1]: (float(m[2]), float(m[3]))
        for m in re.finditer(r"^\s+(\w+)\s+batch\s+1\s+([\d.]+) µs.*per observation ([\d.]+)$", out, re.M)
    }
    assert set(rows) == {"turn", "dialogue", "refused", "snapshot"}, out
    assert rows["turn"][1] == 1.0  # every band change a turn with its command
    assert rows["dialogue"][1] == 0.5  # words and a pat: one turn, one command
    assert rows["refused"][1] == rows["snapshot"][1] == 0.0  # another service's robots: no command
    assert all(per > 0 for per, _ in rows.values())


def test_put_cost_measures_each_kind_of_put() -> None:
    out = run("put_cost.py", "--puts", "300", "--rounds", "1", "--gaps", "100", "0")
    rows = re.findall(
        r"^\s+(command, interactive-high|command, data priority|no subscriber)\s+(one every 100 µs|back to back)\s+([\d.]+) µs$",
        out,
        re.M,
    )
    assert len(rows) == 6, out


def test_serve_breakdown_accounts_for_the_parts_and_threads() -> None:
    out = run("serve_breakdown.py", "--rate", "300", "--duration", "1", timeout=120.0)
    assert re.search(r"^300 observations at 300/s over 1000 robots: 300 commands back", out, re.M), out
    for part in ("samples taken (Inbound)", "decisions (Fleet.handle)", "puts (Bus.put)", "the taking thread"):
        assert re.search(rf"^\s+{re.escape(part)}\s+[\d.]+$", out, re.M), (part, out)
