"""Particle-particle force kernels (the ``Pair`` phase).

Two parallel strategies, chosen by ``Simulation(strategy=...)``:

``owner`` (owner-computes, no reduction)
    Every pair is evaluated once, in the orientation (smaller id, larger id),
    and every particle sums *its own* contacts in one fixed order, that of
    the list entries.  A pair is held in the list of its higher index, so the
    entries naming a particle from other lists come after its own: a chunk
    adds both shares of each of its contacts at once to its own particles
    (with one thread: the same additions as the pair strategy with one
    buffer), and only the shares that entries of *later* chunks give to a
    chunk's boundary particles are kept in rows and added, in entry order,
    after all chunks are done.  No particle
    is written by two threads, there are no per-thread buffers and no
    reduction, both partners get exactly opposite forces, and the result is
    bit-identical for any thread count.  (Two dropped variants: evaluating
    every contact twice, once per particle, from a full list took 1.4x
    longer in the pair phase -- 2.43 against 1.73 ms per step on a 16k-sphere
    bed, one thread; storing every partner's share in a row and summing all
    particles' rows in a second pass took 1.1x longer on the hopper bed and
    1.5x longer on 100k and 900k beds, one thread.)

``pair`` (pair-once, the method of the OpenMP report)
    Half list (each pair once).  Each chunk of particles (one per thread)
    accumulates into its own force/torque buffer; :func:`reduce_range`
    sums the buffers in parallel over particles and zeroes them for the next
    step (in ``finish.finish_forces``, the region of the wall forces).  The result depends on the thread count only through the order of
    the floating-point sums (rounding level).

How a chunk is processed (both strategies)
------------------------------------------
1. *Scan*: in blocks of 64 list entries, the distance test
   ``|x_i - x_j| < R_i + R_j`` of every entry sets a bit of a mask (a SIMD
   loop); the touching entries are then appended, in list order, to a batch
   of ``BATCH`` contacts.
2. *Gather*: for each contact of a full batch, the data of the pair in its
   canonical orientation is copied into a flat per-chunk scratch array
   (without the type-pair constants when all particles have one type, and
   without radii and masses when all have one size and mass).
3. *Compute*: :func:`compute_batch_plain` / :func:`compute_batch_rolling`
   evaluate the contact law (:mod:`reference_solver.contact`, same formulas
   and operation order) for the whole batch in one branch-free loop that LLVM
   turns into SIMD code; the scratch rows sit at compile-time-constant offsets
   so the vectoriser can prove they do not overlap.  Branches of the scalar
   law (Coulomb cap, zero shear, rolling with zero spin) are evaluated as
   selects between the values both branches would produce, which gives the
   same bits as the scalar code.
4. *Scatter*: forces and torques are added to the owners (or to the chunk's
   buffer), the new shear history is stored.

Both kernels take ``roll`` = the rolling-friction coefficient matrix or
``None`` and ``coh`` = the cohesion energy density matrix (SJKR) or ``None``;
numba prunes the ``roll is not None`` / ``coh is not None`` branches at compile
time, so a scene without rolling friction or cohesion runs kernels without any
rolling or cohesion code.  ``fric`` = the friction coefficient matrix, or None
where no contact has friction (and none rolling friction): then the steps that
update the history evaluate the normal force alone (:func:`compute_batch_normal`:
no angular velocities gathered, no tangential spring, no torques, the history
kept zero), which gives the full law's forces (with friction 0 its tangential
force is ``Ft * 0``, contact.py); the setup evaluation (no history update) keeps
the full law, where LIGGGHTS damps the tangential slip of a contact without history.

Units: positions m, velocities m/s, angular velocities rad/s, radii m,
masses kg, gravity m/s^2, forces N, torques N m, history m.
"""
from __future__ import annotations

import math

import numpy as np

from numba.cpython.unsafe.numbers import trailing_zeros

from ._jit import cycles, njit, njit_always_inline, njit_borrow, njit_parallel, prange
from .contact import hertz_core_select, hertz_normal, normal_force_vector, sjkr_pair
from .errors import OVERLAP_PAIR
from .materials import C_COH, C_GAMMA, C_KN, C_MU, C_RMU, C_SN, C_ST
from .neighbor import touching

#: contacts per batch (the scratch of a chunk is NROW * BATCH doubles, 20 kB: stays in L1)
BATCH = 64
#: list entries per block of the scan: one bit each in a 64-bit mask
SCAN_BLOCK = 64

# rows of the per-chunk scratch (each row BATCH doubles): inputs ...
R_DX, R_DY, R_DZ, R_RSQ = 0, 1, 2, 3
R_RI, R_RJ, R_MI, R_MJ = 4, 5, 6, 7
R_VR1, R_VR2, R_VR3 = 8, 9, 10
R_WIX, R_WIY, R_WIZ, R_WJX, R_WJY, R_WJZ = 11, 12, 13, 14, 15, 16
R_KN, R_SN, R_ST, R_G, R_MU, R_RMU = 17, 18, 19, 20, 21, 22
R_S0, R_S1, R_S2 = 23, 24, 25
# ... and outputs
R_FX, R_FY, R_FZ = 26, 27, 28
R_TPX, R_TPY, R_TPZ = 29, 30, 31
R_TQX, R_TQY, R_TQZ = 32, 33, 34
R_DELTAN = 35
R_N0, R_N1, R_N2 = 36, 37, 38
R_COH = 39  # input: cohesion energy density (only when the scene has cohesion)
NROW = 40

_B = BATCH


