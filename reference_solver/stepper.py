"""Compiled stepping: a run of plain time steps in one call, no Python between the kernels.

A *plain* step is one on which nothing but the kernels happens: no neighbour
list rebuild is due, no mesh moves, no output or callback, and no event
(error, particle through the outlet) comes out of it.  Between two such steps
:meth:`Simulation.run` used to spend ~17 us in Python (argument checks of
five kernel calls, numpy reductions, timers): 4-5 % of a 3000-bead step on
one thread, and all of it serial on two.  :func:`drive` runs up to ``nmax``
plain steps calling the very same kernels in the same order, and returns as
soon as a step is not plain, so :meth:`Simulation.run` handles exactly those
steps (and only those) as before: results are the same to the bit (test).

Phase timers: numba has no clock in compiled code, so :func:`drive` counts
CPU cycles (``llvm.readcyclecounter``, the TSC: constant rate on x86-64) per
phase into ``cyc``; the caller converts them to seconds with the wall time of
the whole call (cycles x wall / total cycles), so that the phases add up to
the measured wall time.
"""
from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from ._jit import njit
from .integrate import final_then_initial
from .pair import pair_forces_half, pair_forces_owner, reduce_buffers
from .walls import mesh_wall_forces, primitive_wall_forces

#: slots of the cycle counters: neighbour check, pair, walls, integration, whole call
C_NEIGH, C_PAIR, C_WALLS, C_INTEGRATE, C_TOTAL = 0, 1, 2, 3, 4
NCYC = 5

#: why :func:`drive` returned
DONE, REBUILD_DUE, EVENT = 0, 1, 2


@intrinsic
def _cycles(typingctx):
    """The CPU's cycle counter (``llvm.readcyclecounter``)."""
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
        return builder.call(fn, [])
    return types.int64(), codegen


@njit
def _any_nonzero(a):
    for c in range(a.shape[0]):
        if a[c, 0] != 0.0:
            return True
    return False


@njit
def drive(nmax, owner_data, buf, x, x_old, v, omega, f, torque, radius, mass, ptype, dead,
          dtfm, dtirot, x_build, exit_flag, nb_owner, nb_start, nb_idx, hist, touch, table,
          roll, pc, mono, gravity, bounds, bounds_pair, bounds_wall, scratch, prim, mesh, lo, hi,
          outlet, dt, update, skin, overlap_fraction, err, err_next, nexit, maxdisp, cyc):
    """Run up to ``nmax`` plain steps; returns ``(done, why)``.

    ``done`` steps were completed (the caller adds them to its step count).
    ``why``: :data:`DONE` (``nmax`` reached), :data:`REBUILD_DUE` (the next
    step needs a list rebuild first: nothing of it was done), or
    :data:`EVENT` (the next step ran its forces and fused integration, and an
    error flag or an outlet crossing needs the caller: it finishes that step).
    ``owner_data`` = ``(res, row_of, rev_start, rev_idx, pend)`` for the owner
    strategy, with ``buf`` None; None with the pair strategy's ``buf``.
    ``prim`` / ``mesh``: a flag (walls of that kind to evaluate) and the
    arguments of :func:`primitive_wall_forces` / :func:`mesh_wall_forces`.
    ``update`` is True (a run step advances the shear history); it is an argument,
    not a literal, so that the kernels called here are the ones compiled for the
    Python path (a literal ``True`` is another type: every kernel compiled twice).
    The rest as in :class:`reference_solver.sim.Simulation`.
    """
    (do_prim, wp_start, wp_code, wp_hist, wp_touch, pkind, paxis, pparam, pwtype, pscr) = prim
    (do_mesh, wt_start, wt_code, wt_hist, wt_touch, tri, tnorm, ttype, tmesh, copl0, copl1,
     scr_f, scr_i, tvel, tedge, tlen, wscr) = mesh
    halfsq = 0.25 * skin * skin
    start = _cycles()
    for s in range(nmax):
        c0 = _cycles()
        if maxdisp.max() > halfsq:
            cyc[C_NEIGH] += _cycles() - c0
            cyc[C_TOTAL] += _cycles() - start
            return s, REBUILD_DUE
        c1 = _cycles()
        cyc[C_NEIGH] += c1 - c0
        # numba drops a branch at compile time only on an argument typed None, hence
        # the two tests: each strategy compiles just its own kernel
        if owner_data is None:
            if buf is not None:
                pair_forces_half(x, v, omega, radius, mass, ptype, nb_owner, nb_start, nb_idx,
                                 hist, touch, table, roll, pc, mono, dt, update, buf, bounds_pair,
                                 overlap_fraction, err, scratch)
                reduce_buffers(buf, mass, gravity, f, torque, bounds)
        else:
            res, row_of, rev_start, rev_idx, pend = owner_data
            pair_forces_owner(x, v, omega, radius, mass, ptype, nb_owner, nb_start, nb_idx,
                              hist, touch, table, roll, pc, mono, dt, update, gravity, f, torque,
                              bounds_pair, overlap_fraction, err, scratch, res, row_of,
                              rev_start, rev_idx, pend)
        c2 = _cycles()
        cyc[C_PAIR] += c2 - c1
        if do_prim:
            primitive_wall_forces(x, x_old, v, omega, radius, mass, ptype, wp_start, wp_code,
                                  wp_hist, wp_touch, pkind, paxis, pparam, pwtype, table, roll,
                                  dt, update, f, torque, bounds_wall, overlap_fraction, err,
                                  pscr)
        if do_mesh:
            mesh_wall_forces(x, x_old, v, omega, radius, mass, ptype, wt_start, wt_code, wt_hist,
                             wt_touch, tri, tnorm, ttype, tmesh, copl0, copl1, table, roll, dt,
                             update, f, torque, bounds_wall, scr_f, scr_i, overlap_fraction, err,
                             tvel, tedge, tlen, wscr)
        c3 = _cycles()
        cyc[C_WALLS] += c3 - c2
        final_then_initial(x, x_old, v, omega, f, torque, dtfm, dtirot, dead, lo, hi,
                           outlet, exit_flag, bounds, nexit, err, dt, x_build, skin,
                           maxdisp, err_next)
        c4 = _cycles()
        cyc[C_INTEGRATE] += c4 - c3
        event = _any_nonzero(err) or _any_nonzero(err_next)
        if not event and outlet[0] >= 0:
            for c in range(nexit.size):
                if nexit[c] != 0:
                    event = True
        if event:
            cyc[C_TOTAL] += _cycles() - start
            return s, EVENT
    cyc[C_TOTAL] += _cycles() - start
    return nmax, DONE
