"""Plots to files (PNG or SVG) with matplotlib: belief trajectories of a dialogue, a solver's bounds.

The commands that have the data call these with plain inputs:

- ``belief_trajectories(turns, path)``: one panel per stratum, each state's
  belief over the turns in which that stratum was active, and the action
  taken at each turn (written on the panel of the stratum that chose it).
  ``turns`` are per-turn snapshots: ``BeliefSnapshot`` messages (as on the
  bus, or as ``replay`` reads them), or dicts of the same shape, or the
  objects ``simulate --json`` prints (``stratum`` for ``acting_stratum``).
- ``solver_bounds(rows, path)``: a solver's lower and upper bounds over time,
  from ``(seconds, lower, upper)`` rows; or a dict of such rows per stratum.

Figures are made with ``matplotlib.figure.Figure`` (no pyplot, no GUI
backend, safe off the main thread). In SVG output each drawn series carries
an id (``belief/<stratum>/<state>``, ``action/<turn>``, ``lower/<name>``,
``upper/<name>``) so that a test or a script can read the figure back.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import msgspec

from pepper_pomdp.errors import ConfigError

__all__ = [
    "FORMATS",
    "Turn",
    "belief_trajectories",
    "check_plot_path",
    "require_matplotlib",
    "solver_bounds",
    "turns_of",
]

FORMATS = (".png", ".svg")
PALETTE = ["#2f6fd6", "#d9480f", "#2e9d57", "#9c36b5", "#d99a00", "#0c8599", "#c2255c", "#5c940d", "#495057"]


class StratumAtTurn(msgspec.Struct, kw_only=True):
    name: str
    belief: dict[str, float]
    updated: bool = True


class Turn(msgspec.Struct, kw_only=True):
    """One turn as the plots read it (the fields of ``BeliefSnapshot`` they use)."""

    turn: int
    strata: list[StratumAtTurn]
    action: str | None = None
    acting_stratum: str | None = None
    value: float | None = None


def require_matplotlib() -> None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ConfigError("plots need matplotlib: pip install 'pepper-pomdp[plot]'") from None


def turns_of(snapshots: Sequence[Any]) -> list[Turn]:
    """Per-turn snapshots (messages, dicts, or ``simulate --json`` objects) as ``Turn``s."""
    out = []
    for i, item in enumerate(snapshots):
        data = msgspec.to_builtins(item) if isinstance(item, msgspec.Struct) else dict(item)
        if "acting_stratum" not in data and "stratum" in data:
            data["acting_stratum"] = data.pop("stratum")
        try:
            out.append(msgspec.convert(data, Turn, strict=False))
        except msgspec.ValidationError as exc:
            raise ConfigError(f"turn {i + 1} of the plot's input: {exc}") from None
    return out


def check_plot_path(path: str | os.PathLike[str]) -> Path:
    """``path`` as a Path if a plot can be written there (a known suffix, an existing folder)."""
    target = Path(path)
    if target.suffix.lower() not in FORMATS:
        raise ConfigError(f"{target}: a plot is written as {' or '.join(FORMATS)} (by the file's suffix)")
    if not target.parent.is_dir():
        raise ConfigError(f"{target}: no folder {target.parent}")
    return target


def _save(fig: Any, target: Path) -> Path:
    import matplotlib

    try:
        # SVG text stays text (searchable, and readable back), not glyph outlines.
        with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "pepper-pomdp"}):
            fig.savefig(target, format=target.suffix[1:].lower(), bbox_inches="tight", dpi=120)
    except OSError as exc:
        raise ConfigError(f"{target}: cannot write the plot: {exc.strerror}") from None
    return target


def belief_trajectories(snapshots: Sequence[Any], path: str | os.PathLike[str], *, title: str | None = None) -> Path:
    """Each stratum's belief over the turns, with the actions taken; written to ``path``."""
    require_matplotlib()
    from matplotlib.figure import Figure

    target = check_plot_path(path)
    turns = turns_of(snapshots)
    if not turns:
        raise ConfigError(f"{target}: no turn to plot")
    names: list[str] = []
    for t in turns:
        names += [s.name for s in t.strata if s.name not in names]
    fig = Figure(figsize=(max(6.0, 0.55 * len(turns) + 3), 2.4 * len(names) + 0.6), layout="constrained")
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    first, last = turns[0].turn, turns[-1].turn
    for ax, name in zip(axes, names, strict=True):
        present = [(t.turn, s) for t in turns for s in t.strata if s.name == name]
        states = list(present[0][1].belief)
        for k, state in enumerate(states):
            (line,) = ax.plot(
                [n for n, _ in present],
                [s.belief.get(state, float("nan")) for _, s in present],
                marker="o",
                markersize=4,
                linewidth=1.8,
                color=PALETTE[k % len(PALETTE)],
                label=state,
            )
            line.set_gid(f"belief/{name}/{state}")
        ax.set_ylim(-0.02, 1.12)
        ax.set_ylabel(f"{name}\nbelief")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize="small", frameon=False)
        for t in turns:
            if t.action is not None and t.acting_stratum == name:
                ax.axvline(t.turn, color="#adb5bd", linewidth=0.8, zorder=0)
                label = ax.annotate(
                    t.action,
                    (t.turn, 1.06),
                    ha="center",
                    va="center",
                    fontsize="small",
                    fontweight="bold",
                    annotation_clip=False,
                )
                label.set_gid(f"action/{t.turn}")
    axes[-1].set_xlabel("turn")
    axes[-1].set_xlim(first - 0.5, last + 0.5)
    axes[-1].xaxis.get_major_locator().set_params(integer=True)
    fig.suptitle(title or f"Beliefs per stratum over {len(turns)} turns, with the actions taken")
    return _save(fig, target)


