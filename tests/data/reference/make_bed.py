"""Regenerate ``bed.npz``: a settled polydisperse bed used by tests/test_reference_core.py.

Usage (from the repository root)::

    PYTHONPATH=. python tests/data/reference/make_bed.py [n] [out.npz]

The bed is made by our own reference solver (no randomness outside the fixed
seed): ``n`` spheres with radii uniform in [0.6, 1.2] mm (2:1 size ratio),
density 2500 kg/m^3, dropped from a jittered lattice into a 20 x 20 mm box of
primitive planes (z = 0 floor) and settled under gravity with E = 5e6 Pa,
nu = 0.3, e = 0.3, mu = 0.5, dt = 5e-6 s until the kinetic energy is
negligible.  Stored: ``x`` (n,3) m, ``radius`` (n,) m, ``box`` (lo, hi) m.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from reference_solver import Simulation

BOX_LO = np.array([0.0, 0.0, 0.0])
BOX_HI = np.array([0.02, 0.02, 0.2])


def make_bed(n=1000, seed=12345, side=0.02, steps=30000, dt=5e-6):
    rng = np.random.default_rng(seed)
    radius = rng.uniform(0.6e-3, 1.2e-3, n)
    spacing = 2.5e-3
    per_row = int(side / spacing)
    idx = np.arange(n)
    ix = idx % per_row
    iy = (idx // per_row) % per_row
    iz = idx // (per_row * per_row)
    x = np.stack([(ix + 0.5) * spacing, (iy + 0.5) * spacing, (iz + 0.5) * spacing + 1.3e-3], axis=1)
    x[:, :2] += rng.uniform(-0.05e-3, 0.05e-3, (n, 2))
    lo, hi = BOX_LO.copy(), BOX_HI.copy()
    hi[:2] = side
    sim = Simulation(dt, [0, 0, -9.81], lo - 0.001, hi + 0.001, 0.3e-3,
                     [5e6, 5e6], [0.3, 0.3], [[0.3, 0.3], [0.3, 0.3]], [[0.5, 0.5], [0.5, 0.5]],
                     threads=1, overlap_fraction=0.2)
    sim.add_particles(x, np.zeros((n, 3)), np.zeros((n, 3)), radius, np.full(n, 2500.0),
                      np.zeros(n, np.int64))
    sim.add_box_sides(lo, hi, 1)
    sim.add_plane([0, 0, 0], [0, 0, 1], 1)
    done = 0
    while done < steps:
        sim.run(2000, setup=(done == 0))
        done += 2000
        ke = sim.kinetic_energy()
        print(f"step {done}: ke = {ke:.3e} J, top z = {sim.positions[:, 2].max():.4f} m", flush=True)
        if done >= 10000 and ke < 1e-9:
            break
    return sim.positions, sim.radii, np.array([lo, hi])


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).with_name("bed.npz")
    x, r, box = make_bed(n)
    np.savez_compressed(out, x=x, radius=r, box=box)
    print("wrote", out, x.shape)
