"""Compile the test suite's kernel variants ahead, in several processes (``make test``).

A fresh clone has no numba cache, and the suite's reference-solver tests then spent
about 10 of their 17-19 minutes compiling, one compile at a time, on one core
(session 37, the project's 2-vCPU VM: 74 kernel compiles in 664 s, 24 variants of
the step kernel at 12-65 s each).  The variants a run compiles are named by its
feature set (``reference_solver.variants.KernelFeatures``); the suite's are listed
in ``tests/kernel_variants.json``.  This script compiles them in ``--jobs``
processes at once (default: one a core the process may use, at most 8), each its
share, into numba's cache, where the tests then find them: on that VM 655 s of
compiling took 338 s in two processes (1.94x; about 30 s of it is each process
compiling the helpers every variant shares), 3 s with the cache warm.  A variant
missing from the list only costs its compile inside the suite again, as before;
the list is written anew by::

    make kernel-variants   # runs the suite with REFERENCE_SOLVER_VARIANT_LOG set, then --record

Usage::

    python tests/warm_kernels.py [--jobs N]
    python tests/warm_kernels.py --record LOG     # LOG: the warm-ups' JSON lines
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = Path(__file__).resolve().parent / "kernel_variants.json"
#: what makes a variant costly: the step kernel's argument types (the other fields
#: pick which cheaper kernels are called besides)
COSTLY = ("strategy", "one_region", "meshes", "rolling", "cohesion", "friction", "one_type",
          "one_size")


def load_variants(path=VARIANTS):
    """The feature sets listed in ``path``; a clear error if one is not a feature set."""
    from reference_solver.variants import KernelFeatures

    data = json.loads(Path(path).read_text())
    out = []
    for i, row in enumerate(data["variants"]):
        if set(row) != set(KernelFeatures._fields):
            raise SystemExit(f"{path}: variants[{i}]: fields {sorted(row)} are not "
                             f"KernelFeatures' {list(KernelFeatures._fields)}; "
                             f"run 'make kernel-variants' to list them anew")
        out.append(KernelFeatures(**row))
    return out


def shares(variants, jobs):
    """``variants`` cut into at most ``jobs`` shares of about equal cost: the variants of
    one step-kernel type (:data:`COSTLY`) stay in one share (one compiles it, the others
    load it), and neighbouring types (one strategy, region mode...) go together, as
    they share most of their callees."""
    groups = {}
    for v in sorted(variants, key=lambda v: tuple(str(getattr(v, k)) for k in COSTLY) + (str(v),)):
        groups.setdefault(tuple(getattr(v, k) for k in COSTLY), []).append(v)
    groups = list(groups.values())
    jobs = max(1, min(jobs, len(groups)))
    cut = [round(i * len(groups) / jobs) for i in range(jobs + 1)]
    return [[v for g in groups[cut[i]:cut[i + 1]] for v in g] for i in range(jobs)]


def worker(index, jobs):
    from reference_solver.variants import compile_kernels

    mine = shares(load_variants(), jobs)[index]
    t0 = time.perf_counter()
    for features in mine:
        compile_kernels(features)
    print(f"warm_kernels: share {index + 1}/{jobs}: {len(mine)} variants in "
          f"{time.perf_counter() - t0:.1f} s", flush=True)


def warm(jobs):
    import reference_solver  # noqa: F401  (drops a stale cache once, before the workers start)

    variants = load_variants()
    jobs = len(shares(variants, jobs))
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, __file__, "--worker", f"{i}/{jobs}"], cwd=ROOT,
                              stderr=subprocess.PIPE, text=True) for i in range(jobs)]
    failed = []
    for i, p in enumerate(procs):
        _, err = p.communicate()
        if p.returncode:
            failed.append(f"share {i + 1}/{jobs} failed (exit {p.returncode}):\n{err[-3000:]}")
    if failed:
        raise SystemExit("warm_kernels: " + "\n".join(failed))
    print(f"warm_kernels: {len(variants)} kernel variants of the test suite compiled or loaded "
          f"from numba's cache in {jobs} processes in {time.perf_counter() - t0:.1f} s", flush=True)


def record(log):
    """Write tests/kernel_variants.json from a REFERENCE_SOLVER_VARIANT_LOG file."""
    from reference_solver.variants import KernelFeatures

    seen = {KernelFeatures(**json.loads(line)) for line in Path(log).read_text().splitlines()
            if line.strip()}
    rows = [v._asdict() for v in sorted(seen, key=lambda v: tuple(map(str, v)))]
    about = ("the reference solver's kernel variants that the test suite compiles "
             "(tests/warm_kernels.py; written by 'make kernel-variants')")
    VARIANTS.write_text(f'{{"about": {json.dumps(about)},\n "variants": [\n  '
                        + ",\n  ".join(json.dumps(r) for r in rows) + "\n]}\n")
    print(f"warm_kernels: {len(rows)} variants written to {VARIANTS}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=min(8, len(os.sched_getaffinity(0))))
    ap.add_argument("--record", metavar="LOG")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    if args.record:
        record(args.record)
    elif args.worker:
        i, n = map(int, args.worker.split("/"))
        worker(i, n)
    else:
        warm(args.jobs)


if __name__ == "__main__":
    main()
