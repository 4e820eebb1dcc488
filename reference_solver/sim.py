"""The array-level reference DEM solver: :class:`Simulation`.

It reproduces one LIGGGHTS-PUBLIC 3.8 ``run`` of a deck with
``pair_style gran model hertz tangential history [rolling_friction cdt]``,
``fix wall/gran model hertz tangential history`` (primitive planes and
cylinders, triangle meshes), ``fix nve/sphere`` and ``fix gravity``.

One time step, as LAMMPS' ``Verlet::run`` orders it:

1. ``initial_integrate`` (half kick, drift) -- *integrate* timer;
2. neighbour check and, when any particle moved more than ``skin/2`` since
   the last build, re-sort + rebuild of the lists -- *neigh*;
3. forces from zero: particle pairs, then gravity -- *pair*; then walls
   (primitives in the order they were added, then meshes) -- *walls*;
4. ``final_integrate`` (half kick) and checks -- *integrate*;
5. outlet counting/deletion and error reporting -- *other*.

Inside a run, step n's ``final_integrate`` and step n+1's
``initial_integrate`` are done in one fused pass over the particles (nothing
happens between them; same bits, half the memory traffic), except where the
state after the step is observed (last step, callback).  After the pair
kernel, the rest of a step (the owner strategy's boundary sums or the pair
strategy's reduction, the walls, the fused integration) runs chunk by chunk
in one parallel region (finish.py): every particle gets the same additions in
the same order, with two fork-joins a step instead of four.

Every :meth:`Simulation.run` starts with LIGGGHTS' *setup*: a neighbour
build and a force evaluation in which the shear history is not advanced
(``shearupdate = 0`` while ``update->setupflag``).  A run split in two is
therefore the same trajectory as a deck with two ``run`` commands, not as
one long run; ``run(n, setup=False)`` continues without a setup.

Units are SI throughout: m, s, kg, m/s, rad/s, N, N m, J.
"""
from __future__ import annotations

import math
import time as _time

import numba
import numpy as np

from . import errors as _err
from ._jit import workers_sleep
from . import stepper, sync
from .errors import SimulationError
from .finish import NFCYC, F_END, F_INTEGRATE, F_PAIR, F_WALLS, finish_forces
from .integrate import final_integrate, initial_integrate, integration_factors, kinetic_energy
from .materials import C_COH, C_MU, C_RMU, pair_table, sphere_mass
from .motion import ROTATE, MeshMotion, move_meshes, moved_far, pack
from .neighbor import (balanced_bounds, build_neighbor_list, cell_grid, count_touching,
                       learn_rates, rated_bounds, slab_rows, sort_by_cell,
                       transfer_pair_history, transfer_wall_history)
from .variants import KernelFeatures, compile_kernels, record as record_variant
from .pair import (boundary_particles, boundary_work, make_scratch, mono_values,
                   pair_forces_half, pair_forces_owner, per_chunk_zeros, reverse_list)
from .walls import (CYLINDER, PLANE, bin_triangles, coplanar_neighbors,
                    count_primitive_candidates, triangle_candidates,
                    fill_primitive_candidates, make_wall_scratch,
                    triangle_edges, triangle_normals)

TIMER_PHASES = ("pair", "walls", "neigh", "integrate", "output", "other")
#: work weights of the finishing region's split (see Simulation._rebuild)
FIN_INTEGRATE, FIN_SHARE, FIN_REDUCE = 2.0, 1.0, 1.0
#: the fewest compiled steps between two list builds whose chunk timings update the splits
RATE_MIN_STEPS = 20
#: compiled steps after which the splits learn and are cut anew without a list build
RESPLIT_STEPS = 250
#: cycles (~40 ms at 2.5 GHz) that the threads of stepper.one_region have to start
#: (microseconds when the workers spin), before it is abandoned for two regions a step
ENTER_LIMIT = 100_000_000
#: the bounds of a chunk's learnt relative rate: no chunk gets more than 4x another's share
RATE_MIN, RATE_MAX = 0.5, 2.0
STRATEGIES = ("owner", "pair")
_AXES = {"x": 0, "y": 1, "z": 2, 0: 0, 1: 1, 2: 2}

# feature sets already compiled (or loaded from numba's cache) in this process
_WARM_FEATURES: set = set()


#: motion.pack of no motion (the Python path's single steps move the meshes themselves)
_NO_MOTION = pack([])


def _vec3(name, value):
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size != 3 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {value!r}")
    return np.ascontiguousarray(arr)


def _rows3(name, value, n):
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n, 3):
        raise ValueError(f"{name}: expected shape ({n}, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite")
    return np.ascontiguousarray(arr)


