"""Seeded random insertion of non-overlapping spheres into a region.

The reference solver's counterpart of LIGGGHTS' ``fix insert/pack ... all_in
yes overlapcheck yes``: random sequential addition, largest classes first (as
LIGGGHTS does, for a higher reachable packing), every sphere wholly inside the
region and overlapping no other.  The random streams of the two engines differ,
so the two beds are statistically, not particle-wise, equal.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit


class InsertionError(RuntimeError):
    pass


#: region kinds of :func:`_place`
BOX, CYLINDER = 0, 1
#: the most cells of the insertion grid (one int64 each: 512 MB), so that a region vast
#: against its particles is refused with its sizes rather than exhausting memory
MAX_GRID_CELLS = 1 << 26


def _region_params(region, radii: np.ndarray) -> tuple[int, np.ndarray]:
    """The region as :func:`_place` takes it (kind, parameters), after refusing a region
    too thin for one of ``radii``, with the message the sampling used to raise."""
    if region.kind == "box":
        lo = np.asarray(region.lo, float)
        hi = np.asarray(region.hi, float)
        for r in radii:
            if np.any(lo + r >= hi - r):
                raise InsertionError("insertion box is thinner than a particle")
        return BOX, np.concatenate([lo, hi])
    for r in radii:
        if region.radius - r <= 0 or region.z_max - region.z_min <= 2 * r:
            raise InsertionError("insertion cylinder is thinner than a particle")
    return CYLINDER, np.array([region.center[0], region.center[1], region.radius,
                               region.z_min, region.z_max])


def _region_box(region) -> tuple[np.ndarray, np.ndarray]:
    if region.kind == "box":
        return np.asarray(region.lo, float), np.asarray(region.hi, float)
    c0, c1 = region.center
    return (np.array([c0 - region.radius, c1 - region.radius, region.z_min]),
            np.array([c0 + region.radius, c1 + region.radius, region.z_max]))


@njit
def _cell_ijk(p0, p1, p2, cell, glo):
    """The grid indices of the cell holding (p0, p1, p2) (numba's float ``//`` is Python's
    and numpy's, to the bit)."""
    return int(p0 // cell) - glo[0], int(p1 // cell) - glo[1], int(p2 // cell) - glo[2]


@njit
def _bin(xyz, n0, cell, glo, gdim, head, nxt):
    """Link the first ``n0`` spheres of ``xyz`` into the cells of the grid (those outside
    it are too far from the region to meet a sphere placed in it)."""
    for i in range(n0):
        ci, cj, ck = _cell_ijk(xyz[i, 0], xyz[i, 1], xyz[i, 2], cell, glo)
        if 0 <= ci < gdim[0] and 0 <= cj < gdim[1] and 0 <= ck < gdim[2]:
            c = (ci * gdim[1] + cj) * gdim[2] + ck
            nxt[i] = head[c]
            head[c] = i


@njit
def _place(rng, kind, prm, wanted, cell, glo, gdim, head, nxt, xyz, rad, n0, max_attempts):
    """Random sequential addition of the spheres ``wanted`` (radii, in order) after the
    ``n0`` already in ``xyz`` / ``rad``: each tries up to ``max_attempts`` random points
    of the region (kind, ``prm``: box lo and hi, or cylinder centre, radius, z range;
    the draws of the Python version it replaced, in the same order), and is kept at the
    first that overlaps no sphere in the 27 cells of size ``cell`` around it (``head`` /
    ``nxt``: the particles of each cell).  Returns how many spheres are in ``xyz``, or -1
    if a point fell outside the grid (which has a margin of two cells round the region)."""
    n = n0
    for r in wanted:
        for _ in range(max_attempts):
            if kind == BOX:
                p0 = (prm[0] + r) + rng.random() * ((prm[3] - r) - (prm[0] + r))
                p1 = (prm[1] + r) + rng.random() * ((prm[4] - r) - (prm[1] + r))
                p2 = (prm[2] + r) + rng.random() * ((prm[5] - r) - (prm[2] + r))
            else:
                rr = prm[2] - r
                # uniform in the disc: sqrt of a uniform radius fraction
                rho = rr * math.sqrt(rng.random())
                phi = 2 * math.pi * rng.random()
                p2 = prm[3] + r + rng.random() * (prm[4] - prm[3] - 2 * r)
                p0 = prm[0] + rho * math.cos(phi)
                p1 = prm[1] + rho * math.sin(phi)
            ci, cj, ck = _cell_ijk(p0, p1, p2, cell, glo)
            if ci < 1 or cj < 1 or ck < 1 or ci >= gdim[0] - 1 or cj >= gdim[1] - 1 \
                    or ck >= gdim[2] - 1:
                return -1  # a point outside the region's grid: a bug, not bad input
            ok = True
            for di in range(ci - 1, ci + 2):
                for dj in range(cj - 1, cj + 2):
                    for dk in range(ck - 1, ck + 2):
                        if di < 0 or dj < 0 or dk < 0 or di >= gdim[0] or dj >= gdim[1] \
                                or dk >= gdim[2]:
                            continue
                        j = head[(di * gdim[1] + dj) * gdim[2] + dk]
                        while j >= 0:
                            d0 = p0 - xyz[j, 0]
                            d1 = p1 - xyz[j, 1]
                            d2 = p2 - xyz[j, 2]
                            s = r + rad[j]
                            if d0 * d0 + d1 * d1 + d2 * d2 < s * s:
                                ok = False
                                break
                            j = nxt[j]
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                c = (ci * gdim[1] + cj) * gdim[2] + ck
                xyz[n, 0] = p0
                xyz[n, 1] = p1
                xyz[n, 2] = p2
                rad[n] = r
                nxt[n] = head[c]
                head[c] = n
                n += 1
                break
    return n


def insert_spheres(region, radii: list[float], number_fractions: list[float], *, seed: int,
                   count: int | None = None, mass: float | None = None, density: float = 1.0,
                   max_attempts: int = 2000, existing: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, int]:
    """Positions (n,3) m and radii (n,) m of inserted spheres, and how many were requested.

    Exactly one of ``count`` or ``mass`` (kg, with ``density`` kg/m^3) sets the target.
    Fewer than requested are returned (never an overlap) when the region is too full;
    the caller records that, as LIGGGHTS warns in the same situation.
    """
    rng = np.random.default_rng(seed)
    radii = np.asarray(radii, float)
    frac = np.asarray(number_fractions, float)
    if count is not None:
        n_class = np.floor(frac * count).astype(int)
        # Hand out the remainder to the classes with the largest fractional parts.
        rest = count - n_class.sum()
        order = np.argsort(-(frac * count - n_class), kind="stable")
        n_class[order[:rest]] += 1
        wanted = np.repeat(radii, n_class)
        requested = int(count)
    else:
        vol = 4.0 / 3.0 * math.pi * radii**3
        wanted_list = []
        total = 0.0
        while total < mass:
            k = rng.choice(len(radii), p=frac)
            wanted_list.append(radii[k])
            total += density * vol[k]
        wanted = np.asarray(wanted_list)
        requested = len(wanted)
    wanted = np.ascontiguousarray(np.sort(wanted)[::-1])  # largest first
    kind, prm = _region_params(region, np.unique(wanted))
    if existing is not None:
        ex_pos, ex_rad = (np.asarray(a, float) for a in existing)
    else:
        ex_pos, ex_rad = np.empty((0, 3)), np.empty(0)
    # a cell as wide as the largest new sphere and the largest sphere it can meet, so that
    # any overlap lies within one cell; spheres already there that are larger than the new
    # ones widen it (a cell of two new radii missed them, session 28)
    rmax = float(radii.max())
    cell = rmax + max(rmax, float(ex_rad.max()) if ex_rad.size else 0.0)
    # a grid of such cells over the region and two cells around it: a sphere placed in the
    # region overlaps only spheres whose centres lie in its own or a neighbouring cell
    blo, bhi = _region_box(region)
    glo = np.array([int(v // cell) - 2 for v in blo], np.int64)
    gdim = np.array([int(v // cell) + 3 for v in bhi], np.int64) - glo
    n_cells = int(np.prod(gdim.astype(float)))  # float: no int64 overflow on the way
    if n_cells > MAX_GRID_CELLS:
        raise InsertionError(
            f"insertion region of {bhi[0] - blo[0]:g} x {bhi[1] - blo[1]:g} x {bhi[2] - blo[2]:g} m "
            f"is {n_cells:.3g} cells of {cell:g} m (the largest particle's diameter), over the "
            f"{MAX_GRID_CELLS:.3g} ({MAX_GRID_CELLS * 8 >> 20} MB) the insertion grid may take: "
            f"use a smaller region")
    head = np.full(n_cells, -1, np.int64)
    n0 = len(ex_rad)
    xyz = np.empty((n0 + len(wanted), 3))
    rad = np.empty(n0 + len(wanted))
    xyz[:n0] = ex_pos
    rad[:n0] = ex_rad
    nxt = np.full(n0 + len(wanted), -1, np.int64)
    _bin(xyz, n0, cell, glo, gdim, head, nxt)
    n = _place(rng, kind, prm, wanted, cell, glo, gdim, head, nxt, xyz, rad, n0,
               int(max_attempts))
    if n < 0:
        raise RuntimeError("insertion: a sampled point fell outside the region's grid")
    return xyz[n0:n].copy(), rad[n0:n].copy(), requested
