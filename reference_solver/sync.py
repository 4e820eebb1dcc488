"""Atomics and a spinning barrier, for running many steps in one parallel region.

Each step of the compiled loop had two parallel regions (the pair kernel, then
:func:`finish.finish_forces`), and each ``prange`` costs a fork and a join:
~2.4 us on one thread and ~3.5 us on two with OpenMP on this project's 2-vCPU
VM (two empty regions a step: 4.8 / 7.0 us; the same two phases separated by
this module's barrier instead: 0.02 / 0.3 us).  :func:`stepper.one_region`
runs all the plain steps of a call inside one ``prange`` of one iteration per
thread, and the threads meet at :func:`arrive` / :func:`wait` between phases.

The barrier counts arrivals with an atomic add; the *last* thread to arrive
runs the serial part of the step (timers, the event and rebuild checks) and
then releases the others by advancing a generation number (:func:`release`),
so every thread reads the same decision, and nothing that decision depends on
can change until all have read it (they meet again first).

A spinning barrier deadlocks if two iterations of the ``prange`` run one after
the other on the same thread (TBB may do that; so may any layer given fewer
threads than iterations).  So :func:`enter` first checks that every iteration
is running at once: each arrives, and waits at most ``limit`` cycles for the
others; if one is missing, the region is abandoned before any work is done
(``ABORT``) and the caller runs the steps the ordinary way.  Once every
iteration is running, each holds its own thread, and a wait can only be slow
(a thread preempted by the OS), never endless; a waiter yields its core to
the OS after ``YIELD_CYCLES`` of spinning, so a preempted partner can run.

The slots of the ``sync`` array (int64, :func:`make_sync`) lie on separate
cache lines where threads write them.
"""
from __future__ import annotations

import platform

import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from ._jit import cycles, njit_borrow

#: slots of ``sync``: arrivals and generation of the barrier, arrivals and state of
#: :func:`enter`, then results and time stamps (written by the last arriver only)
COUNT, GEN, ENTERED, STATE = 0, 8, 16, 24
STEPS, WHY, STOP, T_STEP, T_PAIR, MOVE = 32, 33, 34, 35, 36, 37
NSYNC = 40
#: values of ``sync[STATE]``
WAITING, GO, ABORT = 0, 1, 2
#: spin this many cycles (~20 us at 2.5 GHz) before yielding the core at each try
YIELD_CYCLES = 50_000


def make_sync():
    """A zeroed ``sync`` array (int64) for :func:`stepper.one_region`."""
    return np.zeros(NSYNC, np.int64)


def _item(context, builder, aryty, ary, idx):
    arr = context.make_array(aryty)(context, builder, ary)
    return cgutils.get_item_pointer(context, builder, aryty, arr, [idx])


@intrinsic
def atomic_add(typingctx, ary, idx, val):
    """``ary[idx] += val`` atomically (sequentially consistent); returns the old value."""
    def codegen(context, builder, sig, args):
        return builder.atomic_rmw("add", _item(context, builder, sig.args[0], args[0], args[1]),
                                  args[2], "seq_cst")
    return types.int64(ary, idx, types.int64), codegen


@intrinsic
def atomic_load(typingctx, ary, idx):
    """``ary[idx]``, read atomically (sequentially consistent: never hoisted out of a loop)."""
    def codegen(context, builder, sig, args):
        return builder.load_atomic(_item(context, builder, sig.args[0], args[0], args[1]),
                                   "seq_cst", 8)
    return types.int64(ary, idx), codegen


@intrinsic
def atomic_store(typingctx, ary, idx, val):
    """``ary[idx] = val``, written atomically (sequentially consistent)."""
    def codegen(context, builder, sig, args):
        builder.store_atomic(args[2], _item(context, builder, sig.args[0], args[0], args[1]),
                             "seq_cst", 8)
        return context.get_dummy_value()
    return types.void(ary, idx, types.int64), codegen


@intrinsic
def compare_swap(typingctx, ary, idx, expected, new):
    """``ary[idx] = new`` if it holds ``expected``, atomically; returns the old value."""
    def codegen(context, builder, sig, args):
        pair = builder.cmpxchg(_item(context, builder, sig.args[0], args[0], args[1]), args[2],
                               args[3], "seq_cst", "seq_cst")
        return builder.extract_value(pair, 0)
    return types.int64(ary, idx, types.int64, types.int64), codegen


@intrinsic
def cpu_relax(typingctx):
    """The ``pause`` hint of a spin loop on x86-64 (nothing elsewhere)."""
    def codegen(context, builder, sig, args):
        if platform.machine().lower() in ("x86_64", "amd64"):
            fn = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ir.VoidType(), []), "llvm.x86.sse2.pause")
            builder.call(fn, [])
        return context.get_dummy_value()
    return types.void(), codegen


@intrinsic
def yield_core(typingctx):
    """``sched_yield()``: let the OS run another thread on this core (POSIX)."""
    def codegen(context, builder, sig, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(32), []),
                                            "sched_yield")
        builder.call(fn, [])
        return context.get_dummy_value()
    return types.void(), codegen


@njit_borrow
def _spin_until_changed(sync, slot, old):
    t0 = cycles()
    while atomic_load(sync, slot) == old:
        cpu_relax()
        if cycles() - t0 > YIELD_CYCLES:
            yield_core()
            t0 = cycles()


@njit_borrow
def enter(sync, n, limit):
    """True once all ``n`` iterations have entered; False (for every one) if some
    iteration did not arrive within ``limit`` cycles of this one (``sync[STATE]``
    then ``ABORT``).  ``sync`` must be zeroed before the region."""
    if atomic_add(sync, ENTERED, 1) == n - 1:
        compare_swap(sync, STATE, WAITING, GO)
    t0 = cycles()
    while True:
        state = atomic_load(sync, STATE)
        if state != WAITING:
            return state == GO
        if cycles() - t0 > limit:
            compare_swap(sync, STATE, WAITING, ABORT)
        cpu_relax()


@njit_borrow
def arrive(sync, n):
    """Arrive at the barrier of ``n`` threads: ``(last, generation)``.  The last to
    arrive must call :func:`release` (after the step's serial part), the others
    :func:`wait` with the generation."""
    gen = atomic_load(sync, GEN)
    return atomic_add(sync, COUNT, 1) == n - 1, gen


@njit_borrow
def release(sync):
    """Let the threads waiting at the barrier go (the last arriver calls it)."""
    atomic_store(sync, COUNT, 0)
    atomic_add(sync, GEN, 1)


@njit_borrow
def wait(sync, gen):
    """Wait until the last arriver has released generation ``gen``."""
    _spin_until_changed(sync, GEN, gen)
