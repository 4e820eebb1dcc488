"""How fast each core of this machine runs right now, second by second.

Usage (from the repository root)::

    .venv/bin/python benchmarks/vcpu_speed.py [--seconds 40] [--threads 2]
        [--loop chains|stream] [--particles 1500]

Why: on a shared virtual machine the cores behind the vCPUs also run other
tenants' work, and a speedup measured there mixes the solver's own scaling
with how much of each core it got.  This runs, in one process and on numba's
own OpenMP threads (the threads a reference run uses), a loop that touches no
memory (eight independent multiply-add chains, ~1 ms), over and over: on each
thread alone (the others waiting), then on all threads at once.  Per second it
prints each thread's speed against the fastest 5 % of all its timings (1.00 = full
speed): "alone" shows the core, "together" whether the threads slow each other.
``--loop stream`` runs instead the solver's own fused integration
(``integrate.final_then_initial_range``, a stream over ten arrays) over each
thread's own ``--particles`` particles (1500: the hopper's half on two threads,
~280 kB a thread), so that a core slow on memory traffic shows too.

On this project's 2-vCPU AMD EPYC VM (session 17, 40 s): each thread's loop time
moved on its own, from 0.92 to 1.66 times its median, in spells of 1-8 s, and
"together" read the same as "alone": the threads did not slow each other,
the host did.  Session 18: the same integration over the hopper's own arrays
(1500 particles a thread, a probe under /tmp) ran at 21 ns a particle on one
vCPU and 12.3 on the other for a whole 40-s sample, and the register loop read
1.33 and 1.10 of full speed on the two minutes later; ``--loop stream`` in a
calm minute: 12.0 and 12.1 ns on both, alone and together.
``wrapper.machine_check`` (run before and after every ``lgh scaling`` and ``lgh
bench``) asks a coarser question once: how much of n cores n separate
processes get.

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
from reference_solver.integrate import final_then_initial_range  # noqa: E402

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


@numba.njit(parallel=True, nogil=True)
def _probe_stream(nthreads, mask, m, out, x, x_old, v, omega, f, torque, dtfm, dtirot, dead,
                  lo, hi, outlet, exit_flag, nexit, err, x_build, maxdisp, err2):
    """As :func:`_probe`, the loop being one pass of the fused integration over
    thread t's own ``m`` particles (t*m to (t+1)*m)."""
    for t in prange(nthreads):
        if mask & (1 << t):
            t0 = cycles()
            final_then_initial_range(t, t * m, (t + 1) * m, x, x_old, v, omega, f, torque,
                                     dtfm, dtirot, dead, lo, hi, outlet, exit_flag, nexit, err,
                                     1e-6, x_build, 1.0, maxdisp, err2)
            out[t * PAD] = cycles() - t0


def _stream_state(nthreads, m):
    """A motionless state of ``nthreads * m`` particles for :func:`_probe_stream` (no
    outlet, no forces, a domain that holds them all): the integration's arrays only."""
    n = nthreads * m
    rng = np.random.default_rng(0)
    x = rng.random((n, 3))
    z = np.zeros((n, 3))
    return (x, x.copy(), z.copy(), z.copy(), z.copy(), z.copy(), np.full(n, 1e-3),
            np.full(n, 1e-3), np.zeros(n, np.uint8), np.full(3, -10.0), np.full(3, 10.0),
            np.array([-1.0, 0.0, 0.0]), np.zeros(n, np.uint8), np.zeros(nthreads, np.int64),
            np.zeros((nthreads, 3)), x.copy(), np.zeros(nthreads), np.zeros((nthreads, 3)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--loop", choices=("chains", "stream"), default="chains",
                    help="a loop that touches no memory (chains) or the fused integration")
    ap.add_argument("--particles", type=int, default=1500,
                    help="particles a thread for --loop stream")
    args = ap.parse_args(argv)
    nt = args.threads
    if nt < 1 or nt > 62 or args.seconds < 1 or args.particles < 1:
        ap.error("--threads must be 1..62, --seconds and --particles at least 1")
    numba.set_num_threads(nt)
    out = np.zeros(nt * PAD + 2)
    if args.loop == "chains":
        def probe(mask, n=3_000_000):
            _probe(nt, mask, n, out)
        probe((1 << nt) - 1, 10)  # compile
    else:
        state = _stream_state(nt, args.particles)

        def probe(mask):
            _probe_stream(nt, mask, args.particles, out, *state)
        probe((1 << nt) - 1)  # compile
    alone, together, stamp = [], [], []
    end = time.time() + args.seconds
    while time.time() < end:
        row = []
        for t in range(nt):
            probe(1 << t)
            row.append(out[t * PAD])
        alone.append(row)
        probe((1 << nt) - 1)
        together.append([out[t * PAD] for t in range(nt)])
        stamp.append(time.time())
    alone = np.array(alone)
    together = np.array(together)
    stamp = np.array(stamp) - stamp[0]
    full = np.percentile(np.concatenate([alone, together]), 5, axis=0)
    print(f"{nt} threads, {len(stamp)} rounds of the {args.loop} loop; slowdown against each "
          "thread's fastest 5 % (1.00 = full speed)")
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
    hz = _tsc_hz()
    fast = "  ".join(f"{x / hz * 1e6:.1f}" for x in full)
    if args.loop == "stream":
        fast = "  ".join(f"{x / hz * 1e9 / args.particles:.1f}" for x in full)
        print(f"fastest 5 %, ns a particle, thread by thread: {fast}")
    else:
        print(f"fastest 5 %, us a loop, thread by thread: {fast}")
    return 0


def _tsc_hz():
    """Cycles (of :func:`cycles`) a second, from 0.2 s of wall time."""
    c0, t0 = _probe_cycles(), time.perf_counter()
    time.sleep(0.2)
    return (_probe_cycles() - c0) / (time.perf_counter() - t0)


@numba.njit
def _probe_cycles():
    return cycles()


if __name__ == "__main__":
    sys.exit(main())
