"""Common numba options for every kernel of the reference solver.

Floating-point flags are chosen knowingly:

* no ``nnan`` / ``ninf``: they let LLVM delete ``x != x`` and ``isfinite``
  tests, and NaN detection is a required feature (``SimulationError``);
* no ``contract`` (FMA) and no ``reassoc`` / ``arcp``: LIGGGHTS-PUBLIC as
  packaged is compiled for baseline x86-64 without FMA contraction, so strict
  IEEE evaluation in the same operation order lets two-body trajectories agree
  with the real engine to the last bit; the speed cost was measured to be small
  (see benchmarks/bench_reference_core.py);
* ``nsz`` (ignore the sign of zero) is harmless for this physics and kept.

``error_model='numpy'`` makes a division by zero give inf/NaN (caught by our
checks) instead of a Python exception branch in every division.
``cache=True`` stores compiled machine code next to the sources so that only
the first process pays the compile time.
"""
from __future__ import annotations

import numba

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
