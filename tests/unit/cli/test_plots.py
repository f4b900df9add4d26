"""Plots to files: drawn from plain inputs, read back from the SVG (what was drawn, per turn)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from pepper_pomdp.cli import main
from pepper_pomdp.cli.offline import outcome_json
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.solvers import train
from pepper_pomdp.pomdp.strata import StrataController
from pepper_pomdp.schemas import BeliefSnapshot, StratumBelief
from tests.support.paper import PAPER_ACTIONS

pytest.importorskip("matplotlib", reason="plots need matplotlib (the plot extra)")
from pepper_pomdp.plots import belief_trajectories, solver_bounds  # noqa: E402

SVG = "{http://www.w3.org/2000/svg}"
PAPER_TURNS = [
    "distance=far",
    "distance=near",
    "speech=greet",
    "emotion=sad",
    "speech=happy+touch=head",
    "distance=none",
]


def drawn(svg: Path) -> dict[str, ET.Element]:
    """The figure's series by id (``belief/<stratum>/<state>``, ``action/<turn>``, ``lower/…``)."""
    root = ET.parse(svg).getroot()
    return {g.get("id", ""): g for g in root.iter(f"{SVG}g") if "/" in g.get("id", "")}


def points(series: ET.Element) -> int:
    """Markers drawn on a line: one ``<use>`` each."""
    return len(list(series.iter(f"{SVG}use")))


def text(series: ET.Element) -> str:
    return "".join("".join(t.itertext()) for t in series.iter(f"{SVG}text"))


@pytest.fixture(scope="module")
def paper_run() -> list[dict[str, object]]:
    model = load_model()
    controller = StrataController(model, train(model, seed=0))
    from pepper_pomdp.cli.offline import parse_turn

    return [outcome_json(t, controller.step(parse_turn(t))) for t in PAPER_TURNS]


def test_belief_trajectories_draw_every_turn_of_every_stratum_and_each_action(tmp_path: Path, paper_run) -> None:
    svg = belief_trajectories(paper_run, tmp_path / "run.svg")
    series = drawn(svg)
    # The distance stratum is active all six turns, the dialogue stratum on turns 3 to 5.
    for state in ("None", "Far", "Near"):
        assert points(series[f"belief/distance/{state}"]) == 6
    for state in ("Greet", "Sad", "Fun", "Happy", "Unhappy"):
        assert points(series[f"belief/dialogue/{state}"]) == 3
    actions = sorted((int(i.split("/")[1]), text(g)) for i, g in series.items() if i.startswith("action/"))
    assert actions == list(enumerate(PAPER_ACTIONS, start=1))


