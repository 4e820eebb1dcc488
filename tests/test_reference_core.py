"""Physics and engineering properties of the reference solver (no LIGGGHTS needed).

Conservation and symmetry tests catch what golden files cannot; the
parallel tests check the determinism promises of the two strategies; the
error tests check that bad states fail loudly with a typed error.
"""
from __future__ import annotations

import os
from pathlib import Path

import numba
import numpy as np
import pytest

from reference_solver import Simulation, SimulationError
from reference_solver import errors as E
from reference_solver import sim as sim_module

BED = Path(__file__).parent / "data" / "reference" / "bed.npz"
TWO_THREADS = numba.config.NUMBA_NUM_THREADS >= 2


STATE = ("positions", "velocities", "omegas", "forces", "torques")


def assert_same_bits(a, b, fields=STATE):
    """``a`` and ``b`` (simulations) hold the same state to the bit."""
    for name in fields:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def zeros(n):
    return np.zeros((n, 3))


def two_body(e=0.6, mu=0.5, dt=2e-7, v=(1.5, -0.4, 0.2), w1=(30.0, 0.0, -80.0),
             w2=(0.0, 50.0, 0.0), strategy="owner", skin=0.001):
    sim = Simulation(dt, [0, 0, 0], [-0.05] * 3, [0.05] * 3, skin,
                     [5e7, 2e8], [0.25, 0.35], [[e, e], [e, e]], [[mu, mu], [mu, mu]],
                     strategy=strategy, overlap_fraction=0.1)
    sim.add_particles([[-0.0046, 0.0012, -0.0008], [0.0051, -0.0012, 0.0009]],
                      [list(v), [-0.8, 0.3, 0.0]], [list(w1), list(w2)],
                      [0.004, 0.006], [2500, 7800], [0, 1])
    return sim


def load_bed(strategy="owner", threads=1, rolling=True, seed=7, chunks_per_thread=1,
             frictionless=False):
    """The settled polydisperse bed of tests/data/reference/bed.npz, stirred with random
    velocities and spins so that contacts load, slide and open during the test
    (``frictionless``: every friction coefficient 0 and no rolling friction)."""
    data = np.load(BED)
    x, r = data["x"], data["radius"]
    lo, hi = data["box"]
    n = len(r)
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, 0.2, (n, 3))
    w = rng.normal(0.0, 20.0, (n, 3))
    types = (np.arange(n) % 2).astype(np.int64)  # two particle materials, type 2 = walls
    roll = ([[0.05, 0.08, 0.1], [0.08, 0.05, 0.1], [0.1, 0.1, 0.1]]
            if rolling and not frictionless else None)
    mu = np.array([[0.5, 0.4, 0.3], [0.4, 0.6, 0.3], [0.3, 0.3, 0.3]]) * (not frictionless)
    sim = Simulation(5e-6, [0, 0, -9.81], lo - 0.002, hi + 0.002, 0.3e-3,
                     [5e6, 8e6, 1e8], [0.3, 0.25, 0.3],
                     [[0.3, 0.4, 0.5], [0.4, 0.6, 0.5], [0.5, 0.5, 0.5]], mu,
                     rolling_friction=roll, strategy=strategy, threads=threads,
                     overlap_fraction=0.2, chunks_per_thread=chunks_per_thread)
    sim.add_particles(x, v, w, r, np.full(n, 2500.0), types)
    sim.add_box_sides(lo, hi, 2)
    a, b = lo[:2] - 0.001, hi[:2] + 0.001  # a mesh floor
    floor = np.array([[[a[0], a[1], 0.0], [b[0], a[1], 0.0], [b[0], b[1], 0.0]],
                      [[a[0], a[1], 0.0], [b[0], b[1], 0.0], [a[0], b[1], 0.0]]])
    sim.add_mesh(floor, 2)
    return sim


