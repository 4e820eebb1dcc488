"""numba threading layers and chunking on the settled hopper bed (issue 3: "measure what
numba's threading layers (omp, tbb, workqueue) and chunk sizes do").

Usage (from the repository root)::

    .venv/bin/python benchmarks/threading_study.py [--case cases/hopper_small.toml]
        [--steps 1500] [--repeats 3] [--layers omp,workqueue,tbb] [--chunks 1,8]
        [--threads 1,2] [--strategies owner,pair] [--out runs/threading]

Every point is a fresh process (the threading layer is chosen once per process, by
``NUMBA_THREADING_LAYER``) that loads the case's settled bed (LIGGGHTS-settled once,
cached by wrapper.scaling.settled_bed), removes the plug, runs 20 steps of warm-up
(compilation and list build, not timed) and then ``--steps`` timed steps of the
discharge.  ``--chunks k``: k chunks of particles per thread; k = 1 is the static,
work-balanced split, k > 1 hands the chunks out dynamically (``schedule(dynamic)``).
A layer numba cannot load (e.g. tbb without the ``tbb`` package) is recorded as such.
Writes threading.csv and prints a median table.  A benchmark: never part of make test.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHILD = r"""
import json, sys, time
import numpy as np
import numba
from wrapper.bed import read_bed
from wrapper.scene import load_scene
from reference_solver.runner import build_simulation
case, bed_path, threads, strategy, chunks, steps = sys.argv[1:7]
threads, chunks, steps = int(threads), int(chunks), int(steps)
scene = load_scene(case)
sim, walls = build_simulation(scene, threads=threads, strategy=strategy, chunks_per_thread=chunks)
bed = read_bed(bed_path)
sim.add_particles(bed.x, bed.v, bed.omega, bed.radius,
                  np.full(bed.n, scene.particle_material.density), np.zeros(bed.n, np.int64))
for name in [w.name for w in scene.walls if w.name == "plug"]:
    sim.remove_wall(walls[name])
sim.run(20)
n0 = sim.n
t = time.perf_counter()
sim.run(steps, setup=False)
loop = time.perf_counter() - t
print("LGH_POINT " + json.dumps(dict(layer=numba.threading_layer(), loop_s=loop,
      particle_steps_per_s=0.5 * (n0 + sim.n) * steps / loop, compile_s=sim.compile_seconds)))
"""


def run_point(case: Path, bed: Path, layer: str, threads: int, strategy: str, chunks: int,
              steps: int) -> dict:
    env = dict(os.environ, NUMBA_THREADING_LAYER=layer, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", CHILD, str(case), str(bed), str(threads), strategy,
                           str(chunks), str(steps)], capture_output=True, text=True, env=env, cwd=ROOT)
    row = dict(requested_layer=layer, threads=threads, strategy=strategy, chunks_per_thread=chunks)
    for line in proc.stdout.splitlines():
        if line.startswith("LGH_POINT "):
            return {**row, "status": "ok", **json.loads(line[len("LGH_POINT "):])}
    err = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    return {**row, "status": "failed", "error": err[:300]}


def main(argv=None) -> int:
    from wrapper.scaling import settled_bed
    from wrapper.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", default="cases/hopper_small.toml")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--layers", default="omp,workqueue,tbb")
    ap.add_argument("--chunks", default="1,8")
    ap.add_argument("--threads", default=f"1,{os.cpu_count()}")
    ap.add_argument("--strategies", default="owner,pair")
    ap.add_argument("--out", default="runs/threading")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    case = Path(a.case).resolve()
    scene = load_scene(case)
    bed = settled_bed(scene, out / "bed")
    rows = []
    ints = lambda s: [int(x) for x in s.split(",") if x]  # noqa: E731
    for r in range(a.repeats):  # repeats outermost: a slow spell of the machine hits every point
        for layer in a.layers.split(","):
            for strategy in a.strategies.split(","):
                for threads in ints(a.threads):
                    for chunks in ints(a.chunks):
                        if threads == 1 and chunks > 1:
                            continue  # nothing to balance
                        row = run_point(case, bed, layer, threads, strategy, chunks, a.steps)
                        row["repeat"] = r
                        rows.append(row)
                        print(json.dumps(row), flush=True)
    table = pd.DataFrame(rows)
    table["machine"] = f"{os.uname().nodename} {os.cpu_count()} cores"
    table.to_csv(out / "threading.csv", index=False)
    ok = table[table.status == "ok"]
    if len(ok):
        med = ok.groupby(["requested_layer", "strategy", "threads", "chunks_per_thread"]).agg(
            layer=("layer", "first"), runs=("repeat", "count"),
            m_psteps=("particle_steps_per_s", lambda s: s.median() / 1e6)).reset_index()
        print(med.to_string(index=False))
    for row in table[table.status != "ok"].drop_duplicates("requested_layer").itertuples():
        print(f"{row.requested_layer}: not available: {row.error}")
    print(out / "threading.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
