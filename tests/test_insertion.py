"""The reference solver's seeded random insertion (reference_solver.insertion): spheres
wholly inside the region, overlapping none (nor the particles already there), largest
first, the same placements for the same seed, fewer than asked (never an overlap) when
the region is too full, and a clear refusal of a region thinner than a sphere."""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from reference_solver.insertion import InsertionError, insert_spheres
from wrapper.runs import run_scene
from wrapper.scene import scene_from_dict

BOX = SimpleNamespace(kind="box", lo=(-0.01, -0.012, 0.0), hi=(0.01, 0.011, 0.02))
CYLINDER = SimpleNamespace(kind="cylinder", center=(0.001, -0.002), radius=0.01, z_min=0.0,
                           z_max=0.02)
RADII, FRACTIONS = [0.0005, 0.0008], [0.7, 0.3]


def min_gap(pos, rad, pos2=None, rad2=None):
    """The smallest surface gap between two spheres (brute force, every pair)."""
    if pos2 is None:
        d = np.linalg.norm(pos[:, None] - pos[None], axis=2) - (rad[:, None] + rad[None])
        d[np.diag_indices(len(rad))] = np.inf
    else:
        d = np.linalg.norm(pos[:, None] - pos2[None], axis=2) - (rad[:, None] + rad2[None])
    return d.min()


def inside(region, pos, rad):
    if region.kind == "box":
        return bool(np.all(pos - rad[:, None] >= region.lo) and np.all(pos + rad[:, None]
                                                                        <= region.hi))
    rho = np.hypot(pos[:, 0] - region.center[0], pos[:, 1] - region.center[1])
    return bool(np.all(rho + rad <= region.radius) and np.all(pos[:, 2] - rad >= region.z_min)
                and np.all(pos[:, 2] + rad <= region.z_max))


@pytest.mark.parametrize("region", [BOX, CYLINDER], ids=["box", "cylinder"])
def test_spheres_inside_the_region_and_apart(region):
    pos, rad, requested = insert_spheres(region, RADII, FRACTIONS, seed=7, count=1500)
    assert requested == 1500 and len(rad) == 1500
    # 0.7 / 0.3 of 1500 by number, largest first (as LIGGGHTS inserts)
    assert np.sum(rad == 0.0008) == 450 and np.all(np.diff(rad) <= 0)
    assert inside(region, pos, rad)
    # no two touch: the overlap test is strict, so a gap of exactly zero would be allowed
    assert min_gap(pos, rad) >= 0.0


def test_the_same_seed_gives_the_same_bits_and_another_seed_other_ones():
    a = insert_spheres(CYLINDER, RADII, FRACTIONS, seed=7, count=300)
    b = insert_spheres(CYLINDER, RADII, FRACTIONS, seed=7, count=300)
    c = insert_spheres(CYLINDER, RADII, FRACTIONS, seed=8, count=300)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("region, first, last", [
    (CYLINDER, [0.006808878613146656, -0.006377785918834587, 0.01507261670051156],
     [-0.006724783633969005, -0.006377419761228747, 0.017377000535917196]),
    (BOX, [0.002301756585525873, 0.008000375340748914, 0.015072616700511564],
     [0.009323916249959251, -0.010859684016526696, 0.006216566542010363])],
    ids=["cylinder", "box"])
def test_the_placements_of_a_seed_are_pinned(region, first, last):
    """The compiled insertion (session 28) replaced a Python loop and places every sphere
    where that loop did, to the bit: on every fill of cases/ and tests/cases (hopper_seed's
    65,000 beads in 0.2 s instead of 35 s) and on these two regions, whose first and last
    positions the Python loop gave.  Every run's results start from these placements, so a
    change to the order of the random draws must show here, not as drifted discharge
    figures."""
    pos, rad, _ = insert_spheres(region, RADII, FRACTIONS, seed=7, count=300)
    assert pos[0].tolist() == first and pos[-1].tolist() == last
    assert rad[0] == 0.0008 and rad[-1] == 0.0005 and len(rad) == 300


def test_by_mass_stops_at_the_mass():
    pos, rad, requested = insert_spheres(BOX, RADII, FRACTIONS, seed=3, mass=0.004,
                                         density=2500.0)
    mass = 2500.0 * 4 / 3 * np.pi * np.sum(rad**3)
    # the draw stops at the first sphere that reaches the mass: over it by less than one
    # of the largest spheres
    assert len(rad) == requested and 0.004 <= mass < 0.004 + 2500.0 * 4 / 3 * np.pi * 0.0008**3
    assert min_gap(pos, rad) >= 0.0


