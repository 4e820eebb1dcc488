"""Throughput of the reference solver core on a dense, settled polydisperse bed.

Usage (from the repository root)::

    PYTHONPATH=. python benchmarks/bench_reference_core.py [--n 20000] [--steps 200]
        [--repeats 5] [--threads 1 2] [--strategies owner pair] [--memory 900000]

What is measured
----------------
* A bed of ``n`` spheres, radii uniform in [0.75, 1.5] mm (2:1), density
  2500 kg/m^3, E = 5e6 Pa, nu = 0.3, e = 0.5, mu = 0.5 (the hopper of
  /work/shared/LIGGGHTS-NOTES.md: r = 1.5 mm, E = 5e6, dt = 2e-6 s, Hertz with
  tangential history), settled under gravity in a box of primitive planes.  The
  bed is built once by this script with our solver and cached in /tmp.
* For each strategy and thread count: ``--steps`` steps, repeated
  ``--repeats`` times; the median particle-steps per second is reported, with
  the phase breakdown of the median run.  Compile time is measured apart (a
  fresh numba cache directory in a subprocess gives the cold compile time; the
  in-process warm-up with a warm cache is reported too).
* ``--memory N``: peak resident memory of a bed of N particles (the settled
  bed tiled sideways), after setup and a few steps, per strategy.

Nothing here is a unit test: speed is checked in benchmarks, never in tests.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from reference_solver import Simulation  # noqa: E402

RMIN, RMAX = 0.75e-3, 1.5e-3
DT = 2e-6
SKIN = 0.3e-3
MATERIAL = dict(youngs=[5e6, 5e6], poisson=[0.3, 0.3], restitution=[[0.5, 0.5], [0.5, 0.5]],
                friction=[[0.5, 0.5], [0.5, 0.5]])


def make_sim(x, r, box, strategy="owner", threads=1, v=None):
    lo, hi = box
    n = len(r)
    sim = Simulation(DT, [0, 0, -9.81], lo - 0.002, hi + 0.002, SKIN, strategy=strategy,
                     threads=threads, overlap_fraction=0.3, **MATERIAL)
    sim.add_particles(x, np.zeros((n, 3)) if v is None else v, np.zeros((n, 3)), r,
                      np.full(n, 2500.0), np.zeros(n, np.int64))
    sim.add_box_sides(lo, hi, 1)
    sim.add_plane([0, 0, lo[2]], [0, 0, 1], 1)
    return sim


def settled_bed(n, seed=2024):
    """Settled bed of ``n`` spheres (cached in /tmp): returns x (n,3), r (n,), box (2,3).

    Built in two phases to save time: a fast, strongly damped drop (dt 8e-6 s,
    5 g) from a jittered lattice into a box twice as wide as the bed is high,
    then a relaxation at the benchmark's own dt and gravity.
    """
    cache = Path(tempfile.gettempdir()) / f"reference_bed_{n}_{seed}.npz"
    if cache.exists():
        d = np.load(cache)
        return d["x"], d["radius"], d["box"]
    rng = np.random.default_rng(seed)
    r = rng.uniform(RMIN, RMAX, n)
    spacing = 2.0 * RMAX * 1.02
    vol = n * 4.0 / 3.0 * np.pi * np.mean(r ** 3) / 0.6
    side = (2.0 * vol) ** (1 / 3)  # settled height ~ side / 2
    per_row = max(int(side / spacing), 2)
    side = per_row * spacing
    idx = np.arange(n)
    x = np.stack([(idx % per_row + 0.5) * spacing, ((idx // per_row) % per_row + 0.5) * spacing,
                  (idx // (per_row * per_row) + 0.5) * spacing], axis=1)
    x[:, :2] += rng.uniform(-0.5, 0.5, (n, 2)) * (spacing - 2 * RMAX)
    height = x[:, 2].max() + spacing
    box = np.array([[0.0, 0.0, 0.0], [side, side, height]])
    t0 = time.perf_counter()
    phases = [(8e-6, 5 * 9.81, 3.0, 12000), (8e-6, 9.81, 4.0, 12000), (DT, 9.81, 1.0, 4000)]
    for phase, (dt, g, damp, steps) in enumerate(phases):
        lo, hi = box
        sim = Simulation(dt, [0, 0, -g], lo - 0.002, hi + 0.002, SKIN, threads=1,
                         overlap_fraction=0.5, **MATERIAL)
        sim.add_particles(x, np.zeros((n, 3)), np.zeros((n, 3)), r, np.full(n, 2500.0),
                          np.zeros(n, np.int64))
        sim.add_box_sides(lo, hi, 1)
        sim.add_plane([0, 0, lo[2]], [0, 0, 1], 1)
        sim.table[:, :, 3] *= damp
        for k in range(0, steps, 2000):
            sim.run(2000, setup=(k == 0))
            print(f"  settling {n}, phase {phase}: step {k + 2000}, ke/particle "
                  f"{sim.kinetic_energy() / n:.2e} J", file=sys.stderr, flush=True)
        x, r = sim.positions, sim.radii
        box = np.array([[0.0, 0.0, 0.0], [side, side, x[:, 2].max() + 2 * RMAX]])
    print(f"  settled in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    np.savez_compressed(cache, x=x, radius=r, box=box)
    return x, r, box


def measure(x, r, box, strategy, threads, steps, repeats):
    rng = np.random.default_rng(1)
    v = rng.normal(0.0, 0.01, x.shape)  # gentle stirring: contacts load and slide
    sim = make_sim(x, r, box, strategy, threads, v)
    sim.run(50)  # warm-up (compile/cache load reported separately)
    rates, splits = [], []
    for _ in range(repeats):
        before = dict(sim.timers)
        t0 = time.perf_counter()
        sim.run(steps, setup=False)
        wall = time.perf_counter() - t0
        rates.append(sim.n * steps / wall)
        splits.append({k: sim.timers[k] - before[k] for k in sim.timers})
    med = statistics.median(rates)
    k = rates.index(sorted(rates)[len(rates) // 2])
    stats = {"strategy": strategy, "threads": threads, "n": sim.n, "steps": steps,
             "median_psteps_per_s": med, "min": min(rates), "max": max(rates),
             "phases_s": splits[k], "neigh_builds": sim.neigh_builds,
             "contacts_per_particle": float(_touching_entries(sim) / sim.n),
             "list_entries_per_particle": float(sim._nb_idx.size / sim.n),
             "warmup_compile_s": sim.compile_seconds}
    return stats


def _touching_entries(sim):
    """List entries whose spheres overlap now (the touch flags stay set after a
    contact ends, as LIGGGHTS' do, so they are no contact count)."""
    start, idx = sim._nb_start, sim._nb_idx
    i = np.repeat(np.arange(start.size - 1), np.diff(start))
    d = sim._x[i] - sim._x[idx]
    rs = sim._radius[i] + sim._radius[idx]
    return int(np.count_nonzero(np.einsum("ij,ij->i", d, d) < rs * rs))


def cold_compile_seconds():
    """Compile every kernel of a bed scene from scratch (fresh numba cache dir)."""
    code = ("import time, numpy as np, sys; sys.path.insert(0, %r);"
            "t=time.perf_counter(); from reference_solver import Simulation;"
            "s=Simulation(1e-6,[0,0,-9.81],[-1]*3,[1]*3,1e-3,[5e6],[0.3],[[0.5]],[[0.5]]);"
            "s.add_particles([[0,0,0.01],[0.003,0,0.01]],np.zeros((2,3)),np.zeros((2,3)),[1e-3,1e-3],[2500,2500],[0,0]);"
            "s.add_plane([0,0,0],[0,0,1],0); s.run(1); print(s.compile_seconds)") % str(ROOT)
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        cold = float(out.stdout.strip().splitlines()[-1])
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        warm = float(out.stdout.strip().splitlines()[-1])
    return cold, warm


def tile_bed(x, r, box, n_target):
    """Tile the settled bed sideways (k x k copies) and keep the first ``n_target`` spheres."""
    lo, hi = box
    side = hi[0] - lo[0]
    reps = int(np.ceil(np.sqrt(n_target / len(r))))
    xs, rs = [], []
    for i in range(reps):
        for j in range(reps):
            xs.append(x + [i * side, j * side, 0.0])
            rs.append(r)
    xt = np.concatenate(xs)[:n_target]
    rt = np.concatenate(rs)[:n_target]
    boxt = np.array([lo, [lo[0] + reps * side, lo[1] + reps * side, hi[2]]])
    return xt, rt, boxt


def memory_run(x, r, box, n_target, strategy):
    """Peak RSS (bytes) of a tiled bed of ~n_target particles in a child process."""
    code = f"""
import sys, resource, numpy as np
sys.path.insert(0, {str(ROOT)!r}); sys.path.insert(0, {str(Path(__file__).parent)!r})
import bench_reference_core as B
d = np.load({str(Path(tempfile.gettempdir()) / 'tile.npz')!r})
sim = B.make_sim(d['x'], d['r'], d['box'], {strategy!r}, 1)
sim.run(5)
sim._rebuild()  # a rebuild while the old lists are alive is the memory peak
sim.run(5, setup=False)
print(sim.n, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
"""
    xt, rt, boxt = tile_bed(x, r, box, n_target)
    np.savez(Path(tempfile.gettempdir()) / "tile.npz", x=xt, r=rt, box=boxt)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    n, rss = out.stdout.split()
    return int(n), int(rss)


def liggghts_rate(x, r, box, steps, v=None, threads=1):
    """Particle-steps/s of LIGGGHTS-PUBLIC on the same bed and materials (same machine,
    same load): a read_data deck with the box of primitive planes, ``steps`` steps,
    throughput from the log's ``Loop time``."""
    import shutil
    exe = shutil.which("liggghts") or "/usr/bin/liggghts"
    lo, hi = box
    n = len(r)
    rng = np.random.default_rng(1)
    v = rng.normal(0.0, 0.01, x.shape) if v is None else v
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        lines = ["bed for bench_reference_core.py", "", f"{n} atoms", "2 atom types", "",
                 f"{lo[0] - 0.002:.17g} {hi[0] + 0.002:.17g} xlo xhi",
                 f"{lo[1] - 0.002:.17g} {hi[1] + 0.002:.17g} ylo yhi",
                 f"{lo[2] - 0.002:.17g} {hi[2] + 0.002:.17g} zlo zhi", "", "Atoms", ""]
        lines += [f"{i + 1} 1 {2 * r[i]:.17g} 2500 {x[i, 0]:.17g} {x[i, 1]:.17g} {x[i, 2]:.17g}"
                  for i in range(n)]
        lines += ["", "Velocities", ""]
        lines += [f"{i + 1} {v[i, 0]:.17g} {v[i, 1]:.17g} {v[i, 2]:.17g} 0 0 0" for i in range(n)]
        (d / "bed.data").write_text("\n".join(lines) + "\n")
        walls = "\n".join(
            f"fix w{k} all wall/gran model hertz tangential history primitive type 2 {ax}plane {pos:.17g}"
            for k, (ax, pos) in enumerate([("x", lo[0]), ("x", hi[0]), ("y", lo[1]), ("y", hi[1]),
                                           ("z", lo[2])]))
        deck = f"""atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
read_data bed.data
neighbor {SKIN} bin
neigh_modify delay 0
fix m1 all property/global youngsModulus peratomtype 5.e6 5.e6
fix m2 all property/global poissonsRatio peratomtype 0.3 0.3
fix m3 all property/global coefficientRestitution peratomtypepair 2 0.5 0.5 0.5 0.5
fix m4 all property/global coefficientFriction peratomtypepair 2 0.5 0.5 0.5 0.5
pair_style gran model hertz tangential history
pair_coeff * *
timestep {DT}
fix integr all nve/sphere
fix gravi all gravity 9.81 vector 0.0 0.0 -1.0
{walls}
thermo 1000
thermo_modify lost ignore norm no
run 50
run {steps}
"""
        (d / "in.bench").write_text(deck)
        cmd = [exe, "-in", "in.bench", "-log", "log.bench", "-echo", "none"]
        if threads > 1:
            cmd = ["mpirun", "--oversubscribe", "-np", str(threads)] + cmd
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
        out = subprocess.run(cmd, cwd=d, capture_output=True, text=True, env=env)
        log = (d / "log.bench").read_text() if (d / "log.bench").exists() else out.stdout
        loops = [ln for ln in log.splitlines() if ln.startswith("Loop time of")]
        if out.returncode or not loops:
            raise RuntimeError(out.stdout[-1500:] + out.stderr[-1500:])
        loop = float(loops[-1].split()[3])
        return n * steps / loop


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="spheres in the settled bed")
    ap.add_argument("--tile", type=int, default=0,
                    help="benchmark a bed of this many spheres tiled from the settled one")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--strategies", nargs="+", default=["owner", "pair"])
    ap.add_argument("--memory", type=int, default=0)
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--liggghts", action="store_true",
                    help="also run LIGGGHTS-PUBLIC on the same bed (1 process; 2 MPI ranks with --threads 2)")
    args = ap.parse_args(argv)

    x, r, box = settled_bed(args.n)
    bx, br, bbox = tile_bed(x, r, box, args.tile) if args.tile else (x, r, box)
    print(f"load average before: {os.getloadavg()}")
    results = {"n": len(br), "load_before": os.getloadavg()}
    if not args.no_compile:
        cold, warm = cold_compile_seconds()
        results["compile_cold_s"] = cold
        results["compile_cached_s"] = warm
        print(f"compile: cold {cold:.1f} s, from numba cache {warm:.2f} s")
    runs = []
    for strategy in args.strategies:
        for threads in args.threads:
            s = measure(bx, br, bbox, strategy, threads, args.steps, args.repeats)
            runs.append(s)
            ph = ", ".join(f"{k} {v:.3f}" for k, v in s["phases_s"].items())
            print(f"{strategy:5s} threads={threads}: {s['median_psteps_per_s'] / 1e6:6.2f} M particle-steps/s "
                  f"(min {s['min'] / 1e6:.2f}, max {s['max'] / 1e6:.2f}); contacts/particle "
                  f"{s['contacts_per_particle']:.2f}, list entries/particle {s['list_entries_per_particle']:.1f}; "
                  f"phases [s]: {ph}", flush=True)
    results["runs"] = runs
    import numba
    from reference_solver import _jit
    results["threading_layer"] = numba.threading_layer()
    results["omp_wait_policy"] = _jit.OMP_WAIT_POLICY_CHOICE
    print(f"threading layer {results['threading_layer']}, OpenMP wait policy: {results['omp_wait_policy']}")
    if args.liggghts:
        for threads in args.threads:
            rate = statistics.median(liggghts_rate(bx, br, bbox, args.steps, threads=threads)
                                     for _ in range(max(1, min(args.repeats, 3))))
            results[f"liggghts_{threads}"] = rate
            print(f"LIGGGHTS np={threads}: {rate / 1e6:6.2f} M particle-steps/s (same bed, same load)",
                  flush=True)
    for strategy in args.strategies:
        one = [s for s in runs if s["strategy"] == strategy and s["threads"] == 1]
        two = [s for s in runs if s["strategy"] == strategy and s["threads"] == 2]
        if one and two:
            eff = two[0]["median_psteps_per_s"] / (2 * one[0]["median_psteps_per_s"])
            print(f"{strategy}: 2-thread parallel efficiency {eff * 100:.0f} %")
    if args.memory:
        for strategy in args.strategies:
            n, rss = memory_run(x, r, box, args.memory, strategy)
            results[f"memory_{strategy}"] = {"n": n, "peak_rss_bytes": rss}
            print(f"memory {strategy}: {n} particles, peak RSS {rss / 2**30:.2f} GiB")
    print(f"load average after: {os.getloadavg()}")
    print(json.dumps(results, indent=1, default=float))


if __name__ == "__main__":
    main()
