"""The reference solver against the real LIGGGHTS-PUBLIC 3.8 binary, step by step.

Each case runs a hand-made deck from ``tests/data/reference/`` with
``/usr/bin/liggghts`` in a temporary directory; the deck dumps
``id x y z vx vy vz fx fy fz omegax omegay omegaz`` every step with
``%.17g`` (exact doubles).  The same scene is built with
:class:`reference_solver.Simulation` and compared after every step.

Tolerance: both engines evaluate the same formulas in (nearly) the same
floating-point order, and the dumps are exact, so the only differences are
rounding from a different order of sums (several contacts on one particle,
gravity vs wall forces) or from a different closest-point algorithm on
triangles.  Such differences start at ~1e-16 relative and grow at most
linearly-to-mildly-exponentially over the few thousand steps of a case; we
allow ``1e-9`` of the largest magnitude of each quantity over the run.  A
modelling difference (wrong lever arm, missing damping term, wrong history
rescaling, wrong restitution mapping...) shows up at >= 1e-4 relative, so the
tests can fail for any real discrepancy.
"""
from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from reference_solver import Simulation

DATA = Path(__file__).parent / "data" / "reference"
LIGGGHTS = shutil.which("liggghts") or "/usr/bin/liggghts"
HAVE_LIGGGHTS = Path(LIGGGHTS).exists()

#: relative tolerance (of the run's largest magnitude per quantity), see module docstring
RTOL = 1e-9

QUANTITIES = {"x": slice(1, 4), "v": slice(4, 7), "f": slice(7, 10), "omega": slice(10, 13)}

needs_liggghts = pytest.mark.skipif(not HAVE_LIGGGHTS, reason="LIGGGHTS binary not installed")


# ----------------------------------------------------------------------------- helpers

def read_dump(path):
    """Frames of a LIGGGHTS ``dump custom`` file: {step: (n, ncol) array sorted by id}."""
    frames = {}
    lines = Path(path).read_text().splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("ITEM: TIMESTEP"):
            step = int(lines[i + 1])
            n = int(lines[i + 3])
            rows = [lines[i + 9 + k].split() for k in range(n)]
            frames[step] = np.array(rows, dtype=float)
            i += 9 + n
        else:
            i += 1
    return frames