Row = Sequence[float]


def solver_bounds(
    rows: Sequence[Row] | Mapping[str, Sequence[Row]],
    path: str | os.PathLike[str],
    *,
    title: str | None = None,
    time_label: str = "time (s)",
) -> Path:
    """Lower and upper bounds over time from ``(time, lower, upper)`` rows (or such rows per name)."""
    require_matplotlib()
    from matplotlib.figure import Figure

    target = check_plot_path(path)
    runs = dict(rows) if isinstance(rows, Mapping) else {"": rows}
    if not runs or not any(len(r) for r in runs.values()):
        raise ConfigError(f"{target}: no bound to plot")
    fig = Figure(figsize=(7.0, 4.0), layout="constrained")
    ax = fig.subplots()
    for k, (name, run) in enumerate(runs.items()):
        for i, row in enumerate(run):
            if len(row) != 3:
                raise ConfigError(
                    f"{target}: row {i + 1} of {name or 'the bounds'} is not (time, lower, upper): {row!r}"
                )
        times = [float(r[0]) for r in run]
        lower = [float(r[1]) for r in run]
        upper = [float(r[2]) for r in run]
        colour = PALETTE[k % len(PALETTE)]
        suffix = f" ({name})" if name else ""
        (lo,) = ax.plot(times, lower, color=colour, linewidth=1.8, label=f"lower{suffix}")
        (up,) = ax.plot(times, upper, color=colour, linewidth=1.8, linestyle="--", label=f"upper{suffix}")
        lo.set_gid(f"lower/{name or 'bounds'}")
        up.set_gid(f"upper/{name or 'bounds'}")
        ax.fill_between(times, lower, upper, color=colour, alpha=0.12, linewidth=0)
        if times:
            ax.annotate(
                f"gap {upper[-1] - lower[-1]:.3g}",
                (times[-1], (upper[-1] + lower[-1]) / 2),
                xytext=(4, 0),
                textcoords="offset points",
                va="center",
                fontsize="small",
                color=colour,
            )
    ax.set_xlabel(time_label)
    ax.set_ylabel("value")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", frameon=False)
    ax.set_title(title or "Solver bounds over time")
    return _save(fig, target)
