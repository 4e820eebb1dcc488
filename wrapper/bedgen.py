"""Dense benchmark beds made without a settle: a lattice of touching spheres.

A simple-cubic lattice with spacing slightly under one diameter gives every
interior sphere six contacts at a tiny overlap (like a dense settled bed's
coordination number of about six), deterministically and for any size, so
both engines can time the same dense bed from step 0.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .dumpparse import write_dump_frame


def lattice_bed(n: int, radius: float, overlap: float = 1e-3, seed: int = 1):
    """(positions (n,3) m, box lo, box hi) of ~n spheres of ``radius`` on a square-based lattice.

    ``overlap`` is the overlap of lattice neighbours as a fraction of the
    diameter; a sub-percent random jitter breaks the lattice's symmetry.
    """
    a = 2 * radius * (1 - overlap)
    nx = max(2, int(round((n / 2) ** (1 / 3))))  # base nx * nx, height ~ 2 nx
    nz = max(2, math.ceil(n / (nx * nx)))
    rng = np.random.default_rng(seed)
    idx = np.indices((nx, nx, nz)).reshape(3, -1).T[:n]
    pos = (idx + 0.5) * a + rng.uniform(-1e-3, 1e-3, size=idx.shape) * a
    pos[:, 2] = idx[:, 2] * a + radius  # bottom layer rests on the floor at z = 0
    lo = np.array([0.0, 0.0, 0.0])
    hi = np.array([nx * a, nx * a, nz * a * 1.5 + 4 * radius])
    return pos, lo, hi


def write_bed(path: Path, pos: np.ndarray, radius: float, lo, hi) -> None:
    """The bed as a LIGGGHTS text dump (the format ``load`` stages read)."""
    n = len(pos)
    data = np.column_stack([np.arange(1, n + 1), np.ones(n), np.full(n, radius), pos, np.zeros((n, 6))])
    with open(path, "w") as fh:
        write_dump_frame(fh, 0, lo, hi, ["id", "type", "radius", "x", "y", "z", "vx", "vy", "vz",
                                         "omegax", "omegay", "omegaz"], data)


def count_contacts(pos: np.ndarray, radius: float) -> int:
    """Number of overlapping pairs (monodisperse), with a cell grid."""
    cell = 2 * radius
    keys = np.floor(pos / cell).astype(np.int64)
    order = np.lexsort(keys.T)
    from collections import defaultdict

    grid = defaultdict(list)
    for i in order:
        grid[tuple(keys[i])].append(i)
    count = 0
    offsets = [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)]
    for key, members in grid.items():
        pts = pos[members]
        for off in offsets:
            other = grid.get((key[0] + off[0], key[1] + off[1], key[2] + off[2]))
            if not other:
                continue
            d = pts[:, None, :] - pos[other][None, :, :]
            close = (d * d).sum(-1) < (2 * radius) ** 2
            count += int(close.sum())
    return (count - len(pos)) // 2  # drop self-pairs, count each pair once
