"""Compiled stepping: a run of plain time steps in one call, no Python between the kernels.

A *plain* step is one on which nothing but the kernels happens: no neighbour
list rebuild is due, no output or callback, and no event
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

One region for many steps: each ``prange`` is a fork and a join, ~2.4 us on
one thread and ~3.5 us on two here, twice a step.  Where it is safe
(``Simulation._choose_regions``), the steps run in :func:`one_region`
instead of :func:`drive`: one ``prange`` iteration per chunk runs all of them, the
chunks meeting at a spinning barrier (sync.py, ~0.3 us for the two of a step
on two threads) after the pair part and after the finishing part; the last
to arrive does the serial part of the step (:func:`_end_of_step`).  Same
functions, same splits, same bits.
"""
from __future__ import annotations

import numpy as np

from ._jit import cycles as _cycles
from ._jit import njit, njit_borrow, njit_parallel, prange
from .finish import F_END, F_INTEGRATE, F_PAIR, F_WALLS, finish_chunk, finish_forces
from .motion import advance, moved_far, place_meshes
from .pair import half_chunk, owner_chunk, pair_forces_half, pair_forces_owner
from .sync import MOVE, STEPS, STOP, T_PAIR, T_STEP, WHY, arrive, atomic_load, enter
from .sync import release, wait

#: slots of the cycle counters: neighbour check, pair, walls, integration, whole call;
#: then, apart from the phases, the pair region's own time (start to last chunk), for the
#: loss budget of a parallel run (``Simulation.parallel_profile``).  The finishing region's
#: is the rest of the pair, walls and integration counters: they share out exactly the
#: two regions (:func:`split_cycles`)
C_NEIGH, C_PAIR, C_WALLS, C_INTEGRATE, C_TOTAL = 0, 1, 2, 3, 4
C_PAIR_REGION = 5
NCYC = 6

#: why :func:`drive` returned
DONE, REBUILD_DUE, EVENT = 0, 1, 2


@njit_borrow
def _any_nonzero(a):
    for c in range(a.shape[0]):
        if a[c, 0] != 0.0:
            return True
    return False