@njit_always_inline
def _normal_geometry(S, m, mono, mr, mm, mreff, mmeff):
    """The pair's geometry and normal motion for scratch column ``m``:
    ``(r, rinv, enx, eny, enz, meff, ri, rj, reff, deltan, vn)`` (see
    :func:`_contact_math`; contact.hertz_history_pair's operations)."""
    B = _B
    ddx = S[R_DX * B + m]
    ddy = S[R_DY * B + m]
    ddz = S[R_DZ * B + m]
    r = math.sqrt(S[R_RSQ * B + m])
    rinv = 1.0 / r
    enx = ddx * rinv
    eny = ddy * rinv
    enz = ddz * rinv
    if mono is None:
        mi = S[R_MI * B + m]
        mj = S[R_MJ * B + m]
        meff = mi * mj / (mi + mj)
        ri = S[R_RI * B + m]
        rj = S[R_RJ * B + m]
        reff = ri * rj / (ri + rj)
    else:
        meff = mmeff
        ri = mr
        rj = mr
        reff = mreff
    vn = S[R_VR1 * B + m] * enx + S[R_VR2 * B + m] * eny + S[R_VR3 * B + m] * enz
    deltan = (ri + rj) - r
    return r, rinv, enx, eny, enz, meff, ri, rj, reff, deltan, vn


@njit_always_inline
def _contact_math(S, m, dt, update, pc, pkn, psn, pst, pg, pmu, mono, mr, mm, mreff, mmeff,
                  coh, pcoh):
    """Hertz + tangential history for scratch column ``m`` (see contact.hertz_history_pair).

    The type-pair constants come from the scratch rows, or, when ``pc`` is not
    None (all particles of one type), from the scalars ``pkn .. pmu``.  Radii
    and masses likewise, or, when ``mono`` is not None (all particles of one
    size and mass), the scalars ``mr, mm`` with the effective radius and mass
    ``mreff, mmeff`` computed once (the same operations, so the same bits).
    With ``coh`` not None the SJKR cohesion force joins the normal force (its
    energy density from the scratch row, or ``pcoh`` with ``pc``).
    Returns ``(kn, deltan, enx, eny, enz, ri, rj, reff)`` for the overlap check
    and the rolling-friction term.
    """
    B = _B
    r, rinv, enx, eny, enz, meff, ri, rj, reff, deltan, vn = _normal_geometry(
        S, m, mono, mr, mm, mreff, mmeff)
    ddx = S[R_DX * B + m]
    ddy = S[R_DY * B + m]
    ddz = S[R_DZ * B + m]
    vt1 = S[R_VR1 * B + m] - vn * enx
    vt2 = S[R_VR2 * B + m] - vn * eny
    vt3 = S[R_VR3 * B + m] - vn * enz
    cri = ri - 0.5 * deltan
    crj = rj - 0.5 * deltan
    wr1 = (cri * S[R_WIX * B + m] + crj * S[R_WJX * B + m]) * rinv
    wr2 = (cri * S[R_WIY * B + m] + crj * S[R_WJY * B + m]) * rinv
    wr3 = (cri * S[R_WIZ * B + m] + crj * S[R_WJZ * B + m]) * rinv
    vtr1 = vt1 - (ddz * wr2 - ddy * wr3)
    vtr2 = vt2 - (ddx * wr3 - ddz * wr1)
    vtr3 = vt3 - (ddy * wr1 - ddx * wr2)

    sqrtval = math.sqrt(reff * deltan)
    if pc is None:
        csn = S[R_SN * B + m]
        cst = S[R_ST * B + m]
        ckn = S[R_KN * B + m]
        cg = S[R_G * B + m]
        cmu = S[R_MU * B + m]
    else:
        csn = psn
        cst = pst
        ckn = pkn
        cg = pg
        cmu = pmu
    s0 = S[R_S0 * B + m]
    s1 = S[R_S1 * B + m]
    s2 = S[R_S2 * B + m]
    if coh is not None:
        fc = sjkr_pair(r, ri, rj, S[R_COH * B + m] if pc is None else pcoh)
    else:
        fc = 0.0
    fx, fy, fz, tor1, tor2, tor3, kn, s0, s1, s2 = hertz_core_select(
        meff, deltan, sqrtval, vn, vtr1, vtr2, vtr3, enx, eny, enz, ckn, csn, cst, cg, cmu,
        s0, s1, s2, update, dt, coh, fc)
    S[R_FX * B + m] = fx
    S[R_FY * B + m] = fy
    S[R_FZ * B + m] = fz
    S[R_TPX * B + m] = -cri * tor1
    S[R_TPY * B + m] = -cri * tor2
    S[R_TPZ * B + m] = -cri * tor3
    S[R_TQX * B + m] = -crj * tor1
    S[R_TQY * B + m] = -crj * tor2
    S[R_TQZ * B + m] = -crj * tor3
    S[R_DELTAN * B + m] = deltan
    S[R_N0 * B + m] = s0
    S[R_N1 * B + m] = s1
    S[R_N2 * B + m] = s2
    return kn, deltan, enx, eny, enz, ri, rj, reff


@njit_always_inline
def _normal_math(S, m, pc, pkn, psn, pg, mono, mr, mm, mreff, mmeff, coh, pcoh):
    """:func:`_contact_math` of a frictionless run step: the normal force (and SJKR
    cohesion) alone, ``F = Fn en`` (``(Fn en + Fc en)``), no torque, no history.
    The full law gives the same force there: its tangential force is ``Ft * 0``
    (contact.py, friction 0), a signed zero added to ``Fn en``.  Returns
    ``(deltan, ri, rj)`` for the overlap check."""
    B = _B
    r, rinv, enx, eny, enz, meff, ri, rj, reff, deltan, vn = _normal_geometry(
        S, m, mono, mr, mm, mreff, mmeff)
    sqrtval = math.sqrt(reff * deltan)
    if pc is None:
        fn, kn = hertz_normal(meff, deltan, sqrtval, vn, S[R_KN * B + m], S[R_SN * B + m],
                              S[R_G * B + m])
    else:
        fn, kn = hertz_normal(meff, deltan, sqrtval, vn, pkn, psn, pg)
    fc = sjkr_pair(r, ri, rj, S[R_COH * B + m] if pc is None else pcoh) if coh is not None else 0.0
    S[R_FX * B + m], S[R_FY * B + m], S[R_FZ * B + m] = normal_force_vector(
        fn, enx, eny, enz, coh, fc)
    S[R_DELTAN * B + m] = deltan
    return deltan, ri, rj


