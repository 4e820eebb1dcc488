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
the measured wall time.  The walls and the integration share one parallel
region (:func:`finish.finish_forces`); its time is split between them (and the
pair phase, for the owner strategy's boundary sums or the pair strategy's
reduction) in the shares of the cycles its chunks spent in each part.
"""
from __future__ import annotations

from ._jit import cycles as _cycles
from ._jit import njit
from .finish import F_END, F_INTEGRATE, F_PAIR, F_WALLS, finish_forces
from .pair import pair_forces_half, pair_forces_owner

#: slots of the cycle counters: neighbour check, pair, walls, integration, whole call
C_NEIGH, C_PAIR, C_WALLS, C_INTEGRATE, C_TOTAL = 0, 1, 2, 3, 4
NCYC = 5

#: why :func:`drive` returned
DONE, REBUILD_DUE, EVENT = 0, 1, 2


@njit
def _any_nonzero(a):
    for c in range(a.shape[0]):
        if a[c, 0] != 0.0:
            return True
    return False


@njit
def drive(nmax, owner_data, buf, x, x_old, v, omega, f, torque, radius, mass, ptype, nb_owner,
          nb_start, nb_idx, hist, touch, table, roll, pc, mono, gravity, bounds_pair,
          bounds_finish, scratch, prim, mesh, integ, dt, update, overlap_fraction, err, fcyc,
          cyc, bal):
    """Run up to ``nmax`` plain steps; returns ``(done, why)``.

    ``done`` steps were completed (the caller adds them to its step count).
    ``why``: :data:`DONE` (``nmax`` reached), :data:`REBUILD_DUE` (the next
    step needs a list rebuild first: nothing of it was done), or
    :data:`EVENT` (the next step ran its forces and fused integration, and an
    error flag or an outlet crossing needs the caller: it finishes that step).
    ``owner_data`` = ``(res, row_of, rev_start, rev_idx, first)`` for the owner
    strategy, with ``buf`` None; None with the pair strategy's ``buf``.
    ``prim`` / ``mesh`` / ``integ``: the arguments of
    :func:`finish.finish_forces` (``integ``'s flag true), which runs the
    walls and the integration of each step in one parallel region after the
    pair kernel.  ``update`` is True (a run step advances the shear history);
    it is an argument, not a literal, so that the kernels called here are the
    ones compiled for the Python path (a literal ``True`` is another type:
    every kernel compiled twice).  ``fcyc``: :func:`finish.finish_forces`'s
    per-chunk cycles, which split its region's time between the timers;
    ``bal``: see :func:`add_balance`.
    The rest as in :class:`reference_solver.sim.Simulation`.
    """
    (_, _, _, _, _, _, outlet, _, nexit, _, skin, maxdisp, err_next) = integ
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
        else:
            res, row_of, _, _, first = owner_data
            pair_forces_owner(x, v, omega, radius, mass, ptype, nb_owner, nb_start, nb_idx,
                              hist, touch, table, roll, pc, mono, dt, update, gravity, f, torque,
                              bounds_pair, overlap_fraction, err, scratch, res, row_of, first)
        c2 = _cycles()
        cyc[C_PAIR] += c2 - c1
        finish_forces(owner_data, buf, x, x_old, v, omega, f, torque, radius, mass, ptype, table,
                      roll, gravity, dt, update, overlap_fraction, err, prim, mesh, integ,
                      bounds_finish, fcyc)
        c3 = _cycles()
        split_cycles(c3 - c2, fcyc, cyc)
        add_balance(bal, scratch[3], fcyc)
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


@njit
def add_balance(bal, pcyc, fcyc):
    """Add one step's per-chunk cycles to ``bal`` (nchunk, 2): row c when chunk c
    ended, counted from the start of the region, in the pair region (column 0,
    the pair kernel's ``pcyc``) and in the finishing region (column 1)."""
    for c in range(fcyc.shape[0]):
        bal[c, 0] += pcyc[c, 0]
        bal[c, 1] += fcyc[c, F_END]


@njit
def split_cycles(region, fcyc, cyc):
    """Add the ``region`` cycles of one :func:`finish.finish_forces` call to the pair,
    walls and integration counters of ``cyc``, in the shares of its chunks' parts.
    (Scalar sums: it runs every compiled step, and ``fcyc.sum(axis=0)`` allocated.)"""
    pair_part = 0
    integ_part = 0
    total = 0
    for c in range(fcyc.shape[0]):
        pair_part += fcyc[c, F_PAIR]
        integ_part += fcyc[c, F_INTEGRATE]
        total += fcyc[c, F_PAIR] + fcyc[c, F_WALLS] + fcyc[c, F_INTEGRATE]
    if total <= 0:
        cyc[C_WALLS] += region
        return
    pair = region * pair_part // total
    integ = region * integ_part // total
    cyc[C_PAIR] += pair
    cyc[C_INTEGRATE] += integ
    cyc[C_WALLS] += region - pair - integ