@njit
def drive(nmax, owner_data, buf, x, x_old, v, omega, f, torque, radius, mass, ptype, nb_owner,
          nb_start, nb_idx, hist, touch, table, roll, coh, fric, pc, mono, gravity, bounds_pair,
          bounds_finish, scratch, prim, mesh, integ, motion, dt, update, overlap_fraction, err, fcyc,
          cyc, bal):
    """Run up to ``nmax`` plain steps; returns ``(done, why)``.

    ``done`` steps were completed (the caller adds them to its step count).
    ``why``: :data:`DONE` (``nmax`` reached), :data:`REBUILD_DUE` (the next
    step needs a list rebuild first: nothing of it was done), or
    :data:`EVENT` (the next step ran its forces and fused integration, and an
    error flag or an outlet crossing needs the caller: it finishes that step).
    ``owner_data`` = ``(res, slot_of, rev_start, boundary, first)`` for the owner
    strategy, with ``buf`` None; None with the pair strategy's ``buf``.
    ``prim`` / ``mesh`` / ``integ``: the arguments of
    :func:`finish.finish_forces` (``integ``'s flag true), which runs the
    walls and the integration of each step in one parallel region after the
    pair kernel.  ``motion``: None in a scene without meshes, else its moving
    meshes (none, or some: :func:`move_step`), moved after each step's integration
    (the next step's nodes); a node that moved skin/2 ends the call with
    :data:`REBUILD_DUE` after that step, and sets ``motion``'s flag.  ``update`` is True (a run step advances the shear history);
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
        if _largest(maxdisp) > halfsq:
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
                                 hist, touch, table, roll, coh, fric, pc, mono, dt, update, buf, bounds_pair,
                                 overlap_fraction, err, scratch)
        else:
            res, slot_of, _, _, first = owner_data
            pair_forces_owner(x, v, omega, radius, mass, ptype, nb_owner, nb_start, nb_idx,
                              hist, touch, table, roll, coh, fric, pc, mono, dt, update, gravity, f, torque,
                              bounds_pair, overlap_fraction, err, scratch, res, slot_of, first)
        c2 = _cycles()
        cyc[C_PAIR] += c2 - c1
        cyc[C_PAIR_REGION] += c2 - c1
        finish_forces(owner_data, buf, x, x_old, v, omega, f, torque, radius, mass, ptype, table,
                      roll, coh, fric, gravity, dt, update, overlap_fraction, err, prim, mesh, integ,
                      bounds_finish, fcyc)
        c3 = _cycles()
        split_cycles(c3 - c2, fcyc, cyc)
        add_balance(bal, scratch[3], fcyc)
        far = False
        if motion is not None:
            far = move_step(motion, halfsq)
            cyc[C_INTEGRATE] += _cycles() - c3
        if _event(err, err_next, outlet, nexit):
            cyc[C_TOTAL] += _cycles() - start
            return s, EVENT
        if far:
            cyc[C_TOTAL] += _cycles() - start
            return s + 1, REBUILD_DUE
    cyc[C_TOTAL] += _cycles() - start
    return nmax, DONE


@njit_borrow
def move_step(motion, halfsq):
    """The moving meshes after a step: whether a node has moved more than skin/2 since
    the list build (LIGGGHTS decides at this step and rebuilds at the next; sets
    ``flag[0]``), then the nodes of the next step (:func:`motion.move_meshes`).
    ``motion`` = ``(kind, par, t, first, count, dt, orig, tri, tvel, tnorm, tedge,
    tlen, tri_build, flag)``; ``Simulation`` runs the same two for its own steps."""
    far = _mesh_far(motion, halfsq)
    advance(motion[2], motion[5])
    _place(motion, np.int64(0), np.int64(1))
    return far


@njit_borrow
def _largest(a):
    """``a.max()`` of a non-empty 1-d array, without numpy's implementation
    (which needs reference counting, see ``_jit.njit_borrow``); the rebuild check of
    both compiled step loops (:func:`drive` and :func:`one_region`)."""
    m = a[0]
    for i in range(1, a.size):
        if a[i] > m:
            m = a[i]
    return m


@njit_borrow
def _event(err, err_next, outlet, nexit):
    """An error flag is set, or a particle went through the outlet."""
    if _any_nonzero(err) or _any_nonzero(err_next):
        return True
    if outlet[0] >= 0:
        for c in range(nexit.size):
            if nexit[c] != 0:
                return True
    return False


@njit_parallel
def one_region(nmax, sync, limit, owner_data, buf, x, x_old, v, omega, f, torque, radius, mass,
               ptype, nb_owner, nb_start, nb_idx, hist, touch, table, roll, coh, fric, pc, mono, gravity,
               bounds_pair, bounds_finish, scratch, prim, mesh, integ, motion, dt, update,
               overlap_fraction, err, fcyc, cyc, bal):
    """:func:`drive`'s steps in one parallel region: one ``prange`` iteration per chunk
    (thread) runs every step, the threads meeting at a barrier (sync.py) after the
    pair part and after the finishing part of each step.

    Each chunk runs the very functions the two regions' kernels run for it
    (``pair.owner_chunk`` / ``pair.half_chunk``, ``finish.finish_chunk``) on the
    same splits, so the bits are those of :func:`drive`'s loop (tests).  The last
    thread to reach the second barrier does the serial part of the step: the
    timers (:func:`split_cycles`), the balance sums, the event check, the step
    count, and the next step's rebuild check; its decision (``sync[STOP]``,
    ``sync[WHY]``, the steps done in ``sync[STEPS]``) is read by all after the
    barrier.  The first rebuild check is the caller's (a call with a rebuild due
    would run a step).  If the threads do not all start within ``limit`` cycles
    (:func:`sync.enter`), nothing is done and ``sync[STATE]`` is not ``GO``.
    ``cyc[C_TOTAL]`` receives the cycles of the whole call.

    Compile time, measured (hopper scene, cold, side by side with the code
    before one region: 131.7 against 130.7 s): the loop's body is one call
    (:func:`_chunk_steps`); with the chunk bodies inlined into it, numba's
    parallel-loop passes took 16-18 % longer.  It is called from Python (also
    for the Python path's single steps, ``Simulation._forces``), so the
    two-region kernels and :func:`drive` compile only where one region falls
    back.
    """
    nchunk = bounds_pair.size - 1
    for q in range(sync.size):
        sync[q] = 0
    start = _cycles()
    sync[T_STEP] = start
    # the loop's body is one call: numba's parallel-loop passes are slow on a big body (above)
    for c in prange(nchunk):
        # unsigned while the caller is typed too: one compile, not two (see _jit.py)
        _chunk_steps(np.uint64(c), nmax, sync, limit, owner_data, buf, x, x_old, v, omega, f,
                     torque, radius, mass, ptype, nb_owner, nb_start, nb_idx, hist, touch, table,
                     roll, coh, fric, pc, mono, gravity, bounds_pair, bounds_finish, scratch, prim, mesh,
                     integ, motion, dt, update, overlap_fraction, err, fcyc, cyc, bal)
    cyc[C_TOTAL] += _cycles() - start


@njit_borrow
def _chunk_steps(c, nmax, sync, limit, owner_data, buf, x, x_old, v, omega, f, torque, radius,
                 mass, ptype, nb_owner, nb_start, nb_idx, hist, touch, table, roll, coh, fric, pc, mono,
                 gravity, bounds_pair, bounds_finish, scratch, prim, mesh, integ, motion, dt, update,
                 overlap_fraction, err, fcyc, cyc, bal):
    """Chunk c's part of :func:`one_region`: every step, between barriers."""
    (_, _, _, _, _, _, outlet, _, nexit, _, skin, maxdisp, err_next) = integ
    halfsq = 0.25 * skin * skin
    nchunk = bounds_pair.size - 1
    if not enter(sync, nchunk, limit):
        return
    while atomic_load(sync, STOP) == 0:
        t_step = sync[T_STEP]
        if motion is not None and sync[MOVE] != 0:
            # this step's mesh nodes, a share a chunk (the walls part reads them, after
            # the barrier); their time counts in the pair part's
            _place(motion, np.int64(c), nchunk)
        if owner_data is None:
            if buf is not None:
                half_chunk(c, t_step, x, v, omega, radius, mass, ptype, nb_owner, nb_start,
                           nb_idx, hist, touch, table, roll, coh, fric, pc, mono, dt, update, buf,
                           bounds_pair, overlap_fraction, err, scratch)
        else:
            res, slot_of, _, _, first = owner_data
            owner_chunk(c, t_step, x, v, omega, radius, mass, ptype, nb_owner, nb_start, nb_idx,
                        hist, touch, table, roll, coh, fric, pc, mono, dt, update, gravity, f, torque,
                        bounds_pair, overlap_fraction, err, scratch, res, slot_of, first)
        last, gen = arrive(sync, nchunk)
        if last:
            now = _cycles()
            cyc[C_PAIR] += now - t_step
            cyc[C_PAIR_REGION] += now - t_step
            sync[T_PAIR] = now
            release(sync)
        else:
            wait(sync, gen)
        finish_chunk(c, sync[T_PAIR], owner_data, buf, x, x_old, v, omega, f, torque, radius,
                     mass, ptype, table, roll, coh, fric, gravity, dt, update, overlap_fraction, err, prim,
                     mesh, integ, bounds_finish, fcyc)
        last, gen = arrive(sync, nchunk)
        if last:
            _end_of_step(sync, nmax, halfsq, maxdisp, err, err_next, outlet, nexit, fcyc,
                         scratch[3], cyc, bal, motion)
            release(sync)
        else:
            wait(sync, gen)


@njit_borrow
def _end_of_step(sync, nmax, halfsq, maxdisp, err, err_next, outlet, nexit, fcyc, pcyc, cyc,
                 bal, motion):
    """The serial part of a step of :func:`one_region`, run by the last thread to
    finish it, in :func:`drive`'s order: timers, balance, the moving meshes' rebuild
    decision and clock, event, step count, the next step's rebuild check.  Where the
    steps go on, the meshes' nodes for the next step are placed by all the chunks
    at its start (``sync[MOVE]``, :func:`_chunk_steps`: the pair part does not read
    them); where they stop, here, so that the caller finds them placed."""
    c3 = _cycles()
    split_cycles(c3 - sync[T_PAIR], fcyc, cyc)
    add_balance(bal, pcyc, fcyc)
    far = False
    if motion is not None:
        far = _mesh_far(motion, halfsq)
        advance(motion[2], motion[5])
    sync[MOVE] = 0
    why = -1
    if _event(err, err_next, outlet, nexit):
        why = EVENT
    else:
        done = sync[STEPS] + 1
        sync[STEPS] = done
        if done >= nmax:
            why = DONE
        elif far:
            why = REBUILD_DUE
        else:
            c0 = _cycles()
            due = _largest(maxdisp) > halfsq
            c1 = _cycles()
            cyc[C_NEIGH] += c1 - c0
            if due:
                why = REBUILD_DUE
            else:
                sync[T_STEP] = c1
    if motion is not None:
        c4 = _cycles()
        if why >= 0:
            _place(motion, np.int64(0), np.int64(1))
        else:
            sync[MOVE] = 1
        cyc[C_INTEGRATE] += _cycles() - c4
    if why >= 0:
        sync[WHY] = why
        sync[STOP] = 1


@njit_borrow
def _mesh_far(motion, halfsq):
    """Whether a moving mesh's node moved skin/2 since the list build (sets the flag)."""
    (_, _, _, first, count, _, _, tri, _, _, _, _, tri_build, flag) = motion
    far = moved_far(first, count, tri, tri_build, halfsq)
    if far:
        flag[0] = 1
    return far


@njit_borrow
def _place(motion, part, nparts):
    """:func:`motion.place_meshes` of share ``part`` of ``nparts`` of the moving meshes."""
    (kind, par, t, first, count, dt, orig, tri, tvel, tnorm, tedge, tlen, _, _) = motion
    place_meshes(kind, par, t, first, count, dt, orig, tri, tvel, tnorm, tedge, tlen, part, nparts)


@njit_borrow
def add_balance(bal, pcyc, fcyc):
    """Add one step's per-chunk cycles to ``bal`` (nchunk, 2): row c when chunk c
    ended, counted from the start of the region, in the pair region (column 0,
    the pair kernel's ``pcyc``) and in the finishing region (column 1)."""
    for c in range(fcyc.shape[0]):
        bal[c, 0] += pcyc[c, 0]
        bal[c, 1] += fcyc[c, F_END]


@njit_borrow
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