def box_mesh(lo, hi):
    """12 triangles of the closed box [lo, hi] (m)."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    c = np.array([[lo[0], lo[1], lo[2]], [hi[0], lo[1], lo[2]], [hi[0], hi[1], lo[2]], [lo[0], hi[1], lo[2]],
                  [lo[0], lo[1], hi[2]], [hi[0], lo[1], hi[2]], [hi[0], hi[1], hi[2]], [lo[0], hi[1], hi[2]]])
    quads = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    tris = []
    for a, b, cc, d in quads:
        tris.append([c[a], c[b], c[cc]])
        tris.append([c[a], c[cc], c[d]])
    return np.array(tris)


# ----------------------------------------------------------------------------- conservation

def test_momentum_conserved_in_oblique_frictional_impact():
    sim = two_body()
    p0 = (sim.masses[:, None] * sim.velocities).sum(axis=0)
    touched = False
    sim.run(0)
    for _ in range(25):
        sim.run(100, setup=False)
        touched |= bool(np.any(sim.forces != 0.0))
        p = (sim.masses[:, None] * sim.velocities).sum(axis=0)
        # pair forces are exact negatives; only m_i * (dtf/m_i * F) rounds: ~1e-16 per step
        np.testing.assert_allclose(p, p0, rtol=0, atol=1e-13 * np.abs(p0).max())
    assert touched
    # the impact really exchanged momentum (guards against a test that cannot fail)
    v = sim.velocities
    assert abs(v[0, 0] - 1.5) > 0.1


def test_momentum_conserved_with_pair_strategy():
    sim = two_body(strategy="pair")
    p0 = (sim.masses[:, None] * sim.velocities).sum(axis=0)
    sim.run(2500)
    p = (sim.masses[:, None] * sim.velocities).sum(axis=0)
    np.testing.assert_allclose(p, p0, rtol=0, atol=1e-13 * np.abs(p0).max())
    assert abs(sim.velocities[0, 0] - 1.5) > 0.1


def _elastic_energy_error(dt):
    # e = 1 -> betaeff = 0 (no damping); mu = 0 -> no friction; no spin
    sim = two_body(e=1.0, mu=0.0, dt=dt, w1=(0, 0, 0), w2=(0, 0, 0))
    ke0 = sim.kinetic_energy()
    nsteps = int(round(1.2e-3 / dt))  # approach + contact (~0.37 ms) + separation
    sim.run(nsteps)
    assert np.all(sim.forces == 0.0), "contact must be over"
    assert abs(sim.velocities[0, 0] - 1.5) > 0.1, "the spheres must have collided"
    return abs(sim.kinetic_energy() - ke0) / ke0


def test_kinetic_energy_conserved_in_elastic_frictionless_impact():
    err_coarse = _elastic_energy_error(1e-6)
    err_fine = _elastic_energy_error(5e-7)
    print("relative KE error after the impact:", err_coarse, err_fine)
    # velocity Verlet is symplectic: once the spheres separate the energy error is the
    # O(dt^2) integration error of the contact (~1e-7 here at dt = tc/370), not a drift;
    # a damping or friction term left switched on would cost > 1e-3
    assert err_coarse < 1e-5
    # second order: halving dt must cut the error by about 4 (accept >= 2.5)
    assert err_fine < err_coarse / 2.5 or err_fine < 1e-12


@pytest.mark.parametrize("e", [0.3, 0.6, 0.9])
def test_normal_restitution_matches_coefficient(e):
    sim = Simulation(5e-7, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.001, [2e8], [0.3], [[e]], [[0.5]])
    sim.add_particles([[-0.00505, 0, 0], [0.00505, 0, 0]], [[0.5, 0, 0], [-0.5, 0, 0]], zeros(2),
                      [0.005, 0.005], [2500, 2500], [0, 0])
    sim.run(2000)
    v = sim.velocities
    measured = (v[1, 0] - v[0, 0]) / 1.0
    # LIGGGHTS' Hertz damping (betaeff with the sqrt(5/6) factor) is calibrated to give
    # e; at dt = 1/300 of the contact time the discretisation adds < 0.1 % (1 % allowed)
    assert measured == pytest.approx(e, rel=0.01)


# A kernel variant (a compile of its own, 20-50 s cold on the project's VM) is one
# strategy with or without rolling friction, one particle type or several, one size or
# several (the argument types); walls, meshes and an outlet are run-time data.

def test_rolling_friction_none_equals_zero_coefficients():
    # the rolling-free kernel and the rolling kernel with rmu = 0 give the same bits
    a = load_bed(rolling=False)
    b = load_bed(rolling=False)
    b._roll = np.zeros_like(b.table[:, :, 0])
    a.run(40)
    b.run(40)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.omegas, b.omegas)


def test_rolling_friction_decelerates_rolling_sphere():
    def final_spin(rmu):
        roll = None if rmu is None else [[rmu, rmu], [rmu, rmu]]
        sim = Simulation(1e-6, [0, 0, -9.81], [-0.05, -0.05, -0.01], [0.1, 0.05, 0.05], 0.001,
                         [5e7, 1e9], [0.3, 0.25], [[0.5, 0.5], [0.5, 0.5]], [[0.5, 0.5], [0.5, 0.5]],
                         rolling_friction=roll)
        sim.add_particles([[0, 0, 0.004998]], [[0.3, 0, 0]], [[0, 60.0, 0]], [0.005], [2500], [0])
        sim.add_plane([0, 0, 0], [0, 0, 1], 1)
        sim.run(3000)
        return sim.omegas[0, 1], sim.velocities[0, 0]
    w0, v0 = final_spin(None)
    w1, v1 = final_spin(0.1)
    # pure rolling without rolling friction keeps its speed (2e-4 m/s: the sphere settles
    # 2 um into the plane at the start, which exchanges a little energy with the contact)
    assert v0 == pytest.approx(0.3, abs=2e-4)
    # the CDT torque rmu*kn*deltan*R slows it: dv = (5/7) rmu g t = 0.0021 m/s after 3 ms
    # with kn*deltan = m g on average; 30 %: the normal force oscillates about m g while
    # the sphere settles (no rolling torque would give dv ~ 0, far outside)
    assert 0.3 - v1 == pytest.approx(5 / 7 * 0.1 * 9.81 * 3e-3, rel=0.3)
    assert w1 < w0


# ----------------------------------------------------------------------------- parallel

@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
def test_owner_strategy_bit_identical_for_1_and_2_threads():
    one = load_bed(strategy="owner", threads=1)
    two = load_bed(strategy="owner", threads=2)
    one.run(150)
    two.run(150)
    assert one.neigh_builds > 1  # lists were rebuilt and particles re-sorted on the way
    np.testing.assert_array_equal(one.ids, two.ids)
    assert_same_bits(one, two)


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
def test_owner_strategy_bit_identical_with_dynamic_chunks():
    # 8 chunks per thread handed out dynamically (schedule(dynamic)) change who computes
    # what and when, never the bits
    static = load_bed(strategy="owner", threads=1)
    dynamic = load_bed(strategy="owner", threads=2, chunks_per_thread=8)
    static.run(150)
    dynamic.run(150)
    assert dynamic._nchunk == 16 and dynamic.neigh_builds > 1
    assert_same_bits(static, dynamic, STATE[:4])


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
@pytest.mark.parametrize("chunks_per_thread", [1, 8])
def test_pair_strategy_agrees_with_owner_to_rounding(chunks_per_thread):
    # 2 chunks, and 16 handed out dynamically (16 buffers summed per particle)
    owner = load_bed(strategy="owner", threads=1)
    pair2 = load_bed(strategy="pair", threads=2, chunks_per_thread=chunks_per_thread)
    owner.run(150)
    pair2.run(150)
    assert pair2._nchunk == 2 * chunks_per_thread and pair2.neigh_builds > 1
    assert not pair2._buf.any()  # the reduction leaves the buffers zero for the next step
    rmin = owner.radii.min()
    dx = np.abs(owner.positions - pair2.positions).max()
    dv = np.abs(owner.velocities - pair2.velocities).max()
    scale_v = np.abs(owner.velocities).max()
    print("pair vs owner after 150 steps: max |dx| / rmin =", dx / rmin, " max |dv| / vmax =", dv / scale_v)
    # only the order of the force sums differs (~1e-16 relative per step); over 150
    # steps of a dense bed this stays far below 1e-9 of a radius / of the velocity scale
    assert dx < 1e-9 * rmin
    assert dv < 1e-7 * scale_v
    # ... and the two runs really differ in rounding (the test is not vacuous)
    assert dv > 0.0


def skew_finish_split(sim):
    """Make every list build cut ``sim``'s finishing region (finish.py: boundary sums or
    buffer reduction, walls, integration) far from its balanced split: chunk c ends at
    (c+1)^4 / nchunk^4 of the particles."""
    rebuild = sim._rebuild

    def skewed():
        rebuild()
        b = sim._bounds_finish
        k = b.size - 1
        b[:] = np.round(b[-1] * (np.arange(k + 1) / k) ** 4).astype(np.int64)
    sim._rebuild = skewed


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
@pytest.mark.parametrize("strategy", ["owner", "pair"])
def test_finish_region_split_never_changes_the_bits(strategy):
    # every particle gets its boundary shares or buffer sums, its wall contacts and its
    # integration inside its own chunk of the finishing region, in the same order for
    # any cut: a cut far from the balanced one gives the same bits (for the pair strategy
    # too, whose pair chunks, and so its sums, stay the same)
    balanced = load_bed(strategy=strategy, threads=2)
    skewed = load_bed(strategy=strategy, threads=2)
    for sim in (balanced, skewed):
        sim._learn_rates = lambda: None  # splits from the lists alone, not from timings
    skew_finish_split(skewed)
    balanced.run(150)
    skewed.run(150)
    assert skewed.neigh_builds > 1
    # the two splits really differ (the test is not vacuous)
    assert not np.array_equal(balanced._bounds_finish, skewed._bounds_finish)
    np.testing.assert_array_equal(balanced._bounds_pair, skewed._bounds_pair)
    assert_same_bits(balanced, skewed)


def finish_wait(sim):
    """The share of the finishing region's thread time spent waiting for its last chunk,
    from :meth:`Simulation.parallel_profile`."""
    par = sim.parallel_profile()
    region = par["chunks"] * par["region_s"]["finish"]
    return (region - par["busy_s"]["finish"]) / region


def test_parallel_profile_one_chunk_is_busy_for_its_whole_region():
    # on one thread the region is the chunk: busy_s is the work, a hair below the region
    # (the region ends a few cycles after its chunk; a bed step takes ~100 us, so 5 % is
    # thousands of times that), and each region fits in the time of the compiled calls
    sim = load_bed(threads=1)
    assert sim.parallel_profile() is None  # nothing compiled ran yet
    sim.run(150)
    par = sim.parallel_profile()
    assert par["chunks"] == 1 and 0 < par["compiled_steps"] < 150  # steps after builds: Python
    for name in ("pair", "finish"):
        busy, region = par["busy_s"][name], par["region_s"][name]
        assert 0.95 * region <= busy <= region
    assert sum(par["region_s"].values()) <= par["calls_s"]


def test_boundary_share_counts_the_particles_a_later_chunk_names():
    # parallel_profile's boundary_share: the particles of a chunk that an entry of a later
    # chunk's lists also names (their sums finish after that chunk's pairs), here counted
    # straight from the lists and the pair split of the first build; exact (a count); on
    # one thread there is no later chunk and no boundary
    one = load_bed(threads=1)
    one.run(150)
    assert one.parallel_profile()["boundary_share"] == 0.0
    pair = load_bed(strategy="pair", threads=1)
    pair.run(150)
    assert pair.parallel_profile()["boundary_share"] is None  # the pair strategy has none
    if not TWO_THREADS:
        pytest.skip("needs 2 numba threads for a second chunk")
    sim = load_bed(threads=2)
    sim._learn_rates = lambda: None
    sim.run(0)  # the first list build and its split
    b, start = sim._bounds_pair, sim._nb_start
    later = slice(start[b[1]], start[b[2]])
    named = np.concatenate([sim._nb_owner[later], sim._nb_idx[later]])
    expected = np.unique(named[named < b[1]]).size / sim.n
    assert 0 < expected < 0.5  # a cut through a 3D bed, not the whole of it
    assert sim._bnd_splits == 1 and sim._bnd_sum == expected
    sim.run(150)
    share = sim.parallel_profile()["boundary_share"]
    assert sim._bnd_splits > 1 and 0 < share < 0.5


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
def test_parallel_profile_sees_a_skewed_split_as_waiting():
    # the loss budget's waiting term: a finishing split that gives chunk 0 one sixteenth
    # of the particles (skew_finish_split) leaves that thread idle for ~(15/16 - 1/16) of
    # the region, 0.47 of the two threads' time there at equal cost a particle (measured:
    # 0.44-0.45 in six runs, session 18); the split from the lists waits less (measured
    # 0.09-0.15 on this 1000-bead bed: its finishing regions are ~16 us a chunk, and the
    # lists' weights do not foresee them to 1 us).  0.3 leaves 0.14 below the skewed
    # figure for this VM's noise: with one eighth (0.36 typical since session 18's cheaper
    # boundary sums) a full test run once read 0.24
    balanced = load_bed(threads=2)
    skewed = load_bed(threads=2)
    for sim in (balanced, skewed):
        sim._learn_rates = lambda: None  # splits from the lists alone, not from timings
    skew_finish_split(skewed)
    balanced.run(150)
    skewed.run(150)
    assert finish_wait(skewed) > 0.3
    assert finish_wait(balanced) < finish_wait(skewed) - 0.05
    for sim in (balanced, skewed):
        par = sim.parallel_profile()
        for name in ("pair", "finish"):
            assert 0 < par["busy_s"][name] <= 2 * par["region_s"][name]


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
def test_splits_learn_which_chunk_ends_late():
    # Simulation._learn_rates: a chunk that ended late since the last list build gets
    # less work at the next one, in both regions, and in proportion.  The timings
    # here are made up (chunk 1 ended 1.5x as late per unit of work as chunk 0), so
    # that the expected rates are exact: relative 0.8 / 1.2, half-way from 1 / 1
    # (each interval weighs half) gives 0.9 / 1.1.
    sim = load_bed(strategy="owner", threads=2)
    sim.run(0)  # the first list build
    sim._rate[:] = 1.0
    work = sim._chunk_work.copy()
    assert work.min() > 0
    sim._bal[:] = 0
    sim._bal[:, 0] = np.round(1e6 * work[0] * [1.0, 1.5]).astype(np.int64)
    sim._bal[:, 1] = np.round(1e6 * work[1] * [1.0, 1.5]).astype(np.int64)
    sim._bal_steps = 100
    sim._rebuild()
    np.testing.assert_allclose(sim._rate, [[0.9, 1.1], [0.9, 1.1]], rtol=1e-9)
    # chunk 1 now gets ~0.9 / 1.1 of chunk 0's work (a whole particle of slack: the
    # cut falls at a particle)
    for region in (0, 1):
        w = sim._chunk_work[region]
        assert abs(w[1] / w[0] - 0.9 / 1.1) < 0.02, (region, w)
    # too short an interval teaches nothing
    sim._bal[:] = sim._bal[:] + 1
    sim._bal_steps = 5
    sim._rebuild()
    np.testing.assert_allclose(sim._rate, [[0.9, 1.1], [0.9, 1.1]], rtol=1e-9)
    # without a list build, after RESPLIT_STEPS compiled steps (a bed whose lists are
    # never rebuilt): the same made-up timings again move the rates on to 0.85 / 1.15
    # (half-way from 0.9 / 1.1 to 0.8 / 1.2), and the splits follow
    work = sim._chunk_work.copy()
    sim._bal[:] = 0
    sim._bal[:, 0] = np.round(1e6 * work[0] * [1.0, 1.5]).astype(np.int64)
    sim._bal[:, 1] = np.round(1e6 * work[1] * [1.0, 1.5]).astype(np.int64)
    sim._bal_steps = sim_module.RESPLIT_STEPS
    builds = sim.neigh_builds
    sim.run(2, setup=False)
    assert sim.neigh_builds == builds
    np.testing.assert_allclose(sim._rate, [[0.85, 1.15], [0.85, 1.15]], rtol=1e-9)
    for region in (0, 1):
        w = sim._chunk_work[region]
        assert abs(w[1] / w[0] - 0.85 / 1.15) < 0.02, (region, w)
    # and in a real run the compiled steps' timings reach it (the wiring works)
    sim._rate[:] = 1.0
    sim.run(150)
    assert sim.neigh_builds > 1 and not np.all(sim._rate == 1.0)
    assert np.all((sim._rate >= 0.5) & (sim._rate <= 2.0))


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
def test_learnt_splits_never_change_the_owner_bits(monkeypatch):
    # the owner strategy sums each particle's contacts in list order whatever the
    # chunks, so splits fed back from timings (here forced far off: one chunk rated 4x
    # as slow as the other) change the speed, never the trajectory: the same bits as
    # 1 thread
    one = load_bed(strategy="owner", threads=1)
    fed = load_bed(strategy="owner", threads=2)
    skews = ([[2.0, 0.5], [0.5, 2.0]], [[0.5, 2.0], [2.0, 0.5]])
    fed._learn_rates = lambda: None
    splits = []
    real = fed._set_splits

    def set_splits():
        # every split swaps the skews, so that each one cuts far from the last
        fed._rate[:] = skews[len(splits) % 2]
        splits.append(1)
        real()
    fed._set_splits = set_splits
    # cut anew every 30 compiled steps too, so that the split also changes between
    # two list builds (the rows, boundary particles and sums must follow)
    monkeypatch.setattr(sim_module, "RESPLIT_STEPS", 30)
    one.run(150)
    fed.run(150)
    assert fed.neigh_builds > 1 and len(splits) > fed.neigh_builds
    # the splits really are skewed: one chunk got ~1/4 of the other's pair work and
    # ~4x its finishing work
    w = fed._chunk_work
    assert min(w[0]) < 0.3 * max(w[0]) and min(w[1]) < 0.3 * max(w[1])
    assert_same_bits(one, fed)


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
@pytest.mark.parametrize("strategy", ["owner", "pair"])
def test_one_region_equals_two_regions(strategy, monkeypatch):
    # stepper.one_region runs a call's plain steps in one parallel region, the chunks
    # meeting at a barrier (sync.py) after the pair part and after the finishing part:
    # the same functions on the same splits as two regions a step, so the same bits,
    # through list builds (the calls end when one is due), resplits between builds,
    # and outlet events.  The choice of one region also reads the wait policy libgomp
    # started with (PASSIVE on busy cores); the barrier is correct under either, so
    # the test uses it whatever the policy.
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.setattr(sim_module, "RESPLIT_STEPS", 40)
    one = load_bed(strategy=strategy, threads=2)
    two = load_bed(strategy=strategy, threads=2)
    two.one_region = False
    one.run(300)
    two.run(300)
    assert (one.step_regions, two.step_regions) == (1, 2), one.step_regions_reason
    assert one.neigh_builds == two.neigh_builds > 1
    assert_same_bits(one, two)
    if strategy == "pair":
        return
    logs = []
    for threads, single in ((1, True), (2, True), (2, False)):
        sim, plug, _ = row_over_outlet(threads, single, stagger=0.002)  # 7 crossing times
        sim.remove_wall(plug)
        sim.run(12000)
        assert sim.step_regions == (1 if single else 2)
        logs.append(sim.discharge_log)
    assert len(logs[0]) == 7 and logs[0] == logs[1] == logs[2]  # 7 events, at the same steps


def _holds_array(t):
    """Whether numba type ``t`` is, or holds, an array."""
    if isinstance(t, numba.types.Array):
        return True
    if isinstance(t, numba.types.BaseTuple):
        return any(_holds_array(e) for e in t.types)
    return isinstance(t, numba.types.Optional) and _holds_array(t.type)


def _compiled_signatures(disp):
    """The signatures of ``disp`` compiled in this process and those numba's cache holds
    for its current source.  A kernel loaded from the cache does not compile its callees
    in this process, so with a warm cache a helper's dispatcher lists none of its own."""
    sigs = list(disp.nopython_signatures)
    cache_file = getattr(disp._cache, "_cache_file", None)
    if cache_file is not None:
        for key in cache_file._load_index():
            cres = disp._cache.load_overload(key[0], disp.targetctx)
            if cres is not None:
                sigs.append(cres.signature)
    return sigs


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
def test_step_loop_helpers_borrow_and_hand_back_no_array():
    # The step loop's serial helpers are compiled without reference counting
    # (reference_solver._jit.njit_borrow).  That is safe only while none of them
    # returns an array: its caller would later release a reference it was never
    # given, and free memory still in use.  Compile them all (both strategies, one
    # and two parallel regions a step, planes, a mesh, rolling friction) and check
    # the return type of every compiled signature, in this process or in numba's cache
    # (loaded from it, the kernels compile none of their callees here); and that the hot
    # ones do borrow (the test fails if a decorator goes back to plain njit).
    from reference_solver import _jit, finish, integrate, pair, stepper, sync, walls

    for strategy in ("owner", "pair"):
        for one_region in (True, False):
            sim = load_bed(strategy=strategy, threads=2)
            sim.one_region = one_region
            sim.run(60)
    borrowing = {}
    for module in (pair, walls, finish, integrate, stepper, sync):
        for name, obj in vars(module).items():
            if (isinstance(obj, numba.core.registry.CPUDispatcher)
                    and obj.targetoptions.get("_nrt") is False):
                borrowing[name] = obj
    hot = {"_flush_slots", "_flush_half", "owner_chunk", "half_chunk", "finish_chunk",
           "final_then_initial_range", "compute_batch_rolling", "_chunk_steps",
           "mesh_wall_range", "primitive_wall_range"}
    if _jit.HAS_BORROW:
        assert hot <= set(borrowing)
        # compiled above (or loaded with their callers from numba's cache)
        assert all(_compiled_signatures(borrowing[name]) for name in hot)
    t = numba.types
    assert _holds_array(t.float64[:]) and _holds_array(t.Tuple((t.int64, t.float64[:, :])))
    assert not _holds_array(t.int64) and not _holds_array(t.UniTuple(t.boolean, 2))
    for name, disp in borrowing.items():
        for sig in _compiled_signatures(disp):
            assert not _holds_array(sig.return_type), f"{name} returns {sig.return_type}"


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
def test_one_region_abandoned_when_its_threads_do_not_all_start(monkeypatch):
    # A spinning barrier waits forever if two chunks run one after the other on one
    # thread; numba given one thread for two chunks does exactly that.  sync.enter sees
    # that not every chunk started within ENTER_LIMIT cycles (shortened here), the region
    # is left before any work, and the steps run in two regions a step from then on:
    # the run neither hangs nor changes (the bits of 1 thread).
    if numba.threading_layer() != "omp":
        pytest.skip("one region is only chosen with numba's OpenMP layer")
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.setattr(sim_module, "ENTER_LIMIT", 5_000_000)
    one = load_bed(threads=1)
    one.run(150)
    starved = load_bed(threads=2)
    real = numba.set_num_threads
    monkeypatch.setattr(numba, "set_num_threads", lambda n: real(1))
    try:
        starved.run(150)
    finally:
        real(numba.config.NUMBA_NUM_THREADS)
    assert starved.step_regions == 2
    assert "did not all start" in starved.step_regions_reason
    assert_same_bits(one, starved)


