"""Time integration: LIGGGHTS ``fix nve/sphere`` (velocity Verlet), plus per-step checks.

From ``fix_nve_sphere.cpp`` (our code, same operation order):

* ``dtf = 0.5 dt`` (SI: ``ftm2v = 1``), ``dtfm_i = dtf / m_i`` (s/kg),
  ``dtirot_i = (dtf / 0.4) / (R_i R_i m_i)`` (s / (kg m^2)), inertia
  ``I = 2/5 m R^2``;
* ``initial_integrate``: ``v += dtfm f``; ``x += dt v``; ``w += dtirot T``;
* forces are then recomputed (``Pair``, gravity, walls);
* ``final_integrate``: ``v += dtfm f``; ``w += dtirot T``.

Both are parallel over chunks of particles.  ``dtfm``/``dtirot`` are
precomputed per particle (the same IEEE values LIGGGHTS computes every step);
a deleted particle has ``dtfm = dtirot = 0`` and never moves.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, njit_borrow, njit_parallel, prange
from .errors import LEFT_DOMAIN, MOVED_TOO_FAR, NONFINITE

INERTIA = 0.4  #: moment of inertia factor of a solid sphere (fix_nve_sphere.cpp)


def integration_factors(dt, mass, radius):
    """Per-particle half-kick factors ``(dtfm, dtirot)`` exactly as LIGGGHTS computes them."""
    dtf = 0.5 * dt * 1.0
    dtfrotate = dtf / INERTIA
    dtfm = dtf / mass
    dtirot = dtfrotate / (radius * radius * mass)
    return np.ascontiguousarray(dtfm), np.ascontiguousarray(dtirot)


@njit_parallel
def initial_integrate(x, v, omega, f, torque, dtfm, dtirot, dt, x_old, x_build,
                      skin, bounds, maxdisp, err):
    """First half kick and drift; returns nothing, writes ``maxdisp[c]``.

    ``maxdisp[c]`` = the largest squared displacement (m^2) since the last
    neighbour build in chunk c (LIGGGHTS ``neigh_modify check yes``).
    ``x_old`` receives the positions before the drift (for wall-crossing and
    outlet detection).  A particle moving more than ``skin`` in one step is
    an error (``MOVED_TOO_FAR``): contacts could be missed.
    """
    nchunk = bounds.size - 1
    skinsq = skin * skin
    for c in prange(nchunk):
        mx = 0.0
        for i in range(bounds[c], bounds[c + 1]):
            a = dtfm[i]
            x0 = x[i, 0]
            x1 = x[i, 1]
            x2 = x[i, 2]
            x_old[i, 0] = x0
            x_old[i, 1] = x1
            x_old[i, 2] = x2
            v0 = v[i, 0] + a * f[i, 0]
            v1 = v[i, 1] + a * f[i, 1]
            v2 = v[i, 2] + a * f[i, 2]
            v[i, 0] = v0
            v[i, 1] = v1
            v[i, 2] = v2
            n0 = x0 + dt * v0
            n1 = x1 + dt * v1
            n2 = x2 + dt * v2
            x[i, 0] = n0
            x[i, 1] = n1
            x[i, 2] = n2
            b = dtirot[i]
            omega[i, 0] += b * torque[i, 0]
            omega[i, 1] += b * torque[i, 1]
            omega[i, 2] += b * torque[i, 2]
            d0 = n0 - x_build[i, 0]
            d1 = n1 - x_build[i, 1]
            d2 = n2 - x_build[i, 2]
            dsq = d0 * d0 + d1 * d1 + d2 * d2
            if dsq > mx:
                mx = dsq
            s0 = n0 - x0
            s1 = n1 - x1
            s2 = n2 - x2
            ssq = s0 * s0 + s1 * s1 + s2 * s2
            if ssq > skinsq and err[c, 0] == 0.0:
                err[c, 0] = MOVED_TOO_FAR
                err[c, 1] = i
                err[c, 2] = math.sqrt(ssq) / skin
        maxdisp[c] = mx


@njit_parallel
def final_integrate(x, x_old, v, omega, f, torque, dtfm, dtirot, dead, lo, hi,
                    outlet, exit_flag, bounds, nexit, err):
    """Second half kick, then checks: finite state, inside the domain, outlet crossing.

    ``lo``/``hi`` (3,) domain box (m).  ``outlet`` (3,) = (axis, position m,
    direction +-1), axis < 0 for none: a live particle whose centre moves
    from ``>= position`` to ``< position`` (direction -1) is flagged in
    ``exit_flag`` and counted in ``nexit[c]``.
    """
    nchunk = bounds.size - 1
    oax = int(outlet[0])
    opos = outlet[1]
    odir = outlet[2]
    for c in prange(nchunk):
        cnt = 0
        for i in range(bounds[c], bounds[c + 1]):
            a = dtfm[i]
            v0 = v[i, 0] + a * f[i, 0]
            v1 = v[i, 1] + a * f[i, 1]
            v2 = v[i, 2] + a * f[i, 2]
            v[i, 0] = v0
            v[i, 1] = v1
            v[i, 2] = v2
            b = dtirot[i]
            w0 = omega[i, 0] + b * torque[i, 0]
            w1 = omega[i, 1] + b * torque[i, 1]
            w2 = omega[i, 2] + b * torque[i, 2]
            omega[i, 0] = w0
            omega[i, 1] = w1
            omega[i, 2] = w2
            if dead[i] != 0:
                continue
            p0 = x[i, 0]
            p1 = x[i, 1]
            p2 = x[i, 2]
            # a NaN or inf anywhere makes this sum non-finite
            s = p0 + p1 + p2 + v0 + v1 + v2 + w0 + w1 + w2
            if not math.isfinite(s) and err[c, 0] == 0.0:
                err[c, 0] = NONFINITE
                err[c, 1] = i
                err[c, 2] = math.nan
                continue
            if (p0 < lo[0] or p0 > hi[0] or p1 < lo[1] or p1 > hi[1]
                    or p2 < lo[2] or p2 > hi[2]):
                if err[c, 0] == 0.0:
                    err[c, 0] = LEFT_DOMAIN
                    err[c, 1] = i
                    err[c, 2] = math.nan
                continue
            if oax >= 0:
                before = x_old[i, oax]
                now = x[i, oax]
                if odir < 0.0:
                    crossed = before >= opos and now < opos
                else:
                    crossed = before <= opos and now > opos
                if crossed:
                    exit_flag[i] = 1
                    cnt += 1
        nexit[c] = cnt


@njit
def kinetic_energy(v, mass, dead):
    """Translational kinetic energy ``0.5 * sum m v^2`` (J) of live particles (LIGGGHTS ``ke``)."""
    t = 0.0
    for i in range(mass.size):
        if dead[i] == 0:
            t += (v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]) * mass[i]
    return 0.5 * t


@njit_borrow
def final_then_initial_range(c, i0, i1, x, x_old, v, omega, f, torque, dtfm, dtirot, dead, lo,
                             hi, outlet, exit_flag, nexit, err_final, dt, x_build, skin, maxdisp,
                             err_initial):
    """``final_integrate`` of step n fused with ``initial_integrate`` of step n+1, for
    particles ``i0 <= i < i1`` as chunk ``c``.

    Nothing happens between the two in a LIGGGHTS step sequence (no output,
    no force change), so doing both in one pass over the particles gives the
    same bits while reading and writing the state once instead of twice.
    Checks of the final half are reported in row c of ``err_final`` (step n),
    the displacement guard in row c of ``err_initial`` (step n+1); the
    chunk's outlet count goes to ``nexit[c]``, its largest squared
    displacement since the build to ``maxdisp[c]``.  Each chunk runs it
    after its wall forces, in ``finish.finish_forces``.
    """
    oax = int(outlet[0])
    opos = outlet[1]
    odir = outlet[2]
    skinsq = skin * skin
    cnt = 0
    mx = 0.0
    for i in range(i0, i1):
        a = dtfm[i]
        b = dtirot[i]
        f0 = f[i, 0]
        f1 = f[i, 1]
        f2 = f[i, 2]
        t0 = torque[i, 0]
        t1 = torque[i, 1]
        t2 = torque[i, 2]
        # final_integrate of step n
        v0 = v[i, 0] + a * f0
        v1 = v[i, 1] + a * f1
        v2 = v[i, 2] + a * f2
        w0 = omega[i, 0] + b * t0
        w1 = omega[i, 1] + b * t1
        w2 = omega[i, 2] + b * t2
        p0 = x[i, 0]
        p1 = x[i, 1]
        p2 = x[i, 2]
        if dead[i] == 0:
            s = p0 + p1 + p2 + v0 + v1 + v2 + w0 + w1 + w2
            if not math.isfinite(s):
                if err_final[c, 0] == 0.0:
                    err_final[c, 0] = NONFINITE
                    err_final[c, 1] = i
                    err_final[c, 2] = math.nan
            elif (p0 < lo[0] or p0 > hi[0] or p1 < lo[1] or p1 > hi[1]
                    or p2 < lo[2] or p2 > hi[2]):
                if err_final[c, 0] == 0.0:
                    err_final[c, 0] = LEFT_DOMAIN
                    err_final[c, 1] = i
                    err_final[c, 2] = math.nan
            elif oax >= 0:
                before = x_old[i, oax]
                now = x[i, oax]
                if odir < 0.0:
                    crossed = before >= opos and now < opos
                else:
                    crossed = before <= opos and now > opos
                if crossed:
                    exit_flag[i] = 1
                    cnt += 1
        # initial_integrate of step n+1 (forces unchanged in between)
        x_old[i, 0] = p0
        x_old[i, 1] = p1
        x_old[i, 2] = p2
        v0 = v0 + a * f0
        v1 = v1 + a * f1
        v2 = v2 + a * f2
        v[i, 0] = v0
        v[i, 1] = v1
        v[i, 2] = v2
        n0 = p0 + dt * v0
        n1 = p1 + dt * v1
        n2 = p2 + dt * v2
        x[i, 0] = n0
        x[i, 1] = n1
        x[i, 2] = n2
        omega[i, 0] = w0 + b * t0
        omega[i, 1] = w1 + b * t1
        omega[i, 2] = w2 + b * t2
        d0 = n0 - x_build[i, 0]
        d1 = n1 - x_build[i, 1]
        d2 = n2 - x_build[i, 2]
        dsq = d0 * d0 + d1 * d1 + d2 * d2
        if dsq > mx:
            mx = dsq
        s0 = n0 - p0
        s1 = n1 - p1
        s2 = n2 - p2
        ssq = s0 * s0 + s1 * s1 + s2 * s2
        if ssq > skinsq and err_initial[c, 0] == 0.0:
            err_initial[c, 0] = MOVED_TOO_FAR
            err_initial[c, 1] = i
            err_initial[c, 2] = math.sqrt(ssq) / skin
    nexit[c] = cnt
    maxdisp[c] = mx
