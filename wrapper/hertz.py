"""Hertz theory of an elastic normal impact (used by validation and the impact benchmarks)."""
from __future__ import annotations

import math


def effective_modulus(e1: float, nu1: float, e2: float, nu2: float) -> float:
    """E* (Pa) of two bodies' Young's moduli and Poisson ratios, as LIGGGHTS' Hertz law has it:
    ``1 / ((1 - nu1^2) / E1 + (1 - nu2^2) / E2)``."""
    return 1.0 / ((1 - nu1**2) / e1 + (1 - nu2**2) / e2)


def hertz_impact(estar: float, rstar: float, mstar: float, speed: float) -> dict[str, float]:
    """Maximum overlap (m), maximum force (N) and contact time (s) of an elastic Hertz impact.

    ``estar`` effective Young's modulus (Pa), ``rstar`` effective radius (m), ``mstar``
    effective mass (kg), ``speed`` relative normal impact speed (m/s).
    """
    dmax = (15 * mstar * speed**2 / (16 * estar * math.sqrt(rstar))) ** 0.4
    return {"max_overlap_m": dmax,
            "max_force_N": 4.0 / 3.0 * estar * math.sqrt(rstar) * dmax**1.5,
            "contact_time_s": 2.868 * (mstar**2 / (rstar * estar**2 * speed)) ** 0.2}
