"""Triangle meshes of the scene's walls, written to and read from STL with meshio.

The same STL files feed LIGGGHTS (``fix mesh/surface``) and the reference
solver, so both engines see identical triangles.  Lengths in metres.
"""
from __future__ import annotations

import math
from pathlib import Path

import meshio
import numpy as np

from .scene import MESH_WALLS, DieTableWall, DrumWall, HopperWall, Scene, ShoeWall, StlWall

UNIT_SCALE = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}


def hopper_triangles(w: HopperWall) -> np.ndarray:
    """(m, 3, 3) triangles of a hopper: cone frustum (or flat annulus) plus barrel.

    Triangles are wound so that normals point into the hopper (towards the
    particles); LIGGGHTS does not need that, but it keeps the mesh tidy.
    """
    n = w.segments
    cx, cy = w.center
    r0, r1 = w.orifice_diameter / 2, w.barrel_diameter / 2
    z0 = w.z_orifice
    z1 = z0 + w.cone_height
    z2 = z1 + w.barrel_height
    ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    ring = lambda r, z: np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang), np.full(n, z)], axis=1)
    rings = [ring(r0, z0), ring(r1, z1), ring(r1, z2)]
    tris = []
    for lower, upper in zip(rings[:-1], rings[1:]):
        for k in range(n):
            k1 = (k + 1) % n
            tris.append([lower[k], upper[k], lower[k1]])
            tris.append([lower[k1], upper[k], upper[k1]])
    return np.asarray(tris, dtype=float)


def drum_triangles(w: DrumWall) -> np.ndarray:
    """(4 segments, 3, 3) triangles of a closed drum: the mantle (two triangles a side,
    nodes on the radius) and two flat end caps (a fan about the axis each).

    Normals point into the drum.  In the drum's own frame (u, v, axis), with (u, v,
    axis) the cyclic order after the axis (x: y, z; y: z, x; z: x, y), the mantle's
    nodes sit at angles 2 pi k / segments from u.
    """
    n = w.segments
    a = "xyz".index(w.axis)
    iu, iv = (a + 1) % 3, (a + 2) % 3
    ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    c = np.asarray(w.center, dtype=float)

    def ring(s):
        pts = np.tile(c, (n, 1))
        pts[:, iu] += w.radius * np.cos(ang)
        pts[:, iv] += w.radius * np.sin(ang)
        pts[:, a] += s
        return pts

    h = w.length / 2
    lo, hi = ring(-h), ring(h)
    end_lo, end_hi = c.copy(), c.copy()
    end_lo[a] -= h
    end_hi[a] += h
    tris = []
    for k in range(n):
        k1 = (k + 1) % n
        tris.append([lo[k], hi[k], lo[k1]])      # mantle, normal to the axis
        tris.append([lo[k1], hi[k], hi[k1]])
        tris.append([end_lo, lo[k], lo[k1]])     # cap at -length/2, normal +axis
        tris.append([end_hi, hi[k1], hi[k]])     # cap at +length/2, normal -axis
    return np.asarray(tris, dtype=float)


def rectangle_triangles(corners) -> list:
    """Two triangles of the planar quadrilateral a, b, c, d (in order around it)."""
    a, b, c, d = corners
    return [[a, b, c], [a, c, d]]