class Simulation:
    """A DEM scene of spheres and static walls, integrated like LIGGGHTS 3.8.

    Parameters
    ----------
    dt : float
        Time step (s).
    gravity : (3,) float
        Gravitational acceleration vector (m/s^2), added as ``m g`` to the force.
    domain_lo, domain_hi : (3,) float
        Domain box (m).  A particle leaving it raises :class:`SimulationError`
        (LIGGGHTS would lose it).
    skin : float
        Neighbour skin (m); lists are rebuilt when a particle moved more than
        ``skin/2`` since the last build.
    youngs, poisson : (ntypes,) arrays
        Young's modulus (Pa, >= 5e6) and Poisson ratio per type (0-based;
        LIGGGHTS type = our type + 1).  Walls have types of their own.
    restitution, friction : (ntypes, ntypes) arrays
        Coefficients of restitution and sliding friction per type pair.
    rolling_friction : (ntypes, ntypes) array or None
        CDT rolling friction coefficients; ``None`` compiles kernels without
        any rolling-friction code.
    cohesion : (ntypes, ntypes) array or None
        SJKR cohesion energy densities (J/m^3, LIGGGHTS' ``cohesionEnergyDensity``);
        ``None`` compiles kernels without any cohesion code.
    threads : int
        Worker threads (numba prange).
    strategy : {"owner", "pair"}
        ``"owner"``: every pair evaluated once (canonical orientation), each
        particle sums its own contacts in list order -- no reduction,
        bit-identical results for any thread count.  ``"pair"``:
        pair-once from a half list with one force buffer per thread and a
        parallel reduction (the report's OpenMP method).
    overlap_fraction : float
        Largest allowed overlap as a fraction of the smaller radius (walls:
        of the particle radius) before :class:`SimulationError` is raised.
    chunks_per_thread : int
        1 (default): one chunk of particles per thread, balanced by the
        number of list entries (static schedule).  k > 1: k chunks per thread,
        handed out dynamically (``numba.set_parallel_chunksize(1)``, the
        equivalent of OpenMP's ``schedule(dynamic)`` that the report used).
        The owner strategy gives the same bits for any value; measured in
        benchmarks/threading_study.py.
    lost : {"error", "ignore"}
        A particle leaving the domain box raises :class:`SimulationError`
        (``"error"``), or is deleted and counted in :attr:`lost_count`
        (``"ignore"``: LIGGGHTS' ``thermo_modify lost ignore``).
    one_region : bool
        True (default): the plain steps of a compiled call run in one parallel
        region, the threads meeting at a spinning barrier between the phases
        (``stepper.one_region``), where that is safe: one thread, or numba's
        OpenMP layer with one chunk per thread and workers that spin (not
        ``OMP_WAIT_POLICY=PASSIVE``).  Otherwise, or False, two regions a step.
        The same bits either way; :attr:`step_regions` says which ran, and
        :attr:`step_regions_reason` why.
    """

    def __init__(self, dt, gravity, domain_lo, domain_hi, skin,
                 youngs, poisson, restitution, friction,
                 rolling_friction=None, threads=1, strategy="owner",
                 overlap_fraction=0.05, chunks_per_thread=1, lost="error", one_region=True,
                 cohesion=None):
        self.dt = float(dt)
        if not (self.dt > 0.0 and math.isfinite(self.dt)):
            raise ValueError(f"dt: must be a positive number of seconds, got {dt!r}")
        self.gravity = _vec3("gravity", gravity)
        self.domain_lo = _vec3("domain_lo", domain_lo)
        self.domain_hi = _vec3("domain_hi", domain_hi)
        if np.any(self.domain_hi <= self.domain_lo):
            raise ValueError("domain_hi: must exceed domain_lo on every axis")
        self.skin = float(skin)
        if not (self.skin > 0.0 and math.isfinite(self.skin)):
            raise ValueError(f"skin: must be a positive length in m, got {skin!r}")
        if strategy not in STRATEGIES:
            raise ValueError(f"strategy: must be one of {STRATEGIES}, got {strategy!r}")
        self.strategy = strategy
        threads = int(threads)
        if threads < 1 or threads > numba.config.NUMBA_NUM_THREADS:
            raise ValueError(f"threads: must be in 1..{numba.config.NUMBA_NUM_THREADS} (numba's "
                             f"NUMBA_NUM_THREADS, fixed when numba started: set it before the "
                             f"import to run more), got {threads}")
        self.threads = threads
        if lost not in ("error", "ignore"):
            raise ValueError(f"lost: must be 'error' or 'ignore', got {lost!r}")
        self.lost = lost
        self.lost_count = 0  #: particles deleted because they left the domain (lost="ignore")
        self.overlap_fraction = float(overlap_fraction)
        if not self.overlap_fraction > 0.0:
            raise ValueError("overlap_fraction: must be > 0")

        self.table = pair_table(youngs, poisson, restitution, friction, rolling_friction, cohesion)
        self.ntypes = self.table.shape[0]
        self._roll = None if rolling_friction is None else np.ascontiguousarray(
            self.table[:, :, C_RMU].copy())
        self._coh = None if cohesion is None else np.ascontiguousarray(
            self.table[:, :, C_COH].copy())
        # None: no contact has friction (nor rolling friction): the pair and wall kernels'
        # run steps skip the tangential law (pair.compute_batch_normal,
        # walls.wall_batch_normal), with the same forces; only its None-ness is read
        self._fric = (None if self._roll is None and not np.any(self.table[:, :, C_MU])
                      else np.ascontiguousarray(self.table[:, :, C_MU].copy()))

        chunks_per_thread = int(chunks_per_thread)
        if chunks_per_thread < 1:
            raise ValueError(f"chunks_per_thread: must be >= 1, got {chunks_per_thread}")
        nchunk = self.threads * chunks_per_thread
        self._nchunk = nchunk
        # 0: numba's static split of the chunks over the threads; 1: dynamic, one at a time
        self._chunksize = 0 if chunks_per_thread == 1 else 1
        # per-particle state (structure of arrays, sorted by cell after each rebuild)
        self._x = np.zeros((0, 3))
        self._v = np.zeros((0, 3))
        self._omega = np.zeros((0, 3))
        self._f = np.zeros((0, 3))
        self._torque = np.zeros((0, 3))
        self._x_old = np.zeros((0, 3))
        self._x_build = np.zeros((0, 3))
        self._radius = np.zeros(0)
        self._mass = np.zeros(0)
        self._dtfm = np.zeros(0)
        self._dtirot = np.zeros(0)
        self._ptype = np.zeros(0, np.int64)
        self._pid = np.zeros(0, np.int64)
        self._dead = np.zeros(0, np.uint8)
        self._exit = np.zeros(0, np.uint8)
        self._next_id = 1
        self._n_dead = 0
        self._far_count = 0

        # walls: stable element indices, never compacted (removed -> inactive)
        self._walls = {}
        self._next_wid = 0
        self._pkind = np.zeros(0, np.int64)
        self._paxis = np.zeros(0, np.int64)
        self._pparam = np.zeros((0, 8))  # geometry (3), moving (0/1), slide velocity (3), spin (rad/s)
        self._pwtype = np.zeros(0, np.int64)
        self._pactive = np.zeros(0, np.uint8)
        self._tri = np.zeros((0, 3, 3))
        self._tnorm = np.zeros((0, 3))
        self._ttype = np.zeros(0, np.int64)
        self._tmesh = np.zeros(0, np.int64)
        self._tactive = np.zeros(0, np.uint8)
        self._copl = (np.zeros(1, np.int64), np.zeros(0, np.int64))
        # moving meshes (fix move/mesh linear, wiggle, rotate, riggle): node velocities as LIGGGHTS'
        # mesh property "v" holds them (m/s, (m,3,3)), edge vectors for the barycentric
        # mix, node positions at the run's setup and at the last list build
        self._tvel = np.zeros((0, 3, 3))
        self._tedge = np.zeros((0, 3, 3))
        self._tlen = np.zeros((0, 3))
        self._movers = {}          # wall id -> MeshMotion
        self._mv = None            # motion.pack of them (None: nothing moves)
        self._mv_walls = []        # the wall ids of its motions, in order
        self._mv_flag = np.zeros(1, np.int64)  # set by the compiled steps: a mesh moved skin/2
        self._torig = np.zeros((0, 3, 3))
        self._tri_build = np.zeros((0, 3, 3))
        self._mesh_rebuild = False
        self._bins = None
        self._bins_dirty = True

        # lists (CSR) and their histories
        self._empty_lists()
        self._bounds = np.zeros(nchunk + 1, np.int64)  # by particles (integration)
        self._bounds_pair = self._bounds.copy()  # by pair work
        self._bounds_finish = self._bounds.copy()  # by wall and integration work (finish.py)
        self._fcyc = np.zeros((nchunk, NFCYC), np.int64)
        # the splits' feedback (_learn_rates): cycles per chunk since the last build
        # (stepper.add_balance), the compiled steps they cover, the work each chunk got,
        # and each chunk's cost per unit of work (relative) in the pair and finishing regions
        self._bal = np.zeros((nchunk, 2), np.int64)
        self._bal_py = np.zeros((nchunk, 2), np.int64)  # the Python path's (not used)
        self._bal_steps = 0
        # the loss budget's sums over the compiled steps (parallel_profile): the steps, the
        # calls' cycles and seconds, the chunks' cycles summed over chunks and the regions'
        # own cycles, each for the pair and the finishing region
        self._par_steps = 0
        self._par_cycles = 0
        self._par_wall = 0.0
        self._par_busy = np.zeros(2, np.int64)
        self._par_region = np.zeros(2, np.int64)
        # the owner strategy's boundary particles over the bed, summed over the splits (the
        # profile's boundary_share: how much of the bed a thread's split cuts through)
        self._bnd_sum, self._bnd_splits = 0.0, 0
        self._learns = nchunk > 1 and self._chunksize == 0  # a static split of several chunks
        self._chunk_work = np.zeros((2, nchunk))
        self._rate = np.ones((2, nchunk))
        self._buf = np.zeros((nchunk, 0, 6))
        self._pair_scratch = make_scratch(nchunk)
        self._scr_f = per_chunk_zeros(nchunk, (1, 4))
        self._scr_i = per_chunk_zeros(nchunk, (1, 2), np.int64)
        self._wall_scratch = make_wall_scratch(nchunk)
        self._maxdisp = np.zeros(nchunk)
        self._nexit = np.zeros(nchunk, np.int64)
        self._err = np.zeros((nchunk, 3))
        self._err_next = np.zeros((nchunk, 3))
        self._outlet = np.array([-1.0, 0.0, -1.0])
        # one parallel region per compiled call (stepper.one_region), decided at the first
        self.one_region = bool(one_region)
        self.step_regions = None   #: parallel regions a compiled step ran in (1 or 2)
        self.step_regions_reason = ""
        self._sync = None

        self.step_count = 0
        self.timers = {k: 0.0 for k in TIMER_PHASES}
        self.setup_seconds = 0.0
        self.compile_seconds = 0.0
        self.neigh_builds = 0
        # LIGGGHTS' "Dangerous builds": a rebuild on the first step the check allows
        # (one step after the previous build, with delay 0 every 1 check yes), a
        # sign that the skin is too thin for the speeds: contacts may have been missed.
        self.dangerous_builds = 0
        self._last_build_step = -10
        self._mass_out = 0.0
        self._count_out = 0
        self.discharge_log = []  #: (time s, mass_out kg, count_out) after each step that discharged
        self._dirty = True       # particles/walls changed since the last force evaluation
        self._failed = None
        self._warm = False

    # ------------------------------------------------------------------ scene building
    def add_particles(self, x, v, omega, radius, density, ptype):
        """Add spheres; returns their stable integer ids (1, 2, ... like LIGGGHTS atom ids).

        ``x``, ``v``, ``omega``: (n,3) position (m), velocity (m/s), angular
        velocity (rad/s); ``radius`` (m) and ``density`` (kg/m^3): (n,);
        ``ptype``: (n,) 0-based material types.  Mass ``4 pi/3 r^3 rho``.
        """
        radius = np.asarray(radius, dtype=np.float64).reshape(-1)
        n = radius.size
        x = _rows3("x", x, n)
        v = _rows3("v", v, n)
        omega = _rows3("omega", omega, n)
        density = np.asarray(density, dtype=np.float64).reshape(-1)
        if density.size != n:
            raise ValueError(f"density: expected {n} entries, got {density.size}")
        ptype = np.asarray(ptype).reshape(-1)
        if ptype.size != n or not np.issubdtype(ptype.dtype, np.integer):
            raise ValueError(f"ptype: expected {n} integer types")
        ptype = ptype.astype(np.int64)
        if np.any(~np.isfinite(radius)) or np.any(radius <= 0.0):
            raise ValueError("radius: must be positive (m)")
        if np.any(~np.isfinite(density)) or np.any(density <= 0.0):
            raise ValueError("density: must be positive (kg/m^3)")
        if np.any(ptype < 0) or np.any(ptype >= self.ntypes):
            raise ValueError(f"ptype: must be in 0..{self.ntypes - 1}")
        if np.any(x < self.domain_lo) or np.any(x > self.domain_hi):
            raise ValueError("x: particles must lie inside the domain box")
        mass = sphere_mass(radius, density)
        dtfm, dtirot = integration_factors(self.dt, mass, radius)
        ids = np.arange(self._next_id, self._next_id + n, dtype=np.int64)
        self._next_id += n
        cat = np.concatenate
        self._x = np.ascontiguousarray(cat([self._x, x]))
        self._v = np.ascontiguousarray(cat([self._v, v]))
        self._omega = np.ascontiguousarray(cat([self._omega, omega]))
        self._f = np.ascontiguousarray(cat([self._f, np.zeros((n, 3))]))
        self._torque = np.ascontiguousarray(cat([self._torque, np.zeros((n, 3))]))
        self._x_old = np.ascontiguousarray(cat([self._x_old, x]))
        self._x_build = np.ascontiguousarray(cat([self._x_build, x]))
        self._radius = np.ascontiguousarray(cat([self._radius, radius]))
        self._mass = np.ascontiguousarray(cat([self._mass, mass]))
        self._dtfm = np.ascontiguousarray(cat([self._dtfm, dtfm]))
        self._dtirot = np.ascontiguousarray(cat([self._dtirot, dtirot]))
        self._ptype = np.ascontiguousarray(cat([self._ptype, ptype]))
        self._pid = np.ascontiguousarray(cat([self._pid, ids]))
        self._dead = np.ascontiguousarray(cat([self._dead, np.zeros(n, np.uint8)]))
        self._exit = np.ascontiguousarray(cat([self._exit, np.zeros(n, np.uint8)]))
        self._dirty = True
        self._bins_dirty = True  # the largest radius may have changed
        return ids.copy()

    def _new_wall(self, info):
        wid = self._next_wid
        self._next_wid += 1
        self._walls[wid] = info
        self._dirty = True
        return wid

    def _check_type(self, wtype):
        wtype = int(wtype)
        if wtype < 0 or wtype >= self.ntypes:
            raise ValueError(f"wtype: must be in 0..{self.ntypes - 1}, got {wtype}")
        return wtype

    def _add_primitive(self, kind, axis, param, wtype):
        idx = self._pkind.size
        self._pkind = np.append(self._pkind, np.int64(kind))
        self._paxis = np.append(self._paxis, np.int64(axis))
        self._pparam = np.ascontiguousarray(np.vstack([self._pparam, np.asarray(param, float)[None, :]]))
        self._pwtype = np.append(self._pwtype, np.int64(wtype))
        self._pactive = np.append(self._pactive, np.uint8(1))
        return idx

    def add_plane(self, point, normal, wtype, velocity=None):
        """Add a LIGGGHTS primitive ``xplane``/``yplane``/``zplane`` wall; returns its wall id.

        ``normal`` must be along a coordinate axis (its sign does not matter:
        LIGGGHTS primitive planes are two-sided); the plane passes through
        ``point`` (m).  ``wtype`` is the wall's 0-based material type.
        ``velocity`` (m/s, in the plane): its surface sliding along itself for the whole
        run, the plane staying put (``fix wall/gran ... shear <dim> <v>``).
        """
        point = _vec3("point", point)
        normal = _vec3("normal", normal)
        nz = np.nonzero(normal)[0]
        if nz.size != 1:
            raise ValueError(f"normal: LIGGGHTS primitive planes are axis-aligned, got {normal}")
        axis = int(nz[0])
        vel = np.zeros(3) if velocity is None else _vec3("velocity", velocity)
        if vel[axis] != 0.0:
            raise ValueError(f"velocity: a plane slides along itself only, got {vel} on a plane "
                             f"normal to axis {axis}")
        wtype = self._check_type(wtype)
        idx = self._add_primitive(PLANE, axis, [point[axis], 0.0, 0.0, float(vel.any()), *vel, 0.0],
                                  wtype)
        return self._new_wall({"kind": "plane", "index": idx, "active": True})

    def add_box_sides(self, lo, hi, wtype):
        """Add the four side walls of a box open along z: the planes ``x = lo[0]``,
        ``x = hi[0]``, ``y = lo[1]``, ``y = hi[1]`` (:meth:`add_plane`); returns their ids."""
        lo = _vec3("lo", lo)
        hi = _vec3("hi", hi)
        ids = []
        for axis in range(2):
            normal = np.zeros(3)
            normal[axis] = 1.0
            for pos in (lo, hi):
                ids.append(self.add_plane(pos, normal, wtype))
        return ids

    def add_cylinder(self, axis, center, radius, wtype, slide=0.0, spin=0.0):
        """Add a LIGGGHTS primitive ``xcylinder``/``ycylinder``/``zcylinder``; returns its wall id.

        ``axis`` in {"x","y","z"} (or 0,1,2); ``center``: a 3-d point on the
        axis, or the two coordinates in LIGGGHTS' argument order (the axes
        ``(axis+1)%3`` and ``(axis+2)%3``, i.e. (y,z) for x, (z,x) for y,
        (x,y) for z); ``radius`` (m).  Two-sided like LIGGGHTS (particles are
        normally inside).  Its surface may move for the whole run, the cylinder
        staying put (``fix wall/gran ... shear``): ``slide`` (m/s) along its axis, or
        ``spin`` (rad/s, right-handed about its axis; the wall velocity at a particle is
        ``spin e_axis x`` the centre's offset from the axis, as LIGGGHTS has it).  Not
        on a y cylinder, which LIGGGHTS 3.8 spins wrongly (wrapper.scene says how).
        """
        if axis not in _AXES:
            raise ValueError(f"axis: must be 'x', 'y' or 'z', got {axis!r}")
        a = _AXES[axis]
        center = np.asarray(center, dtype=np.float64).reshape(-1)
        if center.size == 3:
            c1, c2 = center[(a + 1) % 3], center[(a + 2) % 3]
        elif center.size == 2:
            c1, c2 = center
        else:
            raise ValueError("center: give a 3-d point on the axis or 2 coordinates")
        radius = float(radius)
        if not radius > 0.0:
            raise ValueError("radius: must be positive (m)")
        slide, spin = float(slide), float(spin)
        if not (math.isfinite(slide) and math.isfinite(spin)):
            raise ValueError("slide, spin: must be finite")
        if slide and spin:
            raise ValueError("slide, spin: a cylinder either slides or spins (LIGGGHTS: one shear)")
        if spin and a == 1:
            raise ValueError("spin: LIGGGHTS 3.8 spins a y cylinder wrongly; use x or z")
        vel = np.zeros(3)
        vel[a] = slide
        wtype = self._check_type(wtype)
        idx = self._add_primitive(CYLINDER, a, [radius, float(c1), float(c2), float(bool(slide or spin)),
                                                *vel, spin], wtype)
        return self._new_wall({"kind": "cylinder", "index": idx, "active": True})

    def add_mesh(self, triangles, wtype):
        """Add a static triangle mesh wall (``fix mesh/surface`` + ``wall/gran mesh``).

        ``triangles``: (m,3,3) vertex coordinates (m), the same triangles as
        the STL file the LIGGGHTS deck reads.  Returns the wall id.
        """
        tri = np.asarray(triangles, dtype=np.float64)
        if tri.ndim != 3 or tri.shape[1:] != (3, 3) or tri.shape[0] == 0:
            raise ValueError(f"triangles: expected shape (m, 3, 3), got {tri.shape}")
        if not np.all(np.isfinite(tri)):
            raise ValueError("triangles: must be finite")
        normals = triangle_normals(tri)
        wtype = self._check_type(wtype)
        wid = self._next_wid
        first = self._tri.shape[0]
        m = tri.shape[0]
        self._tri = np.ascontiguousarray(np.concatenate([self._tri, tri]))
        self._tnorm = np.ascontiguousarray(np.concatenate([self._tnorm, normals]))
        edges, lengths = triangle_edges(tri)
        self._tedge = np.ascontiguousarray(np.concatenate([self._tedge, edges]))
        self._tlen = np.ascontiguousarray(np.concatenate([self._tlen, lengths]))
        self._tvel = np.ascontiguousarray(np.concatenate([self._tvel, np.zeros((m, 3, 3))]))
        self._torig = self._tri.copy()
        self._tri_build = self._tri.copy()
        self._ttype = np.append(self._ttype, np.full(m, wtype, np.int64))
        self._tmesh = np.append(self._tmesh, np.full(m, wid, np.int64))
        self._tactive = np.append(self._tactive, np.ones(m, np.uint8))
        self._copl = coplanar_neighbors(self._tri, self._tnorm, self._tmesh)
        self._bins_dirty = True
        return self._new_wall({"kind": "mesh", "first": first, "count": m, "active": True})

    def set_mesh_velocity(self, wid, velocity):
        """Translate mesh wall ``wid`` at ``velocity`` (3,) m/s, or stop it (``None``).

        The same motion as ``fix move/mesh mesh M linear vx vy vz`` (``None``:
        its ``unfix``): from the first step of the next :meth:`run` the nodes move
        by ``v dt`` each step (``X += v dt``, as the Debian binary moves them; the
        manual's ``X0 + v t`` differs by the rounding of the sums); the node velocity
        enters every contact with the mesh (``v_i - v_wall``) from the first
        step on (the setup evaluation still sees the velocity of before: zero
        for a fresh motion, as LIGGGHTS' mesh property ``v``).  Stopping sets
        the velocity to zero and leaves the mesh where it is.  When a node has
        moved more than ``skin/2`` since the last list build, the lists are
        rebuilt at the next step (LIGGGHTS ``FixMesh::pre_force`` /
        ``decideRebuild``).
        """
        motion = None
        if velocity is not None:
            vel = _vec3("velocity", velocity)
            if np.any(vel != 0.0):
                motion = MeshMotion("linear", vel)
        self._set_motion(wid, motion)

    def set_mesh_wiggle(self, wid, amplitude=None, period=None):
        """Oscillate mesh wall ``wid`` along ``amplitude`` (3,) m, one cycle in ``period``
        s, or stop it (``period`` None).

        ``fix move/mesh mesh M wiggle amplitude Ax Ay Az period T`` and its
        ``unfix``: from the first step of the next run all nodes move at ``v = A
        omega cos(omega t)``, ``omega = 2 pi / T``, ``t`` the time since this call
        (summed step by step; it goes on through later runs' setups), and by ``v dt``
        each step, as the binary does: about ``X0 + A sin(omega t)``, within ``A
        omega dt``.  Stopping leaves the mesh where it got to.
        """
        motion = None
        if period is not None:
            amp = _vec3("amplitude", amplitude)
            period = float(period)
            if period == 0.0 or not math.isfinite(period):
                raise ValueError("period: must be finite and nonzero (s)")
            motion = MeshMotion("wiggle", amplitude=amp, omega=2.0 * math.pi / period)
        self._set_motion(wid, motion)

    def set_mesh_rotation(self, wid, origin=None, axis=None, period=None, amplitude=None):
        """Rotate mesh wall ``wid`` about the line through ``origin`` (3,) m along
        ``axis`` (3,), one turn in ``period`` s (right hand about ``axis``; a
        negative period turns the other way), or stop it (``period`` None).  With
        ``amplitude`` (degrees) it swings to and fro instead, by ``amplitude``
        either way, one cycle in ``period`` s (``riggle``).

        ``fix move/mesh mesh M rotate origin .. axis .. period T`` (or ``riggle
        origin .. axis .. period T amplitude A``) and its ``unfix``: from the setup
        of the next run the nodes sit at ``p + R(omega t) (X0 - p)``, ``omega = 2 pi
        / T``, ``X0`` their positions at that setup, and move at ``omega a x (X -
        p)``; a riggle turns them each step by ``w dt`` from where they are, ``w =
        omega alpha cos(omega t)``, ``alpha = A pi / 180``, ``t`` as a wiggle's, and
        they move at ``w a x (X - p)`` (as the binary does); the wall velocity at
        a contact mixes the three node velocities with the contact point's
        barycentric coordinates (``FixWallGran::post_force_mesh``).  The triangles'
        normals and edge vectors follow the nodes every step (LIGGGHTS rotates them
        with the mesh).
        """
        motion = None
        if period is not None:
            p = _vec3("origin", origin)
            a = _vec3("axis", axis)
            norm = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])  # as LIGGGHTS
            period = float(period)
            if norm == 0.0 or not math.isfinite(norm):
                raise ValueError("axis: must be a finite, nonzero vector")
            if period == 0.0 or not math.isfinite(period):
                raise ValueError("period: must be finite and nonzero (s)")
            omega = 2.0 * math.pi / period
            if amplitude is None:
                motion = MeshMotion("rotate", origin=p, axis=a / norm, omega=omega)
            else:
                amplitude = float(amplitude)
                if not math.isfinite(amplitude):
                    raise ValueError("amplitude: must be finite (degrees)")
                motion = MeshMotion("riggle", origin=p, axis=a / norm, omega=omega,
                                    amplitude=amplitude * math.pi / 180.0)  # as LIGGGHTS
        self._set_motion(wid, motion)

    def _set_motion(self, wid, motion):
        info = self._walls.get(wid)
        if info is None or not info["active"] or info["kind"] != "mesh":
            raise KeyError(f"no active mesh wall with id {wid}")
        sl = slice(info["first"], info["first"] + info["count"])
        self._movers.pop(wid, None)
        self._tvel[sl] = 0.0
        if motion is not None:
            self._movers[wid] = motion
        self._pack_motions(fresh=wid)
        self._dirty = True

    def _pack_motions(self, fresh=None):
        """Pack the motions again; each keeps its clock (the time since its fix began)
        but that of wall ``fresh``, whose motion starts now."""
        clock = {}
        if self._mv is not None:
            clock = dict(zip(self._mv_walls, self._mv[2]))
        clock.pop(fresh, None)
        self._mv_walls = list(self._movers)
        self._mv = pack([(self._walls[w]["first"], self._walls[w]["count"], m)
                         for w, m in self._movers.items()]) if self._movers else None
        for i, w in enumerate(self._mv_walls):
            self._mv[2][i] = clock.get(w, 0.0)

    def _move_meshes(self):
        """Node positions and velocities of the moving meshes for the step just begun."""
        move_meshes(*self._mv, self.dt, self._torig, self._tri, self._tvel, self._tnorm,
                    self._tedge, self._tlen)

    def _mesh_moved_far(self):
        """True when a moving mesh node moved more than skin/2 since the last list build."""
        return moved_far(self._mv[3], self._mv[4], self._tri, self._tri_build,
                         0.25 * self.skin * self.skin)

    @property
    def mesh_triangles(self):
        """(m,3,3) current vertex positions (m) of all mesh triangles, in the order added."""
        return self._tri.copy()

    def remove_wall(self, wid):
        """Remove a wall (e.g. the orifice plug); its contact histories are dropped.

        Takes effect at the next force evaluation (the setup of the next run).
        """
        info = self._walls.get(wid)
        if info is None or not info["active"]:
            raise KeyError(f"no active wall with id {wid}")
        info["active"] = False
        self._movers.pop(wid, None)
        self._pack_motions()
        if info["kind"] == "mesh":
            self._tactive[info["first"]:info["first"] + info["count"]] = 0
            self._bins_dirty = True
        else:
            self._pactive[info["index"]] = 0
        self._dirty = True

    def set_outlet(self, z, direction=-1):
        """Counting plane at height ``z`` (m): a particle whose centre crosses it
        (downward for ``direction=-1``) is counted (mass, count, time) and deleted,
        like ``fix massflow/mesh ... delete_atoms yes`` (which deletes at the next
        re-neighbouring; we delete at the end of the step)."""
        direction = -1.0 if direction < 0 else 1.0
        self._outlet = np.array([2.0, float(z), direction])

    # ------------------------------------------------------------------ read-out
    def _order(self):
        live = np.nonzero(self._dead == 0)[0]
        return live[np.argsort(self._pid[live], kind="stable")]

    @property
    def n(self):
        """Number of live particles."""
        return int(self._dead.size - self._n_dead)

    @property
    def time(self):
        """Simulated time (s) = step_count * dt."""
        return self.step_count * self.dt

    @property
    def ids(self):
        """Stable ids of live particles, ascending (the order of every array property)."""
        return self._pid[self._order()].copy()

    positions = property(lambda self: self._x[self._order()].copy(), doc="(n,3) positions, m, id order")
    velocities = property(lambda self: self._v[self._order()].copy(), doc="(n,3) velocities, m/s, id order")
    omegas = property(lambda self: self._omega[self._order()].copy(), doc="(n,3) angular velocities, rad/s")
    radii = property(lambda self: self._radius[self._order()].copy(), doc="(n,) radii, m, id order")
    masses = property(lambda self: self._mass[self._order()].copy(), doc="(n,) masses, kg, id order")
    types = property(lambda self: self._ptype[self._order()].copy(), doc="(n,) 0-based types, id order")
    forces = property(lambda self: self._f[self._order()].copy(),
                      doc="(n,3) total forces of the last evaluation (N), id order (LIGGGHTS fx fy fz)")
    torques = property(lambda self: self._torque[self._order()].copy(),
                       doc="(n,3) total torques of the last evaluation (N m), id order")

    @property
    def discharged(self):
        """``(mass_out_cumulative kg, count_out_cumulative)`` through the outlet."""
        return self._mass_out, self._count_out

    def kinetic_energy(self):
        """Translational kinetic energy of live particles (J), LIGGGHTS thermo ``ke``."""
        return float(kinetic_energy(self._v, self._mass, self._dead))

    # ------------------------------------------------------------------ running
    def run(self, nsteps, setup=True, callback=None, every=0):
        """Integrate ``nsteps`` time steps (one LIGGGHTS ``run nsteps``).

        ``setup=True`` (LIGGGHTS semantics) first rebuilds the lists and
        re-evaluates the forces without advancing the shear history.
        ``setup=False`` continues seamlessly (ignored when particles or walls
        changed since the last force evaluation).  ``callback(sim)`` is called
        every ``every`` steps; its time counts as *output*.
        Raises :class:`SimulationError` on NaN, excessive overlap, a particle
        leaving the domain or crossing a wall.
        """
        nsteps = int(nsteps)
        if nsteps < 0:
            raise ValueError("nsteps: must be >= 0")
        if self._failed is not None:
            raise self._failed
        numba.set_num_threads(self.threads)
        numba.set_parallel_chunksize(self._chunksize)
        if self.step_regions is None:
            self._choose_regions()
        if not self._warm and self._features() not in _WARM_FEATURES:
            self._warmup()
        t0 = _time.perf_counter()
        if setup or self._dirty:
            self._setup()
        self.setup_seconds += _time.perf_counter() - t0
        if nsteps == 0:
            return
        timers = self.timers
        perf = _time.perf_counter
        self._initial(timers)
        first = self.step_count  # the step count seen by iteration s is first + s
        s = 0
        while s < nsteps:
            if not self._mesh_rebuild:
                # plain steps (not the last, no callback due) run compiled, see stepper.py
                k = nsteps - 1 - s
                if callback is not None and every:
                    k = min(k, (-(first + s)) % every)
                if self._learns:
                    if self._bal_steps >= RESPLIT_STEPS:
                        self._resplit()
                    k = min(k, RESPLIT_STEPS - self._bal_steps)
                if k > 0:
                    done, why = self._drive(k, timers)
                    s += done
                    if why == stepper.EVENT:
                        # that step ran its forces and integration: finish it as below
                        self._end_step(timers)
                        s += 1
                        continue
                    if why == stepper.DONE:
                        continue
            s += 1
            t0 = perf()
            rebuilt = False
            moved = self._maxdisp.max() > 0.25 * self.skin * self.skin
            if moved or self._mesh_rebuild:
                if moved and self.step_count - self._last_build_step == 1:
                    self.dangerous_builds += 1
                self._rebuild()
                rebuilt = True
            t1 = perf()
            timers["neigh"] += t1 - t0
            last = s == nsteps  # (s was advanced at the top of this iteration)
            due = callback is not None and every and (self.step_count % every == 0)
            # final_integrate of this step and initial_integrate of the next in one pass,
            # inside the walls' parallel region (finish.py), unless the state after this
            # step is observed
            fused = not (last or due)
            self._forces(update=True, timers=timers, integrate=fused)
            if self._movers and not rebuilt:
                # LIGGGHTS decides at this step and rebuilds at the next one
                self._mesh_rebuild = self._mesh_moved_far()
            if fused:
                if self._movers:
                    t2 = perf()
                    self._move_meshes()
                    timers["integrate"] += perf() - t2
                self._end_step(timers)
            else:
                self._final(timers)
                if due:
                    t = perf()
                    callback(self)
                    timers["output"] += perf() - t
                if not last:
                    self._initial(timers)

    def _end_step(self, timers):
        """After a fused final + initial integration: its checks, the outlet, the step count."""
        t3 = _time.perf_counter()
        self._check_errors()
        if self._outlet[0] >= 0 and self._nexit.any():
            self._discharge()
        self.step_count += 1
        self._check_errors(self._err_next)
        timers["other"] += _time.perf_counter() - t3

    def _drive(self, nmax, timers):
        """Up to ``nmax`` plain steps in compiled code (:func:`stepper.one_region`, or
        :func:`stepper.drive` in two regions a step); the cycle counts of its phases
        become seconds of the timers."""
        numba.set_num_threads(self.threads)  # as before each parallel call (a callback may change it)
        cyc = np.zeros(stepper.NCYC, np.int64)
        args = self._step_args(True, True, cyc, self._bal)
        busy0 = self._bal.sum(axis=0)
        t0 = _time.perf_counter()
        if self._sync is not None:
            # stepper.one_region leaves the first rebuild check to its caller
            if self._maxdisp.max() > 0.25 * self.skin * self.skin:
                timers["neigh"] += _time.perf_counter() - t0
                return 0, stepper.REBUILD_DUE
            if self._one_region_call(nmax, args):
                done, why = int(self._sync[sync.STEPS]), int(self._sync[sync.WHY])
            else:
                cyc[:] = 0
                t0 = _time.perf_counter()
        if self._sync is None:
            done, why = stepper.drive(nmax, *args)
        wall = _time.perf_counter() - t0
        self._add_cycles(cyc, wall, timers)
        # an EVENT's step ran its regions here (the caller finishes it): it counts too
        self._par_steps += done + (why == stepper.EVENT)
        self._par_cycles += int(cyc[stepper.C_TOTAL])
        self._par_wall += wall
        self._par_busy += self._bal.sum(axis=0) - busy0
        pair = int(cyc[stepper.C_PAIR_REGION])
        self._par_region += (pair, int(cyc[stepper.C_PAIR] + cyc[stepper.C_WALLS]
                                       + cyc[stepper.C_INTEGRATE]) - pair)
        self.step_count += done
        self._bal_steps += done
        if self._mv_flag[0]:
            # a mesh moved skin/2 in the last step done: the lists at the next step
            self._mv_flag[0] = 0
            self._mesh_rebuild = True
        return done, why

    def _step_args(self, update, integrate, cyc, bal, moving=True):
        """The arguments of :func:`stepper.drive` after ``nmax`` (and of
        :func:`stepper.one_region` after ``limit``)."""
        owner_fin, buf, prim, mesh, integ = self._finish_args(integrate)
        return (owner_fin, buf, self._x, self._x_old, self._v, self._omega, self._f,
                self._torque, self._radius, self._mass, self._ptype, self._nb_owner,
                self._nb_start, self._nb_idx, self._hist, self._touch, self.table, self._roll, self._coh,
                self._fric, self._pconst, self._mono, self.gravity, self._bounds_pair, self._bounds_finish,
                self._pair_scratch, prim, mesh, integ, self._motion_args(moving), self.dt, update,
                self.overlap_fraction, self._err, self._fcyc, cyc, bal)

    def _motion_args(self, moving=True):
        """The moving meshes for the compiled steps (:func:`stepper.move_step`): None
        without meshes; else ``moving`` (the compiled steps) the meshes that move, or
        (the Python path's single steps, which move them themselves) none.  Both are
        arrays of the same types, so each kernel compiles once for a mesh scene."""
        if not self._tri.shape[0]:
            return None
        mv = self._mv if moving and self._mv is not None else _NO_MOTION
        return (*mv, self.dt, self._torig, self._tri, self._tvel, self._tnorm, self._tedge,
                self._tlen, self._tri_build, self._mv_flag)

    def _one_region_call(self, nmax, args):
        """:func:`stepper.one_region`; False if its threads did not all start (nothing
        was done), and from then on two regions a step."""
        stepper.one_region(nmax, self._sync, ENTER_LIMIT, *args)
        if self._sync[sync.STATE] == sync.GO:
            return True
        self._sync = None
        self.step_regions = 2
        self.step_regions_reason = (f"the {self._nchunk} threads of one region did not all "
                                    f"start within {ENTER_LIMIT} cycles")
        return False

    def parallel_profile(self):
        """Where a parallel run's time went, summed over its compiled steps, or None
        before any: ``{"compiled_steps", "chunks", "calls_s", "tsc_hz", "busy_s",
        "region_s", "boundary_share"}`` (``calls_s``: the wall time of the compiled calls;
        ``boundary_share``, owner strategy only, else None: the share of the particles
        named by a neighbour-list entry of a later chunk, i.e. on the boundary a split
        cuts through the bed, averaged over the splits; 0 on one chunk).

        For each of the step's two parallel regions (``"pair"``, ``"finish"``),
        ``region_s`` is the region's own time (its start to its last chunk's end)
        and ``busy_s`` the sum over the chunks of each chunk's time in it (its
        start to its own end, :func:`stepper.add_balance`), in seconds at the
        cycle rate measured over the same calls (``tsc_hz``).  ``chunks *
        region_s - busy_s`` is time threads spent waiting for the last chunk;
        on one chunk ``busy_s`` is the region's work.  (With ``chunks_per_thread``
        > 1 a chunk's time counts from the region's start, so it includes the
        chunks its thread ran before it.)  ``lgh scaling`` turns
        these into a loss budget (:func:`wrapper.scaling.add_loss_budget`).
        """
        if self._par_steps == 0 or self._par_cycles <= 0 or self._par_wall <= 0:
            return None
        hz = self._par_cycles / self._par_wall
        names = ("pair", "finish")
        return {"compiled_steps": int(self._par_steps), "chunks": int(self._nchunk),
                "calls_s": float(self._par_wall), "tsc_hz": float(hz),
                "busy_s": {k: float(v) / hz for k, v in zip(names, self._par_busy)},
                "region_s": {k: float(v) / hz for k, v in zip(names, self._par_region)},
                "boundary_share": (self._bnd_sum / self._bnd_splits if self._bnd_splits
                                   else None)}

    @staticmethod
    def _add_cycles(cyc, wall, timers):
        """Add a compiled call's phase cycles ``cyc`` to ``timers`` as seconds, in the
        shares of its measured ``wall`` time."""
        total = int(cyc[stepper.C_TOTAL])
        if total > 0:
            scale = wall / total
            for name, slot in (("neigh", stepper.C_NEIGH), ("pair", stepper.C_PAIR),
                               ("walls", stepper.C_WALLS), ("integrate", stepper.C_INTEGRATE)):
                timers[name] += int(cyc[slot]) * scale
            timers["other"] += wall - scale * int(cyc[:stepper.C_TOTAL].sum())
        else:
            timers["other"] += wall

    def _choose_regions(self):
        """One parallel region per compiled call where its spinning barrier is safe and
        useful (see ``one_region`` in the class docstring, and sync.py)."""
        reason = None
        if not self.one_region:
            reason = "one_region=False"
        elif self._nchunk > 1:
            try:
                from numba.np.ufunc.parallel import _launch_threads
                _launch_threads()  # numba picks its layer when it starts its threads
                layer = numba.threading_layer()
            except (ImportError, ValueError):
                layer = None
            if self._chunksize != 0:
                reason = "several chunks per thread"
            elif layer != "omp":
                reason = f"numba's threading layer is {layer}, not omp"
            elif workers_sleep():
                reason = "OMP_WAIT_POLICY=PASSIVE (busy cores: spinning threads would stall)"
        self.step_regions = 2 if reason else 1
        self.step_regions_reason = reason or "one region a call, threads meet at a barrier"
        self._sync = None if reason else sync.make_sync()

    def _finish_args(self, integrate):
        """The strategy's, walls' and integration arguments of :func:`finish.finish_forces`
        (and :func:`stepper.drive`); ``integrate``: fuse this step's final and the next
        step's initial integration into it."""
        owner_fin = ((self._res, self._slot_of, self._rev_start, self._boundary, self._first)
                     if self.strategy == "owner" else None)
        buf = None if self.strategy == "owner" else self._buf
        prim = (bool(self._pkind.size and self._wp_code.size), self._wp_start, self._wp_code,
                self._wp_hist, self._wp_touch, self._pkind, self._paxis, self._pparam,
                self._pwtype) + self._wall_scratch
        mesh = (bool(self._tri.shape[0] and self._wt_code.size), self._wt_start, self._wt_code,
                self._wt_hist, self._wt_touch, self._tri, self._tnorm, self._ttype, self._tmesh,
                self._copl[0], self._copl[1], self._scr_f, self._scr_i, self._tvel, self._tedge,
                self._tlen) + self._wall_scratch
        integ = (bool(integrate), self._dtfm, self._dtirot, self._dead, self.domain_lo,
                 self.domain_hi, self._outlet, self._exit, self._nexit, self._x_build, self.skin,
                 self._maxdisp, self._err_next)
        return owner_fin, buf, prim, mesh, integ

    def _initial(self, timers):
        """Begin a step: ``initial_integrate`` (half kick + drift)."""
        t0 = _time.perf_counter()
        numba.set_num_threads(self.threads)
        self.step_count += 1
        initial_integrate(self._x, self._v, self._omega, self._f, self._torque, self._dtfm,
                          self._dtirot, self.dt, self._x_old, self._x_build, self.skin,
                          self._bounds, self._maxdisp, self._err)
        if self._movers:
            self._move_meshes()
        timers["integrate"] += _time.perf_counter() - t0
        self._check_errors()

    def _final(self, timers):
        """End a step: ``final_integrate`` (half kick), checks, outlet."""
        t0 = _time.perf_counter()
        numba.set_num_threads(self.threads)
        final_integrate(self._x, self._x_old, self._v, self._omega, self._f, self._torque,
                        self._dtfm, self._dtirot, self._dead, self.domain_lo, self.domain_hi,
                        self._outlet, self._exit, self._bounds, self._nexit, self._err)
        t1 = _time.perf_counter()
        timers["integrate"] += t1 - t0
        self._check_errors()
        if self._outlet[0] >= 0 and self._nexit.any():
            self._discharge()
        timers["other"] += _time.perf_counter() - t1

    def _setup(self):
        numba.set_num_threads(self.threads)
        if self._movers:
            # FixMoveMesh::setup_pre_force: a rotate turns from the nodes at this setup,
            # timed from it (time since setup, node_orig); the others move step by step
            # on the time since their fix began (wiggle's and riggle's phase goes on)
            self._mv[2][self._mv[0] == ROTATE] = 0.0
            self._torig = self._tri.copy()
        self._rebuild()
        self._forces(update=False)
        self._check_errors()
        self._dirty = False

    def _forces(self, update, timers=None, integrate=False):
        """Pair forces, then (:func:`finish.finish_forces`) walls and, with ``integrate``,
        this step's final and the next step's initial integration.  With one region
        (:meth:`_choose_regions`) as one step of :func:`stepper.one_region`, so that
        the two-region kernels are not compiled at all."""
        perf = _time.perf_counter
        t0 = perf()
        if self._sync is not None:
            cyc = np.zeros(stepper.NCYC, np.int64)
            # its timings stay out of the splits' feedback (only compiled steps feed it)
            if self._one_region_call(1, self._step_args(update, integrate, cyc, self._bal_py,
                                                        moving=False)):
                if timers is not None:
                    self._add_cycles(cyc, perf() - t0, timers)
                return
            t0 = perf()
        if self.strategy == "owner":
            pair_forces_owner(self._x, self._v, self._omega, self._radius, self._mass, self._ptype,
                              self._nb_owner, self._nb_start, self._nb_idx, self._hist, self._touch,
                              self.table, self._roll, self._coh, self._fric, self._pconst,
                              self._mono, self.dt, update,
                              self.gravity, self._f, self._torque, self._bounds_pair,
                              self.overlap_fraction, self._err, self._pair_scratch, self._res,
                              self._slot_of, self._first)
        else:
            pair_forces_half(self._x, self._v, self._omega, self._radius, self._mass, self._ptype,
                             self._nb_owner, self._nb_start, self._nb_idx, self._hist, self._touch,
                             self.table, self._roll, self._coh, self._fric, self._pconst,
                             self._mono, self.dt, update,
                             self._buf, self._bounds_pair, self.overlap_fraction, self._err,
                             self._pair_scratch)
        t1 = perf()
        owner_fin, buf, prim, mesh, integ = self._finish_args(integrate)
        finish_forces(owner_fin, buf, self._x, self._x_old, self._v, self._omega, self._f,
                      self._torque, self._radius, self._mass, self._ptype, self.table, self._roll, self._coh,
                      self._fric, self.gravity, self.dt, update, self.overlap_fraction, self._err, prim, mesh,
                      integ, self._bounds_finish, self._fcyc)
        if timers is not None:
            t2 = perf()
            timers["pair"] += t1 - t0
            # the finishing region's time in the shares of its chunks' parts
            parts = self._fcyc[:, :F_END].sum(axis=0).astype(float)
            share = parts / parts.sum() if parts.sum() > 0 else np.array([0.0, 1.0, 0.0])
            timers["pair"] += (t2 - t1) * share[F_PAIR]
            timers["walls"] += (t2 - t1) * share[F_WALLS]
            timers["integrate"] += (t2 - t1) * share[F_INTEGRATE]

    def _check_errors(self, err=None):
        if err is None:
            err = self._err
        if not err[:, 0].any():
            return
        codes = err[:, 0][err[:, 0] != 0]
        if self.lost == "ignore" and np.all(codes == _err.LEFT_DOMAIN):
            # like LIGGGHTS with `thermo_modify lost ignore`: gone, counted, not an error
            live = self._dead == 0
            out = live & np.any((self._x < self.domain_lo) | (self._x > self.domain_hi), axis=1)
            idx = np.nonzero(out)[0]
            err[:] = 0.0
            if idx.size:
                self.lost_count += int(idx.size)
                self._delete(idx)
            return
        c = int(np.nonzero(err[:, 0])[0][0])
        code = int(err[c, 0])
        idx = int(err[c, 1])
        detail = float(err[c, 2])
        pid = int(self._pid[idx]) if 0 <= idx < self._pid.size else None
        cause = _err.CAUSES.get(code, f"error code {code}")
        if code == _err.CROSSED_WALL:
            cause += f" (wall element {int(detail)})"
            detail = math.nan
        exc = SimulationError(self.step_count, self.time, pid, cause, code, detail)
        self._failed = exc
        err[:] = 0.0
        raise exc

    def _discharge(self):
        idx = np.nonzero(self._exit)[0]
        self._exit[idx] = 0
        self._nexit[:] = 0
        self._mass_out += float(self._mass[idx].sum())
        self._count_out += int(idx.size)
        self.discharge_log.append((self.time, self._mass_out, self._count_out))
        self._delete(idx)

    def _delete(self, idx):
        """Retire particles without touching the lists: park them far outside the
        domain, at rest, with zero half-kick factors, until the next rebuild drops them."""
        span = float(np.max(self.domain_hi - self.domain_lo))
        spacing = 10.0 * (2.0 * float(self._radius.max()) + self.skin) + span
        for i in idx:
            self._far_count += 1
            far = self.domain_hi + (10.0 * span + self._far_count * spacing)
            self._x[i] = far
            self._x_old[i] = far
            self._x_build[i] = far
            self._v[i] = 0.0
            self._omega[i] = 0.0
            self._f[i] = 0.0
            self._torque[i] = 0.0
            self._dtfm[i] = 0.0
            self._dtirot[i] = 0.0
            self._dead[i] = 1
        self._n_dead += len(idx)

    # ------------------------------------------------------------------ neighbour lists
    def _empty_lists(self):
        z64 = np.zeros(0, np.int64)
        self._nb_start = np.zeros(1, np.int64)
        self._nb_idx = np.zeros(0, np.int32)
        self._nb_owner = np.zeros(0, np.int32)
        self._pconst = None
        self._mono = None
        self._rev_start = np.zeros(1, np.int64)
        self._rev_idx = np.zeros(0, np.int64)
        self._res = np.zeros((0, 6))
        self._slot_of = np.zeros(0, np.int64)
        self._first = np.zeros(0, np.int64)
        self._boundary = np.zeros(0, np.int64)
        self._hist = np.zeros((0, 3))
        self._touch = np.zeros(0, np.uint8)
        self._wp_start = np.zeros(1, np.int64)
        self._wp_code = z64.copy()
        self._wp_hist = np.zeros((0, 3))
        self._wp_touch = np.zeros(0, np.uint8)
        self._wt_start = np.zeros(1, np.int64)
        self._wt_code = z64.copy()
        self._wt_hist = np.zeros((0, 3))
        self._wt_touch = np.zeros(0, np.uint8)

    def _rebuild(self):
        """Drop deleted particles, re-sort by cell, rebuild all lists, carry histories over."""
        self._learn_rates()
        self.neigh_builds += 1
        self._last_build_step = self.step_count
        nchunk = self._nchunk
        keep = self._dead == 0
        nkeep = int(keep.sum())
        old = (self._nb_start, self._nb_idx, self._hist, self._touch,
               self._wp_start, self._wp_code, self._wp_hist, self._wp_touch,
               self._wt_start, self._wt_code, self._wt_hist, self._wt_touch)
        old_owner = self._nb_owner
        n_old = self._dead.size
        if nkeep == 0:
            perm = np.zeros(0, np.int64)
            lo = np.zeros(3)
            inv = np.ones(3)
            ncell = np.ones(3, np.int64)
            cell_start = np.zeros(2, np.int64)
            slab = 1
        else:
            rmax = float(self._radius[keep].max())
            keep8 = keep.view(np.uint8)
            lo, inv, ncell = cell_grid(self._x, 2.0 * rmax + self.skin, max(8 * nkeep, 4096), keep8)
            slab = slab_rows(ncell)
            perm, cell_start = sort_by_cell(self._x, keep8, lo, inv, ncell, slab)
        if old[0].size != n_old + 1:
            # particles were added since the last build: old lists cover a prefix only
            pad = np.full(n_old + 1 - old[0].size, old[0][-1], np.int64)
            old = (np.concatenate([old[0], pad]),) + old[1:4] + \
                  (np.concatenate([old[4], np.full(n_old + 1 - old[4].size, old[4][-1], np.int64)]),) + \
                  old[5:8] + \
                  (np.concatenate([old[8], np.full(n_old + 1 - old[8].size, old[8][-1], np.int64)]),) + \
                  old[9:]
        for name in ("_x", "_v", "_omega", "_f", "_torque", "_x_old", "_radius", "_mass",
                     "_dtfm", "_dtirot", "_ptype", "_pid", "_dead", "_exit"):
            # np.take: a fresh C-contiguous copy; indexing an (n, 3) array with ``[perm]``
            # took 48 us against 12 (hopper_small, 3000 particles)
            setattr(self, name, np.take(getattr(self, name), perm, axis=0))
        self._n_dead = 0
        n = nkeep
        bounds0 = balanced_bounds(np.ones(n), nchunk)

        # both strategies evaluate each pair once from a half list (each pair held by its
        # higher index, oriented by id); "owner" adds the reverse lists (the entries
        # naming each particle from other lists) so that every particle can sum its own
        # contacts
        start, idx, owner = build_neighbor_list(self._x, self._radius, self._pid, lo, inv, ncell,
                                                slab, cell_start, self.skin, bounds0,
                                                guess=np.diff(old[0])[perm])
        hist = np.empty((idx.size, 3))
        touch = np.zeros(idx.size, np.uint8)
        if n:
            transfer_pair_history(self._x, self._radius, start, idx, owner, hist, touch, perm,
                                  old[0], old[1], old_owner, old[2], old[3], bounds0)
        self._nb_start, self._nb_idx, self._hist, self._touch = start, idx, hist, touch
        self._nb_owner = owner
        self._pconst = self._one_type_constants()
        self._mono = mono_values(self._radius, self._mass)
        if self.strategy == "owner":
            self._rev_start, self._rev_idx, self._slot_of = reverse_list(start, idx, owner, n)
            # the later chunks' shares, one row an entry (pair.boundary_sum): zero
            # except between a pair kernel and its boundary sums, so a big enough one is
            # kept (a fresh 0.9 MB of zeros took ~0.17 ms of a 2.6 ms hopper rebuild)
            if self._res.shape[0] < idx.size:
                self._res = np.zeros((idx.size + idx.size // 4, 6))
            self._first = np.empty(n, np.int64)

        # primitive wall candidates
        if self._pkind.size and n:
            counts = np.zeros(n, np.int64)
            count_primitive_candidates(self._x, self._radius, self._dead, self._pkind, self._paxis,
                                       self._pparam, self._pactive, self.skin, bounds0, counts)
            wstart = np.zeros(n + 1, np.int64)
            np.cumsum(counts, out=wstart[1:])
            code = np.empty(int(wstart[-1]), np.int64)
            fill_primitive_candidates(self._x, self._radius, self._dead, self._pkind, self._paxis,
                                      self._pparam, self._pactive, self.skin, bounds0, wstart, code)
            whist = np.empty((code.size, 3))
            wtouch = np.zeros(code.size, np.uint8)
            transfer_wall_history(wstart, code, whist, wtouch, perm, old[4], old[5], old[6], old[7],
                                  bounds0)
            self._wp_start, self._wp_code, self._wp_hist, self._wp_touch = wstart, code, whist, wtouch
        else:
            self._wp_start = np.zeros(n + 1, np.int64)
            self._wp_code = np.zeros(0, np.int64)
            self._wp_hist = np.zeros((0, 3))
            self._wp_touch = np.zeros(0, np.uint8)

        # a moved mesh: LIGGGHTS refreshes its edge vectors and normals at the rebuild
        if self._tri.shape[0] and np.any(self._tri != self._tri_build):
            self._tnorm = triangle_normals(self._tri)
            self._tedge, self._tlen = triangle_edges(self._tri)
            self._bins_dirty = True
        self._tri_build = self._tri.copy()
        self._mesh_rebuild = False

        # triangle candidates
        if self._tri.shape[0] and n and self._tactive.any():
            rmax = float(self._radius.max())
            if self._bins_dirty or self._bins is None or rmax > self._bins[-1]:
                self._build_bins(rmax)
            blo, binv, nbin, bstart, btri, _ = self._bins
            # split by the candidates of the last build: on the hopper nearly all are in
            # the bottom half of the particles (the cone)
            tguess = np.diff(old[8])[perm]
            tbounds = balanced_bounds(1.0 + 4.0 * tguess, nchunk)
            tstart, code, counts = triangle_candidates(
                self._x, self._radius, self._dead, self._tri, self._tnorm, blo, binv, nbin, bstart,
                btri, self.skin, tbounds, guess=tguess)
            thist = np.empty((code.size, 3))
            ttouch = np.zeros(code.size, np.uint8)
            transfer_wall_history(tstart, code, thist, ttouch, perm, old[8], old[9], old[10],
                                  old[11], tbounds)
            self._wt_start, self._wt_code, self._wt_hist, self._wt_touch = tstart, code, thist, ttouch
            maxc = max(1, int(counts.max()))
            if self._scr_f.shape[1] < maxc:
                self._scr_f = per_chunk_zeros(nchunk, (maxc, 4))
                self._scr_i = per_chunk_zeros(nchunk, (maxc, 2), np.int64)
        else:
            self._wt_start = np.zeros(n + 1, np.int64)
            self._wt_code = np.zeros(0, np.int64)
            self._wt_hist = np.zeros((0, 3))
            self._wt_touch = np.zeros(0, np.uint8)

        # chunks balanced by work (the static equivalent of schedule(dynamic)), each
        # parallel region by its own: one split for the pair and wall work together left
        # the pair phase 1.09x and the walls the other way imbalanced on the hopper
        # (bottom particles: fewer pairs, more walls).  Pair weights: a touching pair
        # costs ~6 list entries; wall weights: a triangle candidate ~3 primitive ones.
        touching = np.zeros(n, np.int64)
        if n:
            count_touching(self._x, self._radius, self._nb_start, self._nb_idx, self._nb_owner,
                           bounds0, touching)
        self._bounds = bounds0
        self._pair_work = 1.0 + np.diff(self._nb_start) + 6.0 * touching
        # the finishing region (finish.py), in the units of the wall weights above (a
        # triangle candidate 3, a primitive 1); measured on the hopper (cycles per
        # chunk, finish.py's fcyc): a triangle candidate 56-58 cycles, a particle's
        # integration 37, a share a boundary particle collects from a later chunk
        # 15-22 (before session 18 put a particle's shares side by side; the splits'
        # learning takes up the difference), the pair strategy's reduction 17 a particle
        self._wall_work = FIN_INTEGRATE + np.diff(self._wp_start) + 3.0 * np.diff(self._wt_start)
        self._set_splits()
        self._x_build = self._x.copy()
        if self.strategy == "pair" and self._buf.shape[1] != n:
            self._buf = np.zeros((nchunk, n, 6))

    def _set_splits(self):
        """The pair and finishing splits, from the list build's work weights and the
        learnt rates (:meth:`_learn_rates`); the owner strategy's boundary particles
        follow its pair split (``_first``; ``_boundary``: their indices, ascending)."""
        # the pair strategy's bits depend on its pair split (which buffer a pair's force
        # goes to), so that split is never fed back: it stays a function of the lists
        self._bounds_pair = self._split(self._pair_work, 0 if self.strategy == "owner" else None)
        work = self._wall_work
        n = work.size
        self._boundary = np.zeros(0, np.int64)
        if self.strategy == "owner" and n:
            boundary_particles(self._nb_start, self._rev_start, self._rev_idx, self._bounds_pair,
                               self._first)
            work, self._boundary = boundary_work(work, self._first, self._rev_start, FIN_SHARE)
            self._bnd_sum += self._boundary.size / n
            self._bnd_splits += 1
        elif self.strategy == "pair":
            work = work + FIN_REDUCE
        self._bounds_finish = self._split(work, 1)

    def _resplit(self):
        """Between list builds: learn from the chunks' timings and split anew (a bed
        whose lists are never rebuilt would otherwise keep its first split)."""
        self._learn_rates()
        self._set_splits()

    def _learn_rates(self):
        """Update each chunk's measured cost per unit of predicted work (``_rate``), from
        when its chunks ended, since the last list build (``_bal``, counted from
        the start of each parallel region, so a thread that starts late counts).

        The work weights predict each particle's cost; what they cannot see is
        that the same work can take longer on one thread than on the other.  On
        the hopper discharge (2 threads, AMD EPYC VM) the second chunk took
        0-9 % longer than the first in the pair region and 4-12 % longer in the
        finishing region, interval after interval, with splits that run level
        (0-2.5 %) when one thread runs both chunks; the faster thread then
        waited at the end of every region.  So each split (:meth:`_split`)
        gives chunk c a share of the work in inverse proportion to its rate; the
        rates stop changing when the chunks end together.
        Rates are relative (mean 1), averaged over the intervals (each new
        estimate weighs half), and kept within [``RATE_MIN``, ``RATE_MAX``];
        intervals of fewer than ``RATE_MIN_STEPS`` compiled steps are not used.
        Called at every list build, and after ``RESPLIT_STEPS`` compiled steps
        without one (:meth:`_resplit`).  Only the owner strategy's pair split and
        both strategies' finishing split learn: their bits do not depend on the
        split (tests), so the feedback changes the speed, not the trajectories
        (only which particle an error names, when several fail in one step).
        Nothing is learnt with one chunk or with ``chunks_per_thread > 1``
        (chunks handed out dynamically, not one per thread).
        """
        if self._learns:
            learn_rates(self._rate, self._chunk_work, self._bal,
                        self._bal_steps >= RATE_MIN_STEPS, RATE_MIN, RATE_MAX)
        self._bal[:] = 0
        self._bal_steps = 0

    def _split(self, work, region):
        """Chunk bounds for ``work`` (one weight a particle): equal predicted time per
        chunk, each chunk's share in inverse proportion to its learnt rate
        (:meth:`_learn_rates`) for ``region`` 0 (pair) or 1 (finishing); equal
        work for None.  Remembers the work each chunk got, for the next estimate."""
        nchunk = self._nchunk
        if region is None or not self._learns:
            return balanced_bounds(work, nchunk)
        return rated_bounds(work, self._rate[region], self._chunk_work[region])

    def _one_type_constants(self):
        """The pair kernels' constants when all particles have one type, else None."""
        if self._ptype.size == 0 or self._mixed_types():
            return None
        t = int(self._ptype[0])
        pc = self.table[t, t].copy()
        pc[C_RMU] = 0.0 if self._roll is None else self._roll[t, t]
        return pc

    def _build_bins(self, rmax):
        act = self._tactive.astype(bool)
        tri = self._tri[act]
        cutoff = rmax + self.skin
        lo = tri.reshape(-1, 3).min(axis=0) - cutoff
        hi = tri.reshape(-1, 3).max(axis=0) + cutoff
        ext = hi - lo
        size = max(2.0 * rmax + self.skin, 1e-12)
        max_bins = 2_000_000
        while np.prod(np.maximum(np.ceil(ext / size), 1)) > max_bins:
            size *= 1.25
        nbin = np.maximum(np.ceil(ext / size).astype(np.int64), 1)
        bsize = ext / nbin
        bstart, btri = bin_triangles(self._tri, self._tnorm, self._tactive, lo, bsize, nbin, cutoff)
        self._bins = (lo, 1.0 / bsize, nbin, bstart, btri, rmax)
        self._bins_dirty = False

    # ------------------------------------------------------------------ compilation
    def _features(self):
        """This run's kernel variant (:class:`variants.KernelFeatures`): the argument types
        of its kernels (rolling friction, cohesion, friction, strategy, one particle type,
        one size: the pair kernels' ``pc`` and ``mono``) and which kernels it calls (walls,
        meshes, an outlet, the region mode: a run in two regions a step compiles the
        two-region kernels in its warm-up)."""
        return KernelFeatures(self.ntypes, self._roll is not None, self._coh is not None,
                              self.strategy, bool(self._pkind.size), bool(self._tri.shape[0]),
                              bool(self._outlet[0] >= 0), self._one_type_constants() is not None,
                              mono_values(self._radius, self._mass) is not None,
                              self.step_regions == 1, self._fric is not None)

    def _mixed_types(self):
        """Whether the particles have more than one type (the pair kernels then read
        the contact constants per pair; see :meth:`_one_type_constants`)."""
        return bool(self._ptype.size) and bool(np.any(self._ptype != self._ptype[0]))

    def _warmup(self):
        """Compile (or load from numba's cache) every kernel this scene needs, on a tiny
        copy of it (:func:`variants.compile_kernels`), so that compile time is reported
        apart (``compile_seconds``).  Done again whenever the scene gains a feature (e.g.
        a first mesh)."""
        key = self._features()
        t0 = _time.perf_counter()
        compile_kernels(key, self.threads)
        record_variant(key)
        _WARM_FEATURES.add(key)
        self.compile_seconds += _time.perf_counter() - t0
