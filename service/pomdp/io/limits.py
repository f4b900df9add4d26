"""Caps on what a model or policy file may declare, checked before anything is allocated.

A file of a few bytes can declare ``actions: 100000000`` or ``<NumValues>``
of 10^8; read as it says, it takes gigabytes and minutes before failing.
Every reader checks what a file declares against these caps first, and
refuses in one line that names the file, the cap and the flag that lifts
it. Each cap can be lifted on the command line of the commands that read
models and policies (``--max-states``, ``--max-values``,
``--max-table-size``); the file's size in bytes is capped apart
(``PEPPER_POMDP_MAX_FILE_BYTES``, see ``pepper_pomdp.files``).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MAX_TABLE_NUMBERS", "MAX_VALUES", "TABLES_READ", "Limits", "over_table_cap", "over_values_cap"]

#: Values one variable may have (actions, observations, the values of a POMDPX variable).
#: Each name costs about 60 bytes, so a million is 60 MB and a fraction of a second to
#: make; the benchmark models have at most 50 values (RockSample's robot position).
MAX_VALUES = 1_000_000
#: Numbers any one table of a model (T, one Z, one POMDPX table, alpha vectors × states)
#: may hold: 2^26 is 512 MiB as float64, so that a model's few tables stay within a few
#: GiB of a robot PC. The largest table of the benchmark models (RockSample 7×8's
#: factor for the robot's position, 13 actions × 12,800 states × 50 values) is an eighth
#: of it; a dense .pomdp model at the 5,000-state cap still fits with 2 actions.
MAX_TABLE_NUMBERS = 1 << 26
#: The numbers a reader may write or combine for one file, in table caps: a model has a
#: handful of tables near its largest size (T, Z, R), far fewer than this, while a file of
#: a thousand wildcard entries, each filling a whole table, would take minutes.
TABLES_READ = 8


@dataclass(frozen=True, slots=True)
class Limits:
    """The caps a reader applies; ``states`` None means the format's own default."""

    states: int | None = None
    values: int = MAX_VALUES
    table: int = MAX_TABLE_NUMBERS


def over_values_cap(count: int, what: str, limits: Limits) -> str | None:
    """The message for ``count`` values of ``what`` over the cap, or None when within it."""
    if count <= limits.values:
        return None
    return f"{count} {what}, over the cap of {limits.values} values (--max-values lifts it)"


def over_table_cap(numbers: int, what: str, limits: Limits) -> str | None:
    """The message for a table of ``numbers`` numbers over the cap, or None when within it."""
    if numbers <= limits.table:
        return None
    return (
        f"{what} would hold {numbers} numbers ({numbers * 8 / 2**30:.1f} GiB), over the cap of "
        f"{limits.table} (--max-table-size lifts it, if the machine has the memory)"
    )
