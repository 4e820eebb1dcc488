"""A/B of two versions of the reference solver in one process, interleaved.

Usage (from the repository root)::

    .venv/bin/python benchmarks/ab_solver.py BASE [--case cases/hopper_small.toml]
        [--strategy owner] [--threads 1,2] [--calls 16] [--steps 250]

``BASE`` is a git commit (or branch) of this repository.  Its
``reference_solver/`` is copied out of git into ``runs/ab/base-<commit>/`` as
the package ``reference_solver_base`` (the package uses relative imports
only), so both versions live in one Python process; numba's cache of it
stays there for the next comparison.  For each version and thread count a
simulation starts from the same settled bed (LIGGGHTS settles the scene once,
as ``lgh scaling`` does; kept in ``runs/ab/``; a scene without a settle stage
that starts by loading a bed, such as the beds ``lgh bench`` writes, starts
from that bed), with the scene's ``open`` stages applied; then every simulation in turn runs ``--steps`` steps, and
that round is repeated ``--calls`` times.  Each call continues the run without a
setup (no list build or force evaluation of its own, as within one LIGGGHTS
``run``; until session 15 each call had one).

Why in one process, interleaved: the project's machines are shared VMs whose
speed drifts by 10-60 % from one minute to the next (benchmarks/RESULTS.md).
Two separate runs a minute apart compare two machines; here every version
meets the same drift, call by call.  Printed per version and thread count:
the median and the minimum of the calls (us per step), the 2-thread
efficiency against the same version's 1 thread, the median (and quartiles)
of the work tree's call over the base's call of the same round, and whether the two versions
reached the same positions to the bit (they should, unless the change is
meant to alter results), and the median of each phase timer.  Compile time is excluded (a first short run
compiles, or loads numba's cache).

Nothing here is a test: speed is measured in benchmarks, never asserted.
"""
from __future__ import annotations

import argparse
import importlib
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def base_package(commit: str, into: Path) -> str:
    """Copy ``reference_solver/`` at ``commit`` into ``into/reference_solver_base``
    (once); the package's name."""
    dest = into / "reference_solver_base"
    if (dest / "__init__.py").exists():
        return dest.name
    dest.mkdir(parents=True)
    files = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", commit,
                            "reference_solver/"], check=True, capture_output=True,
                           text=True).stdout.split()
    for name in files:
        blob = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{name}"], check=True,
                              capture_output=True).stdout
        (dest / Path(name).name).write_bytes(blob)
    return dest.name


def start(runner, scene, bed, threads, strategy):
    from wrapper.scene import OpenStage

    sim, walls = runner.build_simulation(scene, threads=threads, strategy=strategy)
    sim.add_particles(bed.x, bed.v, bed.omega, bed.radius,
                      np.full(bed.n, scene.particle_material.density), np.zeros(bed.n, np.int64))
    for s in scene.stages:
        if isinstance(s, OpenStage):
            for w in s.remove:
                sim.remove_wall(walls[w])
    sim.run(20)  # compiles (or loads the cache); not timed
    return sim


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("base", help="git commit or branch to compare the working tree against")
    ap.add_argument("--case", default="cases/hopper_small.toml")
    ap.add_argument("--strategy", default="owner", choices=("owner", "pair"))
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--calls", type=int, default=16)
    ap.add_argument("--steps", type=int, default=250)
    args = ap.parse_args(argv)

    from wrapper.bed import read_bed
    from wrapper.scaling import settled_bed
    from wrapper.scene import LoadStage, SettleStage, load_scene

    scene = load_scene(Path(args.case))
    out = ROOT / "runs" / "ab"
    if any(isinstance(s, SettleStage) for s in scene.stages):
        bed_path = out / f"{scene.name}_bed.dump"
        if not bed_path.exists():
            made = settled_bed(scene, out / "settle")
            shutil.copy(made, bed_path)
    elif scene.stages and isinstance(scene.stages[0], LoadStage):
        bed_path = scene.bed_path(scene.stages[0])  # e.g. a bed of `lgh bench`
    else:
        ap.error(f"{args.case}: needs a settle stage (to make the bed) or to start with a load stage")
    bed = read_bed(bed_path)
    threads = [int(t) for t in args.threads.split(",")]

    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", args.base], check=True,
                         capture_output=True, text=True).stdout.strip()
    home = out / f"base-{sha}"
    name = base_package(sha, home)
    sys.path.insert(0, str(home))
    runners = {"base": importlib.import_module(f"{name}.runner"),
               "work tree": importlib.import_module("reference_solver.runner")}
    sims = {(v, t): start(r, scene, bed, t, args.strategy)
            for v, r in runners.items() for t in threads}
    times = {k: [] for k in sims}
    phases = {k: [] for k in sims}
    for _ in range(args.calls):
        for key, sim in sims.items():
            before = dict(sim.timers)
            t0 = time.perf_counter()
            # no setup: a call continues the run, as the steps of one LIGGGHTS `run` do
            # (lgh's runner times them so); until session 15 every call began with a
            # setup (a list build and a force evaluation, ~2.5 ms on the hopper on 2
            # threads), which the loop times of lgh scaling leave out
            sim.run(args.steps, setup=False)
            times[key].append((time.perf_counter() - t0) / args.steps * 1e6)
            phases[key].append({p: (sim.timers[p] - before[p]) / args.steps * 1e6
                                for p in sim.timers})

    print(f"{scene.name}, {bed.n} particles, strategy {args.strategy}, base {sha}, {args.calls} interleaved "
          f"calls of {args.steps} steps (us per step)")
    for v in runners:
        cells = []
        for t in threads:
            med = statistics.median(times[v, t])
            cell = f"{t} thread(s): median {med:.1f}, min {min(times[v, t]):.1f}"
            if t > 1 and 1 in threads:
                cell += f", efficiency {statistics.median(times[v, 1]) / t / med * 100:.1f} %"
            cells.append(cell)
        print(f"  {v:9s}  " + "; ".join(cells))
    # the ratio of each call to the other version's call of the same round: both met
    # the same minute of the machine, so this is steadier than the ratio of medians
    for t in threads:
        r = np.array(times["work tree", t]) / np.array(times["base", t])
        rp = (np.array([p["pair"] for p in phases["work tree", t]])
              / np.array([p["pair"] for p in phases["base", t]]))
        print(f"  {t} thread(s): work tree / base, call by call: step {np.median(r):.4f} "
              f"(quartiles {np.percentile(r, 25):.3f}-{np.percentile(r, 75):.3f}), "
              f"pair phase {np.median(rp):.4f}")
    print("  phases, medians (us per step):")
    for key, rows in phases.items():
        print(f"    {key[0]:9s} {key[1]} thread(s): " + ", ".join(
            f"{p} {statistics.median(r[p] for r in rows):.1f}" for p in rows[0]))
    for t in threads:
        a, b = sims["base", t], sims["work tree", t]
        same = np.array_equal(a.positions, b.positions) and a.step_count == b.step_count
        print(f"  {t} thread(s): same positions after {a.step_count} steps: {same}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
