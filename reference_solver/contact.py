"""Contact laws: Hertz normal + tangential history (+ optional CDT rolling friction
and SJKR cohesion).

These are small numba functions over scalars, called from the force kernels
in :mod:`reference_solver.pair` and :mod:`reference_solver.walls`.  They
reproduce, step for step, LIGGGHTS-PUBLIC 3.8 ``pair_style gran model hertz
tangential history [cohesion sjkr] [rolling_friction cdt]`` and the same models
in ``fix wall/gran``.  The code is ours; the formulas and the order of
operations come from reading ``surface_model_default.h``, ``normal_model_hertz.h``,
``tangential_model_history.h``, ``cohesion_model_sjkr.h``, ``rolling_model_cdt.h``,
``contact_models.h`` (normal, cohesion, tangential, rolling: in this order),
``pair_gran_base.h`` and ``fix_wall_gran_base.h``.  Floating-point operations are evaluated in the
same order as there (see :mod:`reference_solver._jit` for the flags), so a
two-body contact matches the real engine to the last bit.

Conventions (SI units throughout)
---------------------------------
Particle pair ``(i, j)``: ``delta = x_i - x_j`` (m), ``r = |delta|``,
``en = delta / r`` points from j to i.  A pair is always evaluated in the
orientation ``i = smaller id`` by the callers, so that both owners of a
contact see exactly opposite forces (owner-computes strategy).

* relative velocity ``vr = v_i - v_j``; normal part ``vn = vr . en`` (m/s,
  negative when approaching); tangential ``vt = vr - vn en``.
* overlap ``deltan = (R_i + R_j) - r`` (m).
* contact radii (lever arms) ``cr_i = R_i - deltan/2``, ``cr_j = R_j - deltan/2``.
* ``wr = (cr_i w_i + cr_j w_j) / r`` and the relative tangential velocity at
  the contact point ``vtr = vt - (wr x delta)`` (m/s), i.e.
  ``vt - (cr_i w_i + cr_j w_j) x en``.
* effective radius ``reff = R_i R_j / (R_i + R_j)``, mass ``meff = m_i m_j / (m_i + m_j)``.
* ``sqrtval = sqrt(reff deltan)``; ``kn = 4/3 Yeff sqrtval``, ``kt = 8 Geff sqrtval``
  (N/m); ``gamman = -2 sqrt(5/6) betaeff sqrt(2 Yeff sqrtval meff)``,
  ``gammat = -2 sqrt(5/6) betaeff sqrt(8 Geff sqrtval meff)`` (kg/s;
  ``tangential_damping`` is on by default).
* normal force ``Fn = -gamman vn + kn deltan`` (N) -- may be slightly
  attractive at the end of a contact: LIGGGHTS' ``limitForce`` default is off.
* shear history ``s`` (m), only when the history is updated (not during the
  setup force evaluation of a run): ``s += vtr dt``; then projected onto the
  tangent plane ``s -= (s . en) en``.
* ``Ft = -kt s``; if ``kt |s| > mu |Fn|`` (Coulomb): ``Ft *= mu |Fn| / (kt |s|)``
  and (history update on) ``s = -Ft / kt``; no tangential damping while
  sliding.  Otherwise ``Ft -= gammat vtr``.
* friction 0 (``mu = 0``): in a step that updates the history ``kt |s| > 0`` caps
  ``Ft`` to ``Ft * 0`` (zero) and sets ``s`` to zero; only where ``s`` is exactly zero
  is it not capped, and ``Ft = -gammat vtr``: in the setup evaluation (every contact of
  a frictionless run: its history is zero) and, in a run step, where ``vtr dt`` lies
  exactly along ``en`` (a rounding-level ``vtr``).  The kernels' frictionless run steps
  (:func:`reference_solver.pair.compute_batch_normal`,
  :func:`reference_solver.walls.wall_batch_normal`) use ``Ft = 0`` and the full law for
  the setup.
* forces: ``F_i = Fn en + Ft = -F_j``; torques ``T_i = -cr_i (en x Ft)``,
  ``T_j = -cr_j (en x Ft)`` (N m).
* rolling friction CDT: ``wroll = w_i - w_j``; if ``|wroll| > 0``:
  ``Tr = wroll * (rmu kn deltan reff / |wroll|)`` minus its normal part
  (``torsionTorque off``), ``T_i -= Tr``, ``T_j += Tr``.
* cohesion SJKR (``cohesion sjkr``, cohesion_model_sjkr.h): while touching,
  ``Fc = -ced A`` along ``en`` (attractive), ``ced`` the cohesion energy density
  (J/m^3), ``A = -pi/4 (r-R_i-R_j)(r+R_i-R_j)(r-R_i+R_j)(r+R_i+R_j) / r^2`` the
  intersection circle's area (m^2); walls ``A = pi (R_i^2 - r^2)``.  Summed as
  ``(Fn en + Fc en) + Ft``; the Coulomb limit sees ``Fn`` alone
  (``tangential_reduce off``, LIGGGHTS' default).

Walls (particle i, wall as j): the wall solver passes ``dist`` from the centre
to the closest wall point and ``delta_w = wallpoint - x_i``.  As in
``fix_wall_gran``: ``deltan0 = -(dist - R_i)``, ``r = R_i - deltan0``,
``en = -delta_w / r`` (from the wall to the particle), ``reff = R_i``,
``meff = m_i``, wall velocity 0, lever arm ``cr = R_i - deltan0/2``,
``wr = cr w_i / r``; the surface model then recomputes
``deltan = R_i - r`` which is what the normal model uses.  Rolling (CDT, wall):
``Tr = rmu (deltan kn) wr/|wr| reff`` minus the normal part, ``T_i -= Tr``.
"""
from __future__ import annotations

