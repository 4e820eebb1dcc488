"""Is it the machine or the solver? A step-synchronised synthetic load beside the solver.

Usage (from the repository root)::

    .venv/bin/python benchmarks/sync_probe.py --bed runs/<study>/bed/<...>/bed.dump
        [--case cases/hopper_small.toml] [--rounds 12] [--steps 1000]

The machine check (wrapper/machine_check.py) times independent copies of a loop: it
says whether the machine gives n cores, not whether it gives them *together*, step
after step, as a DEM step on two threads needs them.  This probe runs, in one process
and interleaved round by round:

* a synthetic step: each thread runs a fixed dependent chain of floating-point
  multiply-adds on registers (no memory traffic, nothing shared), and the threads meet
  at the solver's own spinning barrier (reference_solver/sync.py) twice a step, as the
  solver's one-region step does; ``--work`` sets the chain (20000: ~41 us a phase on
  the Zen 5 VM of session 25, about the length of a hopper_small phase on 2 threads).
  Its 2-thread efficiency is one thread's time over two threads' for the same steps,
  each thread doing one thread's work (weak scaling): 100 % when the cores run together
  at full speed;
* the reference solver on the bed, 1 and 2 threads (owner strategy), ``--steps`` steps.

If the synthetic reads ~100 % while the solver reads less, the solver's loss is its own
(data, caches, the split) or the machine slows memory-touching code only; if both fall
together, the machine does not give the cores together.  Nothing here is a test.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numba
import numpy as np
from numba import njit, prange

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from reference_solver._jit import njit_borrow  # noqa: E402
from reference_solver.sync import arrive, enter, make_sync, release, wait  # noqa: E402


@njit_borrow
def _thread_steps(c, nsteps, work, sync, n, limit, out):
    if not enter(sync, n, limit):
        return
    acc = 1.0 + c
    for _ in range(nsteps):
        for _phase in range(2):
            for _i in range(work):
                acc = acc * 0.9999999 + 1e-7
            last, gen = arrive(sync, n)
            if last:
                release(sync)
            else:
                wait(sync, gen)
    out[c] = acc  # kept, so the chain is not optimised away


@njit(parallel=True)
def _synthetic(n, nsteps, work, sync, limit, out):
    for q in range(sync.size):
        sync[q] = 0
    for c in prange(n):
        _thread_steps(np.uint64(c), nsteps, work, sync, n, limit, out)


def synthetic_seconds(threads: int, nsteps: int, work: int) -> float:
    numba.set_num_threads(threads)
    sync, out = make_sync(), np.zeros(threads)
    t = time.perf_counter()
    _synthetic(threads, nsteps, work, sync, 10**9, out)
    return time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bed", required=True, help="a settled bed.dump of the case (lgh scaling's bed/)")
    ap.add_argument("--case", default="cases/hopper_small.toml")
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--work", type=int, default=20000)
    args = ap.parse_args(argv)

    from ab_solver import start
    from reference_solver import runner
    from wrapper.bed import read_bed
    from wrapper.scene import load_scene

    scene, bed = load_scene(Path(args.case)), read_bed(Path(args.bed))
    sims = {th: start(runner, scene, bed, th, "owner") for th in (1, 2)}
    for sim in sims.values():
        sim.run(300, setup=False)
    for th in (1, 2):
        synthetic_seconds(th, 10, args.work)  # compiles
    phase = synthetic_seconds(1, 200, args.work) / 400
    print(f"synthetic phase on one thread: {1e6 * phase:.1f} us")
    syn, sol = [], []
    for r in range(args.rounds):
        a, b = synthetic_seconds(1, 1500, args.work), synthetic_seconds(2, 1500, args.work)
        t = {}
        for th, sim in sims.items():
            t0 = time.perf_counter()
            sim.run(args.steps, setup=False)
            t[th] = time.perf_counter() - t0
        syn.append(a / b)
        sol.append(t[1] / t[2] / 2)
        print(f"round {r}: synthetic {100 * syn[-1]:5.1f} %   solver 1 thread {1e6 * t[1] / args.steps:6.1f} "
              f"us/step, 2 threads {1e6 * t[2] / args.steps:6.1f} us/step, {100 * sol[-1]:5.1f} %", flush=True)
    print(f"medians: synthetic {100 * statistics.median(syn):.1f} % (range {100 * min(syn):.1f}-"
          f"{100 * max(syn):.1f}), solver {100 * statistics.median(sol):.1f} % (range "
          f"{100 * min(sol):.1f}-{100 * max(sol):.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