@njit_always_inline
def _mono_values(mono):
    """``(R, m, R R/(R+R), m m/(m+m))`` of the one particle size and mass, or zeros when
    ``mono`` is None (then the kernels read radii and masses from the scratch rows)."""
    if mono is None:
        return 0.0, 0.0, 0.0, 0.0
    return mono[0], mono[1], mono[2], mono[3]


def mono_values(radius, mass):
    """The pair kernels' ``mono`` argument: ``[R, m, R R/(R+R), m m/(m+m)]`` when every
    particle has the radius R and the mass m, else None.  The effective radius and
    mass are computed with the kernels' own operations (contact.hertz_history_pair),
    so a contact gets the bits it would get from the particles' own values."""
    if radius.size == 0 or np.any(radius != radius[0]) or np.any(mass != mass[0]):
        return None
    r = float(radius[0])
    m = float(mass[0])
    return np.array([r, m, r * r / (r + r), m * m / (m + m)])


@njit_always_inline
def _touch_mask(x, radius, owner, nb_idx, k0, k1):
    """Bit ``k - k0`` set for each entry k in ``[k0, k1)`` (at most SCAN_BLOCK) whose pair touches.

    A loop of loads, the test (:func:`neighbor.touching`) and an OR: no
    stores, so LLVM turns it into SIMD code with gathers (the scan that
    appended touching entries as it went stayed scalar: on the hopper_small
    bed 86 against 74 us per pass over its 19158 entries, one thread)."""
    mask = np.uint64(0)
    for k in range(k0, k1):
        hit = touching(x, radius, owner[k], nb_idx[k])
        mask |= np.uint64(1 if hit else 0) << np.uint64(k - k0)
    return mask


@njit_always_inline
def _append_touching(x, radius, owner, nb_idx, touch, k0, k1, kk, fresh, nb):
    """Append the touching entries of ``[k0, k1)`` (at most SCAN_BLOCK) to ``kk`` from slot
    ``nb``, in entry order, with ``fresh`` = "no history yet", and set their sticky
    touch flag: a pair that touched keeps its history (and the flag) while it stays
    in the list, separated or not, as the real engine does.  Returns the new count."""
    mask = _touch_mask(x, radius, owner, nb_idx, k0, k1)
    while mask != 0:
        k = k0 + trailing_zeros(mask)
        mask &= mask - np.uint64(1)
        kk[nb] = k
        fresh[nb] = 1 if touch[k] == 0 else 0
        touch[k] = 1
        nb += 1
    return nb


@njit_always_inline
def _carry_over(kk, fresh, nb):
    """After a flush of the first BATCH slots, move slots ``BATCH..nb-1`` to the front."""
    for m in range(BATCH, nb):
        kk[m - BATCH] = kk[m]
        fresh[m - BATCH] = fresh[m]
    return nb - BATCH


@njit_always_inline
def _overlapping(m, nb, deltan, ri, rj, frac):
    """1 if column ``m`` (< ``nb``) overlaps by more than ``frac`` of the smaller radius."""
    rmin = ri if ri < rj else rj
    return 1 if (deltan > frac * rmin) & (m < nb) else 0


@njit_always_inline
def _constants(pc):
    """The one type pair's constants ``(kn, sn, st, gamma, mu, rmu, coh)``, or zeros when
    ``pc`` is None (then the kernels read them from the scratch rows)."""
    if pc is None:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return pc[C_KN], pc[C_SN], pc[C_ST], pc[C_GAMMA], pc[C_MU], pc[C_RMU], pc[C_COH]


@njit_borrow
def compute_batch_plain(S, dt, update, nb=0, frac=math.inf, pc=None, mono=None, coh=None):
    """Contact law for all BATCH columns of the flat scratch ``S`` (no rolling friction).

    Returns how many of the first ``nb`` columns overlap by more than ``frac``
    of the smaller radius (counted in the same SIMD loop; the caller finds
    which one only when there is one).  ``pc``: the contact constants (NCOL,)
    when every particle has the same type, else None (see :func:`_gather`);
    ``mono``: see :func:`mono_values`; ``coh``: None, or the scene has SJKR
    cohesion (its energy densities in the scratch row R_COH, or in ``pc``).
    """
    pkn, psn, pst, pg, pmu, prmu, pcoh = _constants(pc)
    mr, mm, mreff, mmeff = _mono_values(mono)
    nover = 0
    for m in range(_B):
        kn, deltan, enx, eny, enz, ri, rj, reff = _contact_math(
            S, m, dt, update, pc, pkn, psn, pst, pg, pmu, mono, mr, mm, mreff, mmeff,
            coh, pcoh)
        nover += _overlapping(m, nb, deltan, ri, rj, frac)
    return nover