def run_liggghts(deck, tmp_path, extra_files=(), variables=()):
    """Run ``deck`` from tests/data/reference in ``tmp_path``; returns the dump frames.

    ``variables``: ``(name, value)`` pairs passed as ``-var name value``."""
    shutil.copy(DATA / deck, tmp_path / deck)
    for name, text in extra_files:
        (tmp_path / name).write_text(text)
    var_args = [a for name, value in variables for a in ("-var", name, str(value))]
    proc = subprocess.run([LIGGGHTS, "-in", deck, "-log", "log.liggghts", "-echo", "none", *var_args],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return read_dump(tmp_path / "traj.dump")


def state(sim):
    return np.hstack([sim.ids[:, None].astype(float), sim.positions, sim.velocities,
                      sim.forces, sim.omegas])


def compare_trajectory(sim, frames, nsteps, run_length=None):
    """Advance ``sim`` step by step against LIGGGHTS frames 0..nsteps.

    ``run_length``: the deck's steps per ``run`` command where it has several (each
    run starts with a setup: lists and forces again, no history update).
    Returns {quantity: max relative error} (error / largest magnitude of the
    quantity over the run) and asserts them below ``RTOL``.
    """
    sim.run(0)  # LIGGGHTS setup: lists and forces at step 0
    ours = [state(sim)]
    for step in range(nsteps):
        if run_length and step and step % run_length == 0:
            sim.run(0)  # the next run's setup
        sim.run(1, setup=False)
        ours.append(state(sim))
    ours = np.array(ours)
    ref = np.array([frames[s] for s in range(nsteps + 1)])
    assert ours.shape == ref.shape
    np.testing.assert_array_equal(ours[:, :, 0], ref[:, :, 0])
    errors = {}
    for name, cols in QUANTITIES.items():
        scale = np.max(np.abs(ref[:, :, cols]))
        diff = float(np.max(np.abs(ours[:, :, cols] - ref[:, :, cols])))
        # a quantity that stays exactly zero (no spin in a head-on impact) must stay zero
        errors[name] = diff / scale if scale > 0 else (0.0 if diff == 0 else math.inf)
    print("max relative error per quantity:", {k: f"{v:.2e}" for k, v in errors.items()})
    for name, err in errors.items():
        assert err < RTOL, f"{name}: relative error {err:.3e} exceeds {RTOL}"
    return errors


def run_recorded(sim, nsteps, ours):
    """One LIGGGHTS ``run nsteps`` (its setup, then single steps): each step's state into
    ``ours`` {step: state}."""
    sim.run(0)
    ours.setdefault(sim.step_count, state(sim))
    for _ in range(nsteps):
        sim.run(1, setup=False)
        ours[sim.step_count] = state(sim)


def assert_runs_match(ours, frames, tolerances=None):
    """Every dumped step of ``frames`` against ``ours``: each quantity's largest error over
    its largest magnitude below ``tolerances[name]`` (default RTOL); returns the arrays."""
    steps = sorted(frames)
    assert steps == sorted(ours)
    a = np.array([ours[s] for s in steps])
    b = np.array([frames[s] for s in steps])
    for name, cols in QUANTITIES.items():
        err = np.max(np.abs(a[:, :, cols] - b[:, :, cols])) / np.max(np.abs(b[:, :, cols]))
        tol = (tolerances or {}).get(name, RTOL)
        assert err < tol, f"{name}: relative error {err:.3e} exceeds {tol}"
    return a, b


def write_ascii_stl(triangles, name="mesh"):
    """Plain ASCII STL text of (m,3,3) triangles, vertices printed exactly (%.17g)."""
    out = [f"solid {name}"]
    for tri in np.asarray(triangles, dtype=float):
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        n /= np.linalg.norm(n)
        out.append("facet normal " + " ".join(f"{c:.17g}" for c in n))
        out.append("  outer loop")
        for v in tri:
            out.append("    vertex " + " ".join(f"{c:.17g}" for c in v))
        out.append("  endloop")
        out.append("endfacet")
    out.append(f"endsolid {name}")
    return "\n".join(out) + "\n"


def zeros(n):
    return np.zeros((n, 3))


# ----------------------------------------------------------------------------- scenes
# Each builder mirrors its deck line by line (types are the deck's minus one).

def scene_two_sphere_normal(strategy="owner", threads=1):
    # E = 5e6 Pa (LIGGGHTS' SI minimum) is soft: the peak overlap of this 1 m/s
    # impact is ~9 % of the radius, so the overlap guard is widened to 15 %
    sim = Simulation(5e-6, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.001,
                     [5e6], [0.3], [[0.6]], [[0.5]], strategy=strategy, threads=threads,
                     overlap_fraction=0.15)
    sim.add_particles([[-0.0051, 0, 0], [0.0051, 0, 0]], [[0.5, 0, 0], [-0.5, 0, 0]], zeros(2),
                      [0.005, 0.005], [2500, 2500], [0, 0])
    return sim


def scene_two_sphere_oblique(strategy="owner", threads=1):
    sim = Simulation(5e-7, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.001,
                     [5e7, 2e8], [0.25, 0.35], [[0.8, 0.7], [0.7, 0.9]], [[0.4, 0.3], [0.3, 0.2]],
                     strategy=strategy, threads=threads,
                     overlap_fraction=0.1)  # soft type 1 at 2.3 m/s: peak overlap ~6 %
    sim.add_particles([[-0.0046, 0.0012, -0.0008], [0.0051, -0.0012, 0.0009]],
                      [[1.5, -0.4, 0.2], [-0.8, 0.3, 0.0]],
                      [[30.0, 0.0, -80.0], [0.0, 50.0, 0.0]],
                      [0.004, 0.006], [2500, 7800], [0, 1])
    return sim


def scene_sphere_walls(strategy="owner", threads=1):
    sim = Simulation(1e-6, [0, 0, -9.81], [-0.05, -0.05, -0.01], [0.08, 0.05, 0.05], 0.001,
                     [5e7, 1e9], [0.3, 0.25], [[0.6, 0.5], [0.5, 0.6]], [[0.5, 0.4], [0.4, 0.5]],
                     strategy=strategy, threads=threads)
    sim.add_particles([[-0.01, 0.0, 0.0051], [0.0398, 0.0, 0.02]],
                      [[0.5, 0.2, -0.8], [0.6, 0.3, 0.1]],
                      [[10.0, -20.0, 5.0], [0.0, 0.0, 30.0]],
                      [0.005, 0.005], [2500, 2500], [0, 0])
    sim.add_plane([0, 0, 0.0], [0, 0, 1], 1)
    sim.add_cylinder("z", [0.03, 0.0], 0.015, 1)
    return sim


MESH_TRIANGLES = np.array([
    # convex ridge along y at x = 0, z = 0 (two triangles sharing the ridge edge)
    [[0.0, -0.02, 0.0], [0.0, 0.02, 0.0], [-0.03, 0.0, -0.015]],
    [[0.0, -0.02, 0.0], [0.03, 0.0, -0.015], [0.0, 0.02, 0.0]],
    # flat square 0.1..0.14 x -0.02..0.02 at z = 0, split along its diagonal
    [[0.1, -0.02, 0.0], [0.14, -0.02, 0.0], [0.14, 0.02, 0.0]],
    [[0.1, -0.02, 0.0], [0.14, 0.02, 0.0], [0.1, 0.02, 0.0]],
])


def scene_mesh_edge(strategy="owner", threads=1):
    sim = Simulation(1e-6, [0, 0, -9.81], [-0.05, -0.05, -0.03], [0.2, 0.05, 0.05], 0.001,
                     [5e7, 1e9], [0.3, 0.25], [[0.6, 0.5], [0.5, 0.6]], [[0.5, 0.4], [0.4, 0.5]],
                     strategy=strategy, threads=threads)
    sim.add_particles([[0.0, 0.003, 0.0052], [0.11995, 0.00005, 0.004998], [0.1438, 0.0, 0.0038],
                       [0.0968, -0.0232, 0.0032], [0.1319, 0.0122, 0.004998]],
                      [[0.1, 0.0, -0.5], [0.5, -0.5, 0.0], [-0.3, 0.0, -0.3], [0.3, 0.3, -0.3],
                       [0.3, -0.3, 0.0]],
                      [[0.0, 15.0, 0.0], [0.0, 0.0, 20.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                       [60.0, 59.6, 0.0]],
                      [0.005] * 5, [2500] * 5, [0] * 5)
    sim.add_mesh(MESH_TRIANGLES, 1)
    return sim


def scene_rolling(strategy="owner", threads=1):
    sim = Simulation(1e-6, [0, 0, -9.81], [-0.05, -0.05, -0.01], [0.08, 0.05, 0.05], 0.001,
                     [5e7, 1e9], [0.3, 0.25], [[0.5, 0.5], [0.5, 0.5]], [[0.5, 0.4], [0.4, 0.5]],
                     rolling_friction=[[0.1, 0.05], [0.05, 0.1]],
                     strategy=strategy, threads=threads)
    sim.add_particles([[0.0, 0.0, 0.00499], [0.02, 0.0, 0.00499], [0.02998, 0.0, 0.00499]],
                      [[0.3, 0, 0], [0, 0, 0], [0, 0, 0]],
                      [[0.0, 50.0, 0.0], [0, 0, 0], [20.0, 0.0, 25.0]],
                      [0.005] * 3, [2500] * 3, [0] * 3)
    sim.add_plane([0, 0, 0.0], [0, 0, 1], 1)
    return sim


def scene_sheared_walls(strategy="owner", threads=1):
    # in.sheared_walls: primitive walls whose surfaces move (fix wall/gran ... shear), one
    # sphere on each: a plane sliding along y, z and x cylinders spinning (a shear dim other
    # than the axis: rad/s), a y cylinder sliding along its axis
    sim = Simulation(1e-6, [0, 0, -9.81], [-0.1, -0.1, -0.01], [0.1, 0.1, 0.1], 0.001,
                     [5e7, 1e9], [0.3, 0.25], [[0.6, 0.5], [0.5, 0.6]], [[0.5, 0.4], [0.4, 0.5]],
                     strategy=strategy, threads=threads)
    sim.add_particles([[0.0, 0.0, 0.00499], [0.0751, 0.06, 0.05], [0.0, -0.06, 0.0349],
                       [-0.06, 0.03, 0.0349]],
                      [[0.1, 0, 0], [0, 0, 0], [-0.2, 0, 0], [0, 0, 0]],
                      [[0, 0, 0], [0, 0, 5.0], [0, 0, 0], [0, 0, 0]],
                      [0.005] * 4, [2500] * 4, [0] * 4)
    sim.add_plane([0, 0, 0.0], [0, 0, 1], 1, velocity=[0.0, 0.2, 0.0])
    sim.add_cylinder("z", [0.06, 0.06], 0.02, 1, spin=15.0)
    sim.add_cylinder("x", [-0.06, 0.05], 0.02, 1, spin=-10.0)
    sim.add_cylinder("y", [0.05, -0.06], 0.02, 1, slide=0.3)
    return sim


#: in.cohesion's cohesionEnergyDensity (J/m^3), types 1-2 particles, 3 walls
COHESION = [[5e4, 8e4, 1.5e5], [8e4, 6e4, 1.2e5], [1.5e5, 1.2e5, 1.5e5]]


def scene_cohesion(strategy="owner", threads=1, cohesion=COHESION):
    # in.cohesion: SJKR on a sliding oblique pair (two types), a sphere hanging under a
    # plane, spheres on a mesh face, its ridge edge and a corner (spheres 4-6, the edge and
    # corner ones held there by cohesion; without it they miss by 1e-4 / 6e-5 m in 6 ms);
    # without the cohesion term (cohesion=None) this
    # case misses LIGGGHTS by 2e-3 in x, and with the Coulomb limit seeing the cohesion
    # force too (tangential_reduce on) by 6e-5: both far above RTOL
    sim = Simulation(1e-6, [0, 0, -9.81], [-0.05, -0.05, -0.03], [0.2, 0.05, 0.05], 0.001,
                     [5e6, 2e7, 1e9], [0.3, 0.25, 0.25],
                     [[0.5, 0.4, 0.6], [0.4, 0.3, 0.5], [0.6, 0.5, 0.5]],
                     [[0.1, 0.1, 0.3], [0.1, 0.2, 0.3], [0.3, 0.3, 0.3]],
                     cohesion=cohesion, strategy=strategy, threads=threads)
    sim.add_particles([[0.0449, 0.0, 0.02], [0.0551, 0.003, 0.0205], [-0.03, 0.0, 0.03501],
                       [0.12, 0.0, 0.00499], [0.0, 0.005, 0.00499], [0.0, 0.024, 0.00299]],
                      [[0.15, 0, 0], [-0.15, -0.05, 0], [0, 0, 0], [0.2, 0, 0], [0, 0.1, 0], [0, 0, 0]],
                      [[0, 0, 20.0], [-15.0, 0, 0], [0, 0, 0], [0, 30.0, 0], [10.0, 0, 0], [0, 0, 0]],
                      [0.005] * 6, [2500] * 6, [0, 1, 0, 0, 1, 0])
    sim.add_plane([0, 0, 0.04], [0, 0, 1], 2)
    sim.add_mesh(MESH_TRIANGLES, 2)
    return sim


def scene_restitution(strategy="owner", threads=1):
    e = [[0.3, 0.5, 0.5], [0.5, 0.6, 0.5], [0.5, 0.5, 0.9]]
    sim = Simulation(5e-7, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.001,
                     [2e8] * 3, [0.3] * 3, e, np.full((3, 3), 0.5),
                     strategy=strategy, threads=threads)
    x = [[-0.00505, -0.03, 0], [0.00505, -0.03, 0], [-0.00505, 0, 0], [0.00505, 0, 0],
         [-0.00505, 0.03, 0], [0.00505, 0.03, 0]]
    v = [[0.5, 0, 0], [-0.5, 0, 0]] * 3
    sim.add_particles(x, v, zeros(6), [0.005] * 6, [2500] * 6, [0, 0, 1, 1, 2, 2])
    return sim


def scene_frictionless_runs(strategy="owner", threads=1):
    sim = Simulation(1e-6, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.001,
                     [5e7, 2e8, 1e8], [0.25, 0.35, 0.3],
                     [[0.5, 0.6, 0.5], [0.6, 0.7, 0.6], [0.5, 0.6, 0.5]], np.zeros((3, 3)),
                     strategy=strategy, threads=threads)
    sim.add_particles([[-0.0041, 0.0023, -0.0015], [0.0041, -0.0023, 0.0015], [0.02, 0.0, -0.0161]],
                      [[0.02, 0.6, 0.3], [-0.01, -0.2, 0.1], [0.5, 0.2, -0.05]],
                      [[40.0, 0.0, -90.0], [0.0, 60.0, 0.0], [20.0, -30.0, 10.0]],
                      [0.0045, 0.0055, 0.004], [2500, 7800, 2500], [0, 1, 0])
    sim.add_plane([0, 0, -0.02], [0, 0, 1], 2)
    return sim


CASES = {
    "two_sphere_normal": ("in.two_sphere_normal", scene_two_sphere_normal, 400, ()),
    "two_sphere_oblique": ("in.two_sphere_oblique", scene_two_sphere_oblique, 1200, ()),
    "sphere_walls": ("in.sphere_walls", scene_sphere_walls, 1500, ()),
    "mesh_edge": ("in.mesh_edge", scene_mesh_edge, 2000,
                  (("mesh.stl", write_ascii_stl(MESH_TRIANGLES)),)),
    "rolling": ("in.rolling", scene_rolling, 3000, ()),
    "sheared_walls": ("in.sheared_walls", scene_sheared_walls, 3000, ()),
    "cohesion": ("in.cohesion", scene_cohesion, 6000,
                 (("mesh.stl", write_ascii_stl(MESH_TRIANGLES)),)),
}


# ----------------------------------------------------------------------------- tests

@pytest.mark.liggghts
@needs_liggghts
@pytest.mark.parametrize("case", sorted(CASES))
def test_trajectory_matches_liggghts(case, tmp_path):
    deck, builder, nsteps, extra = CASES[case]
    frames = run_liggghts(deck, tmp_path, extra)
    assert max(frames) == nsteps
    compare_trajectory(builder(), frames, nsteps)
    # one uninterrupted run (fused final/initial integration between steps) must end
    # in the same state as the step-by-step comparison above
    sim = builder()
    sim.run(nsteps)
    end = state(sim)
    for name, cols in QUANTITIES.items():
        scale = max(np.max(np.abs(frames[nsteps][:, cols])), 1e-300)
        err = np.max(np.abs(end[:, cols] - frames[nsteps][:, cols])) / scale
        assert err < RTOL, f"{name} after run({nsteps}): relative error {err:.3e}"


@pytest.mark.liggghts
@needs_liggghts
@pytest.mark.parametrize("case", ["two_sphere_oblique", "cohesion"])
def test_trajectory_matches_liggghts_pair_strategy(case, tmp_path):
    # the pair-once kernel must reproduce LIGGGHTS just as well (one contact per particle:
    # the summation order is the same, so this is as tight as the owner kernel)
    deck, builder, nsteps, extra = CASES[case]
    frames = run_liggghts(deck, tmp_path, extra)
    compare_trajectory(builder(strategy="pair"), frames, nsteps)


@pytest.mark.liggghts
@needs_liggghts
@pytest.mark.parametrize("strategy", ["owner", "pair"])
def test_frictionless_runs_match_liggghts(strategy, tmp_path):
    """Friction 0 and damped (e 0.5-0.7): LIGGGHTS caps the tangential force to zero in
    every step, but the setup of each ``run`` evaluates without a history update, and
    there it damps the slip of the history-free contact (``-gammat vtr``): in this deck's
    eight runs the spins change only at the six run starts in contact (0.12-0.16 rad/s
    each, exactly 0 in between).  The reference solver's frictionless kernels (the normal
    force alone in run steps, the full law at setups; ``_fric`` is None here) must follow
    it step by step; a version that used the normal force alone at the setups too was
    0.14 off in force (of the run's largest force)."""
    frames = run_liggghts("in.frictionless_runs", tmp_path)
    assert max(frames) == 320
    # the pair's six setups in contact, and the wall contact's eight
    for atom, runs in ((0, list(range(0, 201, 40))), (2, list(range(0, 281, 40)))):
        spin = np.array([frames[s][atom, 10:13] for s in range(321)])
        kicked = np.flatnonzero(np.abs(np.diff(spin, axis=0)).max(axis=1) > 0)
        assert list(kicked) == runs  # the deck's premise
    sim = scene_frictionless_runs(strategy)
    assert sim._fric is None  # the frictionless kernels run
    compare_trajectory(sim, frames, 320, run_length=40)


@pytest.mark.liggghts
@needs_liggghts
def test_cohesion_holds_a_sphere_under_a_plane(tmp_path):
    # in.cohesion's sphere 3 starts at rest touching the plane z = 0.04 from below:
    # gravity pulls it away, cohesion (1.5e5 J/m^3: up to ~4x its weight) pulls it in.
    # In LIGGGHTS and in ours it must still touch after 6 ms, pulled in from its start
    # (overlap 1e-5 m; LIGGGHTS: 7.0e-5 m); without cohesion it falls free within
    # ~0.05 ms and is 1.7e-4 m below the plane after 6 ms (g t^2 / 2 less the push)
    frames = run_liggghts("in.cohesion", tmp_path, (("mesh.stl", write_ascii_stl(MESH_TRIANGLES)),))
    sim = scene_cohesion()
    sim.run(6000)
    for z in (frames[6000][2, 3], sim.positions[2, 2]):
        overlap = z + 0.005 - 0.04
        assert 2e-5 < overlap < 2.5e-4, overlap  # held: 0.4-5 % of the radius
    free = scene_cohesion(cohesion=None)
    free.run(6000)
    assert free.positions[2, 2] + 0.005 - 0.04 < -1e-4  # fell: a gap of at least 0.1 mm


def _measured_restitution(frame):
    """-(relative normal velocity after) / (before) of the three x-aligned pairs."""
    out = []
    for a in (0, 2, 4):
        v1, v2 = frame[a, 4], frame[a + 1, 4]
        out.append(-(v2 - v1) / (-0.5 - 0.5))
    return np.array(out)


@pytest.mark.liggghts
@needs_liggghts
def test_restitution_matches_liggghts(tmp_path):
    frames = run_liggghts("in.restitution", tmp_path)
    sim = scene_restitution()
    sim.run(2000)
    ours = state(sim)
    e_ours = _measured_restitution(ours)
    e_lig = _measured_restitution(frames[2000])
    print("restitution ours", e_ours, "LIGGGHTS", e_lig)
    # same formulas and operation order: the separation velocities agree to rounding
    np.testing.assert_allclose(e_ours, e_lig, rtol=1e-12, atol=0)
    # and the damping model of LIGGGHTS' Hertz law (gamma from betaeff with the
    # sqrt(5/6) factor) reproduces the nominal e: measured within 1 % at
    # dt = 5e-7 s (about 1/300 of the contact time, so discretisation adds < 0.1 %);
    # a wrong betaeff mapping would be off by > 10 %
    np.testing.assert_allclose(e_ours, [0.3, 0.6, 0.9], rtol=0.01)


# ----------------------------------------------------------------------------- moving meshes

PLATE = np.array([[[-0.03, -0.02, 0.0], [0.05, -0.02, 0.0], [0.05, 0.02, 0.0]],
                  [[-0.03, -0.02, 0.0], [0.05, 0.02, 0.0], [-0.03, 0.02, 0.0]]])
_XP = 0.0316  # 1.5 mm from sphere 2's surface: outside its first list (skin 1 mm)
PUSHER = np.array([[[_XP, -0.02, 0.0005], [_XP, 0.02, 0.0005], [_XP, 0.02, 0.03]],
                   [[_XP, -0.02, 0.0005], [_XP, 0.02, 0.03], [_XP, -0.02, 0.03]]])


@pytest.mark.liggghts
@needs_liggghts
def test_moving_mesh_matches_liggghts(tmp_path):
    """Spheres resting on a plate that slides (fix move/mesh linear), a pusher wall that
    comes in and hits one of them, then the plate re-fixed to go back, then rest.

    Checks the wall velocity in the contact (friction drags the spheres, the pusher
    kicks sphere 2), node positions X0 + v t per run, the setup evaluation with the
    old (zero) mesh velocity, and the list rebuild when a mesh moved skin/2 (without
    it the pusher would pass through sphere 2: it is not a candidate at the start).
    Tolerance RTOL as above: with the nodes moved step by step as the binary moves
    them (``X += v dt``), positions agree to 1.4e-16 of their range, forces to 6.2e-15
    (``X0 + v t``, what the manual says, read 2.4e-13 and 2.9e-10); a wrong wall
    velocity (e.g. the wall velocity left out of the tangential slip) is off by O(1).
    """
    frames = run_liggghts("in.moving_mesh", tmp_path,
                          (("plate.stl", write_ascii_stl(PLATE)), ("pusher.stl", write_ascii_stl(PUSHER))))
    sim = Simulation(1e-6, [0, 0, -9.81], [-0.05, -0.03, -0.01], [0.08, 0.03, 0.04], 0.001,
                     [5e7, 1e9], [0.3, 0.25], [[0.6, 0.5], [0.5, 0.6]], [[0.5, 0.4], [0.4, 0.5]])
    sim.add_particles([[0.0013, 0.0021, 0.004995], [0.0251, -0.0017, 0.004995]], zeros(2), zeros(2),
                      [0.005] * 2, [2500] * 2, [0, 0])
    plate, pusher = sim.add_mesh(PLATE, 1), sim.add_mesh(PUSHER, 1)
    ours = {}

    def run(nsteps):  # one LIGGGHTS `run nsteps`, compared at every step
        run_recorded(sim, nsteps, ours)

    sim.set_mesh_velocity(plate, [0.2, 0, 0])
    sim.set_mesh_velocity(pusher, [-0.5, 0, 0])
    run(4000)
    sim.set_mesh_velocity(plate, None)
    sim.set_mesh_velocity(pusher, None)
    sim.set_mesh_velocity(plate, [-0.1, 0, 0])
    run(2500)
    sim.set_mesh_velocity(plate, None)
    run(1000)
    assert max(frames) == 7500
    a, b = assert_runs_match(ours, frames)
    # the pusher really hit sphere 2, the plate really dragged sphere 1
    assert b[-1, 1, 4] < -0.5 and b[-1, 0, 1] > 0.0013
    # the nodes move step by step (X += v dt), as the binary's: 1e-16 of the range of
    # the positions against its dump, where X0 + v t read 2.4e-13
    x = PLATE[0].copy()
    for v, n in ((0.2, 4000), (-0.1, 2500)):
        for _ in range(n):
            x[:, 0] += v * 1e-6
    np.testing.assert_array_equal(sim.mesh_triangles[0], x)


#: force tolerance of test_rotating_mesh_matches_liggghts: a contact's first step (see there)
RTOL_ONSET = 1e-8


def drum_mantle(radius=0.02, length=0.04, sides=24):
    """(2 sides, 3, 3) triangles of a drum's mantle about the y axis: nodes at ``radius``
    (m) and angles -90 - 7.5 + 15 k degrees, so that a face's middle is lowest."""
    th = np.radians(-90.0 - 180.0 / sides + 360.0 / sides * np.arange(sides + 1))
    ring = np.stack([radius * np.cos(th), np.zeros_like(th), radius * np.sin(th)], axis=1)
    lo, hi = ring + [0, -length / 2, 0], ring + [0, length / 2, 0]
    tris = []
    for k in range(sides):
        tris.append([lo[k], lo[k + 1], hi[k + 1]])
        tris.append([lo[k], hi[k + 1], hi[k]])
    return np.array(tris)


def drum_spheres(radius=0.02, sides=24, r=0.004, overlap=5e-6):
    """Centres (3, 3) of in.rotating_mesh's spheres: on the lowest face's middle, in the
    crease at -67.5 degrees (touching both faces), and on the face centred at -120
    degrees 2 mm towards its edge at -112.5."""
    half = math.pi / sides
    d = radius * math.cos(half)  # axis to a face
    s2 = (d - r + overlap) / math.cos(half)
    a3 = math.radians(-120.0)
    n3 = np.array([-math.cos(a3), 0.0, -math.sin(a3)])  # inward normal of that face
    t3 = np.array([-math.sin(a3), 0.0, math.cos(a3)])   # along it, towards -112.5
    c3 = d * -n3 + 0.002 * t3 + (r - overlap) * n3
    return np.array([[0.0, -0.01, -(d - r + overlap)],
                     [s2 * math.cos(math.radians(-67.5)), 0.0, s2 * math.sin(math.radians(-67.5))],
                     [c3[0], 0.01, c3[2]]])


@pytest.mark.liggghts
@needs_liggghts
@pytest.mark.parametrize("strategy", ["owner", "pair"])
def test_rotating_mesh_matches_liggghts(strategy, tmp_path):
    """Three spheres in a turning drum (fix move/mesh rotate): on a face, in a crease
    (two contacts), near a face's edge; the drum turns (one turn in 0.5 s), is
    re-fixed turning the other way about a line 0.58 mm off its axis, then stops.

    Checks the node positions p + R(omega t)(X0 - p) from each run's setup, the node
    velocities omega a x (X - p) mixed at the contact point (face, edge and crease
    contacts: friction drags the spheres along the wall), normals that follow the
    rotation, and the list rebuilds as the nodes move skin/2.  Tolerance RTOL as the
    module says, except the force: ``RTOL_ONSET``.  Sphere 1 leaves the wall at
    step 574 and lands again at 2861, with its position 5.6e-16 m off LIGGGHTS'
    (rounding; positions agree to 1.1e-12 of their range over the run); that
    step's overlap is below one step's approach (~2e-8 m) and its force is the
    Coulomb cap mu Fn, so the rounding is 1e-7 of it, 3.4e-9 of the run's largest
    force, in that one step (the next step 1.8e-10).  Measured: a wall velocity
    taken at a triangle's first node (not mixed at the contact point) is off by
    0.8 of the range in v and f; normals left as at the list build, by 0.7 in f.
    """
    c = drum_spheres()
    frames = run_liggghts("in.rotating_mesh", tmp_path, (("drum.stl", write_ascii_stl(drum_mantle())),),
                          [(f"{a}{i + 1}", repr(float(c[i, j]))) for i in range(3)
                           for j, a in ((0, "x"), (2, "z"))])
    sim = Simulation(1e-6, [0, 0, -9.81], [-0.04, -0.03, -0.04], [0.04, 0.03, 0.04], 0.001,
                     [5e7, 1e9], [0.3, 0.25], [[0.6, 0.5], [0.5, 0.6]], [[0.5, 0.6], [0.6, 0.5]],
                     strategy=strategy)
    sim.add_particles(c, zeros(3), zeros(3), [0.004] * 3, [2500] * 3, [0] * 3)
    drum = sim.add_mesh(drum_mantle(), 1)
    ours = {}

    def run(nsteps):  # one LIGGGHTS `run nsteps`, compared at every step
        run_recorded(sim, nsteps, ours)

    sim.set_mesh_rotation(drum, [0, 0, 0], [0, 1, 0], 0.5)
    run(5000)
    sim.set_mesh_rotation(drum, [0.0005, 0, 0.0003], [0, -2, 0], 0.3)
    run(2000)
    sim.set_mesh_rotation(drum)
    run(1000)
    assert max(frames) == 8000
    _, b = assert_runs_match(ours, frames, {"f": RTOL_ONSET})
    # the drum really dragged the spheres: each turned about y (omega_y)
    assert np.all(np.abs(b[5000, :, 11]) > 1.0), b[5000, :, 11]


@pytest.mark.liggghts
@needs_liggghts
@pytest.mark.parametrize("strategy", ["owner", "pair"])
def test_oscillating_meshes_match_liggghts(strategy, tmp_path):
    """The drum of in.rotating_mesh swinging to and fro (fix move/mesh riggle) and a
    plate shaking (fix move/mesh wiggle) under two spheres: first 2 degrees about the
    axis and sideways, then re-fixed 1.5 degrees about a line off the axis the other
    way round and straight up and down at 25 g (the spheres leave the plate), then
    still.

    Checks the nodes moved step by step, as the binary does (riggle: turned each step
    by ``w dt``, ``w = omega alpha cos(omega t)``; wiggle: ``X += A omega cos(omega t)
    dt``), their velocities ``w a x (X - p)`` and ``A omega cos(omega t)`` in the
    contacts from a start at full speed, and the phase going on through a second
    run's setup under the same fixes.  Tolerances as test_rotating_mesh_matches_liggghts
    (``RTOL_ONSET`` for the forces: the largest error, 7.0e-10 of the run's largest
    force, is sphere 1's first step back on the drum after a flight, step 6301; the
    next step 2.4e-10).  Measured: positions 1.0e-14 of their range, velocities
    9.6e-12, spins 3.2e-11; the shaken spheres to 4.5e-16.  Nodes placed at ``X0 + A
    sin(omega t)`` (the formula of the manual) are 7.8e-6 off in x, the riggle
    turned by ``alpha sin(omega t)`` from the setup 0.29 of the force's range, the
    phase restarted at the second setup 3.4e-4 in x.
    """
    c = drum_spheres()
    plate = PLATE + [0.09, 0.0, 0.0]
    frames = run_liggghts("in.oscillating_mesh", tmp_path,
                          (("drum.stl", write_ascii_stl(drum_mantle())), ("plate.stl", write_ascii_stl(plate))),
                          [(f"{a}{i + 1}", repr(float(c[i, j]))) for i in range(3)
                           for j, a in ((0, "x"), (2, "z"))])
    sim = Simulation(1e-6, [0, 0, -9.81], [-0.04, -0.03, -0.04], [0.15, 0.03, 0.04], 0.001,
                     [5e7, 1e9], [0.3, 0.25], [[0.6, 0.5], [0.5, 0.6]], [[0.5, 0.6], [0.6, 0.5]],
                     strategy=strategy)
    sim.add_particles(np.vstack([c, [[0.0913, 0.0021, 0.004995], [0.1151, -0.0017, 0.004995]]]),
                      zeros(5), zeros(5), [0.004] * 3 + [0.005] * 2, [2500] * 5, [0] * 5)
    drum, shaker = sim.add_mesh(drum_mantle(), 1), sim.add_mesh(plate, 1)
    ours = {}
    sim.set_mesh_rotation(drum, [0, 0, 0], [0, 1, 0], 0.01, amplitude=2.0)
    sim.set_mesh_wiggle(shaker, [0.0002, 0, 0.000003], 0.004)
    run_recorded(sim, 2500, ours)
    run_recorded(sim, 1500, ours)  # the same fixes: a setup between, their phase goes on
    sim.set_mesh_rotation(drum, [0.0005, 0, 0.0003], [0, -2, 0], 0.006, amplitude=1.5)
    sim.set_mesh_wiggle(shaker, [0, 0, 0.0001], 0.004)
    run_recorded(sim, 2500, ours)
    sim.set_mesh_rotation(drum)
    sim.set_mesh_wiggle(shaker)
    run_recorded(sim, 1000, ours)
    assert max(frames) == 7500
    _, b = assert_runs_match(ours, frames, {"f": RTOL_ONSET})
    # the drum really swung the spheres (each spun about y), the shaker dragged its
    # spheres sideways and then threw them up
    assert np.all(np.abs(b[:4000, :3, 11]).max(axis=0) > 1.0), np.abs(b[:4000, :3, 11]).max(axis=0)
    assert np.all(np.abs(b[:4000, 3:, 4]).max(axis=0) > 0.02)  # 0.037 m/s
    assert np.all(b[-1, 3:, 3] > 0.0052), b[-1, 3:, 3]


# ----------------------------------------------------------------------------- contacts that end and start again

def scene_retouch(vd, strategy="owner", threads=1):
    sim = Simulation(2e-6, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.001, [5e6], [0.3], [[0.5]], [[0.5]],
                     strategy=strategy, threads=threads)
    sim.add_particles([[0.0, 0, 0], [0.0102, 0, 0], [0.0206, 0, 0], [0.0, 0.03, 0]],
                      [[0.05, 0, 0], [0, 0.02, 0], [-0.05, 0, 0], [vd, 0, 0]],
                      [[0, 0, 0], [0, 0, 5.0], [0, 0, 0], [0, 0, 0]],
                      [0.005] * 4, [2500] * 4, [0] * 4)
    return sim


@pytest.mark.liggghts
@needs_liggghts
@pytest.mark.parametrize("strategy", ["owner", "pair"])
@pytest.mark.parametrize("vd, builds", [
    (0.0, []),                                  # no rebuild at all
    (0.18846, [1327, 2654, 3981]),  # a rebuild at the very step 1-2 touch again
    (0.5, [500, 1000, 1501, 2002, 2502, 3002, 3502, 4002]),  # one while 1-2 are apart
])
def test_retouching_pair_matches_liggghts(vd, builds, strategy, tmp_path):
    """A pair that touched, separated and touches again (spheres 1-2: steps 2004-3341,
    apart 3342-3980, again from 3981) keeps its old shear history in LIGGGHTS-PUBLIC
    3.8.0 as long as the pair stays in the neighbour list: the history is not reset
    when the spheres separate.  A list rebuild while they are apart drops it (the
    granular list build carries history only for pairs touching at the build); one
    at the step they touch again carries it (the contact flag of a separated pair
    stays set).  Resetting on separation -- the earlier behaviour of our solver --
    is off by 1e-3 of the force range from step 3981 on (vd = 0 and 0.18846; the
    die-bed discrepancy of tests/test_diefill.py, where such a re-touch came out 7x
    LIGGGHTS' Coulomb-capped tangential force).  Tolerance RTOL as for the other decks;
    measured: 0 (bit-identical) for every quantity, both strategies.
    """
    frames = run_liggghts("in.retouch", tmp_path, variables=(("vd", vd),))
    assert max(frames) == 4200
    sim = scene_retouch(vd, strategy=strategy)
    seen = []
    sim.run(0)
    ours = [state(sim)]
    for _ in range(4200):
        nb = sim.neigh_builds
        sim.run(1, setup=False)
        if sim.neigh_builds != nb:
            seen.append(sim.step_count)
        ours.append(state(sim))
    assert seen == builds  # the scene does what the parameters say (as in LIGGGHTS' log)
    ref = np.array([frames[s] for s in range(4201)])
    gap = np.linalg.norm(ref[:, 0, 1:4] - ref[:, 1, 1:4], axis=1) - 0.01
    touching = np.nonzero(np.diff((gap < 0).astype(int)))[0] + 1
    assert list(touching) == [2004, 3342, 3981]  # touch, apart, touch again
    ours = np.array(ours)
    for name, cols in QUANTITIES.items():
        err = np.max(np.abs(ours[:, :, cols] - ref[:, :, cols])) / np.max(np.abs(ref[:, :, cols]))
        assert err < RTOL, f"{name}: relative error {err:.3e} exceeds {RTOL}"
