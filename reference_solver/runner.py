"""Run a Scene on the reference solver and return the same Result as LIGGGHTS.

This is the Python layer above the kernels: it builds arrays from the Scene,
drives the stages exactly as the rendered deck does (fill with a seeded
insertion then ``run 1``, settle in chunks until KE < threshold, open removes
walls, discharge for a time or a mass), records thermo rows at the same step
multiples LIGGGHTS uses, and writes the Result tables.
"""
from __future__ import annotations

import math
import os
import platform
import socket
import time
from pathlib import Path

import numpy as np
import pandas as pd

from wrapper import geometry
from wrapper.launch import now_iso
from wrapper.progress import Progress
from wrapper.result import Result
from wrapper.scene import (
    CylinderWall,
    DischargeStage,
    FillStage,
    LoadStage,
    MoveStage,
    RiggleStage,
    RotateStage,
    OpenStage,
    SaveStage,
    PlaceStage,
    PlaneWall,
    RunStage,
    Scene,
    SettleStage,
    WiggleStage,
)

from . import _jit
from .errors import SimulationError
from .insertion import InsertionError, insert_spheres

AXES = {"x": 0, "y": 1, "z": 2}
PHASES = ("pair", "walls", "neigh", "integrate", "output", "other")


def build_simulation(scene: Scene, threads: int = 1, strategy: str = "owner", chunks_per_thread: int = 1):
    """A Simulation with the scene's materials and walls (no particles yet); wall ids by name."""
    from .sim import Simulation

    order = scene.material_order()
    n = len(order)
    youngs = np.array([scene.materials[m].youngs_modulus for m in order])
    poisson = np.array([scene.materials[m].poisson_ratio for m in order])
    rest = np.ones((n, n))
    fric = np.zeros((n, n))
    roll = np.zeros((n, n))
    coh = np.zeros((n, n))
    for i, a in enumerate(order):
        for j, b in enumerate(order):
            c = scene.contact(a, b)
            if c is not None:
                rest[i, j] = c.restitution
                fric[i, j] = c.friction
                roll[i, j] = c.rolling_friction or 0.0
                coh[i, j] = c.cohesion_energy_density or 0.0
    sim = Simulation(scene.timestep, np.asarray(scene.domain.gravity, float),
                     np.asarray(scene.domain.lo, float), np.asarray(scene.domain.hi, float),
                     scene.skin, youngs, poisson, rest, fric,
                     rolling_friction=roll if scene.rolling_friction else None,
                     cohesion=coh if scene.cohesion else None,
                     threads=threads, strategy=strategy,
                     overlap_fraction=scene.numerics.max_overlap, chunks_per_thread=chunks_per_thread,
                     # the deck says `thermo_modify lost ignore`: LIGGGHTS drops such atoms
                     lost="ignore")
    mtype = {m: i for i, m in enumerate(order)}
    walls = {}
    for w in scene.walls:
        t = mtype[w.material]
        if isinstance(w, PlaneWall):
            k = AXES[w.axis]
            point = np.zeros(3)
            point[k] = w.position
            normal = np.zeros(3)
            normal[k] = 1.0
            velocity = np.zeros(3)
            if w.shear is not None:
                velocity[AXES[w.shear.axis]] = w.shear.speed
            walls[w.name] = sim.add_plane(point, normal, t, velocity=velocity)
        elif isinstance(w, CylinderWall):
            # the two centre coordinates in LIGGGHTS' argument order, exactly as the deck
            # passes them (x: (y, z), y: (z, x), z: (x, y))
            walls[w.name] = sim.add_cylinder(w.axis, tuple(w.center), w.radius, t,
                                             slide=w.shear.speed if w.shear is not None else 0.0,
                                             spin=w.spin or 0.0)
        else:
            walls[w.name] = sim.add_mesh(geometry.wall_triangles(scene, w), t)
    if scene.measure.outlet is not None:
        sim.set_outlet(scene.measure.outlet.z, direction=-1)
    return sim, walls


