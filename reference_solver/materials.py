"""Material tables: per-type properties -> per-type-pair contact constants.

The definitions follow LIGGGHTS-PUBLIC 3.8 ``global_properties.cpp``
(``createYeff``, ``createGeff``, ``createBetaEff``) and the Hertz model in
``normal_model_hertz.h``; the code here is ours, written from the formulas.
Every quantity is evaluated in the same floating-point order as LIGGGHTS so
that a two-body trajectory can agree with the real engine to the last bit.

Formulas (SI units)
-------------------
``Yeff_ij = 1 / ((1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j)``                  (Pa)

``Geff_ij = 1 / (2 (2 - nu_i)(1 + nu_i)/E_i + 2 (2 - nu_j)(1 + nu_j)/E_j)`` (Pa)

``betaeff_ij = ln(e_ij) / sqrt(ln(e_ij)^2 + pi^2)``   (dimensionless, <= 0)

With ``sqrtval = sqrt(reff * deltan)`` (m) the Hertz model uses
``kn = 4/3 Yeff sqrtval`` (N/m), ``kt = St = 8 Geff sqrtval`` (N/m),
``Sn = 2 Yeff sqrtval`` (N/m), ``gamman = -2 sqrt(5/6) betaeff sqrt(Sn meff)``
and ``gammat = -2 sqrt(5/6) betaeff sqrt(St meff)`` (kg/s).

The pair table built here holds the type-pair factors of those products,
each computed exactly as the left-to-right evaluation in LIGGGHTS would
(``4./3.*Yeff`` first, then ``* sqrtval``), so folding them in changes no bit.
"""
from __future__ import annotations

import math

import numpy as np

#: sqrt(5/6) as the literal LIGGGHTS uses (normal_model_hertz.h)
SQRT_FIVE_OVER_SIX = 0.91287092917527685576161630466800355658790782499663875

# column layout of the pair table (ntypes, ntypes, NCOL)
C_KN = 0      #: (4/3) Yeff            -> kn = C_KN * sqrtval         (Pa)
C_SN = 1      #: 2 Yeff                -> Sn = C_SN * sqrtval         (Pa)
C_ST = 2      #: 8 Geff                -> St = kt = C_ST * sqrtval    (Pa)
C_GAMMA = 3   #: -2 sqrt(5/6) betaeff  -> gamma = C_GAMMA * sqrt(S meff) (-)
C_MU = 4      #: sliding friction coefficient                          (-)
C_RMU = 5     #: rolling friction coefficient (cdt), 0 if unused        (-)
C_COH = 6     #: cohesion energy density (sjkr), 0 if unused            (J/m^3)
NCOL = 7

#: LIGGGHTS refuses youngsModulus < 5e6 in SI units (global_properties.cpp)
MIN_YOUNGS_SI = 5e6


def _as_vector(name, value, ntypes=None):
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name}: must be a 1-d array with one entry per type, got shape {arr.shape}")
    if ntypes is not None and arr.size != ntypes:
        raise ValueError(f"{name}: expected {ntypes} entries (one per type), got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {arr}")
    return arr


def _as_matrix(name, value, ntypes):
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (ntypes, ntypes):
        raise ValueError(f"{name}: expected shape ({ntypes}, {ntypes}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite")
    if not np.array_equal(arr, arr.T):
        raise ValueError(f"{name}: must be symmetric (a property of the type pair)")
    return arr


def youngs_effective(youngs, poisson):
    """Effective Young's modulus ``Yeff`` (ntypes, ntypes) in Pa (global_properties.cpp)."""
    n = len(youngs)
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            yi, yj, vi, vj = float(youngs[i]), float(youngs[j]), float(poisson[i]), float(poisson[j])
            out[i, j] = 1.0 / ((1.0 - math.pow(vi, 2.0)) / yi + (1.0 - math.pow(vj, 2.0)) / yj)
    return out


def shear_effective(youngs, poisson):
    """Effective shear modulus ``Geff`` (ntypes, ntypes) in Pa (global_properties.cpp)."""
    n = len(youngs)
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            yi, yj, vi, vj = float(youngs[i]), float(youngs[j]), float(poisson[i]), float(poisson[j])
            out[i, j] = 1.0 / (2.0 * (2.0 - vi) * (1.0 + vi) / yi + 2.0 * (2.0 - vj) * (1.0 + vj) / yj)
    return out