def test_a_region_too_full_gives_fewer_and_never_an_overlap():
    pos, rad, requested = insert_spheres(BOX, RADII, FRACTIONS, seed=7, count=20000,
                                         max_attempts=30)
    assert requested == 20000 and 1000 < len(rad) < 20000
    assert inside(BOX, pos, rad) and min_gap(pos, rad) >= 0.0


def test_particles_already_there_are_avoided():
    ex_pos, ex_rad, _ = insert_spheres(CYLINDER, [0.0008], [1.0], seed=1, count=400)
    pos, rad, _ = insert_spheres(CYLINDER, [0.0004], [1.0], seed=2, count=600,
                                 existing=(ex_pos, ex_rad))
    assert len(rad) == 600 and min_gap(pos, rad) >= 0.0
    assert min_gap(pos, rad, ex_pos, ex_rad) >= 0.0
    # and the check is real: the same draw without them lands on some of them
    free, free_rad, _ = insert_spheres(CYLINDER, [0.0004], [1.0], seed=2, count=600)
    assert min_gap(free, free_rad, ex_pos, ex_rad) < 0.0


@pytest.mark.parametrize("region, why", [
    (SimpleNamespace(kind="box", lo=(0, 0, 0), hi=(0.0009, 0.01, 0.01)),
     "insertion box is thinner than a particle"),
    (SimpleNamespace(kind="cylinder", center=(0, 0), radius=0.0004, z_min=0.0, z_max=1.0),
     "insertion cylinder is thinner than a particle")], ids=["box", "cylinder"])
def test_a_region_thinner_than_a_sphere_is_refused(region, why):
    with pytest.raises(InsertionError, match=why):
        insert_spheres(region, [0.0005], [1.0], seed=1, count=3)


def test_a_region_too_vast_for_the_grid_is_refused_with_its_sizes():
    # 2 m cube of 0.1 mm beads: (2 / 2e-4)^3 = 1e12 cells of the placement grid, 8 TB;
    # refused before any memory is taken, naming the region and the cell
    vast = SimpleNamespace(kind="box", lo=(-1.0, -1.0, 0.0), hi=(1.0, 1.0, 2.0))
    with pytest.raises(InsertionError, match=r"2 x 2 x 2 m is 1e\+12 cells of 0.0002 m"):
        insert_spheres(vast, [1e-4], [1.0], seed=1, count=10)


def test_a_run_whose_fill_is_refused_is_recorded_failed_with_the_reason(tmp_path):
    # the same refusal inside a run: a failed run with the insertion's line in run.json and
    # the Result (it was a traceback, and run.json stayed "running"); no step is compiled
    glass = {"density": 2500.0, "youngs_modulus": 5e7, "poisson_ratio": 0.25}
    scene = scene_from_dict({
        "name": "vast_layer", "domain": {"lo": [-1.0, -1.0, 0.0], "hi": [1.0, 1.0, 0.01]},
        "materials": {"glass": glass},
        "contacts": [{"materials": ["glass", "glass"], "restitution": 0.6, "friction": 0.5}],
        "particles": {"material": "glass", "size": {"kind": "constant", "radius": 1e-4}},
        "walls": [{"kind": "plane", "name": "floor", "material": "glass", "axis": "z",
                   "position": 0.0}],
        "stages": [{"kind": "fill", "count": 10, "region": {
            "kind": "box", "lo": [-0.99, -0.99, 0.0002], "hi": [0.99, 0.99, 0.002]}},
            {"kind": "run", "duration": 1e-4}],
        "measure": {"thermo_interval": 5e-5},
        "numerics": {"timestep_rayleigh_fraction": 0.2, "seed": 1}})
    res = run_scene(scene, "reference", out=tmp_path, progress=False)
    assert res.meta["status"] == "failed"
    assert res.meta["error"].startswith("reference solver stopped: insertion region of 1.98 x "
                                        "1.98 x 0.0018 m is 1.28e+09 cells")
    on_disk = json.loads((Path(res.meta["run_dir"]) / "run.json").read_text())
    assert on_disk["status"] == "failed" and on_disk["error"] == res.meta["error"]