def test_belief_trajectories_take_bus_snapshots_and_write_png(tmp_path: Path) -> None:
    snapshots = [
        BeliefSnapshot(
            robot="r1",
            turn=n,
            action="Call" if n % 2 else None,
            acting_stratum="top" if n % 2 else None,
            strata=[StratumBelief(name="top", belief={"a": n / 10, "b": 1 - n / 10})],
        )
        for n in range(1, 8)
    ]
    series = drawn(belief_trajectories(snapshots, tmp_path / "bus.svg"))
    assert points(series["belief/top/a"]) == 7
    assert sorted(i for i in series if i.startswith("action/")) == ["action/1", "action/3", "action/5", "action/7"]
    png = belief_trajectories(snapshots, tmp_path / "bus.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_solver_bounds_draw_each_row_per_run(tmp_path: Path) -> None:
    rows = [(0.0, -10.0, 50.0), (0.5, 2.0, 30.0), (1.0, 9.0, 12.0), (2.0, 10.0, 10.5)]
    series = drawn(solver_bounds(rows, tmp_path / "bounds.svg"))
    lower, upper = series["lower/bounds"], series["upper/bounds"]
    # A plain line has no markers: count the vertices of its path (M x y L x y …).
    for line in (lower, upper):
        d = next(line.iter(f"{SVG}path")).get("d", "")
        assert d.count("L") + d.count("M") == len(rows)
    per_stratum = drawn(solver_bounds({"distance": rows, "dialogue": rows[:2]}, tmp_path / "two.svg"))
    assert {"lower/distance", "upper/distance", "lower/dialogue", "upper/dialogue"} <= set(per_stratum)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda p: belief_trajectories([], p / "x.svg"), "no turn"),
        (lambda p: belief_trajectories([{"turn": 1}], p / "x.svg"), "turn 1 of the plot's input"),
        (lambda p: belief_trajectories([{"turn": 1, "strata": []}], p / "x.pdf"), "as .png or .svg"),
        (lambda p: solver_bounds([(0.0, 1.0)], p / "x.svg"), "row 1 of the bounds is not"),
        (lambda p: solver_bounds([], p / "x.svg"), "no bound"),
        (lambda p: solver_bounds([(0.0, 1.0, 2.0)], p / "missing" / "x.svg"), "no folder"),
    ],
)
def test_bad_plot_input_is_a_clear_error(tmp_path: Path, call, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        call(tmp_path)


def test_simulate_plot_writes_the_run_it_prints(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "simulate.svg"
    assert main(["simulate", *PAPER_TURNS, "--plot", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    series = drawn(out)
    assert points(series["belief/distance/Far"]) == len(PAPER_TURNS)
    assert [text(series[f"action/{n}"]) for n in range(1, 7)] == PAPER_ACTIONS


def test_simulate_refuses_a_plot_it_cannot_write_before_running(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["simulate", "distance=far", "--plot", str(tmp_path / "x.gif")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("pepper-pomdp simulate: error: ") and ".png or .svg" in err


def test_solve_plot_draws_each_strata_bounds_as_the_search_went(tmp_path: Path) -> None:
    svg = tmp_path / "bounds.svg"
    assert (
        main(
            [
                "solve",
                "paper",
                "-o",
                str(tmp_path / "p.policy"),
                "--time-limit",
                "2",
                "--max-trials",
                "20",
                "--quiet",
                "--plot",
                str(svg),
            ]
        )
        == 0
    )
    series = drawn(svg)
    for stratum in ("distance", "dialogue"):
        for bound in ("lower", "upper"):
            d = next(series[f"{bound}/{stratum}"].iter(f"{SVG}path")).get("d", "")
            assert d.count("M") == 1 and d.count("L") >= 1, (bound, stratum)  # a line through the search's reports


def test_replay_plot_draws_the_recorded_turns_of_each_robot(tmp_path: Path, paper_run) -> None:
    import json

    from pepper_pomdp.runtime.recording import Entry, RecordingWriter

    with RecordingWriter(tmp_path / "rec") as writer:
        for n, turn in enumerate(paper_run):
            for robot in ("r1", "r2"):
                snapshot = {**turn, "robot": robot}
                writer.write(
                    Entry(1000.0 + n, 1000.0 + n, f"pepper/{robot}/state/belief", json.dumps(snapshot).encode())
                )
    out = tmp_path / "dialogue.svg"
    assert main(["replay", "--check", str(tmp_path / "rec"), "--plot", str(out)]) in (0, 1)
    for robot in ("r1", "r2"):
        series = drawn(tmp_path / f"dialogue-{robot}.svg")
        assert sorted(k for k in series if k.startswith("action/")) == sorted(f"action/{t}" for t in range(1, 7))


def test_evaluate_plot_draws_the_first_episode_of_each_stratum(tmp_path: Path) -> None:
    out = tmp_path / "episode.svg"
    assert main(["evaluate", "paper", "qmdp", "--episodes", "20", "--horizon", "12", "--plot", str(out)]) == 0
    for stratum in ("distance", "dialogue"):
        series = drawn(tmp_path / f"episode-{stratum}.svg")
        assert sorted(k for k in series if k.startswith("action/")) == sorted(f"action/{t}" for t in range(1, 13))
        assert any(k.startswith(f"belief/{stratum}/") for k in series)
