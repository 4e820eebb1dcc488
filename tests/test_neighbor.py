"""The neighbour list against brute force, in the plain cell order and in slabs."""
from __future__ import annotations

import numpy as np
import pytest

from reference_solver.neighbor import (balanced_bounds, build_neighbor_list, cell_grid, cell_rank,
                                       slab_rows, sort_by_cell)


@pytest.mark.parametrize("ncell", [(5, 7, 3), (4, 9, 2), (6, 1, 4)])
@pytest.mark.parametrize("slab", [1, 2, 4, 100])
def test_cell_rank_is_a_permutation_with_rows_consecutive(ncell, slab):
    nx, ny, nz = ncell
    ranks = np.array([[[cell_rank(cx, cy, cz, nx, ny, nz, slab) for cx in range(nx)]
                       for cy in range(ny)] for cz in range(nz)])
    assert sorted(ranks.ravel()) == list(range(nx * ny * nz))
    # the neighbour scan reads a row's cells as one consecutive range
    assert np.all(np.diff(ranks, axis=2) == 1)
    if slab >= ny:  # the plain order
        assert np.array_equal(ranks.ravel(), np.arange(nx * ny * nz))


def test_slab_rows_only_for_wide_planes():
    assert slab_rows(np.array([17, 17, 12])) == 17      # hopper_small: plain order
    assert slab_rows(np.array([63, 63, 180])) == 8      # the 900k bed: slabs of 8 rows
    assert slab_rows(np.array([1000, 5, 5])) == 2       # never fewer than 2 rows


@pytest.mark.parametrize("slab", [None, 2, 3])
def test_list_holds_exactly_the_pairs_within_the_cutoff(slab):
    """Every pair closer than R_i + R_j + skin once, no other: any cell order."""
    rng = np.random.default_rng(5)
    n, skin = 1500, 0.2
    x = rng.uniform([0, 0, 0], [24.0, 18.0, 4.0], (n, 3))  # flat: 17 x 12 cells a plane
    radius = rng.uniform(0.4, 0.6, n)
    lo, inv, ncell = cell_grid(x, 2 * radius.max() + skin, 8 * n)
    slab = slab_rows(ncell) if slab is None else slab
    perm, cell_start = sort_by_cell(x, np.ones(n, np.uint8), lo, inv, ncell, slab)
    xs, rs = x[perm], radius[perm]
    pid = perm + 1
    start, idx, owner = build_neighbor_list(xs, rs, pid, lo, inv, ncell, slab, cell_start, skin,
                                            balanced_bounds(np.ones(n), 2))
    got = {(min(int(pid[a]), int(pid[b])), max(int(pid[a]), int(pid[b]))) for a, b in zip(owner, idx)}
    assert len(got) == idx.size  # no pair twice
    d = np.linalg.norm(xs[:, None] - xs[None], axis=2)
    cut = rs[:, None] + rs[None] + skin
    a, b = np.nonzero(np.triu(d < cut, 1))
    want = {(min(int(pid[p]), int(pid[q])), max(int(pid[p]), int(pid[q]))) for p, q in zip(a, b)}
    assert got == want
    assert len(want) > 2 * n  # a dense enough cloud to mean something