@njit_borrow
def compute_batch_normal(S, nb=0, frac=math.inf, pc=None, mono=None, coh=None):
    """The contact law of a frictionless run step (:func:`_normal_math`) for all
    BATCH columns; returns the overlap count as :func:`compute_batch_plain`.

    Used where no contact has friction or rolling friction (``fric`` None, see
    :func:`pair_forces_owner`) in steps that update the history; the setup
    evaluation keeps the full law, whose tangential damping acts there."""
    pkn, psn, pst, pg, pmu, prmu, pcoh = _constants(pc)
    mr, mm, mreff, mmeff = _mono_values(mono)
    nover = 0
    for m in range(_B):
        deltan, ri, rj = _normal_math(S, m, pc, pkn, psn, pg, mono, mr, mm, mreff, mmeff,
                                      coh, pcoh)
        nover += _overlapping(m, nb, deltan, ri, rj, frac)
    return nover


@njit_borrow
def compute_batch_rolling(S, dt, update, nb=0, frac=math.inf, pc=None, mono=None, coh=None):
    """Contact law plus CDT rolling-friction torque (rolling_model_cdt.h) for all columns.

    ``Tr = (w_i - w_j) * (rmu kn deltan reff / |w_i - w_j|)`` minus its normal
    part; ``T_i -= Tr``, ``T_j += Tr``; nothing when ``|w_i - w_j| = 0``.
    Returns the overlap count as :func:`compute_batch_plain`.
    """
    B = _B
    pkn, psn, pst, pg, pmu, prmu, pcoh = _constants(pc)
    mr, mm, mreff, mmeff = _mono_values(mono)
    nover = 0
    for m in range(B):
        kn, deltan, enx, eny, enz, ri, rj, reff = _contact_math(
            S, m, dt, update, pc, pkn, psn, pst, pg, pmu, mono, mr, mm, mreff, mmeff,
            coh, pcoh)
        nover += _overlapping(m, nb, deltan, ri, rj, frac)
        crmu = S[R_RMU * B + m] if pc is None else prmu
        w1 = S[R_WIX * B + m] - S[R_WJX * B + m]
        w2 = S[R_WIY * B + m] - S[R_WJY * B + m]
        w3 = S[R_WIZ * B + m] - S[R_WJZ * B + m]
        wmag = math.sqrt(w1 * w1 + w2 * w2 + w3 * w3)
        scale = crmu * kn * deltan * reff / wmag
        t1 = w1 * scale
        t2 = w2 * scale
        t3 = w3 * scale
        dot = t1 * enx + t2 * eny + t3 * enz
        spin = wmag > 0.0
        a1 = t1 - enx * dot if spin else 0.0
        a2 = t2 - eny * dot if spin else 0.0
        a3 = t3 - enz * dot if spin else 0.0
        S[R_TPX * B + m] = S[R_TPX * B + m] - a1
        S[R_TPY * B + m] = S[R_TPY * B + m] - a2
        S[R_TPZ * B + m] = S[R_TPZ * B + m] - a3
        S[R_TQX * B + m] = S[R_TQX * B + m] + a1
        S[R_TQY * B + m] = S[R_TQY * B + m] + a2
        S[R_TQZ * B + m] = S[R_TQZ * B + m] + a3
    return nover


@njit_always_inline
def _gather(nb, kk, fresh, S, x, v, omega, radius, mass, ptype, owner, nb_idx, hist,
            table, roll, coh, pc, mono, lean):
    """Copy the data of ``nb`` touching entries into ``S``: ``owner[k]`` is
    the first particle of the pair (it has the smaller id, see neighbor.py).
    With ``lean`` (a frictionless run step, :func:`compute_batch_normal`) the
    angular velocities, the tangential constants and the history are not copied.
    With ``pc`` (one particle type) the type-pair constants are not copied:
    five loads and stores fewer per contact, and five loads fewer in the
    contact loop.  With ``mono`` (one size and mass) radii and masses are not
    copied either, and the contact loop has two divisions fewer (on the
    hopper_small bed, one thread: 236 against 221 us per pair kernel call)."""
    B = _B
    for m in range(nb):
        k = kk[m]
        p = owner[k]
        q = nb_idx[k]
        dx = x[p, 0] - x[q, 0]
        dy = x[p, 1] - x[q, 1]
        dz = x[p, 2] - x[q, 2]
        S[R_DX * B + m] = dx
        S[R_DY * B + m] = dy
        S[R_DZ * B + m] = dz
        S[R_RSQ * B + m] = dx * dx + dy * dy + dz * dz
        if mono is None:
            S[R_RI * B + m] = radius[p]
            S[R_RJ * B + m] = radius[q]
            S[R_MI * B + m] = mass[p]
            S[R_MJ * B + m] = mass[q]
        S[R_VR1 * B + m] = v[p, 0] - v[q, 0]
        S[R_VR2 * B + m] = v[p, 1] - v[q, 1]
        S[R_VR3 * B + m] = v[p, 2] - v[q, 2]
        if not lean:
            S[R_WIX * B + m] = omega[p, 0]
            S[R_WIY * B + m] = omega[p, 1]
            S[R_WIZ * B + m] = omega[p, 2]
            S[R_WJX * B + m] = omega[q, 0]
            S[R_WJY * B + m] = omega[q, 1]
            S[R_WJZ * B + m] = omega[q, 2]
        if pc is None:
            tp = ptype[p]
            tq = ptype[q]
            S[R_KN * B + m] = table[tp, tq, C_KN]
            S[R_SN * B + m] = table[tp, tq, C_SN]
            S[R_G * B + m] = table[tp, tq, C_GAMMA]
            if not lean:
                S[R_ST * B + m] = table[tp, tq, C_ST]
                S[R_MU * B + m] = table[tp, tq, C_MU]
            if roll is not None:
                S[R_RMU * B + m] = roll[tp, tq]
            if coh is not None:
                S[R_COH * B + m] = coh[tp, tq]
        if not lean:
            new = fresh[m] != 0
            S[R_S0 * B + m] = 0.0 if new else hist[k, 0]
            S[R_S1 * B + m] = 0.0 if new else hist[k, 1]
            S[R_S2 * B + m] = 0.0 if new else hist[k, 2]


