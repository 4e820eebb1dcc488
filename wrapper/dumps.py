"""Particle dumps of a run directory: find them, read them (both engines alike).

Both engines write legacy VTK files ``post/particles_<step>.vtk`` every
``measure.dump_interval``:

- LIGGGHTS (``dump custom/vtk``) writes POLYDATA with the points in single
  precision and the point-data arrays ``id`` (int), ``type`` (int),
  ``v`` (m/s, 3), ``f`` (N, 3), ``radius`` (m) and ``omega`` (1/s, 3); beside
  each it writes ``particles_boundingBox_<step>.vtk``, which is not a dump.
- The reference solver (meshio, ``reference_solver.runner.write_dump``) writes an
  UNSTRUCTURED_GRID of vertex cells with the same array names and types.

VTK's own legacy reader (through pyvista) reads both; meshio cannot read
LIGGGHTS' POLYDATA.  Only points and point data are used.  A parser reads, it
never renders: pictures are made in :mod:`wrapper.pictures`.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import LghError

DUMP_NAME = re.compile(r"^particles_(\d+)\.vtk$")
#: Point-data names of LIGGGHTS' ``dump custom/vtk`` (id type radius x y z vx vy vz fx fy fz
#: omegax omegay omegaz): the x/y/z columns become the points, vector columns are grouped.
POINT_DATA_NAMES = ("id", "type", "v", "f", "radius", "omega")
_POINTS_LINE = re.compile(rb"^POINTS\s+(\d+)\s", re.M)


class DumpError(LghError):
    """A dump file is missing, unreadable, or lacks a point-data array we need."""


@dataclass(frozen=True)
class DumpFile:
    """One dump on disk: its step, simulated time (s, None when the timestep is unknown)
    and the number of particles its header announces."""

    path: Path
    step: int
    time: float | None
    count: int


@dataclass
class ParticleFrame:
    """The particles of one dump.  Positions (m, (n, 3)), radius (m), velocity (m/s, (n, 3)
    or None when the dump has no ``v``), ids and types (ints)."""

    step: int
    time: float | None
    positions: np.ndarray
    radius: np.ndarray
    velocity: np.ndarray | None
    ids: np.ndarray
    types: np.ndarray

    def __len__(self) -> int:
        return len(self.radius)

    @property
    def speed(self) -> np.ndarray:
        if self.velocity is None:
            raise DumpError(f"dump of step {self.step} has no velocity array 'v'")
        return np.linalg.norm(self.velocity, axis=1)

    def select(self, mask: np.ndarray) -> "ParticleFrame":
        """The particles where ``mask`` is true (a new frame)."""
        return ParticleFrame(self.step, self.time, self.positions[mask], self.radius[mask],
                             None if self.velocity is None else self.velocity[mask],
                             self.ids[mask], self.types[mask])


def run_timestep(run_dir: Path) -> float | None:
    """The run's time step (s) from run.json, or None (a user deck without a timestep line)."""
    try:
        meta = json.loads((Path(run_dir) / "run.json").read_text())
    except (OSError, ValueError):
        return None
    dt = meta.get("timestep")
    return float(dt) if dt else None


def _header_count(path: Path) -> int:
    """Particles announced by a legacy VTK header (``POINTS n type``), without reading the data."""
    with open(path, "rb") as fh:
        head = fh.read(512)
    m = _POINTS_LINE.search(head)
    if m is None:
        raise DumpError(f"{path}: not a legacy VTK particle dump (no POINTS line in its header)")
    return int(m.group(1))


def list_dumps(run_dir: Path, *, include_empty: bool = False) -> list[DumpFile]:
    """Dumps under ``run_dir/post`` in step order (LIGGGHTS' bounding-box files skipped).

    Dumps with no particles (LIGGGHTS writes one at step 0, before the fill) are
    left out unless ``include_empty``.
    """
    post = Path(run_dir) / "post"
    dt = run_timestep(run_dir)
    out = []
    for p in post.glob("particles_*.vtk") if post.is_dir() else ():
        m = DUMP_NAME.match(p.name)
        if not m:
            continue
        step = int(m.group(1))
        n = _header_count(p)
        if n or include_empty:
            out.append(DumpFile(p, step, step * dt if dt is not None else None, n))
    return sorted(out, key=lambda d: d.step)


def read_dump(dump: DumpFile | Path, *, need_velocity: bool = False) -> ParticleFrame:
    """Read one dump (either engine's) into a ParticleFrame.  Raises DumpError."""
    import pyvista as pv

    if not isinstance(dump, DumpFile):
        path = Path(dump)
        m = DUMP_NAME.match(path.name)
        dump = DumpFile(path, int(m.group(1)) if m else 0, None, _header_count(path))
    path = dump.path
    if not path.is_file():
        raise DumpError(f"{path}: no such dump")
    try:
        mesh = pv.read(str(path), force_ext=".vtk")
    except Exception as err:  # VTK raises plain exceptions with its own message
        raise DumpError(f"{path}: unreadable VTK dump: {err}") from None
    names = set(mesh.point_data.keys())
    n = mesh.n_points
    if n != dump.count:
        raise DumpError(f"{path}: header announces {dump.count} particles, VTK read {n} "
                        "(truncated file, or an array type VTK cannot read)")
    need = {"radius"} | ({"v"} if need_velocity else set())
    missing = sorted(need - names)
    if missing:
        raise DumpError(f"{path}: no point data {', '.join(repr(m) for m in missing)}; "
                        f"it has {', '.join(sorted(names)) or 'none'} "
                        f"(LIGGGHTS names: {', '.join(POINT_DATA_NAMES)})")

    def arr(name, dtype, default):
        return np.asarray(mesh.point_data[name], dtype=dtype) if name in names else default

    return ParticleFrame(
        step=dump.step,
        time=dump.time,
        positions=np.asarray(mesh.points, dtype=np.float64).reshape(-1, 3),
        radius=arr("radius", np.float64, None).reshape(-1),
        velocity=arr("v", np.float64, None),
        ids=arr("id", np.int64, np.arange(1, n + 1)).reshape(-1),
        types=arr("type", np.int64, np.ones(n, dtype=np.int64)).reshape(-1),
    )
