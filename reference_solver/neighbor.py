"""Cell lists, spatial sorting, Verlet neighbour lists and history hand-over (``Neigh`` phase).

A neighbour list is rebuilt when any particle moved more than ``skin/2``
since the last build (LIGGGHTS ``neigh_modify delay 0 check yes``).  On a
rebuild the particles are re-sorted by cell (a stable counting sort), which
keeps neighbours close in memory; the tangential history of every touching
pair and wall contact is carried over to the new list and the new particle
order.

A pair (i, j) is listed when ``|x_i - x_j| < R_i + R_j + skin`` (LIGGGHTS'
granular list criterion).  Lists are CSR arrays: ``start`` (n+1,) int64,
``idx`` (E,) int32 and ``owner`` (E,) int32.
Each pair is listed once, in the list of its particle of *higher index*, and
oriented by id: ``owner[k]`` is the pair's smaller-id particle, ``idx[k]``
the other, the orientation in which the contact law is evaluated (the one in
which the two-body trajectories agree with LIGGGHTS bit for bit,
tests/test_reference_liggghts.py), so the force kernels never swap an entry
round: looking up and comparing the ids of every contact cost 3-4 ns of the
~13 ns that gathering a contact's data took.  Holding a pair under its higher
index means that the entries naming a particle from other lists all come
after its own (the owner strategy relies on it, see
:func:`reference_solver.pair.pair_forces_owner`).  Both force strategies use
this half list; the owner strategy adds the reverse lists of
:func:`reference_solver.pair.reverse_list`.  The building
order of entries depends only on positions and the particle order, never on
the thread count.

Units: m.
"""
from __future__ import annotations

import numpy as np

from ._jit import njit, njit_always_inline, njit_parallel, prange