import math

from ._jit import njit_always_inline, njit_inline


@njit_always_inline
def hertz_history_core(reff, meff, deltan, vn, vtr1, vtr2, vtr3, enx, eny, enz,
                       c_kn, c_sn, c_st, c_gamma, mu, hist, k, update, dt):
    """Hertz normal force and tangential history of one contact (pair or wall).

    ``reff`` effective radius (m; a wall contact passes R_i), ``meff`` effective
    mass (kg; a wall contact passes m_i), overlap ``deltan`` (m), normal relative
    velocity ``vn`` and tangential slip velocity ``vtr`` (m/s), unit normal
    ``en``; constants and history as for :func:`hertz_history_pair`.  Evaluated
    in LIGGGHTS' operation order (normal_model_hertz.h, tangential_model_history.h).

    Returns ``(Fx, Fy, Fz, (en x Ft)x, (en x Ft)y, (en x Ft)z, kn)``: the contact
    force (N), the cross product that the lever arms turn into torques (N), and
    the normal stiffness (N/m).
    """
    # normal_model_hertz.h
    sqrtval = math.sqrt(reff * deltan)
    sn = c_sn * sqrtval
    st = c_st * sqrtval
    kn = c_kn * sqrtval
    kt = st
    gamman = c_gamma * math.sqrt(sn * meff)
    gammat = c_gamma * math.sqrt(st * meff)
    fn = -gamman * vn + kn * deltan

    # tangential_model_history.h
    if update:
        s0 = hist[k, 0] + vtr1 * dt
        s1 = hist[k, 1] + vtr2 * dt
        s2 = hist[k, 2] + vtr3 * dt
        rsht = s0 * enx + s1 * eny + s2 * enz
        s0 -= rsht * enx
        s1 -= rsht * eny
        s2 -= rsht * enz
    else:
        s0 = hist[k, 0]
        s1 = hist[k, 1]
        s2 = hist[k, 2]
    shrmag = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    ft1 = -(kt * s0)
    ft2 = -(kt * s1)
    ft3 = -(kt * s2)
    ft_shear = kt * shrmag
    ft_friction = mu * abs(fn)
    if ft_shear > ft_friction:
        if shrmag != 0.0:
            ratio = ft_friction / ft_shear
            ft1 *= ratio
            ft2 *= ratio
            ft3 *= ratio
            if update:
                s0 = -ft1 / kt
                s1 = -ft2 / kt
                s2 = -ft3 / kt
        else:
            ft1 = 0.0
            ft2 = 0.0
            ft3 = 0.0
    else:
        ft1 -= gammat * vtr1
        ft2 -= gammat * vtr2
        ft3 -= gammat * vtr3
    if update:
        hist[k, 0] = s0
        hist[k, 1] = s1
        hist[k, 2] = s2

    tor1 = eny * ft3 - enz * ft2
    tor2 = enz * ft1 - enx * ft3
    tor3 = enx * ft2 - eny * ft1
    fx = fn * enx + ft1
    fy = fn * eny + ft2
    fz = fn * enz + ft3
    return fx, fy, fz, tor1, tor2, tor3, kn


