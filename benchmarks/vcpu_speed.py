"""How fast each core of this machine runs right now, second by second.

Usage (from the repository root)::

    .venv/bin/python benchmarks/vcpu_speed.py [--seconds 40] [--threads 2]

Why: on a shared virtual machine the cores behind the vCPUs also run other
tenants' work, and a speedup measured there mixes the solver's own scaling
with how much of each core it got.  This runs, in one process and on numba's
own OpenMP threads (the threads a reference run uses), a loop that touches no
memory (eight independent multiply-add chains, ~1 ms), over and over: on each
thread alone (the others waiting), then on all threads at once.  Per second it
prints each thread's speed against the fastest 5 % of all its timings (1.00 = full
speed): "alone" shows the core, "together" whether the threads slow each other.

On this project's 2-vCPU AMD EPYC VM (session 17, 40 s): each thread's loop time
moved on its own, from 0.92 to 1.66 times its median, in spells of 1-8 s, and
"together" read the same as "alone": the threads did not slow each other,
the host did.  ``wrapper.machine_check`` (run before and after every ``lgh
scaling`` and ``lgh bench``) asks a coarser question once: how much of n cores
n separate processes get.

Nothing here is a test: it measures the machine, and asserts nothing.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "ACTIVE")  # waiting threads spin, as in a run
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numba  # noqa: E402
import numpy as np  # noqa: E402
from numba import prange  # noqa: E402

from reference_solver._jit import cycles  # noqa: E402  (also selects numba's OpenMP layer)

#: padding between the threads' result slots (doubles): one cache line each, and more
PAD = 64


@numba.njit(fastmath=True, nogil=True)
def _chains(n):
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 1.0
    b = 1.0000001
    c = 1e-9
    for _ in range(n):
        a0 = a0 * b + c
        a1 = a1 * b + c
        a2 = a2 * b + c
        a3 = a3 * b + c
        a4 = a4 * b + c
        a5 = a5 * b + c
        a6 = a6 * b + c
        a7 = a7 * b + c
    return a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7


@numba.njit(parallel=True, nogil=True)
def _probe(nthreads, mask, n, out):
    """Chunk t (one per thread) runs the loop if bit t of ``mask`` is set; its cycles
    into ``out[t * PAD]``."""
    for t in prange(nthreads):
        if mask & (1 << t):
            t0 = cycles()
            r = _chains(n)
            out[t * PAD] = cycles() - t0
            out[t * PAD + 1] = r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    nt = args.threads
    if nt < 1 or nt > 62 or args.seconds < 1:
        ap.error("--threads must be 1..62 and --seconds at least 1")
    numba.set_num_threads(nt)
    out = np.zeros(nt * PAD + 2)
    _probe(nt, (1 << nt) - 1, 10, out)  # compile
    n = 3_000_000
    alone, together, stamp = [], [], []
    end = time.time() + args.seconds
    while time.time() < end:
        row = []
        for t in range(nt):
            _probe(nt, 1 << t, n, out)
            row.append(out[t * PAD])
        alone.append(row)
        _probe(nt, (1 << nt) - 1, n, out)
        together.append([out[t * PAD] for t in range(nt)])
        stamp.append(time.time())
    alone = np.array(alone)
    together = np.array(together)
    stamp = np.array(stamp) - stamp[0]
    full = np.percentile(np.concatenate([alone, together]), 5, axis=0)
    print(f"{nt} threads, {len(stamp)} rounds; slowdown against each thread's fastest 5 % "
          "(1.00 = full speed)")
    print("  s  " + "  ".join(f"alone {t}" for t in range(nt)) + "  "
          + "  ".join(f"together {t}" for t in range(nt)))
    for s in range(int(stamp[-1]) + 1):
        m = (stamp >= s) & (stamp < s + 1)
        if m.any():
            a = np.median(alone[m], axis=0) / full
            b = np.median(together[m], axis=0) / full
            print(f"{s:3d}  " + "  ".join(f"{x:7.2f}" for x in a) + "  "
                  + "  ".join(f"{x:10.2f}" for x in b))
    a = np.median(alone, axis=0) / full
    b = np.median(together, axis=0) / full
    print("all  " + "  ".join(f"{x:7.2f}" for x in a) + "  " + "  ".join(f"{x:10.2f}" for x in b))
    return 0


if __name__ == "__main__":
    sys.exit(main())
