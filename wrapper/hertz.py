"""Hertz theory of an elastic normal impact (used by validation and the impact benchmarks)."""
from __future__ import annotations

import math


def hertz_impact(estar: float, rstar: float, mstar: float, speed: float) -> dict[str, float]:
    """Maximum overlap (m), maximum force (N) and contact time (s) of an elastic Hertz impact.

    ``estar`` effective Young's modulus (Pa), ``rstar`` effective radius (m), ``mstar``
    effective mass (kg), ``speed`` relative normal impact speed (m/s).
    """
    dmax = (15 * mstar * speed**2 / (16 * estar * math.sqrt(rstar))) ** 0.4
    return {"max_overlap_m": dmax,
            "max_force_N": 4.0 / 3.0 * estar * math.sqrt(rstar) * dmax**1.5,
            "contact_time_s": 2.868 * (mstar**2 / (rstar * estar**2 * speed)) ** 0.2}