@njit_inline
def hertz_history_pair(dx, dy, dz, rsq, ri, rj, mi, mj,
                       vix, viy, viz, vjx, vjy, vjz,
                       wix, wiy, wiz, wjx, wjy, wjz,
                       c_kn, c_sn, c_st, c_gamma, mu,
                       hist, k, update, dt):
    """Hertz + tangential-history force of one touching particle pair.

    Parameters are scalars in SI units: ``dx, dy, dz`` = x_i - x_j (m),
    ``rsq`` = |delta|^2 (m^2), radii (m), masses (kg), velocities (m/s),
    angular velocities (rad/s), the type-pair constants of
    :func:`reference_solver.materials.pair_table`, the history array
    ``hist`` (m) with this contact's row ``k`` (updated in place), ``update``
    (advance the history this call) and ``dt`` (s).

    Returns ``(Fx, Fy, Fz, Tix, Tiy, Tiz, Tjx, Tjy, Tjz, deltan, kn, enx, eny, enz)``:
    the force on i (N; j gets the opposite), torques on i and j (N m), the
    overlap (m), normal stiffness (N/m) and unit normal (for rolling friction).
    """
    # pair_gran_base.h: r, rinv, en, meff
    r = math.sqrt(rsq)
    rinv = 1.0 / r
    enx = dx * rinv
    eny = dy * rinv
    enz = dz * rinv
    meff = mi * mj / (mi + mj)
    radsum = ri + rj

    # surface_model_default.h: relative velocities at the contact point
    vr1 = vix - vjx
    vr2 = viy - vjy
    vr3 = viz - vjz
    vn = vr1 * enx + vr2 * eny + vr3 * enz
    vt1 = vr1 - vn * enx
    vt2 = vr2 - vn * eny
    vt3 = vr3 - vn * enz
    deltan = radsum - r
    cri = ri - 0.5 * deltan
    crj = rj - 0.5 * deltan
    wr1 = (cri * wix + crj * wjx) * rinv
    wr2 = (cri * wiy + crj * wjy) * rinv
    wr3 = (cri * wiz + crj * wjz) * rinv
    vtr1 = vt1 - (dz * wr2 - dy * wr3)
    vtr2 = vt2 - (dx * wr3 - dz * wr1)
    vtr3 = vt3 - (dy * wr1 - dx * wr2)

    reff = ri * rj / (ri + rj)
    fx, fy, fz, tor1, tor2, tor3, kn = hertz_history_core(
        reff, meff, deltan, vn, vtr1, vtr2, vtr3, enx, eny, enz,
        c_kn, c_sn, c_st, c_gamma, mu, hist, k, update, dt)
    return (fx, fy, fz,
            -cri * tor1, -cri * tor2, -cri * tor3,
            -crj * tor1, -crj * tor2, -crj * tor3,
            deltan, kn, enx, eny, enz)


@njit_inline
def cdt_rolling_torque_pair(wix, wiy, wiz, wjx, wjy, wjz, rmu, kn, deltan, ri, rj, enx, eny, enz):
    """CDT rolling-friction torque ``Tr`` (N m) of a particle pair (rolling_model_cdt.h).

    ``Tr`` is subtracted from the torque on i and added to the torque on j.
    Its magnitude is ``rmu * kn * deltan * reff`` along ``w_i - w_j`` with the
    normal (torsion) component removed (LIGGGHTS default ``torsionTorque off``).
    """
    w1 = wix - wjx
    w2 = wiy - wjy
    w3 = wiz - wjz
    wmag = math.sqrt(w1 * w1 + w2 * w2 + w3 * w3)
    if wmag > 0.0:
        reff = ri * rj / (ri + rj)
        scale = rmu * kn * deltan * reff / wmag
        t1 = w1 * scale
        t2 = w2 * scale
        t3 = w3 * scale
        dot = t1 * enx + t2 * eny + t3 * enz
        return t1 - enx * dot, t2 - eny * dot, t3 - enz * dot
    return 0.0, 0.0, 0.0


