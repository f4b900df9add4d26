"""Writing a model as a TOML model file (the format ``model_file`` reads).

Numbers are written to six decimals; in each probability row the largest
entry takes the rounding remainder, so every row written sums to exactly 1
and the file loads without ``normalise``. A table that is one matrix for
every action is written as that one matrix, as a person would write it.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence

import numpy as np

from pepper_pomdp.errors import ModelError
from pepper_pomdp.pomdp.model import FloatArray, Model, Stratum
from pepper_pomdp.pomdp.transitions import dense

__all__ = ["dump_model", "write_model"]

DIGITS = 6
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _key(name: str) -> str:
    return name if _BARE_KEY.fullmatch(name) else json.dumps(name)


def _string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)


def _number(x: float) -> str:
    text = f"{x:.{DIGITS}f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def _stochastic_row(row: FloatArray) -> list[float]:
    """The row rounded, the remainder given to its largest entry (so it sums to 1)."""
    scale = 10**DIGITS
    units = np.rint(np.asarray(row, dtype=np.float64) * scale).astype(np.int64)
    units[int(np.argmax(row))] += scale - int(units.sum())
    return [int(u) / scale for u in units]


def _matrix(rows: FloatArray, *, stochastic: bool, indent: str) -> str:
    lines = []
    for row in rows:
        values = _stochastic_row(row) if stochastic else [float(x) for x in row]
        lines.append(f"{indent}  [{', '.join(_number(v) for v in values)}],")
    return "[\n" + "\n".join(lines) + f"\n{indent}]"


def _strings(names: Sequence[str]) -> str:
    return "[" + ", ".join(_string(n) for n in names) + "]"


def _per_action(name: str, table: FloatArray, stratum: Stratum, header: str) -> str:
    """``name = matrix`` for a table shared by every action, else a table of matrices by action."""
    if bool(np.all(table == table[:1])):
        return f"{name} = {_matrix(table[0], stochastic=True, indent='')}\n"
    out = [f"\n[{header}.{name}]"]
    for a, action in enumerate(stratum.actions):
        out.append(f"{_key(action)} = {_matrix(table[a], stochastic=True, indent='')}")
    return "\n".join(out) + "\n"


def _stratum(stratum: Stratum, note: str) -> str:
    header = f"strata.{_key(stratum.name)}"
    out = [f"[{header}]"]
    if note:
        out.append(f"note = {_string(note)}")
    for field in ("parent", "enter", "exit"):
        value = getattr(stratum, field)
        if value is not None:
            out.append(f"{field} = {_string(value)}")
    out.append(f"first_step = {_string(stratum.first_step)}")
    out.append(f"states = {_strings(stratum.states)}")
    out.append(f"actions = {_strings(stratum.actions)}")
    out.append(f"discount = {_number(stratum.discount)}")
    out.append(f"b0 = [{', '.join(_number(v) for v in _stochastic_row(stratum.b0))}]")
    text = "\n".join(out) + "\n"
    text += _per_action("T", dense(stratum.T), stratum, header)
    text += f"\n[{header}.R]\n"
    text += "".join(
        f"{_key(s)} = [{', '.join(_number(float(v)) for v in stratum.R[i])}]\n" for i, s in enumerate(stratum.states)
    )
    for name, modality in stratum.modalities.items():
        mheader = f"{header}.modalities.{_key(name)}"
        text += f"\n[{mheader}]\nvalues = {_strings(modality.values)}\n"
        text += _per_action("Z", modality.Z, stratum, mheader)
    return text


def dump_model(model: Model, *, description: str = "", notes: dict[str, str] | None = None, comment: str = "") -> str:
    """The TOML text of ``model``; ``notes`` by stratum name; ``comment`` heads the file."""
    head = "".join(f"# {line}".rstrip() + "\n" for line in comment.splitlines()) if comment else ""
    head += "format = 1\n"
    if description:
        head += f"description = {_string(description)}\n"
    return head + "".join("\n" + _stratum(s, (notes or {}).get(s.name, "")) for s in model.strata)


def write_model(
    path: str | os.PathLike[str],
    model: Model,
    *,
    description: str = "",
    notes: dict[str, str] | None = None,
    comment: str = "",
) -> None:
    """Write ``dump_model(model, ...)`` to ``path``."""
    text = dump_model(model, description=description, notes=notes, comment=comment)
    try:
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError as exc:
        raise ModelError(f"{path}: cannot write the model: {exc.strerror}") from None
