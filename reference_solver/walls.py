"""Static walls (``fix wall/gran``): primitive planes and cylinders, and triangle meshes.

Primitive walls follow ``primitive_wall_definitions.h`` of LIGGGHTS-PUBLIC
3.8 (our code): both are two-sided.

* ``xplane/yplane/zplane c``: axis ``a``; if ``x_a > c`` the closest wall
  point is at ``x_a = c`` below, distance ``x_a - c``, else above, distance
  ``c - x_a``;  ``delta_w = (c - x_a) e_a`` (m).
* ``xcylinder/ycylinder/zcylinder R c1 c2``: radial offset ``(dy, dz)`` of
  the centre from the axis in LIGGGHTS' cyclic axis order
  (``(a+1)%3, (a+2)%3``), ``d = sqrt(dy^2+dz^2)``; inside (``d <= R``)
  distance ``R - d`` and ``delta_w = (dy, dz) (R - d)/d``; outside distance
  ``d - R`` and ``delta_w = -(dy, dz)(d - R)/d``.

A contact exists when ``distance - R_i <= 0``.  A primitive wall stays where it is; its
surface may move (``fix wall/gran ... shear``, :func:`primitive_velocity`): a plane or a
cylinder sliding along itself, or a cylinder spinning about its axis.

Triangle meshes: the closest point on each candidate triangle (face, edge or
vertex region, Ericson's method; the face foot point by normal projection
as LIGGGHTS does).  A sphere near a shared edge or vertex finds the same
closest point on several triangles, and a sphere over the face of one
triangle can also reach the boundary of a coplanar neighbour.  LIGGGHTS
removes these duplicates with active edge/corner flags and a "coplanar
contact already handled" test; we remove them with one geometric rule per
particle and mesh: contacts are taken closest first, and a contact whose
point lies on or beyond the tangent plane of an already accepted contact
(``(c_b - x).n_a >= d_a``, within rounding) is the same physical contact and
is dropped.  Coincident points (shared edges/vertices) and coplanar
neighbours are dropped; a genuine second contact in a concave corner is kept.
A new contact on a triangle inherits the shear history of a coplanar
node-neighbour triangle that was touched at the last step (LIGGGHTS
``checkCoplanarContactHistory``), so rolling across a flat tessellated floor
keeps its history.

Moving meshes (``fix move/mesh ... linear``, ``wiggle``, ``rotate``, ``riggle``, see motion.py): each
triangle carries the velocities of its three nodes, ``tvel`` (m/s; zero for a
static mesh).  As in ``FixWallGran::post_force_mesh`` the wall velocity at the
contact is the barycentric mix of the node velocities, ``v_wall = b0 v0 + b1 v1
+ b2 v2``, and enters the contact as ``v_i - v_wall`` (``surface_model_default.h``:
``vr = v_i - v_j``).  For a face contact the barycentric coordinates are
LIGGGHTS' ``calcBaryTriCoords`` (edge unit vectors ``tedge`` and lengths
``tlen``); where the nodes share one velocity (translation) an edge or corner
contact uses it unmixed, which equals LIGGGHTS' mix to rounding; on a turning
mesh the coordinates are those of the closest point (:func:`wall_velocity`).

Leak detection: a particle centre whose step segment crosses a wall (plane,
cylinder surface or triangle) raises ``CROSSED_WALL``.

Wall contact forces (primitives and meshes) are evaluated in batches of WBATCH
touching contacts per chunk, in one SIMD loop (:func:`wall_batch`: the wall law
in branch-free form, the same bits as :func:`contact.hertz_history_wall`); the
forces are added in the order the contacts were accepted.  An overlap beyond
the limit is therefore checked when its batch is evaluated: if the same step
also has a wall crossing later in the chunk, the crossing is the error
reported.

Units: m, m/s, rad/s, kg, N, N m.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, njit_borrow, njit_always_inline, njit_parallel, prange
from .contact import hertz_core_select, hertz_normal, normal_force_vector, sjkr_wall, wall_kinematics
from .errors import CROSSED_WALL, OVERLAP_WALL
from .materials import C_GAMMA, C_KN, C_MU, C_SN, C_ST
from .neighbor import walk_in_chunks
from .pair import per_chunk_zeros

PLANE = 0
CYLINDER = 1

#: relative tolerance of the "same contact" (shadow) test, times the radius
SHADOW_TOL = 1e-9

# The per-candidate helpers below are inlined by numba (``njit_always_inline``):
# compiled apart, LLVM left them as calls, and on the hopper_small bed (3098 triangle
# candidates, ~420 contacts) the mesh kernel took 58.5 against 48.7 us per call on one
# thread.  Same bits (no FP contraction is allowed, see _jit.FASTMATH).


# --------------------------------------------------------------------------- primitives

@njit_always_inline
def primitive_distance(kind, axis, p0, p1, p2, px, py, pz):
    """Distance (m) from point (px,py,pz) to a primitive wall and ``delta_w`` = wall point - point."""
    if axis == 0:
        a = px
        b = py
        cc = pz
    elif axis == 1:
        a = py
        b = pz
        cc = px
    else:
        a = pz
        b = px
        cc = py
    # (a, b, cc) = coordinates along (axis, axis+1, axis+2)
    if kind == PLANE:
        da = p0 - a
        db = 0.0
        dc = 0.0
        if a > p0:
            dist = a - p0
        else:
            dist = p0 - a
    else:
        dy = b - p1
        dz = cc - p2
        d = math.sqrt(dy * dy + dz * dz)
        da = 0.0
        if d > p0:
            dist = d - p0
            fact = (d - p0) / d
            db = -dy * fact
            dc = -dz * fact
        else:
            dist = p0 - d
            fact = (p0 - d) / d
            db = dy * fact
            dc = dz * fact
    if axis == 0:
        return dist, da, db, dc
    elif axis == 1:
        return dist, dc, da, db
    return dist, db, dc, da


@njit_always_inline
def primitive_velocity(axis, param, w, px, py, pz):
    """Velocity (m/s) of a moving primitive wall ``w``'s surface (``param[w, 3]`` = 1) at
    a particle centred at (px,py,pz): ``param[w, 4:7]``, a slide (LIGGGHTS ``shear``), or
    for a spinning cylinder ``param[w, 7] e_axis x r``, ``r`` the centre's offset from the
    axis (``FixWallGran::post_force_primitive``: the centre's offset, not the contact
    point's)."""
    vx = param[w, 4]
    vy = param[w, 5]
    vz = param[w, 6]
    spin = param[w, 7]
    if spin != 0.0:
        # offsets along (axis+1, axis+2): v along them = (-spin r_c, spin r_b)
        if axis == 0:
            vy = -(spin * (pz - param[w, 2]))
            vz = spin * (py - param[w, 1])
        elif axis == 1:
            vz = -(spin * (px - param[w, 2]))
            vx = spin * (pz - param[w, 1])
        else:
            vx = -(spin * (py - param[w, 2]))
            vy = spin * (px - param[w, 1])
    return vx, vy, vz


@njit_always_inline
def primitive_side(kind, axis, p0, p1, p2, px, py, pz):
    """Signed side of a point w.r.t. a primitive wall surface (m): sign changes = crossing."""
    if axis == 0:
        a = px
        b = py
        cc = pz
    elif axis == 1:
        a = py
        b = pz
        cc = px
    else:
        a = pz
        b = px
        cc = py
    if kind == PLANE:
        return a - p0
    dy = b - p1
    dz = cc - p2
    return math.sqrt(dy * dy + dz * dz) - p0


@njit_parallel
def count_primitive_candidates(x, radius, dead, kind, axis, param, active, skin, bounds, counts):
    nchunk = bounds.size - 1
    nw = kind.size
    for c in prange(nchunk):
        for i in range(bounds[c], bounds[c + 1]):
            cnt = 0
            if dead[i] == 0:
                for w in range(nw):
                    if active[w]:
                        d, a, b, e = primitive_distance(kind[w], axis[w], param[w, 0], param[w, 1],
                                                        param[w, 2], x[i, 0], x[i, 1], x[i, 2])
                        if d - radius[i] < skin:
                            cnt += 1
            counts[i] = cnt


@njit_parallel
def fill_primitive_candidates(x, radius, dead, kind, axis, param, active, skin, bounds, start, code):
    nchunk = bounds.size - 1
    nw = kind.size
    for c in prange(nchunk):
        for i in range(bounds[c], bounds[c + 1]):
            pos = start[i]
            if dead[i] == 0:
                for w in range(nw):
                    if active[w]:
                        d, a, b, e = primitive_distance(kind[w], axis[w], param[w, 0], param[w, 1],
                                                        param[w, 2], x[i, 0], x[i, 1], x[i, 2])
                        if d - radius[i] < skin:
                            code[pos] = w
                            pos += 1


@njit_borrow
def primitive_wall_range(c, i0, i1, x, x_old, v, omega, radius, mass, ptype, start, code,
                         hist, touch, kind, axis, param, wtype, table, roll, coh, fric, dt, update, f,
                         torque, overlap_fraction, err, wscr):
    """Add primitive-wall forces and torques of candidate contacts to ``f``/``torque``,
    for particles ``i0 <= i < i1``, as chunk ``c`` (its scratch and its error row);
    run per chunk by ``finish.finish_forces``.

    ``start``/``code`` CSR: candidate primitive walls per particle (built at
    the neighbour rebuild), ``hist`` (E,3) shear history (m), ``touch`` (E,).
    The touching contacts of a chunk are evaluated in SIMD batches
    (:func:`wall_batch`, ``wscr`` from :func:`make_wall_scratch`, shared with
    the mesh kernel, which runs after this one), their forces added in the
    order of the candidates, as the scalar law did: the same bits.  On the
    10k lattice bed (2516 wall candidates, nearly all touching; 1 thread) the
    kernel took 97-100 -> 78-79 us (minima; the crossing guard below: 2 us of it).
    """
    WS = wscr[0][c]
    lean = fric is None and update  # a frictionless run step: wall_batch_normal
    WI = wscr[1][c]
    nb = np.int64(0)  # not a literal 0: see _jit.py, one compile a signature
    for i in range(i0, i1):
        k0 = start[i]
        k1 = start[i + 1]
        if k0 == k1:
            continue
        ri = radius[i]
        ti = ptype[i]
        # A crossing needs |s_new| <= |s_new - s_old| <= step length (a plane's or a
        # cylinder's side is 1-Lipschitz in the position), so the old side is only
        # computed where the step can reach the surface; margin as for the meshes
        mvx = x[i, 0] - x_old[i, 0]
        mvy = x[i, 1] - x_old[i, 1]
        mvz = x[i, 2] - x_old[i, 2]
        reach = (mvx * mvx + mvy * mvy + mvz * mvz) * (1.0 + 1e-6) + 1e-300
        for k in range(k0, k1):
            w = code[k]
            dist, wdx, wdy, wdz = primitive_distance(kind[w], axis[w], param[w, 0], param[w, 1],
                                                     param[w, 2], x[i, 0], x[i, 1], x[i, 2])
            s_new = primitive_side(kind[w], axis[w], param[w, 0], param[w, 1], param[w, 2],
                                   x[i, 0], x[i, 1], x[i, 2])
            if s_new * s_new <= reach:
                s_old = primitive_side(kind[w], axis[w], param[w, 0], param[w, 1],
                                       param[w, 2], x_old[i, 0], x_old[i, 1], x_old[i, 2])
                if s_new * s_old < 0.0 and err[c, 0] == 0.0:
                    err[c, 0] = CROSSED_WALL
                    err[c, 1] = i
                    err[c, 2] = w
            if dist - ri <= 0.0:
                if touch[k] == 0:
                    hist[k, 0] = 0.0
                    hist[k, 1] = 0.0
                    hist[k, 2] = 0.0
                    touch[k] = 1
                # relative to the wall's surface; most walls are at rest (param[w, 3] = 0):
                # their contacts load no wall velocity (3 % of this kernel on the 10k bed)
                vx = v[i, 0]
                vy = v[i, 1]
                vz = v[i, 2]
                if param[w, 3] != 0.0:
                    vwx, vwy, vwz = primitive_velocity(axis[w], param, w, x[i, 0], x[i, 1], x[i, 2])
                    vx -= vwx
                    vy -= vwy
                    vz -= vwz
                nb = _append_wall_contact(WS, WI, nb, i, k, dist, wdx, wdy, wdz, ri, mass[i],
                                          vx, vy, vz, omega, table, ti, wtype[w], roll, coh, lean, hist)
                if nb == WBATCH:
                    _flush_wall_batch(nb, c, WS, WI, dt, update, roll, coh, lean, f, torque, hist,
                                      overlap_fraction, err)
                    nb = np.int64(0)
            else:
                touch[k] = 0
    if nb:
        _flush_wall_batch(nb, c, WS, WI, dt, update, roll, coh, lean, f, torque, hist,
                          overlap_fraction, err)


# --------------------------------------------------------------------------- triangles

def triangle_normals(tri):
    """Unit normals (m,3) of triangles (m,3,3) (right-hand rule on the vertex order)."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    if np.any(norm <= 0.0):
        bad = int(np.nonzero(norm <= 0.0)[0][0])
        raise ValueError(f"triangles: triangle {bad} is degenerate (zero area)")
    return np.ascontiguousarray(n / norm[:, None])


@njit_always_inline
def closest_point_on_triangle(px, py, pz, tri, t, nx, ny, nz):
    """Closest point (m) of triangle ``tri[t]`` to (px,py,pz); Ericson, Real-Time Collision Detection 5.1.5."""
    ax = tri[t, 0, 0]
    ay = tri[t, 0, 1]
    az = tri[t, 0, 2]
    abx = tri[t, 1, 0] - ax
    aby = tri[t, 1, 1] - ay
    abz = tri[t, 1, 2] - az
    acx = tri[t, 2, 0] - ax
    acy = tri[t, 2, 1] - ay
    acz = tri[t, 2, 2] - az
    apx = px - ax
    apy = py - ay
    apz = pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx = px - tri[t, 1, 0]
    bpy = py - tri[t, 1, 1]
    bpz = pz - tri[t, 1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return tri[t, 1, 0], tri[t, 1, 1], tri[t, 1, 2]
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        s = d1 / (d1 - d3)
        return ax + s * abx, ay + s * aby, az + s * abz
    cpx = px - tri[t, 2, 0]
    cpy = py - tri[t, 2, 1]
    cpz = pz - tri[t, 2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return tri[t, 2, 0], tri[t, 2, 1], tri[t, 2, 2]
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        s = d2 / (d2 - d6)
        return ax + s * acx, ay + s * acy, az + s * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        s = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        bx = tri[t, 1, 0]
        by = tri[t, 1, 1]
        bz = tri[t, 1, 2]
        return (bx + s * (tri[t, 2, 0] - bx), by + s * (tri[t, 2, 1] - by),
                bz + s * (tri[t, 2, 2] - bz))
    # face region: foot of the normal, as LIGGGHTS resolveFaceContactBary
    dn = nx * apx + ny * apy + nz * apz
    return px - nx * dn, py - ny * dn, pz - nz * dn


@njit_always_inline
def segment_crosses_triangle(ox, oy, oz, px, py, pz, s1, tri, t, nx, ny, nz):
    """True when the segment old->new strictly crosses the plane inside triangle ``t``.

    ``s1`` = n . (new - node 0), the signed distance of the new position to
    the plane (the caller has it already)."""
    ax = tri[t, 0, 0]
    ay = tri[t, 0, 1]
    az = tri[t, 0, 2]
    s0 = nx * (ox - ax) + ny * (oy - ay) + nz * (oz - az)
    if not (s0 * s1 < 0.0):
        return False
    u = s0 / (s0 - s1)
    qx = ox + u * (px - ox)
    qy = oy + u * (py - oy)
    qz = oz + u * (pz - oz)
    # inside test with the edge functions (normals consistent with n)
    for e in range(3):
        e1 = (e + 1) % 3
        ex = tri[t, e1, 0] - tri[t, e, 0]
        ey = tri[t, e1, 1] - tri[t, e, 1]
        ez = tri[t, e1, 2] - tri[t, e, 2]
        wx = qx - tri[t, e, 0]
        wy = qy - tri[t, e, 1]
        wz = qz - tri[t, e, 2]
        cx = ey * wz - ez * wy
        cy = ez * wx - ex * wz
        cz = ex * wy - ey * wx
        if cx * nx + cy * ny + cz * nz < -1e-14 * (ex * ex + ey * ey + ez * ez):
            return False
    return True


@njit_always_inline
def _tri_dist_sq(px, py, pz, tri, normals, t):
    cx, cy, cz = closest_point_on_triangle(px, py, pz, tri, t, normals[t, 0], normals[t, 1], normals[t, 2])
    return (cx - px) ** 2 + (cy - py) ** 2 + (cz - pz) ** 2


@njit
def bin_triangles(tri, normals, active, lo, bsize, nbin, cutoff):
    """Uniform binning of triangles: each bin lists the triangles that come within
    ``cutoff`` (m) of any point of the bin (conservative test: distance from the bin
    centre <= half diagonal + cutoff).  Returns CSR ``(bin_start, bin_tri)``.
    """
    nx = nbin[0]
    ny = nbin[1]
    nz = nbin[2]
    nb = nx * ny * nz
    half_diag = 0.5 * math.sqrt(bsize[0] ** 2 + bsize[1] ** 2 + bsize[2] ** 2)
    reach = half_diag + cutoff
    reach_sq = reach * reach
    counts = np.zeros(nb + 1, np.int64)
    for sweep in range(2):
        if sweep == 1:
            for b in range(nb):
                counts[b + 1] += counts[b]
            out = np.empty(counts[nb], np.int64)
            fill = counts[:nb].copy()
        else:
            out = np.empty(0, np.int64)
            fill = np.empty(0, np.int64)
        for t in range(tri.shape[0]):
            if not active[t]:
                continue
            lo_i = np.empty(3, np.int64)
            hi_i = np.empty(3, np.int64)
            for d in range(3):
                mn = min(tri[t, 0, d], min(tri[t, 1, d], tri[t, 2, d])) - cutoff
                mx = max(tri[t, 0, d], max(tri[t, 1, d], tri[t, 2, d])) + cutoff
                a = int(math.floor((mn - lo[d]) / bsize[d]))
                b = int(math.floor((mx - lo[d]) / bsize[d]))
                lo_i[d] = min(max(a, 0), nbin[d] - 1)
                hi_i[d] = min(max(b, 0), nbin[d] - 1)
            for zz in range(lo_i[2], hi_i[2] + 1):
                for yy in range(lo_i[1], hi_i[1] + 1):
                    for xx in range(lo_i[0], hi_i[0] + 1):
                        px = lo[0] + (xx + 0.5) * bsize[0]
                        py = lo[1] + (yy + 0.5) * bsize[1]
                        pz = lo[2] + (zz + 0.5) * bsize[2]
                        if _tri_dist_sq(px, py, pz, tri, normals, t) <= reach_sq:
                            b = (zz * ny + yy) * nx + xx
                            if sweep == 0:
                                counts[b + 1] += 1
                            else:
                                out[fill[b]] = t
                                fill[b] += 1
    return counts, out


@njit_parallel
def _scan_triangles(x, radius, dead, tri, normals, lo, inv_bsize, nbin, bin_start, bin_tri,
                    skin, bounds, cap, counts, buf, used):
    """Each live particle's candidate triangles (those of its bin closer than its radius
    plus the skin), in bin order, written by chunk c from ``cap[c]`` while there is
    room; ``counts`` and ``used`` are complete (see neighbor.walk_in_chunks)."""
    nchunk = bounds.size - 1
    for c in prange(nchunk):
        pos = cap[c]
        end = cap[c + 1]
        for i in range(bounds[c], bounds[c + 1]):
            p0 = pos
            if dead[i] == 0:
                b = _bin_of(x[i, 0], x[i, 1], x[i, 2], lo, inv_bsize, nbin)
                if b >= 0:
                    cut = radius[i] + skin
                    for m in range(bin_start[b], bin_start[b + 1]):
                        t = bin_tri[m]
                        if _tri_dist_sq(x[i, 0], x[i, 1], x[i, 2], tri, normals, t) < cut * cut:
                            if pos < end:
                                buf[pos] = t
                            pos += 1
            counts[i] = pos - p0
        used[c] = pos - cap[c]


def triangle_candidates(x, radius, dead, tri, normals, lo, inv_bsize, nbin, bin_start, bin_tri,
                        skin, bounds, guess=None):
    """CSR ``(start (n+1,), code (C,) int64, counts (n,))`` of every particle's candidate
    triangles, in one walk (neighbor.walk_in_chunks; ``guess`` each particle's candidates
    at the last build).  Two walks, counting then filling, took 322 + 332 us on the
    hopper_small bed, one thread."""
    def walk(cap, counts, used, buf):
        _scan_triangles(x, radius, dead, tri, normals, lo, inv_bsize, nbin, bin_start, bin_tri,
                        skin, bounds, cap, counts, buf, used)

    start, (code,), counts = walk_in_chunks(walk, x.shape[0], bounds, guess, (np.int64,))
    return start, code, counts


@njit_always_inline
def _bin_of(px, py, pz, lo, inv, nbin):
    fx = (px - lo[0]) * inv[0]
    fy = (py - lo[1]) * inv[1]
    fz = (pz - lo[2]) * inv[2]
    if fx < 0.0 or fy < 0.0 or fz < 0.0:
        return -1
    bx = int(fx)
    by = int(fy)
    bz = int(fz)
    if bx >= nbin[0] or by >= nbin[1] or bz >= nbin[2]:
        return -1
    return (bz * nbin[1] + by) * nbin[0] + bx


def coplanar_neighbors(tri, normals, mesh_of, tol=1e-10):
    """CSR ``(start, idx)``: for each triangle, the triangles of the same mesh that share
    a vertex with it and lie in the same plane (LIGGGHTS ``areCoplanarNodeNeighs``)."""
    m = tri.shape[0]
    if m == 0:
        return np.zeros(1, np.int64), np.zeros(0, np.int64)
    verts = tri.reshape(-1, 3)
    scale = max(float(np.max(np.abs(verts))), 1e-30)
    keys = np.round(verts / (scale * 1e-12)).astype(np.int64)
    _, vid = np.unique(keys, axis=0, return_inverse=True)
    vid = vid.reshape(m, 3)
    by_vertex = {}
    for t in range(m):
        for a in range(3):
            by_vertex.setdefault(int(vid[t, a]), []).append(t)
    nbrs = []
    for t in range(m):
        s = set()
        for a in range(3):
            for u in by_vertex[int(vid[t, a])]:
                if u != t and mesh_of[u] == mesh_of[t] and abs(float(normals[t] @ normals[u])) >= 1.0 - tol:
                    s.add(u)
        nbrs.append(sorted(s))
    start = np.zeros(m + 1, np.int64)
    start[1:] = np.cumsum([len(s) for s in nbrs])
    idx = np.array([u for s in nbrs for u in s], dtype=np.int64)
    return start, idx


#: LIGGGHTS' SMALL_TRIMESH: barycentric coordinates above -this count as inside
SMALL_TRIMESH = 1e-10


@njit_always_inline
def bary_coords(qx, qy, qz, tri, t, tedge, tlen):
    """Barycentric coordinates (b0, b1, b2) of the point (qx,qy,qz) in the plane of
    triangle ``t`` (LIGGGHTS' ``calcBaryTriCoords``, operation order kept)."""
    apx = qx - tri[t, 0, 0]
    apy = qy - tri[t, 0, 1]
    apz = qz - tri[t, 0, 2]
    a = apx * tedge[t, 0, 0] + apy * tedge[t, 0, 1] + apz * tedge[t, 0, 2]
    b = apx * tedge[t, 2, 0] + apy * tedge[t, 2, 1] + apz * tedge[t, 2, 2]
    c = (tedge[t, 0, 0] * tedge[t, 2, 0] + tedge[t, 0, 1] * tedge[t, 2, 1]
         + tedge[t, 0, 2] * tedge[t, 2, 2])
    one_min_csq = 1.0 - c * c
    b1 = (a - b * c) / (tlen[t, 0] * one_min_csq)
    b2 = (a * c - b) / (tlen[t, 2] * one_min_csq)
    return 1.0 - b1 - b2, b1, b2


@njit_always_inline
def wall_velocity(px, py, pz, cx, cy, cz, tri, t, tvel, tedge, tlen):
    """Velocity (m/s) of triangle ``t`` at the contact of a sphere centred at
    (px,py,pz) whose closest point on the triangle is (cx,cy,cz).

    LIGGGHTS mixes the node velocities ``tvel[t]`` (3,3) with the barycentric
    coordinates of the contact.  Where the three nodes share one velocity (a
    static or a translating mesh) a face contact mixes it with the coordinates
    of the centre, and an edge or corner contact takes it unmixed (LIGGGHTS'
    mix of equal velocities, to rounding); a static triangle costs nine
    comparisons.  Where they differ (a rotating mesh: the velocity field
    ``omega x r`` is linear, so the mix is exact at any point of the plane) the
    coordinates are those of the closest point, on the face, an edge or a corner.
    """
    vx = tvel[t, 0, 0]
    vy = tvel[t, 0, 1]
    vz = tvel[t, 0, 2]
    if (vx == tvel[t, 1, 0] and vx == tvel[t, 2, 0] and vy == tvel[t, 1, 1]
            and vy == tvel[t, 2, 1] and vz == tvel[t, 1, 2] and vz == tvel[t, 2, 2]):
        if vx == 0.0 and vy == 0.0 and vz == 0.0:
            return 0.0, 0.0, 0.0
        b0, b1, b2 = bary_coords(px, py, pz, tri, t, tedge, tlen)
        if b0 > -SMALL_TRIMESH and b1 > -SMALL_TRIMESH and b2 > -SMALL_TRIMESH:
            return (b0 * vx + b1 * vx + b2 * vx, b0 * vy + b1 * vy + b2 * vy,
                    b0 * vz + b1 * vz + b2 * vz)
        return vx, vy, vz
    b0, b1, b2 = bary_coords(cx, cy, cz, tri, t, tedge, tlen)
    return (b0 * vx + b1 * tvel[t, 1, 0] + b2 * tvel[t, 2, 0],
            b0 * vy + b1 * tvel[t, 1, 1] + b2 * tvel[t, 2, 1],
            b0 * vz + b1 * tvel[t, 1, 2] + b2 * tvel[t, 2, 2])


def triangle_edges(tri):
    """Unit edge vectors (m,3,3) and lengths (m,3) of triangles, edge i from node i to
    node i+1, as LIGGGHTS' ``calcEdgeVecLen`` (difference, sqrt of the sum of squares,
    division)."""
    vec = np.roll(tri, -1, axis=1) - tri
    length = np.sqrt(vec[:, :, 0] * vec[:, :, 0] + vec[:, :, 1] * vec[:, :, 1]
                     + vec[:, :, 2] * vec[:, :, 2])
    return np.ascontiguousarray(vec / length[:, :, None]), np.ascontiguousarray(length)


#: accepted mesh contacts per batch of the wall law (the scratch of a chunk: 14 kB)
WBATCH = 64
# rows of a chunk's wall scratch (each row WBATCH doubles): inputs ...
(W_D, W_DX, W_DY, W_DZ, W_RI, W_MI, W_VX, W_VY, W_VZ, W_WX, W_WY, W_WZ,
 W_KN, W_SN, W_ST, W_G, W_MU, W_RMU, W_S0, W_S1, W_S2) = range(21)
# ... and outputs (the new history goes back into W_S0..W_S2)
W_FX, W_FY, W_FZ, W_TX, W_TY, W_TZ, W_DELTAN = range(21, 28)
W_COH = 28  # input: cohesion energy density (only when the scene has cohesion)
NWROW = 29


def make_wall_scratch(nchunk):
    """Per-chunk work arrays of :func:`primitive_wall_range` and :func:`mesh_wall_range`:
    ``(rows, (particle, entry) per slot)``."""
    return (per_chunk_zeros(nchunk, (NWROW * WBATCH,)),
            per_chunk_zeros(nchunk, (WBATCH, 2), np.int64))


@njit_borrow
def wall_batch(S, dt, update, roll, coh=None):
    """The wall law (contact.hertz_history_wall, with the CDT rolling torque when
    ``roll`` is not None and the SJKR cohesion force, contact.sjkr_wall, when ``coh``
    is not None) for all WBATCH columns of ``S``, in one branch-free loop
    that LLVM turns into SIMD code.  Same operations in the same order as the
    scalar law, the branches evaluated as selects: the same bits (test).  On the
    hopper_small bed (~500 mesh contacts) the mesh kernel took 52 -> 46 us."""
    B = WBATCH
    for m in range(B):
        ri = S[W_RI * B + m]
        enx, eny, enz, vn, vtr1, vtr2, vtr3, deltan, cr, wr1, wr2, wr3, r = wall_kinematics(
            S[W_D * B + m], S[W_DX * B + m], S[W_DY * B + m], S[W_DZ * B + m], ri,
            S[W_VX * B + m], S[W_VY * B + m], S[W_VZ * B + m],
            S[W_WX * B + m], S[W_WY * B + m], S[W_WZ * B + m])
        sqrtval = math.sqrt(ri * deltan)
        fc = sjkr_wall(r, ri, S[W_COH * B + m]) if coh is not None else 0.0
        fx, fy, fz, tor1, tor2, tor3, kn, s0, s1, s2 = hertz_core_select(
            S[W_MI * B + m], deltan, sqrtval, vn, vtr1, vtr2, vtr3, enx, eny, enz,
            S[W_KN * B + m], S[W_SN * B + m], S[W_ST * B + m], S[W_G * B + m],
            S[W_MU * B + m], S[W_S0 * B + m], S[W_S1 * B + m], S[W_S2 * B + m], update, dt,
            coh, fc)
        tx = -cr * tor1
        ty = -cr * tor2
        tz = -cr * tor3
        if roll is not None:
            wrmag = math.sqrt(wr1 * wr1 + wr2 * wr2 + wr3 * wr3)
            fnr = deltan * kn
            rmu = S[W_RMU * B + m]
            t1 = rmu * fnr * wr1 / wrmag * ri
            t2 = rmu * fnr * wr2 / wrmag * ri
            t3 = rmu * fnr * wr3 / wrmag * ri
            dot = t1 * enx + t2 * eny + t3 * enz
            spin = wrmag > 0.0
            tx = tx - (t1 - enx * dot) if spin else tx
            ty = ty - (t2 - eny * dot) if spin else ty
            tz = tz - (t3 - enz * dot) if spin else tz
        S[W_FX * B + m] = fx
        S[W_FY * B + m] = fy
        S[W_FZ * B + m] = fz
        S[W_TX * B + m] = tx
        S[W_TY * B + m] = ty
        S[W_TZ * B + m] = tz
        S[W_DELTAN * B + m] = deltan
        S[W_S0 * B + m] = s0
        S[W_S1 * B + m] = s1
        S[W_S2 * B + m] = s2


@njit_borrow
def wall_batch_normal(S, coh=None):
    """:func:`wall_batch` of a frictionless run step (no contact has friction or rolling
    friction, ``fric`` None, and the history is updated): the normal force (and the SJKR
    cohesion force) alone, ``Fn en`` (``(Fn en + Fc en)``), no torque.  The full law gives
    the same force there: its tangential force is ``Ft * 0`` (contact.py, friction 0)."""
    B = WBATCH
    for m in range(B):
        ri = S[W_RI * B + m]
        enx, eny, enz, vn, _v1, _v2, _v3, deltan, _cr, _w1, _w2, _w3, r = wall_kinematics(
            S[W_D * B + m], S[W_DX * B + m], S[W_DY * B + m], S[W_DZ * B + m], ri,
            S[W_VX * B + m], S[W_VY * B + m], S[W_VZ * B + m], 0.0, 0.0, 0.0)
        sqrtval = math.sqrt(ri * deltan)
        fn, kn = hertz_normal(S[W_MI * B + m], deltan, sqrtval, vn, S[W_KN * B + m],
                              S[W_SN * B + m], S[W_G * B + m])
        fc = sjkr_wall(r, ri, S[W_COH * B + m]) if coh is not None else 0.0
        S[W_FX * B + m], S[W_FY * B + m], S[W_FZ * B + m] = normal_force_vector(
            fn, enx, eny, enz, coh, fc)
        S[W_DELTAN * B + m] = deltan


@njit_always_inline
def _append_wall_contact(WS, WI, nb, i, k, d, dx, dy, dz, ri, mi, vx, vy, vz, omega, table, ti,
                         tw, roll, coh, lean, hist):
    """Put the contact of particle ``i`` (candidate entry ``k``) with a wall of type
    ``tw`` into column ``nb`` of a chunk's wall scratch; returns ``nb + 1``.
    ``d, dx, dy, dz``: distance (m) and vector to the closest wall point; ``v*``
    the particle's velocity relative to the wall (m/s).  With ``lean`` (a frictionless
    run step, :func:`wall_batch_normal`) neither the spin, the tangential constants nor
    the history are copied."""
    B = WBATCH
    WS[W_D * B + nb] = d
    WS[W_DX * B + nb] = dx
    WS[W_DY * B + nb] = dy
    WS[W_DZ * B + nb] = dz
    WS[W_RI * B + nb] = ri
    WS[W_MI * B + nb] = mi
    WS[W_VX * B + nb] = vx
    WS[W_VY * B + nb] = vy
    WS[W_VZ * B + nb] = vz
    WS[W_KN * B + nb] = table[ti, tw, C_KN]
    WS[W_SN * B + nb] = table[ti, tw, C_SN]
    WS[W_G * B + nb] = table[ti, tw, C_GAMMA]
    if roll is not None:
        WS[W_RMU * B + nb] = roll[ti, tw]
    if coh is not None:
        WS[W_COH * B + nb] = coh[ti, tw]
    if not lean:
        WS[W_WX * B + nb] = omega[i, 0]
        WS[W_WY * B + nb] = omega[i, 1]
        WS[W_WZ * B + nb] = omega[i, 2]
        WS[W_ST * B + nb] = table[ti, tw, C_ST]
        WS[W_MU * B + nb] = table[ti, tw, C_MU]
        WS[W_S0 * B + nb] = hist[k, 0]
        WS[W_S1 * B + nb] = hist[k, 1]
        WS[W_S2 * B + nb] = hist[k, 2]
    WI[nb, 0] = i
    WI[nb, 1] = k
    return nb + 1


@njit_borrow
def _flush_wall_batch(nb, c, S, I, dt, update, roll, coh, lean, f, torque, hist,
                      overlap_fraction, err):
    """Evaluate a chunk's batch of ``nb`` wall contacts; add forces and torques to the
    particles in batch order, store the new histories, check the overlaps.  A
    frictionless run step (``lean``, :func:`wall_batch_normal`) adds no torque and
    writes zero histories (the full law's, to the sign of zero)."""
    if lean:
        wall_batch_normal(S, coh)
    else:
        wall_batch(S, dt, update, roll, coh)
    B = WBATCH
    for m in range(nb):
        i = I[m, 0]
        k = I[m, 1]
        f[i, 0] += S[W_FX * B + m]
        f[i, 1] += S[W_FY * B + m]
        f[i, 2] += S[W_FZ * B + m]
        if not lean:
            torque[i, 0] += S[W_TX * B + m]
            torque[i, 1] += S[W_TY * B + m]
            torque[i, 2] += S[W_TZ * B + m]
        hist[k, 0] = 0.0 if lean else S[W_S0 * B + m]
        hist[k, 1] = 0.0 if lean else S[W_S1 * B + m]
        hist[k, 2] = 0.0 if lean else S[W_S2 * B + m]
        ri = S[W_RI * B + m]
        dn = S[W_DELTAN * B + m]
        if dn > overlap_fraction * ri and err[c, 0] == 0.0:
            err[c, 0] = OVERLAP_WALL
            err[c, 1] = i
            err[c, 2] = dn / ri


@njit_borrow
def mesh_wall_range(c, i0, i1, x, x_old, v, omega, radius, mass, ptype, start, code, hist,
                    touch, tri, normals, tri_type, tri_mesh, copl_start, copl_idx, table, roll, coh,
                    fric, dt, update, f, torque, scr_f, scr_i, overlap_fraction, err, tvel, tedge,
                    tlen, wscr):
    """Add triangle-mesh forces and torques to ``f``/``torque`` (deduplicated contacts),
    for particles ``i0 <= i < i1``, as chunk ``c``; run per chunk by
    ``finish.finish_forces``, after :func:`primitive_wall_range`.

    ``start``/``code``: candidate triangles per particle; ``hist``/``touch``:
    per-candidate history (m) and touch flag.  ``scr_f`` (nchunk, maxc, 4)
    and ``scr_i`` (nchunk, maxc, 2) are per-chunk scratch arrays
    (``maxc`` = largest candidate count of a particle).  ``tvel`` (m,3,3): node
    velocities of each triangle (m/s), ``tedge`` (m,3,3) unit edge vectors and
    ``tlen`` (m,3) edge lengths (m), for the wall velocity at the contact point.
    ``wscr``: :func:`make_wall_scratch`, where each chunk collects its accepted
    contacts for :func:`wall_batch` (in the order the scalar law would take them).
    """
    sf = scr_f[c]
    si = scr_i[c]
    WS = wscr[0][c]
    lean = fric is None and update  # a frictionless run step: wall_batch_normal
    WI = wscr[1][c]
    nb = np.int64(0)  # not a literal 0: see _jit.py, one compile a signature
    for i in range(i0, i1):
        k0 = start[i]
        k1 = start[i + 1]
        if k0 == k1:
            continue
        px = x[i, 0]
        py = x[i, 1]
        pz = x[i, 2]
        ri = radius[i]
        ti = ptype[i]
        ox = x_old[i, 0]
        oy = x_old[i, 1]
        oz = x_old[i, 2]
        # The step's segment can only cross a plane that the new position is closer
        # to than the step is long (|s_new - s_old| <= |x - x_old| for a unit
        # normal), so the crossing test runs only for those candidates; the margin
        # (1e-6 relative) covers the rounding of both sides many times over.  On
        # hopper_small that is none of 3098 candidates: mesh kernel 48.8 -> 46.6 us.
        mvx = px - ox
        mvy = py - oy
        mvz = pz - oz
        reach = (mvx * mvx + mvy * mvy + mvz * mvz) * (1.0 + 1e-6) + 1e-300
        # 1) geometry of every candidate; collect touching ones
        nc = 0
        for k in range(k0, k1):
            t = code[k]
            nx = normals[t, 0]
            ny = normals[t, 1]
            nz = normals[t, 2]
            # signed distance to the triangle's plane (unit normal)
            sp = (nx * (px - tri[t, 0, 0]) + ny * (py - tri[t, 0, 1])
                  + nz * (pz - tri[t, 0, 2]))
            if (sp * sp <= reach
                    and segment_crosses_triangle(ox, oy, oz, px, py, pz, sp, tri, t, nx, ny, nz)
                    and err[c, 0] == 0.0):
                err[c, 0] = CROSSED_WALL
                err[c, 1] = i
                err[c, 2] = t
            # Cheap rejection: the distance to the triangle is at least the distance
            # to its plane, so a particle farther than its radius from the plane
            # cannot touch it.  Most candidates (within the skin) end here; the
            # margin (1e-9 of the radius, far above rounding of the closest-point
            # distance) keeps every accepted contact exactly as before.  NaN
            # positions fall through to the full test.
            if abs(sp) > ri * (1.0 + SHADOW_TOL):
                continue
            cx, cy, cz = closest_point_on_triangle(px, py, pz, tri, t, nx, ny, nz)
            wdx = cx - px
            wdy = cy - py
            wdz = cz - pz
            d = math.sqrt(wdx * wdx + wdy * wdy + wdz * wdz)
            if d - ri <= 0.0:
                sf[nc, 0] = d
                sf[nc, 1] = wdx
                sf[nc, 2] = wdy
                sf[nc, 3] = wdz
                si[nc, 0] = k
                si[nc, 1] = 0  # accepted flag
                nc += 1
        if nc == 0:
            for k in range(k0, k1):
                touch[k] = 0
            continue
        if nc > 1:
            # 2) closest first; on a tie the contact that already has history first
            for a in range(1, nc):
                b = a
                while b > 0:
                    ka = si[b, 0]
                    kb = si[b - 1, 0]
                    da = sf[b, 0]
                    db = sf[b - 1, 0]
                    if da < db or (da == db and touch[ka] > touch[kb]):
                        for col in range(4):
                            tmp = sf[b, col]
                            sf[b, col] = sf[b - 1, col]
                            sf[b - 1, col] = tmp
                        si[b, 0] = kb
                        si[b - 1, 0] = ka
                        b -= 1
                    else:
                        break
            # 3) shadow test within the same mesh
            tol = SHADOW_TOL * ri
            for a in range(nc):
                keep = True
                ma = tri_mesh[code[si[a, 0]]]
                for b in range(a):
                    if si[b, 1] == 1 and tri_mesh[code[si[b, 0]]] == ma:
                        db = sf[b, 0]
                        if db > 0.0:
                            dot = (sf[a, 1] * sf[b, 1] + sf[a, 2] * sf[b, 2] + sf[a, 3] * sf[b, 3]) / db
                            if dot >= db - tol:
                                keep = False
                                break
                si[a, 1] = 1 if keep else 0
        else:
            si[0, 1] = 1
        # 4) new contacts inherit history from a coplanar neighbour touched last step
        for a in range(nc):
            if si[a, 1] == 1:
                ka = si[a, 0]
                if touch[ka] == 0:
                    ta = code[ka]
                    for k in range(k0, k1):
                        if touch[k] == 0 or k == ka:
                            continue
                        # skip candidates accepted now (they keep their own history)
                        taken = False
                        for b in range(nc):
                            if si[b, 0] == k and si[b, 1] == 1:
                                taken = True
                                break
                        if taken:
                            continue
                        tk = code[k]
                        neighbour = False
                        for m in range(copl_start[ta], copl_start[ta + 1]):
                            if copl_idx[m] == tk:
                                neighbour = True
                                break
                        if neighbour:
                            hist[ka, 0] = hist[k, 0]
                            hist[ka, 1] = hist[k, 1]
                            hist[ka, 2] = hist[k, 2]
                            touch[ka] = 1
                            break
        # 5) candidates that are not accepted contacts lose their history
        for k in range(k0, k1):
            acc = False
            for b in range(nc):
                if si[b, 0] == k and si[b, 1] == 1:
                    acc = True
                    break
            if not acc:
                touch[k] = 0
        # 6) the accepted contacts join the chunk's batch, in this order (their
        # forces are added in batch order: the same additions in the same order)
        for a in range(nc):
            if si[a, 1] == 0:
                continue
            k = si[a, 0]
            if touch[k] == 0:
                hist[k, 0] = 0.0
                hist[k, 1] = 0.0
                hist[k, 2] = 0.0
                touch[k] = 1
            t = code[k]
            vwx, vwy, vwz = wall_velocity(px, py, pz, px + sf[a, 1], py + sf[a, 2], pz + sf[a, 3],
                                          tri, t, tvel, tedge, tlen)
            nb = _append_wall_contact(WS, WI, nb, i, k, sf[a, 0], sf[a, 1], sf[a, 2],
                                      sf[a, 3], ri, mass[i], v[i, 0] - vwx, v[i, 1] - vwy,
                                      v[i, 2] - vwz, omega, table, ti, tri_type[t], roll, coh,
                                      lean, hist)
            if nb == WBATCH:
                _flush_wall_batch(nb, c, WS, WI, dt, update, roll, coh, lean, f, torque, hist,
                                  overlap_fraction, err)
                nb = np.int64(0)
    if nb:
        _flush_wall_batch(nb, c, WS, WI, dt, update, roll, coh, lean, f, torque, hist,
                          overlap_fraction, err)