class _Recorder:
    """Thermo rows and dumps at the same step multiples as the LIGGGHTS deck."""

    def __init__(self, scene: Scene, sim, run_dir: Path, bar: Progress):
        self.scene, self.sim, self.run_dir, self.bar = scene, sim, run_dir, bar
        self.thermo_every = scene.steps(scene.measure.thermo_interval)
        self.dump_every = (scene.steps(scene.measure.dump_interval)
                           if scene.measure.dump_interval is not None else None)
        self.trace_every = scene.measure.trace_every
        self.trace = open(run_dir / "trace.dump", "w") if self.trace_every else None
        self.rows: list[dict] = []
        self.loop_s = 0.0
        self.t0 = time.perf_counter()

    def record(self, stage: str) -> None:
        sim = self.sim
        if self.rows and self.rows[-1]["step"] == sim.step_count:
            return
        mass_out, count_out = sim.discharged
        m, r, w = sim.masses, sim.radii, sim.omegas
        rke = float(0.5 * np.sum(0.4 * m * r * r * np.einsum("ij,ij->i", w, w))) if len(m) else 0.0
        self.rows.append({"stage": stage, "step": sim.step_count, "time": sim.step_count * self.scene.timestep,
                          "atoms": sim.n, "ke": sim.kinetic_energy(), "rke": rke,
                          "mass_out": mass_out, "count_out": count_out,
                          "cpu": time.perf_counter() - self.t0})

    def write_trace(self) -> None:
        """One frame of trace.dump, sorted by id, in LIGGGHTS' dump custom layout."""
        if self.trace_last == self.sim.step_count:
            return
        self.trace_last = self.sim.step_count
        self._frame(self.trace)

    def write_frame(self, path: Path) -> None:
        with open(path, "w") as fh:
            self._frame(fh)

    def _frame(self, fh) -> None:
        from wrapper.dumpparse import write_dump_frame

        sim = self.sim
        order = np.argsort(sim.ids)
        data = np.column_stack([sim.ids, sim.types + 1, sim.radii, sim.positions, sim.velocities,
                                sim.forces, sim.omegas])[order]
        write_dump_frame(fh, sim.step_count, self.scene.domain.lo, self.scene.domain.hi,
                         ["id", "type", "radius", "x", "y", "z", "vx", "vy", "vz", "fx", "fy", "fz",
                          "omegax", "omegay", "omegaz"], data)

    trace_last = None

    def close(self) -> None:
        if self.trace is not None:
            self.trace.close()

    def advance(self, nsteps: int, stage: str) -> None:
        sim = self.sim
        self.record(stage)  # LIGGGHTS prints a row at the setup of every run
        remaining = nsteps = int(nsteps)
        while remaining > 0:
            k = min(remaining, self.thermo_every - sim.step_count % self.thermo_every)
            if self.dump_every:
                k = min(k, self.dump_every - sim.step_count % self.dump_every)
            if self.trace_every:
                k = min(k, self.trace_every - sim.step_count % self.trace_every)
            t = time.perf_counter()
            # One LIGGGHTS `run` = one setup (list rebuild, force evaluation without
            # advancing shear history); our chunks of it continue seamlessly.
            sim.run(k, setup=remaining == nsteps)
            self.loop_s += time.perf_counter() - t
            remaining -= k
            if sim.step_count % self.thermo_every == 0:
                self.record(stage)
            if self.trace_every and sim.step_count % self.trace_every == 0:
                self.write_trace()
            if self.dump_every and sim.step_count % self.dump_every == 0:
                t = time.perf_counter()
                write_dump(sim, self.run_dir / "post" / f"particles_{sim.step_count}.vtk")
                sim.timers["output"] = sim.timers.get("output", 0.0) + time.perf_counter() - t
            self.bar.update(sim.step_count)
        self.record(stage)  # LIGGGHTS prints the last step of every run


def write_dump(sim, path: Path) -> None:
    """Particles as a legacy VTK file named and typed like LIGGGHTS' ``dump custom/vtk``.

    Point data ``id`` and ``type`` (integers, type 1-based), ``radius`` (m), ``v`` (m/s),
    ``f`` (N) and ``omega`` (1/s): the names LIGGGHTS gives the columns ``id type radius
    vx vy vz fx fy fz omegax omegay omegaz``, so one reader serves both engines
    (wrapper.dumps).  Binary (smaller and faster than LIGGGHTS' ASCII; VTK reads
    both), VTK file version 4.2 because meshio's 5.1 writer labels integer arrays
    ``vtktypeint32``, which VTK's legacy reader refuses.
    """
    import meshio

    path.parent.mkdir(parents=True, exist_ok=True)
    pts = np.asarray(sim.positions, dtype=np.float64).reshape(-1, 3)
    n = len(pts)
    cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))] if n else []
    mesh = meshio.Mesh(
        pts, cells,
        point_data={"id": np.asarray(sim.ids).astype(np.int32),
                    "type": np.asarray(sim.types).astype(np.int32) + 1,
                    "radius": np.asarray(sim.radii, dtype=np.float64),
                    "v": np.asarray(sim.velocities, dtype=np.float64).reshape(-1, 3),
                    "f": np.asarray(sim.forces, dtype=np.float64).reshape(-1, 3),
                    "omega": np.asarray(sim.omegas, dtype=np.float64).reshape(-1, 3)})
    # Temporary name, then rename: an interrupted run never leaves a truncated dump.
    tmp = path.with_name(f".{path.name}.tmp")
    meshio.vtk.write(str(tmp), mesh, binary=True, fmt_version="4.2")
    os.replace(tmp, path)


