"""A stratum as the flat POMDP a solver works on: one observation variable.

A stratum may take evidence from several modalities; a solver plans as if
every modality is observed each step, so their values combine into one
joint observation (modalities are conditionally independent given the
state, as the belief update takes them): Z[a, s', (o1, o2, ...)] is the
product of the modalities' Z.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from pepper_pomdp.pomdp.model import FloatArray, Stratum
from pepper_pomdp.pomdp.transitions import TransitionTable

__all__ = ["FlatPomdp", "flatten", "settings_of"]


@dataclass(frozen=True, eq=False)
class FlatPomdp:
    T: TransitionTable  # A × S × S', dense or sparse
    Z: FloatArray  # A × S' × O, the joint observation
    R: FloatArray  # S × A
    b0: FloatArray
    discount: float
    observations: tuple[str, ...]

    @property
    def n_states(self) -> int:
        return int(self.T.shape[1])

    @property
    def n_actions(self) -> int:
        return int(self.T.shape[0])

    @property
    def n_obs(self) -> int:
        return int(self.Z.shape[2])


def settings_of(solver: Any) -> dict[str, float | int | str]:
    """A solver's settings, read from its dataclass fields (what a policy file records)."""
    return {f.name: getattr(solver, f.name) for f in fields(solver)}


def flatten(stratum: Stratum) -> FlatPomdp:
    A, S = stratum.n_actions, stratum.n_states
    Z = np.ones((A, S, 1))
    names: list[str] = [""]
    for modality in stratum.modalities.values():
        Z = (Z[:, :, :, None] * modality.Z[:, :, None, :]).reshape(A, S, -1)
        names = [f"{n}+{modality.name}={v}" if n else f"{modality.name}={v}" for n in names for v in modality.values]
    return FlatPomdp(
        T=stratum.T,
        Z=Z,
        R=np.asarray(stratum.R, dtype=np.float64),
        b0=np.asarray(stratum.b0, dtype=np.float64),
        discount=float(stratum.discount),
        observations=tuple(names),
    )
