"""The neighbour list against brute force, in the plain cell order and in slabs."""
from __future__ import annotations

import numpy as np
import pytest

from reference_solver.neighbor import (balanced_bounds, build_neighbor_list, cell_grid, cell_rank,
                                       chunk_work, slab_rows, sort_by_cell)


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


@pytest.mark.parametrize("nchunk", [1, 2, 3, 7])
def test_balanced_bounds_cut_where_numpy_cuts(nchunk):
    """The compiled split is numpy's cumsum + searchsorted (the pair strategy's sums, and so
    its bits, follow the split): the same bounds for random and for flat work."""
    rng = np.random.default_rng(nchunk)
    for work in (rng.uniform(0.0, 10.0, 1000), 1.0 + rng.integers(0, 12, 997) * 6.0,
                 np.ones(5), np.zeros(4), np.ones(0)):
        want = np.zeros(nchunk + 1, np.int64)
        want[-1] = work.size
        if work.size and nchunk > 1:
            cum = np.cumsum(work)
            want[1:-1] = np.searchsorted(cum, cum[-1] * np.arange(1, nchunk) / nchunk)
            want = np.maximum.accumulate(want)
        assert np.array_equal(balanced_bounds(work, nchunk), want)
        if work.size and nchunk > 1:
            # unequal shares (Simulation._split): the cut at each cumulative share
            ends = np.cumsum(np.arange(1.0, nchunk + 1.0))[:-1] / (nchunk * (nchunk + 1) / 2)
            got = balanced_bounds(work, nchunk, ends)
            want[1:-1] = np.searchsorted(cum, cum[-1] * ends)
            want = np.maximum.accumulate(want)
            assert np.array_equal(got, want)
            # and what each chunk got (chunk_work), empty chunks included; numpy sums
            # pairwise, chunk_work in order: ~1e-16 x 1000 terms apart at most
            sums = [work[a:b].sum() for a, b in zip(got[:-1], got[1:])]
            np.testing.assert_allclose(chunk_work(work, got), sums, rtol=1e-12, atol=0)


def test_cell_grid_covers_only_the_kept_points():
    x = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [-5.0, 9.0, 0.5]])
    lo, _, _ = cell_grid(x, 0.5, 1000)
    assert np.array_equal(lo, [-5.0, 0.0, 0.0])
    lo, inv, ncell = cell_grid(x, 0.5, 1000, np.array([1, 1, 0], np.uint8))
    assert np.array_equal(lo, [0.0, 0.0, 0.0]) and np.array_equal(ncell, [2, 4, 6])


@pytest.mark.parametrize("slab", [None, 2, 3])
@pytest.mark.parametrize("expect", [None, 0, 40])
def test_each_list_holds_its_lower_partners_in_increasing_order(slab, expect):
    """The list of particle h: its partners of lower index in increasing order, each entry
    oriented by id; whatever the chunks, the size guess (too small: the walk is repeated)
    and the cell order.  The force kernels sum contacts in this order, so it is part of
    the bits."""
    rng = np.random.default_rng(11)
    n, skin = 900, 0.2
    x = rng.uniform([0, 0, 0], [20.0, 16.0, 4.0], (n, 3))
    radius = rng.uniform(0.4, 0.6, n)
    lo, inv, ncell = cell_grid(x, 2 * radius.max() + skin, 8 * n)
    slab = slab_rows(ncell) if slab is None else slab
    perm, cell_start = sort_by_cell(x, np.ones(n, np.uint8), lo, inv, ncell, slab)
    xs, rs = x[perm], radius[perm]
    pid = rng.permutation(n) + 1  # ids in no relation to the order
    d = np.linalg.norm(xs[:, None] - xs[None], axis=2)
    results = []
    for nchunk in (1, 3):
        start, idx, owner = build_neighbor_list(xs, rs, pid, lo, inv, ncell, slab, cell_start,
                                                skin, balanced_bounds(np.ones(n), nchunk),
                                                guess=None if expect is None else np.full(n, expect))
        for h in range(n):
            ks = range(start[h], start[h + 1])
            other = [int(owner[k]) + int(idx[k]) - h for k in ks]
            want = [j for j in range(h) if d[j, h] < (rs[j] + skin) + rs[h]]
            assert other == want
            for k in ks:
                assert pid[owner[k]] < pid[idx[k]] and h in (owner[k], idx[k])
        results.append((start, idx, owner))
    for a, b in zip(*results):
        assert np.array_equal(a, b)


def test_reverse_lists_name_each_particles_entries_in_order():
    """pair.reverse_list: particle j's reverse list holds exactly the entries naming j
    from other lists, in increasing entry order (the order the owner strategy sums its
    shares in: part of the bits), and ``slot_of`` points back to each entry's place."""
    from reference_solver.pair import reverse_list

    rng = np.random.default_rng(7)
    n, skin = 1200, 0.2
    x = rng.uniform([0, 0, 0], [22.0, 16.0, 4.0], (n, 3))
    radius = rng.uniform(0.4, 0.6, n)
    lo, inv, ncell = cell_grid(x, 2 * radius.max() + skin, 8 * n)
    slab = slab_rows(ncell)
    perm, cell_start = sort_by_cell(x, np.ones(n, np.uint8), lo, inv, ncell, slab)
    xs, rs = x[perm], radius[perm]
    start, idx, owner = build_neighbor_list(xs, rs, perm + 1, lo, inv, ncell, slab, cell_start,
                                            skin, balanced_bounds(np.ones(n), 1))
    holder = np.repeat(np.arange(n), np.diff(start))
    named = owner + idx - holder
    rev_start, rev, slot_of = reverse_list(start, idx, owner, n)
    assert rev_start[0] == 0 and rev_start[-1] == idx.size
    for j in range(n):
        assert np.array_equal(rev[rev_start[j]:rev_start[j + 1]], np.flatnonzero(named == j)), j
    assert np.array_equal(rev[slot_of], np.arange(idx.size))
    assert sum(np.diff(rev_start) > 1) > n // 2  # most particles are named more than once
