"""Velocity sets (DdQq lattices) with constants derived from their definition, not typed in.

A lattice is the set of integer velocities ``c`` (one row per population) and their weights ``w``.
The velocities are generated from ``{-1, 0, 1}^d`` filtered by the largest allowed squared length;
weights depend only on ``|c|^2`` and come from the standard tables (Qian, d'Humieres & Lallemand
1992). Opposite indices are found by searching ``c[j] == -c[i]``. Order: rest velocity first, then
by increasing ``|c|^2``, then lexicographically, so that ``c`` is reproducible.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

#: name -> (dimension, largest |c|^2 kept, weight per |c|^2)
_DEFINITIONS: dict[str, tuple[int, int, dict[int, float]]] = {
    "D2Q9": (2, 2, {0: 4.0 / 9.0, 1: 1.0 / 9.0, 2: 1.0 / 36.0}),
    "D3Q19": (3, 2, {0: 1.0 / 3.0, 1: 1.0 / 18.0, 2: 1.0 / 36.0}),
    "D3Q27": (3, 3, {0: 8.0 / 27.0, 1: 2.0 / 27.0, 2: 1.0 / 54.0, 3: 1.0 / 216.0}),
}

LATTICE_NAMES = tuple(_DEFINITIONS)


@dataclass(frozen=True, eq=False)
class Lattice:
    """A DdQq velocity set.

    Attributes:
        name: ``"D2Q9"``, ``"D3Q19"`` or ``"D3Q27"``.
        d: spatial dimension.
        q: number of populations.
        c: integer velocities, shape ``(q, d)``.
        w: weights, float64, shape ``(q,)``, summing to 1.
        opp: index of the opposite velocity, ``c[opp[i]] == -c[i]``.
        cs2: squared lattice speed of sound, 1/3.
    """

    name: str
    d: int
    q: int
    c: np.ndarray = field(repr=False)
    w: np.ndarray = field(repr=False)
    opp: np.ndarray = field(repr=False)
    cs2: float = 1.0 / 3.0

    @property
    def c3(self) -> np.ndarray:
        """Velocities embedded in 3D, shape ``(q, 3)``, int64.

        2D lattices map (x, y) -> (x, 0, y): the solver views a 2D grid ``(nx, ny)`` as
        ``(nx, 1, ny)`` so that the contiguous axis stays last and one kernel serves both.
        """
        if self.d == 3:
            return self.c.astype(np.int64)
        out = np.zeros((self.q, 3), dtype=np.int64)
        out[:, 0] = self.c[:, 0]
        out[:, 2] = self.c[:, 1]
        return out


def _build(name: str) -> Lattice:
    d, max_norm2, weight_of = _DEFINITIONS[name]
    vectors = [v for v in itertools.product((-1, 0, 1), repeat=d) if sum(x * x for x in v) <= max_norm2]
    vectors.sort(key=lambda v: (sum(x * x for x in v), tuple(-x for x in v)))
    c = np.array(vectors, dtype=np.int64)
    c.setflags(write=False)
    norm2 = (c * c).sum(axis=1)
    w = np.array([weight_of[int(n)] for n in norm2], dtype=np.float64)
    w.setflags(write=False)
    opp = np.array([int(np.flatnonzero((c == -ci).all(axis=1))[0]) for ci in c], dtype=np.int64)
    opp.setflags(write=False)
    return Lattice(name=name, d=d, q=len(c), c=c, w=w, opp=opp)


_CACHE: dict[str, Lattice] = {}


def get_lattice(name: str | Lattice) -> Lattice:
    """Return the lattice called ``name`` (``"D2Q9"``, ``"D3Q19"``, ``"D3Q27"``), case-insensitive."""
    if isinstance(name, Lattice):
        return name
    key = str(name).upper()
    if key not in _DEFINITIONS:
        raise ValueError(f"lattice must be one of {list(LATTICE_NAMES)}, got {name!r}")
    if key not in _CACHE:
        _CACHE[key] = _build(key)
    return _CACHE[key]