@njit_always_inline
def wall_kinematics(dist, wdx, wdy, wdz, ri, vx, vy, vz, wx, wy, wz):
    """The normal, relative velocities and lever arm of a sphere-wall contact, as
    fix_wall_gran and surface_model_default.h (wall branch) compute them.

    Arguments as for :func:`hertz_history_wall` (``v`` relative to the wall).
    Returns ``(enx, eny, enz, vn, vtr1, vtr2, vtr3, deltan, cr, wr1, wr2, wr3, r)``:
    unit normal from the wall to the particle, normal and tangential slip velocity
    (m/s), overlap (m), lever arm (m), ``wr = cr w / r`` (m/s) and the distance
    ``r`` (m) from the centre to the wall.
    """
    # fix_wall_gran.cpp / fix_wall_gran_base.h conventions
    deltan0 = -(dist - ri)
    ddx = -wdx
    ddy = -wdy
    ddz = -wdz
    r = ri - deltan0
    rinv = 1.0 / r
    enx = ddx * rinv
    eny = ddy * rinv
    enz = ddz * rinv

    # surface_model_default.h (wall branch)
    vn = vx * enx + vy * eny + vz * enz
    vt1 = vx - vn * enx
    vt2 = vy - vn * eny
    vt3 = vz - vn * enz
    deltan = ri - r
    cr = ri - 0.5 * deltan0
    wr1 = cr * wx * rinv
    wr2 = cr * wy * rinv
    wr3 = cr * wz * rinv
    vtr1 = vt1 - (ddz * wr2 - ddy * wr3)
    vtr2 = vt2 - (ddx * wr3 - ddz * wr1)
    vtr3 = vt3 - (ddy * wr1 - ddx * wr2)
    return enx, eny, enz, vn, vtr1, vtr2, vtr3, deltan, cr, wr1, wr2, wr3, r


@njit_inline
def hertz_history_wall(dist, wdx, wdy, wdz, ri, mi, vx, vy, vz, wx, wy, wz,
                       c_kn, c_sn, c_st, c_gamma, mu, rmu, rolling,
                       hist, k, update, dt):
    """Hertz + tangential-history force of a sphere on a static wall.

    ``dist`` = distance from the sphere centre to the closest wall point (m),
    ``(wdx, wdy, wdz)`` = closest wall point - centre (m), radius ``ri`` (m),
    mass ``mi`` (kg), velocity (m/s), angular velocity (rad/s); constants as
    for the pair; ``rmu`` and ``rolling`` select the CDT rolling torque.
    The history row ``hist[k]`` (m) is updated in place when ``update``.

    Returns ``(Fx, Fy, Fz, Tx, Ty, Tz, deltan)`` on the particle (N, N m, m).
    """
    enx, eny, enz, vn, vtr1, vtr2, vtr3, deltan, cr, wr1, wr2, wr3, _r = wall_kinematics(
        dist, wdx, wdy, wdz, ri, vx, vy, vz, wx, wy, wz)
    # normal_model_hertz.h with reff = R_i, meff = m_i
    fx, fy, fz, tor1, tor2, tor3, kn = hertz_history_core(
        ri, mi, deltan, vn, vtr1, vtr2, vtr3, enx, eny, enz,
        c_kn, c_sn, c_st, c_gamma, mu, hist, k, update, dt)
    tx = -cr * tor1
    ty = -cr * tor2
    tz = -cr * tor3

    if rolling:
        # rolling_model_cdt.h, wall branch (lever arm reff = R_i)
        wrmag = math.sqrt(wr1 * wr1 + wr2 * wr2 + wr3 * wr3)
        if wrmag > 0.0:
            fnr = deltan * kn
            t1 = rmu * fnr * wr1 / wrmag * ri
            t2 = rmu * fnr * wr2 / wrmag * ri
            t3 = rmu * fnr * wr3 / wrmag * ri
            dot = t1 * enx + t2 * eny + t3 * enz
            tx -= t1 - enx * dot
            ty -= t2 - eny * dot
            tz -= t3 - enz * dot
    return fx, fy, fz, tx, ty, tz, deltan


@njit_always_inline
def hertz_normal(meff, deltan, sqrtval, vn, c_kn, c_sn, c_gamma):
    """The Hertz normal force ``Fn = -gamman vn + kn deltan`` (N) and the normal
    stiffness ``kn`` (N/m) of a contact, in normal_model_hertz.h's operations
    (``sqrtval = sqrt(reff deltan)`` is the caller's); the first part of
    :func:`hertz_core_select`, and all of a frictionless run step's contact law
    (:func:`reference_solver.pair.compute_batch_normal`)."""
    sn = c_sn * sqrtval
    kn = c_kn * sqrtval
    gamman = c_gamma * math.sqrt(sn * meff)
    return -gamman * vn + kn * deltan, kn


@njit_always_inline
def normal_force_vector(fn, enx, eny, enz, coh=None, fc=0.0):
    """``Fn en`` (N), or with cohesion (``coh`` not None) ``(Fn en + Fc en)``: the
    normal part of a contact force in LIGGGHTS' order of summation, to which
    :func:`hertz_core_select` adds ``Ft`` (and which is all of a frictionless run
    step's force)."""
    if coh is None:
        return fn * enx, fn * eny, fn * enz
    return fn * enx + fc * enx, fn * eny + fc * eny, fn * enz + fc * enz