@pytest.mark.parametrize("chunks_per_thread", [1, 4])
def test_warm_up_compiles_the_kernels_of_the_run_s_region_mode(chunks_per_thread, monkeypatch):
    # compile time is reported apart from the loop (compile_seconds): a run that falls
    # back to two regions a step (here: several chunks per thread; also busy cores, a
    # layer other than OpenMP) must call its two-region loop (stepper.drive) in the
    # warm-up, not first in its loop; a run in one region never calls it
    from reference_solver import stepper

    calls = []
    real = stepper.drive
    monkeypatch.setattr(stepper, "drive", lambda *a: calls.append(1) or real(*a))
    monkeypatch.setattr(sim_module, "_WARM_FEATURES", set())  # as in a fresh process
    sim = load_bed(threads=1, chunks_per_thread=chunks_per_thread)
    sim.run(0)  # the warm-up and the setup, no step
    fallback = chunks_per_thread > 1
    assert sim.step_regions == (2 if fallback else 1), sim.step_regions_reason
    assert bool(calls) == fallback


@pytest.mark.parametrize("scene", ["polydisperse bed", "one-size pair"])
def test_warm_up_calls_the_kernel_variant_the_run_calls(scene, monkeypatch):
    # the warm-up's tiny copy must have the scene's kernel variant (one particle type or
    # several, one size or several), or the run compiles its own kernels after the
    # warm-up, outside compile_seconds (it did for polydisperse scenes: the copy's two
    # spheres had one size)
    from reference_solver import stepper

    calls = []
    real = stepper.one_region
    monkeypatch.setattr(stepper, "one_region", lambda *a: calls.append(
        tuple(numba.typeof(v) for v in a)) or real(*a))
    monkeypatch.setattr(sim_module, "_WARM_FEATURES", set())  # as in a fresh process
    if scene == "polydisperse bed":
        sim = load_bed()
    else:
        sim = Simulation(5e-7, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.001, [2e8], [0.3],
                         [[0.5]], [[0.5]])
        sim.add_particles([[-0.00505, 0, 0], [0.00505, 0, 0]], [[0.5, 0, 0], [-0.5, 0, 0]],
                          zeros(2), [0.005, 0.005], [2500, 2500], [0, 0])
    sim._choose_regions()
    sim._warmup()
    warm = set(calls)
    calls.clear()
    sim.run(30)
    assert calls and set(calls) <= warm