def run_stages(scene: Scene, sim, walls: dict, rec: _Recorder, meta: dict) -> None:
    pm = scene.particle_material
    radii, _, _ = scene.particles.classes()
    nfrac = scene.particles.number_fractions()
    for k, (name, s) in enumerate(zip(scene.stage_names(), scene.stages)):
        if isinstance(s, FillStage):
            rec.record(name)  # LIGGGHTS prints this row at the run's setup, before inserting
            seed = s.seed if s.seed is not None else scene.numerics.seed
            existing = (sim.positions, sim.radii) if sim.n else None
            pos, rad, requested = insert_spheres(
                s.region, list(radii), list(nfrac), seed=seed * 1000 + k, count=s.count, mass=s.mass,
                density=pm.density, existing=existing)
            n = len(rad)
            sim.add_particles(pos, np.tile(np.asarray(s.velocity, float), (n, 1)), np.zeros((n, 3)),
                              rad, np.full(n, pm.density), np.zeros(n, dtype=np.int64))
            meta.setdefault("variables", {}).setdefault("inserted", []).append(float(n))
            if n < requested:
                meta.setdefault("warnings", []).append(
                    f"fill {name}: inserted {n} of {requested} particles (region too full)")
            rec.advance(1, name)
        elif isinstance(s, SaveStage):
            rec.write_frame(rec.run_dir / f"{s.name}.dump")
        elif isinstance(s, LoadStage):
            from wrapper.bed import read_bed

            bed = read_bed(scene.bed_path(s))
            sim.add_particles(bed.x, bed.v, bed.omega, bed.radius, np.full(bed.n, pm.density),
                              np.zeros(bed.n, dtype=np.int64))
            meta.setdefault("variables", {}).setdefault("inserted", []).append(float(bed.n))
            if rec.trace_every:
                rec.write_trace()
        elif isinstance(s, PlaceStage):
            ps = s.particles
            n = len(ps)
            sim.add_particles(np.array([p.position for p in ps], float), np.array([p.velocity for p in ps], float),
                              np.array([p.omega for p in ps], float), np.array([p.radius for p in ps], float),
                              np.full(n, pm.density), np.zeros(n, dtype=np.int64))
            meta.setdefault("variables", {}).setdefault("inserted", []).append(float(n))
            if rec.trace_every:
                rec.write_trace()  # LIGGGHTS dumps the placed state at the first run's setup
        elif isinstance(s, RunStage):
            rec.advance(scene.steps(s.duration), name)
        elif isinstance(s, MoveStage):
            # the deck's fix move/mesh + run + unfix
            sim.set_mesh_velocity(walls[s.wall], s.velocity)
            rec.advance(scene.steps(s.duration), name)
            sim.set_mesh_velocity(walls[s.wall], None)
        elif isinstance(s, WiggleStage):
            # the deck's fix move/mesh wiggle + run + unfix
            sim.set_mesh_wiggle(walls[s.wall], s.amplitude, s.period)
            rec.advance(scene.steps(s.duration), name)
            sim.set_mesh_wiggle(walls[s.wall])
        elif isinstance(s, (RotateStage, RiggleStage)):
            # the deck's fix move/mesh rotate (riggle) + run + unfix
            origin, axis = scene.rotation(s)
            sim.set_mesh_rotation(walls[s.wall], origin, axis, s.period,
                                  s.amplitude_deg if isinstance(s, RiggleStage) else None)
            rec.advance(scene.steps(s.duration), name)
            sim.set_mesh_rotation(walls[s.wall])
        elif isinstance(s, SettleStage):
            chunk = scene.steps(s.check_interval)
            for _ in range(max(1, math.ceil(s.max_time / s.check_interval))):
                rec.advance(chunk, name)
                if sim.kinetic_energy() < s.ke_threshold:
                    break
            meta["variables"].setdefault("settled_ke", []).append(sim.kinetic_energy())
        elif isinstance(s, OpenStage):
            for w in s.remove:
                sim.remove_wall(walls[w])
        elif isinstance(s, DischargeStage):
            if s.until_mass is not None:
                chunk = scene.steps(s.check_interval)
                for _ in range(max(1, math.ceil(s.max_time / s.check_interval))):
                    rec.advance(chunk, name)
                    if sim.discharged[0] >= s.until_mass:
                        break
            else:
                rec.advance(scene.steps(s.duration), name)
            meta["variables"].setdefault("mass_out", []).append(sim.discharged[0])


