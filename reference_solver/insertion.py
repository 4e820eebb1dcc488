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


class InsertionError(RuntimeError):
    pass


def _sample_point(rng, region, r: float) -> np.ndarray:
    if region.kind == "box":
        lo = np.asarray(region.lo) + r
        hi = np.asarray(region.hi) - r
        if np.any(lo >= hi):
            raise InsertionError("insertion box is thinner than a particle")
        return lo + rng.random(3) * (hi - lo)
    rr = region.radius - r
    if rr <= 0 or region.z_max - region.z_min <= 2 * r:
        raise InsertionError("insertion cylinder is thinner than a particle")
    # Uniform in the disc: sqrt of a uniform radius fraction.
    rho = rr * math.sqrt(rng.random())
    phi = 2 * math.pi * rng.random()
    z = region.z_min + r + rng.random() * (region.z_max - region.z_min - 2 * r)
    return np.array([region.center[0] + rho * math.cos(phi), region.center[1] + rho * math.sin(phi), z])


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
    wanted = np.sort(wanted)[::-1]  # largest first
    rmax = float(radii.max())
    cell = 2 * rmax
    grid: dict[tuple[int, int, int], list[int]] = {}
    pos = np.empty((len(wanted), 3))
    rad = np.empty(len(wanted))
    n = 0
    if existing is not None:
        ex_pos, ex_rad = existing
    else:
        ex_pos, ex_rad = np.empty((0, 3)), np.empty(0)
    all_pos = [p for p in ex_pos]
    all_rad = list(ex_rad)
    for i, p in enumerate(all_pos):
        grid.setdefault(tuple((p // cell).astype(int)), []).append(i)
    for r in wanted:
        for _ in range(max_attempts):
            p = _sample_point(rng, region, float(r))
            c = (p // cell).astype(int)
            ok = True
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for dz in (-1, 0, 1):
                        for j in grid.get((c[0] + dx, c[1] + dy, c[2] + dz), ()):
                            d = p - all_pos[j]
                            if d @ d < (r + all_rad[j]) ** 2:
                                ok = False
                                break
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                grid.setdefault(tuple(c), []).append(len(all_pos))
                all_pos.append(p)
                all_rad.append(float(r))
                pos[n] = p
                rad[n] = r
                n += 1
                break
    return pos[:n], rad[:n], requested