def test_one_region_only_where_its_barrier_is_safe(monkeypatch):
    # where a spinning barrier could hang (a layer other than OpenMP may run two chunks
    # on one thread; so do several chunks per thread) or stall (workers told to sleep
    # because the cores are busy), two regions a step; one thread is always safe
    def regions(policy=None, layer="omp", **kw):
        if policy is None:
            monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
        else:
            monkeypatch.setenv("OMP_WAIT_POLICY", policy)
        monkeypatch.setattr(numba, "threading_layer", lambda: layer)
        sim = Simulation(1e-5, [0, 0, 0], [-1] * 3, [1] * 3, 0.001, [5e6], [0.3], [[0.5]],
                         [[0.5]], **kw)
        sim._choose_regions()
        assert (sim._sync is not None) == (sim.step_regions == 1)
        return sim.step_regions, sim.step_regions_reason
    assert regions(threads=2)[0] == 1
    assert regions(policy="active", threads=2)[0] == 1
    assert regions(policy="passive", threads=2) == (
        2, "OMP_WAIT_POLICY=PASSIVE (busy cores: spinning threads would stall)")
    assert regions(layer="tbb", threads=2) == (2, "numba's threading layer is tbb, not omp")
    if TWO_THREADS:
        assert regions(threads=2, chunks_per_thread=4)[1] == "several chunks per thread"
    assert regions(policy="passive", layer="tbb", threads=1)[0] == 1
    assert regions(threads=2, one_region=False) == (2, "one_region=False")


def test_owner_strategy_equals_pair_strategy_on_one_thread():
    # the owner strategy sums every particle's contacts in list order: with one chunk
    # these are exactly the pair strategy's additions into its one buffer, so the two
    # trajectories agree bit for bit (with more chunks only the pair strategy changes)
    owner = load_bed(strategy="owner", threads=1)
    pair1 = load_bed(strategy="pair", threads=1)
    owner.run(150)
    pair1.run(150)
    assert owner.neigh_builds > 1
    assert_same_bits(owner, pair1)


def test_one_run_equals_single_steps():
    """run(n) (fused final/initial integration between steps) gives the same bits as
    n calls of run(1, setup=False), for both strategies."""
    for strategy in ("owner", "pair"):
        a = load_bed(strategy=strategy)
        b = load_bed(strategy=strategy)
        a.run(60)
        b.run(0)
        for _ in range(60):
            b.run(1, setup=False)
        assert_same_bits(a, b, STATE[:4])


def test_history_survives_rebuilds_and_resorting():
    """A sticking, sliding-on-a-wall pair translating fast (lists rebuilt every few
    steps, particles re-sorted) must give the same bits as with a skin so large that
    the lists are never rebuilt."""
    def run(skin):
        sim = Simulation(1e-6, [0, 0, -9.81], [-1, -1, -0.05], [1, 1, 0.05], skin,
                         [5e7, 1e9], [0.3, 0.3], [[0.5, 0.5], [0.5, 0.5]], [[0.6, 0.4], [0.4, 0.4]],
                         rolling_friction=[[0.05, 0.05], [0.05, 0.05]])
        sim.add_particles([[0.0, 0.0, 0.004998], [0.009999, 0.0, 0.004998]],
                          [[20.0, 0.3, 0.0], [20.0, -0.3, 0.0]],
                          [[0.0, 50.0, 10.0], [0.0, 40.0, -10.0]], [0.005, 0.005], [2500, 2500], [0, 0])
        sim.add_plane([0, 0, 0], [0, 0, 1], 1)
        sim.add_mesh(np.array([[[-1, -1, 0.0], [1, -1, 0.0], [1, 1, 0.0]],
                               [[-1, -1, 0.0], [1, 1, 0.0], [-1, 1, 0.0]]]), 1)
        sim.run(800)
        return sim
    small, large = run(2e-4), run(0.5)
    assert small.neigh_builds > 50 and large.neigh_builds == 1
    assert np.all(small.forces[:, 0] != 0.0)  # contacts carry tangential forces
    assert_same_bits(small, large, ("positions", "omegas", "forces"))


# ----------------------------------------------------------------------------- walls

def test_no_leak_through_closed_box_mesh():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([0.03, 0.03, 0.03])
    sim = Simulation(2e-6, [0, 0, -9.81], lo - 0.01, hi + 0.01, 0.5e-3,
                     [5e7, 1e9], [0.3, 0.3], [[0.9, 0.9], [0.9, 0.9]], [[0.3, 0.3], [0.3, 0.3]],
                     overlap_fraction=0.2)
    rng = np.random.default_rng(3)
    g = (np.arange(4) + 0.5) * 0.0075
    x = np.array([[a, b, c] for a in g for b in g for c in g])
    n = len(x)
    r = rng.uniform(1.5e-3, 2.5e-3, n)
    v = rng.normal(0, 1.5, (n, 3))
    # a few fast particles aimed straight at an edge and at a corner of the box
    v[0] = [-3.0, -3.0, 0.0]
    v[-1] = [3.0, 3.0, 3.0]
    sim.add_particles(x, v, rng.normal(0, 100, (n, 3)), r, np.full(n, 2500.0), np.zeros(n, int))
    sim.add_mesh(box_mesh(lo, hi), 1)
    hits = 0
    for _ in range(30):
        sim.run(100, setup=False)
        p = sim.positions
        assert np.all(p > lo) and np.all(p < hi)
        # centres stay about a radius inside: overlaps with the stiff walls stay below
        # ~5 % of the radius at these speeds, so 0.8 R catches any leak or tunnelling
        depth = np.minimum(p - lo, hi - p).min(axis=1)
        assert np.all(depth > 0.8 * sim.radii)
        hits += int(np.sum(depth < sim.radii))
    assert hits > 0  # particles did hit the walls
    assert sim.n == n


