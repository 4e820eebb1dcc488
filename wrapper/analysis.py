"""Analysis of Results: the steady window of a discharge curve and its rate.

Only ever reads Result tables; never knows which engine made them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd


@dataclass(frozen=True)
class SteadyRate:
    """Discharge rate (kg/s) over the steady window [t_start, t_end] (s)."""

    rate: float
    stderr: float  # kg/s, from the spread of the rates of 4 sub-windows
    t_start: float
    t_end: float
    emptied: bool  # the flow stopped before the end of the record
    n_points: int


def steady_rate(discharge: pd.DataFrame, lo_frac: float = 0.15, hi_frac: float = 0.85,
                blocks: int = 4) -> SteadyRate:
    """Rate of a cumulative discharge curve over its steady part.

    The start-up transient is the time until ``lo_frac`` of the finally
    discharged mass has left; the end is where ``hi_frac`` has left if the
    flow stopped (the hopper emptied or clogged), else the last record.  The
    rate is the least-squares slope over that window; its standard error is
    the standard deviation of the slopes of ``blocks`` equal sub-windows over
    sqrt(blocks) (grain-scale flow is intermittent and correlated in time, so
    the regression's own error would be far too small).
    """
    d = discharge.sort_values("time")
    t = d["time"].to_numpy(float)
    m = d["mass_out"].to_numpy(float)
    if len(t) < 8 or m[-1] <= 0:
        raise ValueError("discharge curve too short or nothing discharged")
    final = m[-1]
    # Flow stopped if the last 10 % of the record added under 1 % of the mass.
    tail = t >= t[0] + 0.9 * (t[-1] - t[0])
    emptied = (m[-1] - m[tail][0]) < 0.01 * final
    if emptied:
        final_t = t[np.argmax(m >= final)]  # first time the final mass was reached
    else:
        final_t = t[-1]
    t_start = t[np.argmax(m >= lo_frac * final)]
    t_end = t[np.argmax(m >= hi_frac * final)] if emptied else final_t
    win = (t >= t_start) & (t <= t_end)
    if win.sum() < 2 * blocks:
        raise ValueError("steady window holds too few points; record the discharge more often")
    tw, mw = t[win], m[win]
    rate = float(np.polyfit(tw, mw, 1)[0])
    edges = np.linspace(tw[0], tw[-1], blocks + 1)
    sub = []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (tw >= a) & (tw <= b)
        if sel.sum() >= 2:
            sub.append(np.polyfit(tw[sel], mw[sel], 1)[0])
    stderr = float(np.std(sub, ddof=1) / np.sqrt(len(sub))) if len(sub) > 1 else float("nan")
    return SteadyRate(rate=rate, stderr=stderr, t_start=float(t_start), t_end=float(t_end),
                      emptied=bool(emptied), n_points=int(win.sum()))


def open_time(thermo: pd.DataFrame) -> float | None:
    """Simulated time (s) at which the discharge stage began, if there is one."""
    rows = thermo[thermo["stage"].astype(str).str.startswith("discharge")]
    return float(rows["time"].min()) if len(rows) else None


def beverloo_rate(orifice: float, d: float, bulk_density: float, c: float = 0.58, k: float = 1.4,
                  g: float = 9.81) -> float:
    """Beverloo's law W = C rho_b sqrt(g) (D0 - k d)^2.5 (kg/s) for a flat-bottomed silo.

    ``orifice`` D0 and particle diameter ``d`` in m, bulk density in kg/m^3.
    Zero when the orifice is under k particle diameters.
    """
    eff = orifice - k * d
    return c * bulk_density * np.sqrt(g) * eff**2.5 if eff > 0 else 0.0


def fit_beverloo_c(orifices, rates, d: float, bulk_density: float, k: float = 1.4, g: float = 9.81) -> float:
    """Least-squares C of Beverloo's law for measured (orifice m, rate kg/s) pairs at fixed k."""
    x = np.array([bulk_density * np.sqrt(g) * max(o - k * d, 0.0) ** 2.5 for o in orifices])
    y = np.asarray(rates, float)
    return float((x @ y) / (x @ x))


def bed_bulk_density(z_top_frac: float, positions, radii, density: float, area: float,
                     z_floor: float) -> float:
    """Bulk density (kg/m^3) of a settled bed: its mass over floor area x bed height.

    The bed height is taken at the ``z_top_frac`` quantile of particle tops
    (so a few particles resting high do not inflate it), measured from the floor.
    """
    tops = np.asarray(positions)[:, 2] + np.asarray(radii)
    height = float(np.quantile(tops, z_top_frac)) - z_floor
    mass = float(np.sum(density * 4.0 / 3.0 * np.pi * np.asarray(radii) ** 3))
    return mass / (area * height)


def bed_packing_fraction(scene, positions, radii) -> float:
    """Solid fraction of a settled bed, measured inside its interior.

    The measuring volume keeps two largest diameters away from the walls, the
    floor (or the top of a hopper's cone) and the free surface (taken at the 95th
    percentile of particle tops), so wall ordering does not bias it; particles
    count whole when their centre lies inside (a surface error of order d / L).
    NaN when the bed is too shallow for such a volume.
    """
    from .scene import HopperWall

    x = np.asarray(positions)
    r = np.asarray(radii)
    if len(r) == 0:
        return float("nan")
    d = 2 * float(r.max())
    top = float(np.quantile(x[:, 2] + r, 0.95)) - 2 * d
    hop = next((w for w in scene.walls if isinstance(w, HopperWall)), None)
    if hop is not None:
        cx, cy = hop.center
        rad = hop.barrel_diameter / 2 - 2 * d
        bottom = hop.z_orifice + hop.cone_height + 2 * d
        if rad <= 0 or top <= bottom:
            return float("nan")
        inside = ((x[:, 0] - cx) ** 2 + (x[:, 1] - cy) ** 2 < rad**2) & (x[:, 2] > bottom) & (x[:, 2] < top)
        volume = np.pi * rad**2 * (top - bottom)
    else:
        lo = x.min(axis=0) + 2 * d
        hi = x.max(axis=0) - 2 * d
        hi[2] = top
        if np.any(hi <= lo):
            return float("nan")
        inside = np.all((x > lo) & (x < hi), axis=1)
        volume = float(np.prod(hi - lo))
    return float(np.sum(4.0 / 3.0 * np.pi * r[inside] ** 3) / volume)


def time_to_empty(discharge: pd.DataFrame, inserted_mass: float, t_open: float | None,
                  fraction: float = 0.99) -> float | None:
    """Time (s) from opening until ``fraction`` of the inserted mass has left; None if it never did."""
    d = discharge[discharge["mass_out"] >= fraction * inserted_mass]
    if d.empty or t_open is None:
        return None
    return float(d["time"].iloc[0] - t_open)
