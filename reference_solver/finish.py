"""The end of a step's forces, one parallel region: pair sums, walls, integration.

After the pair kernel (``pair.pair_forces_owner`` or ``pair.pair_forces_half``)
every remaining part of a step works particle by particle, each particle's
results depending only on its own data and on rows the pair kernel finished:

1. the owner strategy's boundary particles add the shares that later chunks
   stored for them, then their gravity (:func:`pair.boundary_sum`); the pair
   strategy sums its per-thread buffers (:func:`pair.reduce_range`);
2. the primitive walls, then the meshes, add their contacts
   (:func:`walls.primitive_wall_range`, :func:`walls.mesh_wall_range`);
3. the step's ``final_integrate`` and the next step's ``initial_integrate``
   (:func:`integrate.final_then_initial_range`), where the caller asks for them.

So :func:`finish_forces` runs all three for one chunk of particles after
another in a single ``prange``: every particle gets the same additions in the
same order as from three separate kernels, and the bits do not depend on how
the particles are chunked (tests compare thread counts).  Each parallel region
costs a fork and a join: 1.5 us with one thread and 3.3 us with two on this
project's 2-vCPU VM (an empty ``prange``); the hopper's step had four regions
and now has two, or none of its own where ``stepper.one_region`` runs each
chunk's :func:`finish_chunk` between two barriers.

``fcyc`` (nchunk, 4) receives each chunk's cycles in the three parts, so that
the caller can split the region's time into the pair, walls and integration
timers, and when the chunk ended (for the split's feedback,
``Simulation._learn_rates``).
"""
from __future__ import annotations

import numpy as np

from ._jit import cycles, njit, njit_borrow, njit_parallel, prange
from .integrate import final_then_initial_range
from .pair import boundary_sum, reduce_range
from .walls import mesh_wall_range, primitive_wall_range

#: columns of ``fcyc``: the pair part, the walls, the integration; the chunk's end,
#: counted from the start of the region
F_PAIR, F_WALLS, F_INTEGRATE, F_END = 0, 1, 2, 3
NFCYC = 4


@njit_parallel
def finish_forces(owner_fin, buf, x, x_old, v, omega, f, torque, radius, mass, ptype, table,
                  roll, coh, fric, gravity, dt, update, overlap_fraction, err, prim, mesh, integ,
                  bounds, fcyc):
    """Finish the forces of a step after the pair kernel, chunk by chunk (``bounds``).

    ``owner_fin`` = ``(res, slot_of, rev_start, boundary, first)`` for the owner
    strategy (``buf`` None), None for the pair strategy with its per-thread
    ``buf`` (nchunk, n, 6).  ``prim`` / ``mesh``: a flag (walls of that kind to
    evaluate) and the arguments of :func:`walls.primitive_wall_range` /
    :func:`walls.mesh_wall_range`, as ``stepper.drive`` takes them, the two
    arrays of the walls' scratch last, apart (a tuple inside a tuple cannot
    enter a parallel loop: numba passes it as a scalar).  ``integ`` =
    ``(do, dtfm, dtirot, dead, lo, hi, outlet, exit_flag, nexit, x_build, skin,
    maxdisp, err_next)``: with ``do`` true each chunk then integrates its
    particles (:func:`integrate.final_then_initial_range`, its final-half errors
    in ``err``).  ``do`` and ``update`` are run-time flags, so one compiled
    kernel serves the compiled step loop and the Python path.
    """
    start = cycles()
    for c in prange(bounds.size - 1):
        # unsigned while the caller is typed too: one compile, not two (see _jit.py)
        finish_chunk(np.uint64(c), start, owner_fin, buf, x, x_old, v, omega, f, torque, radius,
                     mass, ptype, table, roll, coh, fric, gravity, dt, update, overlap_fraction,
                     err, prim, mesh, integ, bounds, fcyc)


@njit_borrow
def _first_at_least(a, v):
    """The first position in the sorted ``a`` whose value is ``v`` or more (``a.size``
    when none is): numpy's ``searchsorted``, without its reference counting."""
    lo = 0
    hi = a.size
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit_borrow
def finish_chunk(c, start, owner_fin, buf, x, x_old, v, omega, f, torque, radius, mass, ptype,
                 table, roll, coh, fric, gravity, dt, update, overlap_fraction, err, prim, mesh,
                 integ, bounds, fcyc):
    """Chunk c of :func:`finish_forces` (also run by ``stepper.one_region``);
    ``fcyc[c, F_END]`` counts from ``start``."""
    (do_prim, wp_start, wp_code, wp_hist, wp_touch, pkind, paxis, pparam, pwtype, prow,
     pslot) = prim
    (do_mesh, wt_start, wt_code, wt_hist, wt_touch, tri, tnorm, ttype, tmesh, copl0, copl1,
     scr_f, scr_i, tvel, tedge, tlen, wrow, wslot) = mesh
    (do_integ, dtfm, dtirot, dead, lo, hi, outlet, exit_flag, nexit, x_build, skin, maxdisp,
     err_next) = integ
    if owner_fin is not None:
        res, _, rev_start, boundary, first = owner_fin
    gx = gravity[0]
    gy = gravity[1]
    gz = gravity[2]
    i0 = bounds[c]
    i1 = bounds[c + 1]
    t0 = cycles()
    if owner_fin is not None:
        # the boundary particles of [i0, i1) only (none with one chunk): a loop over
        # all of them testing first[i] took ~2 us a step on the hopper, one thread
        for b in range(_first_at_least(boundary, i0), _first_at_least(boundary, i1)):
            i = boundary[b]
            boundary_sum(i, first[i], res, rev_start, mass, gx, gy, gz, f, torque)
    if buf is not None:
        reduce_range(i0, i1, buf, mass, gx, gy, gz, f, torque)
    t1 = cycles()
    if do_prim:
        primitive_wall_range(c, i0, i1, x, x_old, v, omega, radius, mass, ptype, wp_start,
                             wp_code, wp_hist, wp_touch, pkind, paxis, pparam, pwtype, table,
                             roll, coh, fric, dt, update, f, torque, overlap_fraction, err,
                             (prow, pslot))
    if do_mesh:
        mesh_wall_range(c, i0, i1, x, x_old, v, omega, radius, mass, ptype, wt_start, wt_code,
                        wt_hist, wt_touch, tri, tnorm, ttype, tmesh, copl0, copl1, table,
                        roll, coh, fric, dt, update, f, torque, scr_f, scr_i, overlap_fraction, err,
                        tvel, tedge, tlen, (wrow, wslot))
    t2 = cycles()
    if do_integ:
        final_then_initial_range(c, i0, i1, x, x_old, v, omega, f, torque, dtfm, dtirot,
                                 dead, lo, hi, outlet, exit_flag, nexit, err, dt, x_build,
                                 skin, maxdisp, err_next)
    t3 = cycles()
    fcyc[c, F_PAIR] = t1 - t0
    fcyc[c, F_WALLS] = t2 - t1
    fcyc[c, F_INTEGRATE] = t3 - t2
    fcyc[c, F_END] = t3 - start