def test_shared_edge_and_corner_push_once():
    """A sphere resting exactly on the shared diagonal / shared corner of two coplanar
    triangles feels the same force as on a single plane (pushed once, not twice)."""
    square = np.array([[[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0]],
                       [[-0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]])
    for where in ([0.0, 0.0], [0.05, 0.05], [-0.1, -0.1]):
        forces = []
        for use_mesh in (False, True):
            sim = Simulation(1e-6, [0, 0, -9.81], [-0.2, -0.2, -0.05], [0.2, 0.2, 0.05], 0.001,
                             [5e7, 1e9], [0.3, 0.3], [[0.5, 0.5], [0.5, 0.5]], [[0.5, 0.5], [0.5, 0.5]])
            sim.add_particles([[where[0], where[1], 0.00499]], [[0.2, 0.1, 0.0]], [[0, 0, 5.0]],
                              [0.005], [2500], [0])
            if use_mesh:
                sim.add_mesh(square, 1)
            else:
                sim.add_plane([0, 0, 0], [0, 0, 1], 1)
            sim.run(50)
            forces.append(sim.forces[0])
        # at the corner the mesh ends (vertex contact, the sphere centre sits over the
        # corner point), so only the normal force is comparable, to 0.1 %: the contact
        # normal tilts by < 1e-3 rad as the sphere drifts off the corner; a doubled
        # contact would double it.  Elsewhere (face, shared diagonal) the mesh is a plane:
        # same formulas, only the closest-point rounding differs (1e-9)
        if where == [-0.1, -0.1]:
            assert forces[1][2] == pytest.approx(forces[0][2], rel=1e-3)
        else:
            np.testing.assert_allclose(forces[1], forces[0], rtol=1e-9)


def test_compiled_steps_equal_python_steps():
    """Plain steps run compiled (stepper.drive); a callback on every step keeps every step
    in Python.  Both give the same bits, through list rebuilds and outlet events."""
    for strategy in ("owner", "pair"):
        a = load_bed(strategy=strategy)
        b = load_bed(strategy=strategy)
        a.run(400)
        b.run(400, callback=lambda sim: None, every=1)
        assert a.neigh_builds == b.neigh_builds >= 2  # the stirred bed rebuilds
        for name in ("positions", "velocities", "omegas", "forces"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    runs = []
    for every in (0, 1):
        sim = Simulation(1e-5, [0, 0, -9.81], [-0.05, -0.05, -0.2], [0.05, 0.05, 0.05], 0.001,
                         [5e6, 1e9], [0.3, 0.3], [[0.5, 0.5], [0.5, 0.5]],
                         [[0.5, 0.5], [0.5, 0.5]])
        x = np.array([[i * 0.011, 0.0, 0.005 + 0.002 * i] for i in range(-3, 4)])
        sim.add_particles(x, zeros(7), zeros(7), [0.005] * 7, [2500] * 7, [0] * 7)
        sim.set_outlet(-0.05)
        sim.run(12000, callback=(lambda s: None) if every else None, every=every)
        runs.append(sim)
    assert runs[0].discharged[1] == 7  # every sphere went through the outlet (7 events)
    assert runs[0].discharge_log == runs[1].discharge_log


def turning_drum(strategy="owner", threads=1):
    """Twelve spheres in a 24-sided drum mantle (radius 20 mm, about y) that turns one way
    (one turn in 0.2 s), then the other about a line off its axis; a plate under the
    drum slides +x.  The drum's nodes move skin/2 every ~160 steps."""
    th = np.radians(-97.5 + 15.0 * np.arange(25))
    ring = np.stack([0.02 * np.cos(th), np.zeros(25), 0.02 * np.sin(th)], axis=1)
    lo, hi = ring + [0, -0.02, 0], ring + [0, 0.02, 0]
    mantle = np.array([t for k in range(24) for t in ([lo[k], lo[k + 1], hi[k + 1]],
                                                      [lo[k], hi[k + 1], hi[k]])])
    plate = np.array([[[-0.03, -0.02, -0.025], [0.03, -0.02, -0.025], [0.03, 0.02, -0.025]],
                      [[-0.03, -0.02, -0.025], [0.03, 0.02, -0.025], [-0.03, 0.02, -0.025]]])
    sim = Simulation(5e-6, [0, 0, -9.81], [-0.04, -0.03, -0.04], [0.04, 0.03, 0.04], 0.001,
                     [5e7, 1e9], [0.3, 0.25], [[0.6, 0.5], [0.5, 0.6]], [[0.5, 0.6], [0.6, 0.5]],
                     strategy=strategy, threads=threads)
    rng = np.random.default_rng(5)
    x = np.column_stack([np.repeat([-0.003, 0.003], 6), np.tile(np.linspace(-0.015, 0.015, 6), 2),
                         rng.uniform(-0.0165, -0.016, 12)])
    sim.add_particles(x, zeros(12), zeros(12), [0.002] * 12, [2500] * 12, [0] * 12)
    drum, slide = sim.add_mesh(mantle, 1), sim.add_mesh(plate, 1)
    return sim, drum, slide


@pytest.mark.parametrize("strategy, threads", [("owner", 1), ("pair", 1), ("owner", 2)])
def test_compiled_steps_move_meshes_as_python_steps(strategy, threads):
    """With meshes that turn and slide, then swing and shake (fix move/mesh rotate,
    linear, riggle, wiggle), the compiled steps (stepper.drive / one_region, which move the meshes themselves) and the Python
    path's single steps give the same bits, through the lists rebuilt as the nodes
    move skin/2."""
    sims = []
    for every in (0, 1):
        sim, drum, slide = turning_drum(strategy, threads)
        cb = (lambda s: None) if every else None
        sim.run(1500, callback=cb, every=every)  # the spheres fall in
        sim.set_mesh_rotation(drum, [0, 0, 0], [0, 1, 0], 0.2)
        sim.set_mesh_velocity(slide, [0.3, 0, 0])
        sim.run(4000, callback=cb, every=every)
        sim.set_mesh_rotation(drum, [0.001, 0, -0.0005], [0, -1, 0.2], 0.15)
        sim.run(3000, callback=cb, every=every)
        # then to and fro (riggle, wiggle), over two runs: the nodes move step by step
        sim.set_mesh_rotation(drum, [0.001, 0, -0.0005], [0, 1, 0], 0.02, amplitude=10.0)
        sim.set_mesh_wiggle(slide, [0.001, 0, 0.0005], 0.01)
        sim.run(2000, callback=cb, every=every)
        sim.run(1500, callback=cb, every=every)
        sims.append(sim)
    a, b = sims
    assert a.neigh_builds == b.neigh_builds >= 40
    np.testing.assert_array_equal(a.mesh_triangles, b.mesh_triangles)
    for name in ("positions", "velocities", "omegas", "forces"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # the drum dragged the spheres: they spin about y
    assert np.abs(a.omegas[:, 1]).max() > 1.0


def row_over_outlet(threads=1, one_region=True, stagger=0.0):
    """Seven spheres in a row on a plug (a plane; sphere i ``i * stagger`` m higher) and an
    outlet 5 cm below.  Returns the simulation, the plug's wall id and the particle ids."""
    sim = Simulation(1e-5, [0, 0, -9.81], [-0.05, -0.05, -0.2], [0.05, 0.05, 0.05], 0.001,
                     [5e6, 1e9], [0.3, 0.3], [[0.5, 0.5], [0.5, 0.5]], [[0.5, 0.5], [0.5, 0.5]],
                     threads=threads, one_region=one_region)
    x = np.array([[i * 0.011, 0.0, 0.005 + stagger * (i + 3)] for i in range(-3, 4)])
    ids = sim.add_particles(x, zeros(7), zeros(7), [0.005] * 7, [2500] * 7, [0] * 7)
    plug = sim.add_plane([0, 0, 0], [0, 0, 1], 1)
    sim.set_outlet(-0.05)
    return sim, plug, ids


def test_remove_wall_and_outlet_discharge():
    """Particles rest on a plug; removing it lets them fall through an outlet where they
    are counted (mass, count) and deleted."""
    sim, plug, ids = row_over_outlet()
    sim.run(2000)
    assert sim.n == 7 and sim.discharged == (0.0, 0)
    assert np.all(sim.positions[:, 2] > 0.004)
    sim.remove_wall(plug)
    sim.run(20000)
    mass_out, count_out = sim.discharged
    assert count_out == 7 and sim.n == 0
    # a sum of 7 identical masses: exact up to the rounding of the sum
    assert mass_out == pytest.approx(7 * 4 / 3 * np.pi * 0.005 ** 3 * 2500, rel=1e-12)
    t_fall = np.sqrt(2 * 0.055 / 9.81)  # centres fall from z = 0.005 to the outlet at -0.05 m
    times = [t for t, _, _ in sim.discharge_log]
    # plug removed at t = 0.02 s; free fall (air-free, contacts between the row's
    # spheres do not act vertically), so the first crossing time is known to ~1 step
    assert times[0] == pytest.approx(0.02 + t_fall, abs=2e-4)
    assert len(ids) == 7


# ----------------------------------------------------------------------------- errors

def test_nan_raises_simulation_error_with_particle_id():
    sim = two_body()
    sim.run(5)
    sim._v[1, 0] = np.nan  # corrupt one particle's state
    with pytest.raises(SimulationError) as info:
        sim.run(1, setup=False)
    err = info.value
    assert err.code == E.NONFINITE
    assert err.particle_id == int(sim._pid[1])
    assert err.step == 6 and err.time == pytest.approx(6 * 2e-7)  # time = step * dt
    with pytest.raises(SimulationError):  # a failed simulation stays failed
        sim.run(1)


def test_too_large_dt_raises_overlap_error():
    sim = Simulation(2e-4, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.01, [5e7], [0.3], [[0.6]], [[0.5]])
    # 3 m/s each at dt = 2e-4 s: 1.2 mm closer per step, i.e. >= 5 % overlap at once
    sim.add_particles([[-0.0051, 0, 0], [0.0051, 0, 0]], [[3.0, 0, 0], [-3.0, 0, 0]], zeros(2),
                      [0.005, 0.005], [2500, 2500], [0, 0])
    with pytest.raises(SimulationError) as info:
        sim.run(100)
    assert info.value.code == E.OVERLAP_PAIR
    assert info.value.particle_id in (1, 2)
    assert info.value.detail > 0.05


def test_overlap_fraction_is_a_parameter():
    def run(frac):
        sim = Simulation(2e-4, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.01, [5e7], [0.3], [[0.6]], [[0.5]],
                         overlap_fraction=frac)
        sim.add_particles([[-0.0051, 0, 0], [0.0051, 0, 0]], [[0.3, 0, 0], [-0.3, 0, 0]], zeros(2),
                          [0.005, 0.005], [2500, 2500], [0, 0])
        sim.run(20)
    run(0.5)  # a generous limit lets the coarse impact through
    with pytest.raises(SimulationError):
        run(0.01)


def test_wall_overlap_and_leaving_domain_raise():
    sim = Simulation(1e-4, [0, 0, -9.81], [-0.05] * 3, [0.05] * 3, 0.02, [5e7, 1e9], [0.3, 0.3],
                     [[0.6, 0.6], [0.6, 0.6]], [[0.5, 0.5], [0.5, 0.5]])
    sim.add_particles([[0, 0, 0.0052]], [[0, 0, -5.0]], zeros(1), [0.005], [2500], [0])
    sim.add_plane([0, 0, 0], [0, 0, 1], 1)
    with pytest.raises(SimulationError) as info:
        sim.run(50)
    assert info.value.code == E.OVERLAP_WALL and info.value.particle_id == 1

    sim = Simulation(1e-4, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.01, [5e7], [0.3], [[0.6]], [[0.5]])
    sim.add_particles([[0.04025, 0, 0]], [[5.0, 0, 0]], zeros(1), [0.005], [2500], [0])
    with pytest.raises(SimulationError) as info:
        sim.run(100)
    assert info.value.code == E.LEFT_DOMAIN and info.value.step == 20  # x = 0.05025 > 0.05


def test_lost_ignore_deletes_particles_that_leave():
    # LIGGGHTS' `thermo_modify lost ignore` (what the decks say): the leaver is gone, the
    # others go on exactly as without it (it touches nobody)
    def build(lost):
        sim = Simulation(1e-4, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.01, [5e7], [0.3], [[0.6]], [[0.5]],
                         lost=lost)
        sim.add_particles([[0.04025, 0, 0], [-0.02, 0, 0]], [[5.0, 0, 0], [0.3, 0.1, 0]], zeros(2),
                          [0.005, 0.005], [2500, 2500], [0, 0])
        return sim

    sim = build("ignore")
    sim.run(100)
    assert sim.n == 1 and sim.lost_count == 1 and list(sim.ids) == [2]
    # the free particle's path is the one it has alone (100 summed drifts: rounding 1e-15 m)
    np.testing.assert_allclose(sim.positions[0], [-0.02 + 100 * 1e-4 * 0.3, 100 * 1e-4 * 0.1, 0.0],
                               rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="lost"):
        Simulation(1e-4, [0, 0, 0], [-0.05] * 3, [0.05] * 3, 0.01, [5e7], [0.3], [[0.6]], [[0.5]],
                   lost="drop")


def test_crossing_a_mesh_raises():
    # huge skin so that the per-step displacement guard does not fire first
    sim = Simulation(1e-4, [0, 0, 0], [-0.5] * 3, [0.5] * 3, 0.5, [5e7, 1e9], [0.3, 0.3],
                     [[0.6, 0.6], [0.6, 0.6]], [[0.5, 0.5], [0.5, 0.5]], overlap_fraction=10.0)
    sim.add_particles([[0, 0, 0.02]], [[0, 0, -300.0]], zeros(1), [0.005], [2500], [0])
    sim.add_mesh(np.array([[[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.0, 0.1, 0.0]]]), 1)
    with pytest.raises(SimulationError) as info:
        sim.run(5)
    assert info.value.code == E.CROSSED_WALL and info.value.particle_id == 1


@pytest.mark.parametrize("wall", ["plane", "cylinder"])
def test_crossing_a_primitive_wall_raises(wall):
    # the crossing test only runs where the step can reach the surface (walls.py); a step
    # of 30 mm through a plane or a cylinder's surface must still be caught
    sim = Simulation(1e-4, [0, 0, 0], [-0.5] * 3, [0.5] * 3, 0.5, [5e7, 1e9], [0.3, 0.3],
                     [[0.6, 0.6], [0.6, 0.6]], [[0.5, 0.5], [0.5, 0.5]], overlap_fraction=10.0)
    if wall == "plane":
        sim.add_particles([[0, 0, 0.02]], [[0, 0, -300.0]], zeros(1), [0.005], [2500], [0])
        sim.add_plane([0, 0, 0], [0, 0, 1], 1)
    else:
        sim.add_particles([[0.04, 0, 0]], [[300.0, 0, 0]], zeros(1), [0.005], [2500], [0])
        sim.add_cylinder("z", [0.0, 0.0], 0.05, 1)
    with pytest.raises(SimulationError) as info:
        sim.run(5)
    assert info.value.code == E.CROSSED_WALL and info.value.particle_id == 1


def test_moving_too_far_in_one_step_raises():
    sim = Simulation(1e-4, [0, 0, 0], [-0.5] * 3, [0.5] * 3, 0.001, [5e7], [0.3], [[0.6]], [[0.5]])
    sim.add_particles([[0, 0, 0]], [[30.0, 0, 0]], zeros(1), [0.005], [2500], [0])
    with pytest.raises(SimulationError) as info:
        sim.run(2)
    assert info.value.code == E.MOVED_TOO_FAR


def test_invalid_input_is_rejected():
    args = (1e-6, [0, 0, 0], [-1] * 3, [1] * 3, 0.001)
    with pytest.raises(ValueError, match="youngs"):
        Simulation(*args, [1e6], [0.3], [[0.5]], [[0.5]])
    with pytest.raises(ValueError, match="restitution"):
        Simulation(*args, [5e6], [0.3], [[0.01]], [[0.5]])
    with pytest.raises(ValueError, match="strategy"):
        Simulation(*args, [5e6], [0.3], [[0.5]], [[0.5]], strategy="magic")
    sim = Simulation(*args, [5e6], [0.3], [[0.5]], [[0.5]])
    with pytest.raises(ValueError, match="ptype"):
        sim.add_particles([[0, 0, 0]], zeros(1), zeros(1), [0.001], [1000], [1])
    with pytest.raises(ValueError, match="axis-aligned"):
        sim.add_plane([0, 0, 0], [1, 1, 0], 0)


def test_api_surface():
    sim = two_body()
    sim.run(10)
    assert set(sim.timers) == {"pair", "walls", "neigh", "integrate", "output", "other"}
    assert sim.compile_seconds >= 0.0
    assert sim.step_count == 10 and sim.time == pytest.approx(10 * 2e-7)  # step * dt
    assert sim.n == 2 and list(sim.ids) == [1, 2]
    assert sim.positions.shape == (2, 3) and sim.torques.shape == (2, 3)
    assert sim.types.tolist() == [0, 1]
    # 4 pi/3 r^3 rho; only the operation order differs from LIGGGHTS' set.cpp (1e-15)
    assert sim.masses[0] == pytest.approx(4 / 3 * np.pi * 0.004 ** 3 * 2500, rel=1e-14)
    ke = 0.5 * np.sum(sim.masses * np.sum(sim.velocities ** 2, axis=1))
    assert sim.kinetic_energy() == pytest.approx(ke, rel=1e-14)  # summation order only


# ----------------------------------------------------------------------------- kernels

@pytest.mark.parametrize("update", [True, False])
def test_simd_batch_equals_scalar_contact_law(update):
    """The vectorised batch evaluation (pair kernels) gives exactly the bits of the
    scalar, line-by-line LIGGGHTS transcription in contact.hertz_history_pair,
    including sliding (Coulomb-capped), sticking and zero-shear contacts, and the
    CDT rolling torque."""
    from reference_solver import pair as P
    from reference_solver.contact import cdt_rolling_torque_pair, hertz_history_pair
    rng = np.random.default_rng(5)
    B = P.BATCH
    S = np.zeros(P.NROW * B)
    row = lambda r: slice(r * B, (r + 1) * B)  # noqa: E731
    ri = rng.uniform(1e-3, 2e-3, B)
    rj = rng.uniform(1e-3, 2e-3, B)
    d = rng.normal(size=(B, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    d *= ((ri + rj) * rng.uniform(0.95, 0.9999, B))[:, None]
    S[row(P.R_DX)], S[row(P.R_DY)], S[row(P.R_DZ)] = d.T
    S[row(P.R_RSQ)] = (d * d).sum(axis=1)
    S[row(P.R_RI)], S[row(P.R_RJ)] = ri, rj
    S[row(P.R_MI)], S[row(P.R_MJ)] = rng.uniform(1e-5, 1e-4, (2, B))
    vel = rng.normal(0, 0.5, (B, 3))
    S[row(P.R_VR1)], S[row(P.R_VR2)], S[row(P.R_VR3)] = vel.T
    w = rng.normal(0, 50, (B, 6))
    w[:8] = 0.0  # no relative spin: the rolling term must vanish exactly
    for col, r in enumerate((P.R_WIX, P.R_WIY, P.R_WIZ, P.R_WJX, P.R_WJY, P.R_WJZ)):
        S[row(r)] = w[:, col]
    S[row(P.R_KN)], S[row(P.R_SN)], S[row(P.R_ST)] = 1e7, 2e7, 1.5e7
    S[row(P.R_G)] = rng.uniform(0.0, 0.5, B)
    S[row(P.R_MU)] = rng.uniform(0.0, 0.8, B)
    S[row(P.R_RMU)] = rng.uniform(0.0, 0.2, B)
    shear = rng.normal(0, 2e-5, (B, 3))
    shear[8:16] = 0.0  # zero history (Coulomb test with |s| = 0)
    S[row(P.R_S0)], S[row(P.R_S1)], S[row(P.R_S2)] = shear.T
    for rolling in (False, True):
        T = S.copy()
        (P.compute_batch_rolling if rolling else P.compute_batch_plain)(T, 1e-6, update)
        for m in range(B):
            hist = shear[m:m + 1].copy()
            res = hertz_history_pair(*d[m], S[P.R_RSQ * B + m], ri[m], rj[m],
                                     S[P.R_MI * B + m], S[P.R_MJ * B + m], *vel[m], 0.0, 0.0, 0.0,
                                     *w[m], 1e7, 2e7, 1.5e7, S[P.R_G * B + m], S[P.R_MU * B + m],
                                     hist, 0, update, 1e-6)
            tp = np.array(res[3:6])
            tq = np.array(res[6:9])
            if rolling:
                a = np.array(cdt_rolling_torque_pair(*w[m], S[P.R_RMU * B + m], res[10], res[9],
                                                     ri[m], rj[m], res[11], res[12], res[13]))
                tp, tq = tp - a, tq + a
            got = [T[r * B + m] for r in (P.R_FX, P.R_FY, P.R_FZ)]
            assert got == list(res[0:3])
            assert [T[r * B + m] for r in (P.R_TPX, P.R_TPY, P.R_TPZ)] == list(tp)
            assert [T[r * B + m] for r in (P.R_TQX, P.R_TQY, P.R_TQZ)] == list(tq)
            assert [T[r * B + m] for r in (P.R_N0, P.R_N1, P.R_N2)] == list(hist[0])
    # the inputs cover both Coulomb branches (elastic-force proxy of the cap test)
    rsq = (d * d).sum(axis=1)
    deltan = ri + rj - np.sqrt(rsq)
    sq = np.sqrt(ri * rj / (ri + rj) * deltan)
    sliding = 1.5e7 * sq * np.linalg.norm(shear, axis=1) > S[row(P.R_MU)] * 1e7 * sq * deltan
    assert 0 < sliding.sum() < B - 8


def assert_normal_law_is_the_full_law_s(S, row, forces, deltan, torques, nzero, lean, full):
    """The frictionless batch law ``lean(T, coh)`` against the full law ``full(T, update,
    coh)`` at friction 0 on copies of the scratch ``S`` (whose first ``nzero`` columns have
    zero history), with and without cohesion: with the history updated the same forces
    (rows ``forces``) and overlaps (row ``deltan``) in every column, and the full law's
    torques (the ``torques`` slice) signed zeros; in the setup form (no update) other
    forces exactly on the zero-history columns.  Returns what ``lean`` returned, per
    cohesion case (the pair law's overlap counts, which ``full`` must return too)."""
    said = []
    for coh in (None, True):
        lean_s = S.copy()
        counted = lean(lean_s, coh)
        said.append(counted)
        ncol = lean_s[row(deltan)].size
        for update, same in ((True, ncol), (False, ncol - nzero)):
            full_s = S.copy()
            assert full(full_s, update, coh) == counted
            equal = np.all([lean_s[row(r)] == full_s[row(r)] for r in forces], axis=0)
            assert equal.sum() == same, (coh, update, np.flatnonzero(~equal))
            assert np.array_equal(lean_s[row(deltan)], full_s[row(deltan)])
            if update:  # the full law's tangential force and torques are (signed) zeros
                assert not np.any(full_s[torques])
            else:
                assert not np.any(equal[:nzero])
    return said


def test_frictionless_batch_gives_the_full_law_s_forces_in_run_steps():
    """pair.compute_batch_normal (a frictionless run step: the normal force alone) gives
    the forces and overlaps of the full law with friction 0 to the bit, for sliding
    contacts, contacts with zero history and contacts with spin; and in the setup
    evaluation (no history update) the full law differs on the zero-history contacts
    (LIGGGHTS damps their tangential slip there), which is why the setup keeps it."""
    from reference_solver import pair as P
    rng = np.random.default_rng(17)
    B = P.BATCH
    row = lambda r: slice(r * B, (r + 1) * B)  # noqa: E731
    S = np.zeros(P.NROW * B)
    ri = rng.uniform(1e-3, 2e-3, B)
    rj = rng.uniform(1e-3, 2e-3, B)
    d = rng.normal(size=(B, 3))
    d *= ((ri + rj) * rng.uniform(0.95, 0.9999, B) / np.linalg.norm(d, axis=1))[:, None]
    S[row(P.R_DX)], S[row(P.R_DY)], S[row(P.R_DZ)] = d.T
    S[row(P.R_RSQ)] = (d * d).sum(axis=1)
    S[row(P.R_RI)], S[row(P.R_RJ)] = ri, rj
    S[row(P.R_MI)], S[row(P.R_MJ)] = rng.uniform(1e-5, 1e-4, (2, B))
    S[row(P.R_VR1)], S[row(P.R_VR2)], S[row(P.R_VR3)] = rng.normal(0, 0.5, (B, 3)).T
    for r in (P.R_WIX, P.R_WIY, P.R_WIZ, P.R_WJX, P.R_WJY, P.R_WJZ):
        S[row(r)] = rng.normal(0, 50, B)
    S[row(P.R_KN)], S[row(P.R_SN)], S[row(P.R_ST)] = 1e7, 2e7, 1.5e7
    S[row(P.R_G)] = rng.uniform(0.1, 0.5, B)  # damped: -2 sqrt(5/6) betaeff > 0
    S[row(P.R_MU)] = 0.0
    S[row(P.R_COH)] = rng.uniform(0.0, 1e5, B)
    shear = rng.normal(0, 2e-5, (B, 3))
    shear[:16] = 0.0  # zero history: a new contact
    S[row(P.R_S0)], S[row(P.R_S1)], S[row(P.R_S2)] = shear.T
    overlaps = assert_normal_law_is_the_full_law_s(
        S, row, (P.R_FX, P.R_FY, P.R_FZ), P.R_DELTAN, slice(P.R_TPX * B, (P.R_TQZ + 1) * B), 16,
        lambda T, coh: P.compute_batch_normal(T, B, 0.05, None, None, coh),
        lambda T, update, coh: P.compute_batch_plain(T, 1e-6, update, B, 0.05, None, None, coh))
    assert all(0 < over < B for over in overlaps)  # the overlap check sees some columns beyond 5 %


def wall_contacts(rng):
    """A wall scratch (walls.WBATCH columns) of touching contacts with random overlaps,
    normals, masses and velocities: ``(S, row, ri, dist, d)``, ``row(r)`` the slice of row r."""
    from reference_solver import walls as W
    B = W.WBATCH
    row = lambda r: slice(r * B, (r + 1) * B)  # noqa: E731
    S = np.zeros(W.NWROW * B)
    ri = rng.uniform(1e-3, 2e-3, B)
    dist = ri * rng.uniform(0.95, 0.9999, B)
    d = rng.normal(size=(B, 3))
    d *= (dist / np.linalg.norm(d, axis=1))[:, None]
    S[row(W.W_D)], S[row(W.W_RI)], S[row(W.W_MI)] = dist, ri, rng.uniform(1e-5, 1e-4, B)
    S[row(W.W_DX)], S[row(W.W_DY)], S[row(W.W_DZ)] = d.T
    S[row(W.W_VX)], S[row(W.W_VY)], S[row(W.W_VZ)] = rng.normal(0, 0.5, (B, 3)).T
    return S, row, ri, dist, d


def test_frictionless_wall_batch_gives_the_full_law_s_forces_in_run_steps():
    """walls.wall_batch_normal against walls.wall_batch at friction 0, as the pair test
    above: the same forces and overlaps in run steps (with and without cohesion), other
    forces in the setup form on the zero-history contacts."""
    from reference_solver import walls as W
    rng = np.random.default_rng(23)
    S, row = wall_contacts(rng)[:2]
    B = W.WBATCH
    S[row(W.W_WX)], S[row(W.W_WY)], S[row(W.W_WZ)] = rng.normal(0, 50, (B, 3)).T
    S[row(W.W_KN)], S[row(W.W_SN)], S[row(W.W_ST)] = 1e7, 2e7, 1.5e7
    S[row(W.W_G)] = rng.uniform(0.1, 0.5, B)
    S[row(W.W_COH)] = rng.uniform(0.0, 1e5, B)
    shear = rng.normal(0, 2e-5, (B, 3))
    shear[:8] = 0.0  # zero history: a new contact
    S[row(W.W_S0)], S[row(W.W_S1)], S[row(W.W_S2)] = shear.T
    assert_normal_law_is_the_full_law_s(
        S, row, (W.W_FX, W.W_FY, W.W_FZ), W.W_DELTAN, slice(W.W_TX * B, (W.W_TZ + 1) * B), 8,
        W.wall_batch_normal, lambda T, update, coh: W.wall_batch(T, 1e-6, update, None, coh))


@pytest.mark.parametrize("strategy", ["owner", "pair"])
def test_frictionless_run_steps_keep_the_full_law_s_bits(strategy):
    """Where no contact has friction (nor rolling friction) the pair kernels' run steps
    skip the tangential law (pair.compute_batch_normal: no spins gathered, no spring, no
    torque, the history kept zero).  Six runs of the stirred, spinning frictionless bed
    (six setups, each with LIGGGHTS' tangential damping of history-free contacts) on
    those kernels and on the full law (``_fric`` forced to the zero matrix) must agree
    to the bit, on two threads where there are two.  A version that used the normal
    force alone in the setups too put every particle elsewhere, by up to 4e-5 m."""
    threads = 2 if TWO_THREADS else 1
    lean = load_bed(strategy, threads, frictionless=True)
    full = load_bed(strategy, threads, frictionless=True)
    assert lean._fric is None
    full._fric = np.zeros((3, 3))  # the kernels' friction matrix: the full law, mu = 0
    for _ in range(6):
        for sim in (lean, full):
            sim.run(40)
    assert_same_bits(lean, full)
    assert np.abs(lean.omegas).max() > 1.0  # the spins the setups' damping acts on


@pytest.mark.parametrize("rolling", [False, True])
def test_one_size_batch_equals_general_batch(rolling):
    """With one particle size and mass (``mono``) the batch reads neither radius nor
    mass rows and does two divisions fewer; its forces, torques, overlaps and new
    history must be the general batch's, bit for bit (the rows are zeroed for the
    ``mono`` call, so a path that still read them would give other numbers)."""
    from reference_solver import pair as P
    from reference_solver.materials import NCOL
    rng = np.random.default_rng(11)
    B = P.BATCH
    R, M = 1.5e-3, 3.5e-5
    row = lambda r: slice(r * B, (r + 1) * B)  # noqa: E731
    S = np.zeros(P.NROW * B)
    d = rng.normal(size=(B, 3))
    d *= (2 * R * rng.uniform(0.95, 0.9999, B) / np.linalg.norm(d, axis=1))[:, None]
    S[row(P.R_DX)], S[row(P.R_DY)], S[row(P.R_DZ)] = d.T
    S[row(P.R_RSQ)] = (d * d).sum(axis=1)
    S[row(P.R_RI)] = S[row(P.R_RJ)] = R
    S[row(P.R_MI)] = S[row(P.R_MJ)] = M
    S[row(P.R_VR1)], S[row(P.R_VR2)], S[row(P.R_VR3)] = rng.normal(0, 0.5, (B, 3)).T
    for r in (P.R_WIX, P.R_WIY, P.R_WIZ, P.R_WJX, P.R_WJY, P.R_WJZ):
        S[row(r)] = rng.normal(0, 50, B)
    S[row(P.R_S0)], S[row(P.R_S1)], S[row(P.R_S2)] = rng.normal(0, 2e-5, (B, 3)).T
    pc = np.zeros(NCOL)
    pc[[P.C_KN, P.C_SN, P.C_ST, P.C_GAMMA, P.C_MU, P.C_RMU]] = 1e7, 2e7, 1.5e7, -0.3, 0.5, 0.1
    mono = P.mono_values(np.full(3, R), np.full(3, M))
    assert P.mono_values(np.array([R, R, 1.01 * R]), np.full(3, M)) is None
    assert P.mono_values(np.full(3, R), np.array([M, M, 1.01 * M])) is None
    fn = P.compute_batch_rolling if rolling else P.compute_batch_plain
    general = S.copy()
    one = S.copy()
    for r in (P.R_RI, P.R_RJ, P.R_MI, P.R_MJ):
        one[row(r)] = 0.0
    assert fn(general, 1e-6, True, B, 0.01, pc) == fn(one, 1e-6, True, B, 0.01, pc, mono)
    outputs = (P.R_FX, P.R_FY, P.R_FZ, P.R_TPX, P.R_TPY, P.R_TPZ, P.R_TQX, P.R_TQY, P.R_TQZ,
               P.R_DELTAN, P.R_N0, P.R_N1, P.R_N2)
    for r in outputs:
        assert np.array_equal(general[row(r)], one[row(r)]), r
    assert np.all(general[row(P.R_FX)] != 0.0)


@pytest.mark.parametrize("update", [True, False])
def test_simd_wall_batch_equals_scalar_wall_law(update):
    """The mesh kernel's batch of wall contacts (walls.wall_batch) gives exactly the
    bits of the scalar wall law (contact.hertz_history_wall) that the primitive walls
    use: sliding and sticking contacts, zero shear, zero spin (rolling term off), with
    and without CDT rolling friction."""
    from reference_solver import walls as W
    from reference_solver.contact import hertz_history_wall
    rng = np.random.default_rng(7)
    S, row, ri, dist, d = wall_contacts(rng)
    B = W.WBATCH
    w = rng.normal(0, 50, (B, 3))
    w[:8] = 0.0  # no spin: the rolling torque must vanish exactly
    S[row(W.W_WX)], S[row(W.W_WY)], S[row(W.W_WZ)] = w.T
    S[row(W.W_KN)], S[row(W.W_SN)], S[row(W.W_ST)] = 1e7, 2e7, 1.5e7
    S[row(W.W_G)] = rng.uniform(-0.5, 0.0, B)
    S[row(W.W_MU)] = rng.uniform(0.0, 0.8, B)
    S[row(W.W_RMU)] = rng.uniform(0.0, 0.2, B)
    shear = rng.normal(0, 2e-5, (B, 3))
    shear[8:16] = 0.0  # zero history
    S[row(W.W_S0)], S[row(W.W_S1)], S[row(W.W_S2)] = shear.T
    col = lambda T, r, m: T[r * B + m]  # noqa: E731
    nslide = 0
    for roll in (None, np.zeros((1, 1))):
        T = S.copy()
        W.wall_batch(T, 1e-6, update, roll)
        for m in range(B):
            hist = shear[m:m + 1].copy()
            res = hertz_history_wall(
                dist[m], *d[m], ri[m], col(S, W.W_MI, m), *(col(S, r, m) for r in (W.W_VX, W.W_VY, W.W_VZ)),
                *w[m], 1e7, 2e7, 1.5e7, col(S, W.W_G, m), col(S, W.W_MU, m), col(S, W.W_RMU, m),
                roll is not None, hist, 0, update, 1e-6)
            got = [col(T, r, m) for r in (W.W_FX, W.W_FY, W.W_FZ, W.W_TX, W.W_TY, W.W_TZ, W.W_DELTAN)]
            assert got == list(res), m
            assert [col(T, r, m) for r in (W.W_S0, W.W_S1, W.W_S2)] == list(hist[0]), m
            if update and roll is None:
                nslide += int(not np.array_equal(hist[0], shear[m] + 0.0)
                              and np.linalg.norm(hist[0]) < np.linalg.norm(shear[m]))
    # both Coulomb branches occur (a capped contact's history shrinks)
    assert not update or 0 < nslide < B


def test_wait_policy_passive_only_when_cores_are_busy_now():
    """A load average left by finished jobs must not make OpenMP workers sleep at every
    barrier (that made 2 threads 2.3x slower on free cores); cores busy now must."""
    from reference_solver._jit import busy_cores_now, choose_wait_policy

    def never():
        raise AssertionError("the /proc/stat sample is only taken when the load says busy")
    assert choose_wait_policy(0.3, 2, never)[0] is None
    assert choose_wait_policy(None, 2, never)[0] is None
    policy, why = choose_wait_policy(1.9, 2, lambda: 0.1)  # load from a finished benchmark point
    assert policy is None and "finished jobs" in why
    policy, why = choose_wait_policy(1.9, 2, lambda: 1.8)  # another job on both cores
    assert policy == "PASSIVE" and "busy" in why
    assert choose_wait_policy(1.9, 2, lambda: None)[0] == "PASSIVE"  # no /proc/stat: as before
    now = busy_cores_now(0.05)
    assert now is None or -0.01 <= now <= (os.cpu_count() or 1) + 0.01


def test_per_chunk_scratch_blocks_share_no_cache_line():
    """Each thread's scratch block starts on its own page, so two threads never write one
    cache line (false sharing cost each chunk of the pair kernel ~10 % on 2 threads)."""
    from reference_solver.pair import make_scratch, per_chunk_zeros
    for a in make_scratch(3) + (per_chunk_zeros(3, (7, 4)), per_chunk_zeros(3, (7, 2), np.int64)):
        assert a.flags.c_contiguous and a.shape[0] == 3 and not a.any()
        starts = [a[c].ctypes.data for c in range(3)]
        assert all(s % 4096 == 0 for s in starts), starts
        assert a[0].nbytes % 4096 == 0
    assert per_chunk_zeros(2, (7, 4)).shape[1] >= 7
    with pytest.raises(ValueError):
        per_chunk_zeros(2, (7, 3))  # 24-byte entries cannot tile a page


def _slab_rows_used(sim):
    """(rows per slab, rows) of the cell grid the simulation builds (as in Simulation._rebuild)."""
    from reference_solver import neighbor
    n = len(sim.ids)
    lo, inv, ncell = neighbor.cell_grid(sim.positions, 2.0 * sim._radius.max() + sim.skin,
                                        max(8 * n, 4096))
    return neighbor.slab_rows(ncell), int(ncell[1])


@pytest.mark.skipif(not TWO_THREADS, reason="needs 2 numba threads")
def test_slab_cell_order_keeps_the_owner_bits_and_the_motion(monkeypatch):
    """The slab order (wide beds, neighbor.cell_rank) forced on the small test bed (layers
    of one cell: slabs of 2 rows): 1 and 2 threads still give the same bits, and the motion
    is the plain order's to rounding (the same contacts, summed in another particle order)."""
    plain = load_bed(strategy="owner", threads=1)
    plain.run(150)
    from reference_solver import neighbor
    monkeypatch.setattr(neighbor, "LAYER_CELLS", 1)
    one = load_bed(strategy="owner", threads=1)
    two = load_bed(strategy="owner", threads=2)
    slab, ny = _slab_rows_used(one)
    assert slab < ny  # the slab order is really used
    one.run(150)
    two.run(150)
    assert one.neigh_builds > 1
    np.testing.assert_array_equal(one.ids, two.ids)
    assert_same_bits(one, two)
    order_p, order_s = np.argsort(plain.ids), np.argsort(one.ids)
    diff = np.abs(plain.positions[order_p] - one.positions[order_s]).max()
    print("slab vs plain: largest position difference", diff)
    # rounding differences (1e-19 m on mm positions) grown over 150 steps of a stirred bed;
    # a missed or doubled contact would move a bead by ~1e-7 m (its overlap) or more
    assert 0.0 <= diff < 1e-10


def test_kernel_cache_dropped_when_any_source_changes(tmp_path):
    # numba keys a cached kernel by its own file only; a change to a module it calls
    # into (walls.py under finish.py's region) must drop the package's whole cache
    from reference_solver._jit import drop_stale_cache

    pkg = tmp_path / "solver"
    cache = pkg / "__pycache__"
    cache.mkdir(parents=True)
    (pkg / "finish.py").write_text("# calls walls\n")
    (pkg / "walls.py").write_text("LAW = 1\n")
    assert drop_stale_cache(pkg)  # no record yet: dropped (nothing there) and recorded
    for name in ("finish.finish_forces-40.py311.nbi", "finish.finish_forces-40.py311.1.nbc"):
        (cache / name).write_bytes(b"compiled")
    (cache / "finish.cpython-311.pyc").write_bytes(b"bytecode")
    assert not drop_stale_cache(pkg)  # sources unchanged: the cache stays
    assert len(list(cache.glob("*.nb[ic]"))) == 2
    (pkg / "walls.py").write_text("LAW = 2\n")  # another module than the kernel's own
    assert drop_stale_cache(pkg)
    assert not list(cache.glob("*.nb[ic]"))
    assert (cache / "finish.cpython-311.pyc").exists()  # Python's own cache is not ours
    assert not drop_stale_cache(pkg)  # recorded again


def test_each_kernel_compiles_once_a_signature():
    # numba compiles a kernel once for every tuple of argument types; a prange index
    # (unsigned in the parallel body, signed while the caller is typed) or a literal
    # constant (Literal[int](0), Literal[int](64): types of their own) made it compile
    # most kernels two to six times over, for nothing (reference_solver/_jit.py).  This
    # fails if any such twin comes back (two signatures of one kernel that differ only
    # by literals or the index's sign), on both strategies' one- and two-region paths.
    from numba.core import types

    from helpers import kernel_dispatchers

    for strategy in ("owner", "pair"):
        for chunks in ((1, 8) if TWO_THREADS else (1,)):
            load_bed(strategy=strategy, threads=2 if TWO_THREADS else 1,
                     chunks_per_thread=chunks).run(30)
        # and a turning mesh: the mesh motion's kernels, in the compiled steps and from Python
        sim, drum, _ = turning_drum(strategy, threads=2 if TWO_THREADS else 1)
        sim.set_mesh_rotation(drum, [0, 0, 0], [0, 1, 0], 0.2)
        sim.run(400)
    twins = []
    for name, fn_name, fn in kernel_dispatchers():
        seen = {}
        for sig in fn.signatures:
            plain = tuple(types.int64 if t == types.uint64 else types.unliteral(t)
                          for t in sig)
            if plain in seen:
                twins.append(f"{name}.{fn_name}: {seen[plain]} and {sig}")
            seen[plain] = sig
    assert not twins, twins


def test_run_a_case_file_from_python(tmp_path):
    """reference_solver.run: the issue's Python API, the run `lgh run --engine reference`
    makes (same run directory, files and Result)."""
    import reference_solver
    from wrapper import load_scene, run_scene

    from helpers import TEST_CASES

    case = TEST_CASES / "tiny_hopper.toml"
    res = reference_solver.run(case, threads=2, out=tmp_path)
    assert res.ok and res.meta["workers"] == 2 and res.meta["engine"] == "reference"
    run_dir = Path(res.meta["run_dir"])
    for name in ("run.json", "thermo.csv", "discharge.csv", "timings.csv"):
        assert (run_dir / name).stat().st_size > 0, name
    assert len(res.discharge) and res.discharge.mass_out.iloc[-1] > 0
    # the same run as the wrapper's: found and returned as it is, not run again
    again = run_scene(load_scene(case), "reference", out=tmp_path, threads=2)
    assert again.meta.get("skipped") and again.meta["run_dir"] == str(run_dir)