@njit_always_inline
def _compute(S, dt, update, roll, coh, lean, nb, frac, pc, mono):
    if roll is not None:
        return compute_batch_rolling(S, dt, update, nb, frac, pc, mono, coh)
    if lean:
        return compute_batch_normal(S, nb, frac, pc, mono, coh)
    return compute_batch_plain(S, dt, update, nb, frac, pc, mono, coh)


@njit
def _report_overlap(nb, c, kk, owner, S, mono, overlap_fraction, err):
    """The slow path of the overlap check: record the first offending contact of the batch."""
    B = _B
    for m in range(nb):
        if mono is None:
            ri = S[R_RI * B + m]
            rj = S[R_RJ * B + m]
            rmin = ri if ri < rj else rj
        else:
            rmin = mono[0]
        dn = S[R_DELTAN * B + m]
        if dn > overlap_fraction * rmin and err[c, 0] == 0.0:
            err[c, 0] = OVERLAP_PAIR
            err[c, 1] = owner[kk[m]]
            err[c, 2] = dn / rmin


@njit_always_inline
def _store_row(res, row, fx, fy, fz, tx, ty, tz):
    res[row, 0] = fx
    res[row, 1] = fy
    res[row, 2] = fz
    res[row, 3] = tx
    res[row, 4] = ty
    res[row, 5] = tz


@njit_borrow
def _flush_slots(nb, c, kk, fresh, S, x, v, omega, radius, mass, ptype, owner, nb_idx,
                 hist, table, roll, coh, fric, pc, mono, dt, update, f, torque, res, slot_of, lo,
                 overlap_fraction, err):
    """Evaluate a batch of the owner strategy, in list order: ``p = owner[k]``
    gets the contact's force F and its torque, ``q = nb_idx[k]`` -F and its
    torque, added to ``f``/``torque`` at once for a particle of this chunk.
    One of the two holds the entry and is in the chunk; the other may be in an
    earlier chunk (index below ``lo``): its share (force, torque) goes into row
    ``slot_of[k]`` of ``res``, the entry's place in that particle's reverse list
    (:func:`reverse_list`), for :func:`boundary_sum`.  A frictionless run step
    (``fric`` None and ``update``) adds no torque and keeps the history zero."""
    B = _B
    lean = fric is None and update
    _gather(nb, kk, fresh, S, x, v, omega, radius, mass, ptype, owner, nb_idx, hist,
            table, roll, coh, pc, mono, lean)
    nover = _compute(S, dt, update, roll, coh, lean, nb, overlap_fraction, pc, mono)
    for m in range(nb):
        k = kk[m]
        p = owner[k]
        q = nb_idx[k]
        fx = S[R_FX * B + m]
        fy = S[R_FY * B + m]
        fz = S[R_FZ * B + m]
        if p >= lo:
            f[p, 0] += fx
            f[p, 1] += fy
            f[p, 2] += fz
            if not lean:
                torque[p, 0] += S[R_TPX * B + m]
                torque[p, 1] += S[R_TPY * B + m]
                torque[p, 2] += S[R_TPZ * B + m]
        elif lean:
            _store_row(res, slot_of[k], fx, fy, fz, 0.0, 0.0, 0.0)
        else:
            _store_row(res, slot_of[k], fx, fy, fz, S[R_TPX * B + m], S[R_TPY * B + m],
                       S[R_TPZ * B + m])
        if q >= lo:
            f[q, 0] -= fx
            f[q, 1] -= fy
            f[q, 2] -= fz
            if not lean:
                torque[q, 0] += S[R_TQX * B + m]
                torque[q, 1] += S[R_TQY * B + m]
                torque[q, 2] += S[R_TQZ * B + m]
        elif lean:
            _store_row(res, slot_of[k], -fx, -fy, -fz, 0.0, 0.0, 0.0)
        else:
            _store_row(res, slot_of[k], -fx, -fy, -fz, S[R_TQX * B + m], S[R_TQY * B + m],
                       S[R_TQZ * B + m])
        _store_history(hist, k, S, m, lean)
    if nover:
        _report_overlap(nb, c, kk, owner, S, mono, overlap_fraction, err)


@njit_always_inline
def _store_history(hist, k, S, m, lean):
    """Column ``m``'s new shear history into ``hist[k]``; in a frictionless run step
    (``lean``) zero (the full law sets it to ``-Ft / kt`` with ``Ft`` a signed zero),
    so that the next setup's full law finds it so."""
    B = _B
    hist[k, 0] = 0.0 if lean else S[R_N0 * B + m]
    hist[k, 1] = 0.0 if lean else S[R_N1 * B + m]
    hist[k, 2] = 0.0 if lean else S[R_N2 * B + m]


@njit_borrow
def _flush_half(nb, c, kk, fresh, S, x, v, omega, radius, mass, ptype, owner, nb_idx,
                hist, table, roll, coh, fric, pc, mono, dt, update, b, overlap_fraction, err):
    B = _B
    lean = fric is None and update
    _gather(nb, kk, fresh, S, x, v, omega, radius, mass, ptype, owner, nb_idx, hist,
            table, roll, coh, pc, mono, lean)
    nover = _compute(S, dt, update, roll, coh, lean, nb, overlap_fraction, pc, mono)
    for m in range(nb):
        k = kk[m]
        p = owner[k]
        q = nb_idx[k]
        fx = S[R_FX * B + m]
        fy = S[R_FY * B + m]
        fz = S[R_FZ * B + m]
        b[p, 0] += fx
        b[p, 1] += fy
        b[p, 2] += fz
        b[q, 0] -= fx
        b[q, 1] -= fy
        b[q, 2] -= fz
        if not lean:
            b[p, 3] += S[R_TPX * B + m]
            b[p, 4] += S[R_TPY * B + m]
            b[p, 5] += S[R_TPZ * B + m]
            b[q, 3] += S[R_TQX * B + m]
            b[q, 4] += S[R_TQY * B + m]
            b[q, 5] += S[R_TQZ * B + m]
        _store_history(hist, k, S, m, lean)
    if nover:
        _report_overlap(nb, c, kk, owner, S, mono, overlap_fraction, err)