@njit_always_inline
def hertz_core_select(meff, deltan, sqrtval, vn, vtr1, vtr2, vtr3, enx, eny, enz,
                      c_kn, c_sn, c_st, c_gamma, mu, s0, s1, s2, update, dt, coh=None, fc=0.0):
    """:func:`hertz_history_core` in branch-free form, for the SIMD batch loops.

    ``sqrtval = sqrt(reff deltan)`` is the caller's; the shear history ``s``
    (m) comes in as scalars and the new history goes out (it is ``s``
    unchanged when ``update`` is False).  The Coulomb branches are both
    evaluated and the right one selected, which gives the bits of the
    if/else form (test_reference_core checks both laws against each other).
    ``fc``: the SJKR cohesion force (N, :func:`sjkr_pair` / :func:`sjkr_wall`), added
    along ``en`` after the normal force and before the tangential one, as LIGGGHTS
    sums them; only when ``coh`` is not None (numba drops the term otherwise).  It
    does not enter the Coulomb limit (``tangential_reduce off``, the default).
    Returns ``(Fx, Fy, Fz, (en x Ft)x, (en x Ft)y, (en x Ft)z, kn, s0, s1, s2)``.
    """
    fn, kn = hertz_normal(meff, deltan, sqrtval, vn, c_kn, c_sn, c_gamma)
    kt = c_st * sqrtval
    gammat = c_gamma * math.sqrt(kt * meff)
    if update:
        s0 = s0 + vtr1 * dt
        s1 = s1 + vtr2 * dt
        s2 = s2 + vtr3 * dt
        rsht = s0 * enx + s1 * eny + s2 * enz
        s0 -= rsht * enx
        s1 -= rsht * eny
        s2 -= rsht * enz
    shrmag = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    ft1 = -(kt * s0)
    ft2 = -(kt * s1)
    ft3 = -(kt * s2)
    ft_shear = kt * shrmag
    ft_friction = mu * abs(fn)
    capped = ft_shear > ft_friction
    nonzero = shrmag != 0.0
    ratio = ft_friction / ft_shear
    c1 = ft1 * ratio if nonzero else 0.0
    c2 = ft2 * ratio if nonzero else 0.0
    c3 = ft3 * ratio if nonzero else 0.0
    d1 = ft1 - gammat * vtr1
    d2 = ft2 - gammat * vtr2
    d3 = ft3 - gammat * vtr3
    ft1 = c1 if capped else d1
    ft2 = c2 if capped else d2
    ft3 = c3 if capped else d3
    rescale = capped & nonzero & update
    s0 = -ft1 / kt if rescale else s0
    s1 = -ft2 / kt if rescale else s1
    s2 = -ft3 / kt if rescale else s2
    tor1 = eny * ft3 - enz * ft2
    tor2 = enz * ft1 - enx * ft3
    tor3 = enx * ft2 - eny * ft1
    nx, ny, nz = normal_force_vector(fn, enx, eny, enz, coh, fc)
    return nx + ft1, ny + ft2, nz + ft3, tor1, tor2, tor3, kn, s0, s1, s2


@njit_always_inline
def sjkr_pair(r, ri, rj, ced):
    """SJKR cohesion force (N; negative: attractive) of two touching spheres at
    centre distance ``r`` (m), radii ``ri, rj`` (m), cohesion energy density ``ced``
    (J/m^3): ``-ced A``, ``A`` the area of their intersection circle,
    ``-pi/4 (r-ri-rj)(r+ri-rj)(r-ri+rj)(r+ri+rj) / r^2`` (cohesion_model_sjkr.h,
    in its order of operations)."""
    acont = -math.pi / 4.0 * ((r - ri - rj) * (r + ri - rj) * (r - ri + rj) * (r + ri + rj)) / (r * r)
    return -ced * acont


@njit_always_inline
def sjkr_wall(r, ri, ced):
    """SJKR cohesion force (N) of a sphere of radius ``ri`` whose centre is ``r`` (m)
    from a wall: ``-ced pi (ri^2 - r^2)`` (cohesion_model_sjkr.h, wall branch; its
    ``area_ratio`` is 1 for every wall of fix wall/gran)."""
    acont = (ri * ri - r * r) * math.pi
    return -ced * acont