def die_table_triangles(w: DieTableWall) -> np.ndarray:
    """(m, 3, 3) triangles of a table top with a rectangular die cavity.

    The top is the 3 x 3 grid of rectangles cut by the die's edge lines, less the
    middle one (the opening): every edge is shared whole by its neighbours.  Then
    the four side walls of the cavity and its floor.  Normals point to the powder
    (up on the top and the floor, into the cavity on the walls).
    """
    z, zb = w.z, w.z - w.die_depth
    xs = (w.lo[0], w.die_lo[0], w.die_hi[0], w.hi[0])
    ys = (w.lo[1], w.die_lo[1], w.die_hi[1], w.hi[1])
    tris = []
    for i in range(3):
        for j in range(3):
            if i == 1 and j == 1:
                continue
            x0, x1, y0, y1 = xs[i], xs[i + 1], ys[j], ys[j + 1]
            tris += rectangle_triangles([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)])
    (x0, y0), (x1, y1) = w.die_lo, w.die_hi
    tris += rectangle_triangles([(x0, y0, zb), (x1, y0, zb), (x1, y1, zb), (x0, y1, zb)])  # floor
    tris += rectangle_triangles([(x0, y0, zb), (x0, y0, z), (x1, y0, z), (x1, y0, zb)])    # y = y0
    tris += rectangle_triangles([(x1, y1, zb), (x1, y1, z), (x0, y1, z), (x0, y1, zb)])    # y = y1
    tris += rectangle_triangles([(x0, y1, zb), (x0, y1, z), (x0, y0, z), (x0, y0, zb)])    # x = x0
    tris += rectangle_triangles([(x1, y0, zb), (x1, y0, z), (x1, y1, z), (x1, y1, zb)])    # x = x1
    return np.asarray(tris, dtype=float)


def shoe_triangles(w: ShoeWall) -> np.ndarray:
    """(8, 3, 3) triangles of a feed shoe: four side walls, open top and bottom."""
    (x0, y0), (x1, y1) = w.lo, w.hi
    z0, z1 = w.z_bottom, w.z_bottom + w.height
    tris = []
    ring = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    for (ax, ay), (bx, by) in zip(ring, ring[1:] + ring[:1]):
        tris += rectangle_triangles([(ax, ay, z0), (bx, by, z0), (bx, by, z1), (ax, ay, z1)])
    return np.asarray(tris, dtype=float)


def square_triangles(center: tuple[float, float], half: float, z: float) -> np.ndarray:
    """Two triangles forming a horizontal square of half-width ``half`` at height ``z``."""
    cx, cy = center
    a = (cx - half, cy - half, z)
    b = (cx + half, cy - half, z)
    c = (cx + half, cy + half, z)
    d = (cx - half, cy + half, z)
    return np.asarray([[a, b, c], [a, c, d]], dtype=float)


def outlet_triangles(scene: Scene) -> np.ndarray:
    """Counting plane covering the whole domain cross-section at measure.outlet.z."""
    lo, hi = scene.domain.lo, scene.domain.hi
    center = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)
    # Just inside the box: LIGGGHTS deletes mesh elements whose nodes lie outside it.
    half = 0.499 * min(hi[0] - lo[0], hi[1] - lo[1])
    return square_triangles(center, half, scene.measure.outlet.z)


def read_stl(path: Path, scale: float = 1.0) -> np.ndarray:
    # meshio first tries the binary layout; on an ASCII file that probe
    # overflows harmlessly, so silence numpy's warning for the read.
    with np.errstate(over="ignore"):
        mesh = meshio.read(str(path), file_format="stl")
    cells = np.concatenate([c.data for c in mesh.cells if c.type == "triangle"])
    return mesh.points[cells].astype(float) * scale


def write_stl(triangles: np.ndarray, path: Path) -> None:
    """Write (m, 3, 3) triangles as an ASCII STL (LIGGGHTS reads ASCII STL)."""
    pts = triangles.reshape(-1, 3)
    cells = np.arange(len(pts)).reshape(-1, 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    meshio.write_points_cells(str(path), pts, [("triangle", cells)], file_format="stl", binary=False)


def wall_triangles(scene: Scene, wall) -> np.ndarray:
    """Triangles (m) of a mesh wall (hopper or user STL, scaled to metres)."""
    if isinstance(wall, HopperWall):
        return hopper_triangles(wall)
    if isinstance(wall, StlWall):
        return read_stl(scene.stl_path(wall), UNIT_SCALE[wall.units] * wall.scale)
    if isinstance(wall, DieTableWall):
        return die_table_triangles(wall)
    if isinstance(wall, ShoeWall):
        return shoe_triangles(wall)
    if isinstance(wall, DrumWall):
        return drum_triangles(wall)
    raise TypeError(f"wall {wall.name} is not a mesh")


def is_mesh(wall) -> bool:
    return isinstance(wall, MESH_WALLS)