@njit
def _extent(x, keep):
    """``(lo (3,), hi (3,))`` of the rows of ``x`` with ``keep[i] != 0`` (all rows when
    ``keep`` is None): one pass, where numpy's ``x.min(axis=0)`` on an (n, 3) array
    walks it three values at a time (113 us each for the hopper's 3000 rows, 2 us here)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(x.shape[0]):
        if keep is not None and keep[i] == 0:
            continue
        for d in range(3):
            v = x[i, d]
            if v < lo[d]:
                lo[d] = v
            if v > hi[d]:
                hi[d] = v
    return lo, hi


def cell_grid(x, rcut, n_max_cells, keep=None):
    """Cell grid covering the points ``x`` (n,3) (those with ``keep[i] != 0`` when a
    ``keep`` (n,) uint8 mask is given) with cells at least ``rcut`` (m) wide.

    Returns ``(lo (3,), inv_size (3,), ncell (3,) int64)``.  The cell size is
    enlarged when the box would need more than ``n_max_cells`` cells (sparse
    scenes), which only makes the candidate search a little wider.
    """
    lo, hi = _extent(x, keep)
    ext = np.maximum(hi - lo, 0.0)
    size = float(rcut)
    for _ in range(64):
        ncell = np.maximum(np.floor(ext / size).astype(np.int64), 1)
        if int(np.prod(ncell)) <= n_max_cells:
            break
        size *= 1.25
    cs = np.where(ncell > 1, ext / ncell, size)
    cs = np.maximum(cs, size)  # never smaller than the cutoff
    # keep the top boundary inside the last cell
    inv = 1.0 / (cs * (1.0 + 1e-12))
    return lo.astype(np.float64), inv.astype(np.float64), ncell.astype(np.int64)


#: largest number of cells in one layer of the sweep (see :func:`cell_rank`); smaller
#: scenes (the hopper, the 10k bed) keep the plain order
LAYER_CELLS = 512


def slab_rows(ncell):
    """Rows of y per slab of the cell order (:func:`cell_rank`): all of them (the plain
    z, y, x order) when an xy plane has at most :data:`LAYER_CELLS` cells."""
    nx, ny = int(ncell[0]), int(ncell[1])
    if nx * ny <= LAYER_CELLS:
        return ny
    return max(2, LAYER_CELLS // nx)


@njit_always_inline
def cell_rank(cx, cy, cz, nx, ny, nz, slab):
    """Position of cell (cx, cy, cz) in the sorted order: y cut into slabs of ``slab``
    rows, each slab in z, y, x order (x fastest, so that the cells of a row stay
    consecutive).  With ``slab >= ny`` it is the plain ``(cz * ny + cy) * nx + cx``.

    In the plain order a particle's neighbours one z layer down were visited a whole
    xy plane earlier: on the 900k lattice bed (63 x 63 cells a plane) 6200 particles
    and ~3 MB of their data and lists, more than this machine's 2 MB L2, so they came
    from L3.  In a slab the layer is ``slab * nx`` cells (:data:`LAYER_CELLS` at most;
    8 rows there).  Measured in-process on that bed: 2 threads, step 58.1 -> 56.5 ms
    (minima of 8; medians 66.5 -> 58.6, and 63.6 -> 59.2 in another sitting); 1 thread
    unchanged (104 ms), as was the 100k bed (2 slabs) on 1 and 2 threads.  1024-cell
    layers gained less, 256 (4 rows: more neighbours in the previous slab) nothing."""
    y0 = (cy // slab) * slab
    h = min(slab, ny - y0)
    return (y0 * nz + cz * h + (cy - y0)) * nx + cx


@njit
def sort_by_cell(x, keep, lo, inv, ncell, slab):
    """Stable counting sort of the kept particles by cell (in :func:`cell_rank` order).

    Returns ``(perm, cell_start)``: ``perm[new] = old`` index (kept ones only),
    and ``cell_start`` (ncells+1,) offsets of each cell (by rank) in the new order.
    """
    n = x.shape[0]
    nx = ncell[0]
    ny = ncell[1]
    nz = ncell[2]
    ncells = nx * ny * nz
    cell = np.empty(n, np.int64)
    counts = np.zeros(ncells + 1, np.int64)
    for i in range(n):
        if keep[i]:
            cx = int((x[i, 0] - lo[0]) * inv[0])
            cy = int((x[i, 1] - lo[1]) * inv[1])
            cz = int((x[i, 2] - lo[2]) * inv[2])
            cx = min(max(cx, 0), nx - 1)
            cy = min(max(cy, 0), ny - 1)
            cz = min(max(cz, 0), nz - 1)
            cc = cell_rank(cx, cy, cz, nx, ny, nz, slab)
            cell[i] = cc
            counts[cc + 1] += 1
        else:
            cell[i] = -1
    for cc in range(ncells):
        counts[cc + 1] += counts[cc]
    start = counts.copy()
    nkeep = counts[ncells]
    perm = np.empty(nkeep, np.int64)
    fill = counts[:ncells].copy()
    for i in range(n):
        cc = cell[i]
        if cc >= 0:
            perm[fill[cc]] = i
            fill[cc] += 1
    return perm, start


@njit_always_inline
def _scan_rows(x, radius, pid, cell_start, nx, ny, nz, slab, skin, h, cx, cy, cz, y0, y1,
               bidx, bown, pos, end):
    """The partners ``l < h`` of particle ``h`` in the rows ``y0 <= yy < y1`` of the 3 x 3
    row stencil around its cell, z layer by z layer: appended from ``pos`` (while below
    ``end``) as the entry ``(owner, idx)`` oriented by id.  Returns the new ``pos``."""
    xh = x[h, 0]
    yh = x[h, 1]
    zh = x[h, 2]
    rh = radius[h]
    x0 = max(cx - 1, 0)
    x1 = min(cx + 2, nx)
    for zz in range(max(cz - 1, 0), min(cz + 2, nz)):
        for yy in range(y0, y1):
            # the (up to) three cells of a row are consecutive in the sorted order
            row = cell_rank(0, yy, zz, nx, ny, nz, slab)
            for j in range(cell_start[row + x0], min(cell_start[row + x1], h)):
                # the lower index's values first, as the test always was made
                dx = x[j, 0] - xh
                dy = x[j, 1] - yh
                dz = x[j, 2] - zh
                cut = (radius[j] + skin) + rh
                if dx * dx + dy * dy + dz * dz < cut * cut:
                    if pos < end:
                        sw = pid[h] < pid[j]
                        bown[pos] = h if sw else j
                        bidx[pos] = j if sw else h
                    pos += 1
    return pos


@njit_parallel
def _scan_lower(x, radius, pid, lo, inv, ncell, slab, cell_start, skin, bounds, cap, counts,
                bidx, bown, used):
    """One walk over the cells around each particle ``h`` for its partners of *lower*
    index, so that each pair lands in the list of its higher index at once, the
    partners in increasing index order.  Chunk c writes its entries from ``cap[c]``
    on, up to ``cap[c + 1]``; ``counts[h]`` and ``used[c]`` (the chunk's entries) are
    complete even when the space ran out (then the caller makes more and repeats)."""
    nchunk = bounds.size - 1
    nx = ncell[0]
    ny = ncell[1]
    nz = ncell[2]
    for c in prange(nchunk):
        pos = cap[c]
        end = cap[c + 1]
        for h in range(bounds[c], bounds[c + 1]):
            cx = min(max(int((x[h, 0] - lo[0]) * inv[0]), 0), nx - 1)
            cy = min(max(int((x[h, 1] - lo[1]) * inv[1]), 0), ny - 1)
            cz = min(max(int((x[h, 2] - lo[2]) * inv[2]), 0), nz - 1)
            ylo = max(cy - 1, 0)
            yhi = min(cy + 2, ny)
            # rows in increasing rank, so partners in increasing index: a row of the
            # slab below comes before all rows of this one, a row of the slab above
            # after them (with the plain order, slab >= ny, all rows are in one slab)
            s0 = (cy // slab) * slab
            s1 = s0 + slab
            p0 = pos
            pos = _scan_rows(x, radius, pid, cell_start, nx, ny, nz, slab, skin, h, cx, cy, cz,
                             ylo, min(yhi, s0), bidx, bown, pos, end)
            pos = _scan_rows(x, radius, pid, cell_start, nx, ny, nz, slab, skin, h, cx, cy, cz,
                             max(ylo, s0), min(yhi, s1), bidx, bown, pos, end)
            pos = _scan_rows(x, radius, pid, cell_start, nx, ny, nz, slab, skin, h, cx, cy, cz,
                             max(ylo, s1), yhi, bidx, bown, pos, end)
            counts[h] = pos - p0
        used[c] = pos - cap[c]


@njit_parallel
def compact_chunks(buf, cap, start, bounds, out):
    """Copy chunk c's entries (``buf`` from ``cap[c]`` on) to their place ``out[start[bounds[c]]:]``
    of a CSR list: the second half of a one-walk list build (:func:`walk_in_chunks`)."""
    nchunk = bounds.size - 1
    for c in prange(nchunk):
        src = cap[c]
        k0 = start[bounds[c]]
        for k in range(k0, start[bounds[c + 1]]):
            out[k] = buf[src + k - k0]


def chunk_space(bounds, guess=None, used=None):
    """Offsets ``cap`` (nchunk+1,) of each chunk's part of a one-walk build's buffer.

    A list is built in one walk over the particles: chunk c writes its entries into
    ``buf[cap[c]:cap[c + 1]]`` and counts them all, also beyond its part, and the parts
    are then copied into place (:func:`compact_chunks`).  A part holds 25 % (and 64)
    more than the chunk's particles are expected to have: ``guess`` (n,) entries per
    particle (the last list's counts, in the new particle order), or 8 each when None.
    After a walk whose chunk counts ``used`` did not fit, each part gets at least its
    count, and the caller walks again.  (A counting walk and a filling walk, as before,
    made every test twice.)  The parts follow the work, not the particle counts: on
    the hopper the bottom chunk holds nearly all the triangle candidates."""
    nchunk = bounds.size - 1
    if guess is None:
        want = 8 * np.diff(bounds)
    else:
        want = np.array([int(guess[bounds[c]:bounds[c + 1]].sum()) for c in range(nchunk)],
                        np.int64)
    want = want + want // 4 + 64
    if used is not None:
        want = np.maximum(want, used)
    cap = np.zeros(nchunk + 1, np.int64)
    np.cumsum(want, out=cap[1:])
    return cap


def walk_in_chunks(walk, n, bounds, guess, dtypes):
    """Build a CSR list over ``n`` particles in one parallel walk (:func:`chunk_space`).

    ``walk(cap, counts, used, *bufs)`` fills one buffer per dtype of ``dtypes``, chunk
    c from ``cap[c]`` while there is room, and writes every particle's entry count into
    ``counts`` and every chunk's into ``used``; it is called again, once, with parts of
    the exact size when a part was too small.  Returns ``(start (n+1,), [one array per
    dtype, in list order], counts)``."""
    counts = np.zeros(n, np.int64)
    used = np.zeros(bounds.size - 1, np.int64)
    cap = chunk_space(bounds, guess)
    for _ in range(2):
        bufs = [np.empty(int(cap[-1]), dt) for dt in dtypes]
        if n:
            walk(cap, counts, used, *bufs)
        if np.all(used <= np.diff(cap)):
            break
        cap = chunk_space(bounds, guess, used)
    start = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    outs = [np.empty(int(start[-1]), dt) for dt in dtypes]
    if n:
        for buf, out in zip(bufs, outs):
            compact_chunks(buf, cap, start, bounds, out)
    return start, outs, counts


def build_neighbor_list(x, radius, pid, lo, inv, ncell, slab, cell_start, skin, bounds,
                        guess=None):
    """Half Verlet list (by id, see the module doc) of sorted particles:
    ``(start (n+1,) int64, idx (E,) int32, owner (E,) int32)``.

    One walk over the cells (:func:`_scan_lower`, :func:`walk_in_chunks`; ``guess``
    each particle's entries in the last list).  (Before: a counting walk, a filling
    walk from the lower index of each pair, and a serial counting sort into the list
    of the higher index: on the hopper_small bed 566 + 883 + 80 us, one thread;
    now ~1000 us.)  The result does not depend on ``bounds``, ``guess`` or the
    thread count."""
    def walk(cap, counts, used, bidx, bown):
        _scan_lower(x, radius, pid, lo, inv, ncell, slab, cell_start, skin, bounds, cap,
                    counts, bidx, bown, used)

    start, (idx, owner), _ = walk_in_chunks(walk, x.shape[0], bounds, guess,
                                            (np.int32, np.int32))
    return start, idx, owner


@njit_always_inline
def touching(x, radius, p, q):
    """Whether spheres p and q overlap now: the one test of the pair kernels' scan
    (pair._touch_mask), the owner strategy's boundary sums, count_touching and
    transfer_pair_history, so that all of them always agree to the bit."""
    dx = x[p, 0] - x[q, 0]
    dy = x[p, 1] - x[q, 1]
    dz = x[p, 2] - x[q, 2]
    rs = radius[p] + radius[q]
    return dx * dx + dy * dy + dz * dz < rs * rs


@njit_parallel
def count_touching(x, radius, start, idx, owner, bounds, counts):
    """``counts[i]`` = how many entries of particle i's list touch now (chunk balancing)."""
    nchunk = bounds.size - 1
    for c in prange(nchunk):
        for i in range(bounds[c], bounds[c + 1]):
            cnt = 0
            for k in range(start[i], start[i + 1]):
                cnt += 1 if touching(x, radius, owner[k], idx[k]) else 0
            counts[i] = cnt


@njit_parallel
def transfer_pair_history(x, radius, start, idx, owner, hist, touch, perm,
                          old_start, old_idx, old_owner, old_hist, old_touch, bounds):
    """Carry the shear history of touching pairs from the old list to the new one.

    As LIGGGHTS' granular list build: a pair gets its old history only if it
    touches now (at the build's positions) and its old entry has the touch
    flag (it touched since that entry was made, maybe not at the last step:
    flags stay set when a contact ends, see :func:`pair.pair_forces_owner`);
    a pair apart at the build loses its history.  ``perm[new] = old``
    particle index.  Both lists orient a pair by id (``owner`` the smaller-id
    particle) and hold it under its higher index, so the old entry is the one
    of ``(perm[p], perm[q])`` in the list of the higher of the two.  New
    entries without history get ``touch = 0`` (their ``hist`` row is never
    read before being written).
    """
    nchunk = bounds.size - 1
    for c in prange(nchunk):
        for i in range(bounds[c], bounds[c + 1]):
            for k in range(start[i], start[i + 1]):
                touch[k] = 0
                p = owner[k]
                q = idx[k]
                if not touching(x, radius, p, q):
                    continue
                op = perm[p]
                oq = perm[q]
                oh = op if op > oq else oq
                for m in range(old_start[oh], old_start[oh + 1]):
                    if old_idx[m] == oq and old_owner[m] == op:
                        if old_touch[m] != 0:
                            hist[k, 0] = old_hist[m, 0]
                            hist[k, 1] = old_hist[m, 1]
                            hist[k, 2] = old_hist[m, 2]
                            touch[k] = 1
                        break


@njit_parallel
def transfer_wall_history(start, code, hist, touch, perm, old_start, old_code,
                          old_hist, old_touch, bounds):
    """Carry wall-contact history over a rebuild, keyed by (particle, wall code).

    ``code`` is a stable wall element index (primitive wall or triangle).
    """
    nchunk = bounds.size - 1
    for c in prange(nchunk):
        for i in range(bounds[c], bounds[c + 1]):
            oi = perm[i]
            for k in range(start[i], start[i + 1]):
                touch[k] = 0
                w = code[k]
                for m in range(old_start[oi], old_start[oi + 1]):
                    if old_code[m] == w:
                        if old_touch[m] != 0:
                            hist[k, 0] = old_hist[m, 0]
                            hist[k, 1] = old_hist[m, 1]
                            hist[k, 2] = old_hist[m, 2]
                            touch[k] = 1
                        break


@njit
def chunk_work(work, bounds):
    """The sum of ``work`` in each chunk of ``bounds`` (nchunk,); numpy's cumsum and
    concatenate took 24 us a split on 3000 particles."""
    nchunk = bounds.size - 1
    out = np.zeros(nchunk)
    for c in range(nchunk):
        acc = 0.0
        for i in range(bounds[c], bounds[c + 1]):
            acc += work[i]
        out[c] = acc
    return out


@njit
def rated_bounds(work, rate, got):
    """Bounds of ``rate.size`` chunks of ``work``, chunk c's share of the total in
    inverse proportion to ``rate[c]`` (``Simulation._split``); the work each chunk
    got goes into ``got`` (nchunk,).  Compiled with :func:`balanced_bounds` and
    :func:`chunk_work` in one call, as is ``pair.boundary_work``: their numpy glue
    ran cold after each compiled call, and the two splits of a list build took
    97-102 us on hopper_small's 2-thread runs, 61 us so (session 23)."""
    nchunk = rate.size
    total = 0.0
    for c in range(nchunk):
        total += 1.0 / rate[c]
    ends = np.empty(nchunk - 1)
    acc = 0.0
    for c in range(nchunk - 1):
        acc += (1.0 / rate[c]) / total
        ends[c] = acc
    bounds = balanced_bounds(work, nchunk, ends)
    got[:] = chunk_work(work, bounds)
    return bounds


@njit
def learn_rates(rate, work, spent, use, lo, hi):
    """Update the chunks' learnt relative rates in place (``Simulation._learn_rates``).

    ``rate`` (regions, nchunk) the rates (mean 1), ``work`` (regions, nchunk) the
    predicted work each chunk got, ``spent`` (nchunk, regions) the cycles it took;
    for each region whose chunks all had work and took time: the new estimate
    (cycles per unit of work, over its mean) weighs half, and the result is
    scaled to mean 1 and kept within [``lo``, ``hi``].  Nothing changes unless
    ``use`` (enough steps measured); it is still called then, so that it compiles
    in the warm-up, not in a timed loop.  Compiled: the same dozen numpy calls on
    arrays of two took ~100 us a list build on the hopper (25 us warm)."""
    if not use:
        return
    nreg, nchunk = rate.shape
    new = np.empty(nchunk)
    for r in range(nreg):
        ok = True
        for c in range(nchunk):
            if work[r, c] <= 0.0 or spent[c, r] <= 0:
                ok = False
        if not ok:
            continue
        mean = 0.0
        for c in range(nchunk):
            new[c] = spent[c, r] / work[r, c]
            mean += new[c]
        mean /= nchunk
        mixed = 0.0
        for c in range(nchunk):
            new[c] = 0.5 * rate[r, c] + 0.5 * (new[c] / mean)
            mixed += new[c]
        mixed /= nchunk
        for c in range(nchunk):
            rate[r, c] = min(max(new[c] / mixed, lo), hi)


@njit
def balanced_bounds(work, nchunk, ends=None):
    """Split ``range(len(work))`` into ``nchunk`` contiguous chunks of about equal ``work``.

    This is the static equivalent of the report's ``schedule(dynamic)``: coarse
    particles have more contacts, so chunks are cut by cumulative work, not by
    particle count.  Chunk c ends at the first particle whose cumulative work
    reaches ``total * c / nchunk`` (numpy's cumsum and searchsorted, compiled: the
    numpy calls took 30-100 us a split, three splits a list build), or
    ``total * ends[c - 1]`` where ``ends`` (nchunk - 1,) gives the cumulative
    shares of unequal chunks (``Simulation._split``).  Returns (nchunk+1,) int64
    bounds.
    """
    n = work.size
    bounds = np.zeros(nchunk + 1, np.int64)
    bounds[nchunk] = n
    if n == 0 or nchunk == 1:
        return bounds
    cum = np.empty(n)
    acc = 0.0
    for i in range(n):
        acc += work[i]
        cum[i] = acc
    total = cum[n - 1]
    i = 0
    for c in range(1, nchunk):
        if ends is None:
            target = total * c / nchunk
        else:
            target = total * ends[c - 1]
        while i < n and cum[i] < target:
            i += 1
        bounds[c] = i
    return bounds