def run_reference(scene: Scene, run_dir: Path, *, threads: int = 1, strategy: str = "owner",
                  meta: dict | None = None, progress: bool | None = None) -> Result:
    """Run ``scene`` in ``run_dir`` on the reference solver; return the Result (not written;
    on KeyboardInterrupt it is written, failed, and the interrupt raised again)."""
    import numba

    from wrapper import __version__

    run_dir = Path(run_dir)
    (run_dir / "post").mkdir(parents=True, exist_ok=True)
    meta = dict(meta or {})
    meta.update(engine="reference", engine_version=f"{__version__} (numba {numba.__version__})",
                workers=threads, strategy=strategy, host=socket.gethostname(),
                command=f"reference_solver.run(threads={threads}, strategy={strategy!r})",
                machine=f"{platform.machine()} {platform.processor() or ''}".strip(),
                started=now_iso(), variables={}, warnings=[],
                omp_wait_policy=_jit.OMP_WAIT_POLICY_CHOICE)
    if threads > 1 and _jit.workers_sleep():
        meta["warnings"].append(
            f"OpenMP workers sleep at every barrier ({_jit.OMP_WAIT_POLICY_CHOICE}): right for "
            "shared cores, but on free cores it made 2 threads 2.3x slower here; rerun when "
            "the cores are free (the policy is chosen when the solver is imported), or set "
            "OMP_WAIT_POLICY=ACTIVE for a run of its own (lgh run, lgh bench: not lgh scaling, "
            "whose later runs would share the cores with the idle workers' spinning)")
    cores = os.cpu_count() or 1
    if threads > cores:
        meta["warnings"].append(
            f"{threads} threads on {cores} cores: the threads share cores (oversubscribed), "
            f"so no speedup beyond {cores}x is possible, and each parallel region waits for a thread "
            "that is not running (small scenes run many times slower)")
    t_wall = time.perf_counter()
    planned = scene.planned_steps()
    bar = Progress(f"reference x{threads}", planned, scene.timestep, enabled=progress)
    error = None
    interrupted = False
    sim = None
    rec = None
    try:
        sim, walls = build_simulation(scene, threads=threads, strategy=strategy)
        rec = _Recorder(scene, sim, run_dir, bar)
        run_stages(scene, sim, walls, rec, meta)
    except (SimulationError, InsertionError) as err:
        error = f"reference solver stopped: {err}"
    except KeyboardInterrupt:
        error = "interrupted by the user"
        interrupted = True  # recorded as failed below, then raised again (as a LIGGGHTS run is)
    finally:
        bar.close()
        if rec is not None:
            rec.close()
        meta["finished"] = now_iso()
        meta["wall_s"] = time.perf_counter() - t_wall
        meta["exit_code"] = 0 if error is None else 1
        meta["status"] = "ok" if error is None else "failed"
        meta["error"] = error
    thermo = pd.DataFrame(rec.rows if rec else [])
    timings = pd.DataFrame(columns=["phase", "seconds", "fraction"])
    if sim is not None:
        # JIT compilation happens inside the first run() calls; it is reported
        # apart and kept out of the loop time (a cached rerun compiles nothing).
        meta["compile_s"] = float(getattr(sim, "compile_seconds", 0.0))
        # LIGGGHTS' "Loop time" excludes each run's setup (list build, first force
        # evaluation); so does ours.
        meta["setup_s"] = float(getattr(sim, "setup_seconds", 0.0))
        meta["loop_s"] = max(0.0, rec.loop_s - meta["compile_s"] - meta["setup_s"])
        meta["steps"] = sim.step_count
        t = {p: float(sim.timers.get(p, 0.0)) for p in PHASES}
        accounted = sum(v for p, v in t.items() if p != "other")
        t["other"] = max(0.0, meta["loop_s"] - accounted) + t["other"]
        total = sum(t.values()) or 1.0
        timings = pd.DataFrame({"phase": list(t), "seconds": list(t.values()),
                                "fraction": [v / total for v in t.values()]})
        # Same names as the LIGGGHTS log's "Neighbor list builds" and "Dangerous builds".
        meta["neighbor_builds"] = int(sim.neigh_builds)
        meta["dangerous_builds"] = int(sim.dangerous_builds)
        # parallel regions a compiled step ran in (Simulation's one_region) and why
        if sim.step_regions is not None:
            meta["step_regions"] = int(sim.step_regions)
            meta["step_regions_reason"] = sim.step_regions_reason
        # the parallel regions' own time and the chunks' time in them (lgh scaling's loss budget)
        meta["parallel"] = sim.parallel_profile()
        if getattr(sim, "lost_count", 0):
            meta["warnings"].append(f"{sim.lost_count} particles left the domain and were deleted "
                                    "(as LIGGGHTS' thermo_modify lost ignore)")
    discharge = (thermo[["time", "mass_out", "count_out"]].reset_index(drop=True)
                 if len(thermo) and scene.measure.outlet is not None
                 else pd.DataFrame(columns=["time", "mass_out", "count_out"]))
    result = Result(meta=meta, thermo=thermo, discharge=discharge, timings=timings)
    if interrupted:
        result.write(run_dir)
        raise KeyboardInterrupt
    return result