def beta_effective(restitution):
    """Damping ratio ``betaeff = ln e / sqrt(ln^2 e + pi^2)`` (dimensionless, <= 0)."""
    e = np.asarray(restitution, dtype=np.float64)
    out = np.empty_like(e)
    for idx, val in np.ndenumerate(e):
        lg = math.log(float(val))
        out[idx] = lg / math.sqrt(math.pow(lg, 2.0) + math.pow(math.pi, 2.0))
    return out


def pair_table(youngs, poisson, restitution, friction, rolling_friction=None, cohesion=None):
    """Validate per-type material data and build the contact constant table.

    Parameters
    ----------
    youngs, poisson : (ntypes,) arrays
        Young's modulus (Pa, >= 5e6 as LIGGGHTS requires in SI) and Poisson
        ratio (0 <= nu <= 0.5) of each type (walls are types too).
    restitution, friction : (ntypes, ntypes) symmetric arrays
        Coefficient of restitution (0.05 < e <= 1) and of sliding friction (>= 0).
    rolling_friction : (ntypes, ntypes) symmetric array or None
        Coefficient of rolling friction of the ``cdt`` model (>= 0).
    cohesion : (ntypes, ntypes) symmetric array or None
        Cohesion energy density of the ``sjkr`` model (J/m^3, >= 0).

    Returns
    -------
    table : (ntypes, ntypes, NCOL) float64 array, columns ``C_*`` above.
    """
    youngs = _as_vector("youngs", youngs)
    ntypes = youngs.size
    poisson = _as_vector("poisson", poisson, ntypes)
    if np.any(youngs < MIN_YOUNGS_SI):
        raise ValueError(f"youngs: LIGGGHTS requires youngsModulus >= 5e6 Pa in SI units, got {youngs}")
    if np.any((poisson < 0.0) | (poisson > 0.5)):
        raise ValueError(f"poisson: must be in [0, 0.5], got {poisson}")
    restitution = _as_matrix("restitution", restitution, ntypes)
    if np.any((restitution <= 0.05) | (restitution > 1.0)):
        raise ValueError(f"restitution: LIGGGHTS requires 0.05 < e <= 1, got {restitution}")
    friction = _as_matrix("friction", friction, ntypes)
    if np.any(friction < 0.0):
        raise ValueError("friction: must be >= 0")
    if rolling_friction is not None:
        rolling_friction = _as_matrix("rolling_friction", rolling_friction, ntypes)
        if np.any(rolling_friction < 0.0):
            raise ValueError("rolling_friction: must be >= 0")
    if cohesion is not None:
        cohesion = _as_matrix("cohesion", cohesion, ntypes)
        if np.any(cohesion < 0.0):
            raise ValueError("cohesion: must be >= 0 (J/m^3)")

    yeff = youngs_effective(youngs, poisson)
    geff = shear_effective(youngs, poisson)
    beta = beta_effective(restitution)
    table = np.zeros((ntypes, ntypes, NCOL))
    for i in range(ntypes):
        for j in range(ntypes):
            # each entry is the leading part of LIGGGHTS' left-to-right product
            table[i, j, C_KN] = 4.0 / 3.0 * yeff[i, j]
            table[i, j, C_SN] = 2.0 * yeff[i, j]
            table[i, j, C_ST] = 8.0 * geff[i, j]
            table[i, j, C_GAMMA] = -2.0 * SQRT_FIVE_OVER_SIX * beta[i, j]
            table[i, j, C_MU] = friction[i, j]
            table[i, j, C_RMU] = 0.0 if rolling_friction is None else rolling_friction[i, j]
            table[i, j, C_COH] = 0.0 if cohesion is None else cohesion[i, j]
    return np.ascontiguousarray(table)


def sphere_mass(radius, density):
    """Mass of a sphere, kg: ``4 pi / 3 * r * r * r * rho`` in LIGGGHTS' order (set.cpp)."""
    r = np.asarray(radius, dtype=np.float64)
    rho = np.asarray(density, dtype=np.float64)
    return 4.0 * math.pi / 3.0 * r * r * r * rho