def per_chunk_zeros(nchunk, tail, dtype=np.float64, page=4096):
    """Zeros of shape ``(nchunk, tail[0] padded, *tail[1:])``, each chunk's block on its own pages.

    The threads write their chunk's scratch block at every list entry or
    particle; blocks that met inside one cache line (numpy aligns to 16 bytes;
    the hardware also fetches lines in adjacent pairs) made the two cores take
    the line from each other all the time.  On the hopper_small bed, 2 threads,
    each chunk's pass of the pair kernel took 319-355 thousand cycles with
    packed blocks and 295-311 thousand (as when it runs alone) with blocks on
    their own pages.  ``tail[0]`` is padded so that every block is a whole
    number of pages; the kernels use only the first ``tail[0]`` entries.
    """
    tail = tuple(int(t) for t in tail)
    item = np.dtype(dtype).itemsize
    inner = item * int(np.prod(tail[1:], dtype=np.int64))
    if page % inner:
        raise ValueError(f"per_chunk_zeros: an entry of {inner} bytes does not divide a page")
    lead = -(-max(tail[0], 1) * inner // page) * page // inner
    nbytes = nchunk * lead * inner
    raw = np.zeros(nbytes + page, np.uint8)
    off = (-raw.ctypes.data) % page
    return raw[off:off + nbytes].view(dtype).reshape((nchunk, lead) + tail[1:])


def make_scratch(nchunk):
    """Per-chunk work arrays of the pair kernels: ``(S, kk, fresh, pcyc)`` (see
    :func:`per_chunk_zeros`); ``pcyc[c, 0]`` receives the cycles from the start of
    the last call's parallel region to the end of chunk c (``Simulation._learn_rates``)."""
    return (per_chunk_zeros(nchunk, (NROW * BATCH,)),
            per_chunk_zeros(nchunk, (BATCH + SCAN_BLOCK,), np.int64),
            per_chunk_zeros(nchunk, (BATCH + SCAN_BLOCK,), np.uint8),
            per_chunk_zeros(nchunk, (1,), np.int64))


@njit_parallel
def boundary_particles(nb_start, rev_start, rev_idx, bounds, first):
    """Each particle's first entry from a *later* chunk, for :func:`pair_forces_owner`:
    ``first[i]`` the position in ``rev_idx`` of the first entry of a later
    chunk's lists naming i, or -1 where none does (with one chunk: all -1).

    Particles with such entries are the chunk's *boundary* particles; they
    depend only on the list and the chunks, so they are found once per list
    build."""
    nchunk = bounds.size - 1
    for c in prange(nchunk):
        khi = nb_start[bounds[c + 1]]
        for i in range(bounds[c], bounds[c + 1]):
            first[i] = -1
            r1 = rev_start[i + 1]
            if r1 > rev_start[i] and rev_idx[r1 - 1] >= khi:
                r0 = rev_start[i]
                while rev_idx[r0] < khi:
                    r0 += 1
                first[i] = r0


@njit
def boundary_work(work, first, rev_start, weight):
    """The finishing split's work weights with the boundary sums added, and the
    boundary particles: ``(work + weight * shares, indices)``, where particle i
    with ``first[i] >= 0`` (:func:`boundary_particles`) collects
    ``rev_start[i + 1] - first[i]`` shares from later chunks; the indices
    ascending."""
    n = work.size
    out = work.copy()
    nb = 0
    for i in range(n):
        if first[i] >= 0:
            out[i] = work[i] + weight * (rev_start[i + 1] - first[i])
            nb += 1
    boundary = np.empty(nb, np.int64)
    k = 0
    for i in range(n):
        if first[i] >= 0:
            boundary[k] = i
            k += 1
    return out, boundary


@njit_parallel
def pair_forces_owner(x, v, omega, radius, mass, ptype, owner,
                      nb_start, nb_idx, hist, touch, table, roll, coh, fric, pc, mono,
                      dt, update, gravity, f, torque, bounds,
                      overlap_fraction, err, scratch, res, slot_of, first):
    """Owner-sums pair forces; writes ``f`` and ``torque`` (no reduction, thread-count independent).

    Every particle sums its contacts in the order of the list entries (entry
    k: the pair ``owner[k]``, the smaller-id particle, which gets the force F,
    and ``nb_idx[k]``; each pair is held in the list of its higher index, see
    neighbor.py), then adds ``m_i * gravity`` (after the pair forces, as
    ``fix gravity`` does in ``post_force``).  Each chunk of particles (one per
    thread) evaluates its lists' touching entries once, in list order, and adds
    both shares at once to the particles of the chunk.  The entries naming a
    particle from other lists come after its own (``rev_start/rev_idx``, in
    entry order), so the only additions missing at the end of a chunk are those
    of entries of *later* chunks, to the chunk's *boundary* particles (those
    with ``first[i] >= 0``, see :func:`boundary_particles`).  Those shares are
    stored in ``res`` (E, 6) (force, torque), entry k's in row ``slot_of[k]``:
    its place in the reverse list of the particle it names
    (:func:`reverse_list`), so that a boundary particle's shares lie side by side
    in entry order.  :func:`boundary_sum` (in ``finish.finish_forces``, the next
    parallel region) adds them after every chunk is done, then the particle's
    gravity, and clears the rows it read: an entry that does not touch now
    reads zeros, and ``res`` is all zero between calls (it must be zero when
    the list is made).  So the
    additions and their order are the same for any chunking: the forces are
    bit-identical for any thread count (with one thread there are no rows,
    and the additions are those of the pair strategy), and no particle is
    written by two threads.
    ``hist`` (E, 3) / ``touch`` (E,) are the shear history and "has touched
    since this entry was made" flag: a new contact starts from zero history; a
    contact that ends keeps its history and flag while the pair stays in the
    list, so a pair touching again goes on from its old history, as
    LIGGGHTS-PUBLIC 3.8.0 does (measured against the binary:
    ``tests/test_reference_liggghts.py::test_retouching_pair_matches_liggghts``).
    ``pc``: the contact constants (NCOL,) of the one particle type pair when
    all particles have the same type, else None; ``mono``: :func:`mono_values`
    (numba compiles each case apart).  ``roll`` / ``coh`` / ``fric``: the rolling
    friction, cohesion and friction coefficient matrices, or None where no type
    pair has one (``fric`` None: no contact has friction and none rolling friction;
    the steps that update the history then run :func:`compute_batch_normal`).
    ``bounds`` (nchunk+1,) splits particles into chunks, one per thread;
    ``scratch`` comes from :func:`make_scratch`.  ``err`` (nchunk, 3) receives
    ``(code, particle index, overlap/radius)`` of the first overlap beyond
    ``overlap_fraction`` in each chunk.
    """
    nchunk = bounds.size - 1
    t0 = cycles()
    for c in prange(nchunk):
        # unsigned while the caller is typed too: one compile, not two (see _jit.py)
        owner_chunk(np.uint64(c), t0, x, v, omega, radius, mass, ptype, owner, nb_start, nb_idx,
                    hist, touch, table, roll, coh, fric, pc, mono, dt, update, gravity, f, torque, bounds,
                    overlap_fraction, err, scratch, res, slot_of, first)


@njit_borrow
def owner_chunk(c, t0, x, v, omega, radius, mass, ptype, owner, nb_start, nb_idx, hist, touch,
                table, roll, coh, fric, pc, mono, dt, update, gravity, f, torque, bounds, overlap_fraction,
                err, scratch, res, slot_of, first):
    """Chunk c of :func:`pair_forces_owner` (also run by ``stepper.one_region``);
    ``pcyc[c, 0]`` (``scratch[3]``) receives the cycles from ``t0`` to its end."""
    S_all, kk_all, fr_all, pcyc = scratch
    gx = gravity[0]
    gy = gravity[1]
    gz = gravity[2]
    S = S_all[c]
    kk = kk_all[c]
    fresh = fr_all[c]
    lo = bounds[c]
    hi = bounds[c + 1]
    klo = nb_start[lo]
    khi = nb_start[hi]
    nb = np.int64(0)  # not a literal 0: see _jit.py, one compile a signature
    for i in range(lo, hi):
        f[i, 0] = 0.0
        f[i, 1] = 0.0
        f[i, 2] = 0.0
        torque[i, 0] = 0.0
        torque[i, 1] = 0.0
        torque[i, 2] = 0.0
    # the chunk's entries in blocks, one flat pass over all of them (a loop
    # per particle, 2-10 entries long, cost a mispredicted exit branch per particle)
    for k0 in range(klo, khi, SCAN_BLOCK):
        nb = _append_touching(x, radius, owner, nb_idx, touch, k0, min(k0 + SCAN_BLOCK, khi),
                              kk, fresh, nb)
        if nb >= BATCH:
            _flush_slots(np.int64(BATCH), c, kk, fresh, S, x, v, omega, radius, mass, ptype,
                         owner, nb_idx, hist, table, roll, coh, fric, pc, mono, dt, update, f, torque, res,
                         slot_of, lo, overlap_fraction, err)
            nb = _carry_over(kk, fresh, nb)
    if nb:
        _flush_slots(nb, c, kk, fresh, S, x, v, omega, radius, mass, ptype, owner,
                     nb_idx, hist, table, roll, coh, fric, pc, mono, dt, update, f, torque, res, slot_of,
                     lo, overlap_fraction, err)
    # gravity after the pair forces (boundary particles: in boundary_sum, after
    # their shares from later chunks)
    for i in range(lo, hi):
        if first[i] >= 0:
            continue
        m = mass[i]
        f[i, 0] = f[i, 0] + m * gx
        f[i, 1] = f[i, 1] + m * gy
        f[i, 2] = f[i, 2] + m * gz
    pcyc[c, 0] = cycles() - t0


@njit_always_inline
def boundary_sum(i, r0, res, rev_start, mass, gx, gy, gz, f, torque):
    """Finish boundary particle i of :func:`pair_forces_owner` once every chunk is
    done: add the shares of the later chunks' entries naming it (rows ``r0`` to
    ``rev_start[i + 1]`` of ``res``: its reverse list from the first such entry,
    in entry order), then its gravity.

    An entry that is not touching now left its row zero: clearing each row once
    read keeps ``res`` all zero between calls, so no distance test is needed
    here.  In which parallel chunk this runs does not change the bits.  (Until
    session 18 the shares went to the chunk's next free row and entry k's row
    number to ``row_of[k]``: two scattered reads and a write an entry, where
    the rows of one particle now lie side by side.)"""
    fx = f[i, 0]
    fy = f[i, 1]
    fz = f[i, 2]
    tx = torque[i, 0]
    ty = torque[i, 1]
    tz = torque[i, 2]
    for r in range(r0, rev_start[i + 1]):
        fx += res[r, 0]
        fy += res[r, 1]
        fz += res[r, 2]
        tx += res[r, 3]
        ty += res[r, 4]
        tz += res[r, 5]
        for d in range(6):
            res[r, d] = 0.0
    m = mass[i]
    f[i, 0] = fx + m * gx
    f[i, 1] = fy + m * gy
    f[i, 2] = fz + m * gz
    torque[i, 0] = tx
    torque[i, 1] = ty
    torque[i, 2] = tz


@njit_parallel
def pair_forces_half(x, v, omega, radius, mass, ptype, owner,
                     nb_start, nb_idx, hist, touch, table, roll, coh, fric, pc, mono,
                     dt, update, buf, bounds, overlap_fraction, err, scratch):
    """Pair-once forces from a half neighbour list into per-thread buffers.

    ``buf`` (nchunk, n, 6) holds force (N) and torque (N m) per chunk and
    particle; it must be zero on entry (:func:`reduce_range` leaves it so).
    Chunk c writes only ``buf[c]``.  Other arguments as in
    :func:`pair_forces_owner`.
    """
    nchunk = bounds.size - 1
    t0 = cycles()
    for c in prange(nchunk):
        # unsigned while the caller is typed too: one compile, not two (see _jit.py)
        half_chunk(np.uint64(c), t0, x, v, omega, radius, mass, ptype, owner, nb_start, nb_idx,
                   hist, touch, table, roll, coh, fric, pc, mono, dt, update, buf, bounds, overlap_fraction,
                   err, scratch)


@njit_borrow
def half_chunk(c, t0, x, v, omega, radius, mass, ptype, owner, nb_start, nb_idx, hist, touch,
               table, roll, coh, fric, pc, mono, dt, update, buf, bounds, overlap_fraction, err, scratch):
    """Chunk c of :func:`pair_forces_half` (also run by ``stepper.one_region``);
    ``pcyc[c, 0]`` (``scratch[3]``) receives the cycles from ``t0`` to its end."""
    S_all, kk_all, fr_all, pcyc = scratch
    b = buf[c]
    S = S_all[c]
    kk = kk_all[c]
    fresh = fr_all[c]
    nb = np.int64(0)  # not a literal 0: see _jit.py, one compile a signature
    khi = nb_start[bounds[c + 1]]
    for k0 in range(nb_start[bounds[c]], khi, SCAN_BLOCK):
        nb = _append_touching(x, radius, owner, nb_idx, touch, k0, min(k0 + SCAN_BLOCK, khi),
                              kk, fresh, nb)
        if nb >= BATCH:
            _flush_half(np.int64(BATCH), c, kk, fresh, S, x, v, omega, radius, mass, ptype,
                        owner, nb_idx, hist, table, roll, coh, fric, pc, mono, dt, update, b,
                        overlap_fraction, err)
            nb = _carry_over(kk, fresh, nb)
    if nb:
        _flush_half(nb, c, kk, fresh, S, x, v, omega, radius, mass, ptype, owner,
                    nb_idx, hist, table, roll, coh, fric, pc, mono, dt, update, b, overlap_fraction,
                    err)
    pcyc[c, 0] = cycles() - t0


@njit_always_inline
def reduce_range(i0, i1, buf, mass, gx, gy, gz, f, torque):
    """``f = sum_c buf[c, :, :3] + m g`` and ``torque = sum_c buf[c, :, 3:]`` for
    particles ``i0 <= i < i1``, zeroing their rows of ``buf``.

    Run per chunk inside ``finish.finish_forces``, so the reduction and the
    zeroing -- serial phases in the report's profile -- scale with threads."""
    nbuf = buf.shape[0]
    for i in range(i0, i1):
        s0 = buf[0, i, 0]
        s1 = buf[0, i, 1]
        s2 = buf[0, i, 2]
        s3 = buf[0, i, 3]
        s4 = buf[0, i, 4]
        s5 = buf[0, i, 5]
        for t in range(1, nbuf):
            s0 += buf[t, i, 0]
            s1 += buf[t, i, 1]
            s2 += buf[t, i, 2]
            s3 += buf[t, i, 3]
            s4 += buf[t, i, 4]
            s5 += buf[t, i, 5]
        for t in range(nbuf):
            for d in range(6):
                buf[t, i, d] = 0.0
        m = mass[i]
        f[i, 0] = s0 + m * gx
        f[i, 1] = s1 + m * gy
        f[i, 2] = s2 + m * gz
        torque[i, 0] = s3
        torque[i, 1] = s4
        torque[i, 2] = s5


@njit
def reverse_list(start, idx, owner, n):
    """For a half list held by the pairs' higher index (neighbor.py), the CSR
    ``(rev_start, rev_idx)`` of the entries naming each particle from other
    lists (``rev_idx`` holds entry indices k, in increasing order), and
    ``slot_of`` (E,): entry k's position in that reverse list (the row of
    ``res`` where :func:`pair_forces_owner` stores the share of a later chunk's
    entry)."""
    counts = np.zeros(n + 1, np.int64)
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            counts[owner[k] + idx[k] - i + 1] += 1
    for i in range(n):
        counts[i + 1] += counts[i]
    rev = np.empty(idx.size, np.int64)
    slot_of = np.empty(idx.size, np.int64)
    fill = counts[:n].copy()
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            j = owner[k] + idx[k] - i
            rev[fill[j]] = k
            slot_of[k] = fill[j]
            fill[j] += 1
    return counts, rev, slot_of
