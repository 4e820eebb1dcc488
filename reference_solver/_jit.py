"""Common numba options for every kernel of the reference solver.

Floating-point flags are chosen knowingly:

* no ``nnan`` / ``ninf``: they let LLVM delete ``x != x`` and ``isfinite``
  tests, and NaN detection is a required feature (``SimulationError``);
* no ``contract`` (FMA) and no ``reassoc`` / ``arcp``: LIGGGHTS-PUBLIC as
  packaged is compiled for baseline x86-64 without FMA contraction, so strict
  IEEE evaluation in the same operation order lets two-body trajectories agree
  with the real engine to the last bit; allowing FMA made the vectorised
  contact law only ~6 % faster (17.5 vs 18.5 ns per contact), a few percent of
  a step, so we keep the exact agreement;
* ``nsz`` (ignore the sign of zero) is harmless for this physics and kept.

``error_model='numpy'`` makes a division by zero give inf/NaN (caught by our
checks) instead of a Python exception branch in every division.
``cache=True`` stores compiled machine code next to the sources so that only
the first process pays the compile time.
"""
from __future__ import annotations

import os

import numba

# Threading layer: numba prefers TBB when it is installed, but TBB's per-call
# arena set-up made a 2-thread prange launch cost 0.4-0.8 ms here against a few
# microseconds with OpenMP, which dominates a DEM step of a small scene.  We
# ask for OpenMP unless the user chose a layer (NUMBA_THREADING_LAYER); numba
# falls back by itself if OpenMP is unavailable.  This is process-wide and is
# only applied before numba has started its thread pool.
#
# OpenMP wait policy.  libgomp's default (spin a while at a barrier, then
# sleep) scaled a DEM step to 1.96x on 2 idle cores here.  But on a machine
# whose cores are already busy (2 cores, a LIGGGHTS run beside us) a
# preempted spinning worker stalls every parallel region: the same 2-thread
# run fell to 1/15 of the 1-thread speed, while OMP_WAIT_POLICY=PASSIVE
# (workers sleep at once) kept it level with 1 thread -- and costs scaling on
# an idle machine.  So: if the user did not choose, and the 1-minute load
# already fills the cores when we are imported, we ask for PASSIVE; otherwise
# libgomp's default stays.  libgomp reads the variable when numba loads it,
# i.e. at the first parallel kernel call, after this import.
OMP_WAIT_POLICY_CHOICE = os.environ.get("OMP_WAIT_POLICY", "")
if "OMP_WAIT_POLICY" not in os.environ:
    try:
        _busy = os.getloadavg()[0] > (os.cpu_count() or 1) - 0.5
    except OSError:  # pragma: no cover - no load average on this platform
        _busy = False
    if _busy:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        OMP_WAIT_POLICY_CHOICE = "PASSIVE (machine busy at import)"
    else:
        OMP_WAIT_POLICY_CHOICE = "libgomp default"
if "NUMBA_THREADING_LAYER" not in os.environ:
    try:
        from numba.np.ufunc import parallel as _parallel
        if not getattr(_parallel, "_is_initialized", False):
            numba.config.THREADING_LAYER = "omp"
    except Exception:  # pragma: no cover - numba internals moved
        pass

FASTMATH = {"nsz"}

JIT = dict(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")

#: serial kernel
njit = numba.njit(**JIT)
#: helper function compiled on its own and called (LLVM may still inline it)
njit_inline = numba.njit(inline="never", **JIT)
#: helper inlined into its caller at numba IR level (needed for SIMD loops)
njit_always_inline = numba.njit(inline="always", **JIT)
#: kernel parallelised with prange
njit_parallel = numba.njit(parallel=True, **JIT)

prange = numba.prange
