"""Prescribed motion of a mesh wall (LIGGGHTS ``fix move/mesh``): ``linear``, ``wiggle``,
``rotate`` and ``riggle``.

As the Debian LIGGGHTS-PUBLIC 3.8.0 binary does (measured against its per-step
dumps: tests/test_reference_liggghts.py), the translations and the riggle move
the nodes step by step, and the rotate turns them from their positions at the
setup of the run (``node_orig``).  ``t`` is the time since the motion's fix
began (summed step by step; a rotate's is the time since the setup), ``dt`` the
step:

* linear ``v``: ``X += v dt``, every node moves at ``v``.
* wiggle (amplitude ``A``, ``omega = 2 pi / period``): every node moves at
  ``A omega cos(omega t)`` (``MeshMoverWiggle``: ``A * (omega * cos)``) and ``X +=``
  that times ``dt``: ``X0 + A sin(omega t)`` within ``A omega dt`` (the binary's
  nodes are this sum, not the sine: 2e-10 of the contact force apart in the first
  step of a 250 Hz shaker).
* rotate (origin ``p``, unit axis ``a``, ``omega = 2 pi / period``):
  ``X = p + R(phi) (X0 - p)`` with ``phi = omega t`` and ``R`` the rotation by the
  quaternion ``q = (cos(phi/2), a sin(phi/2))`` that ``MultiNodeMesh::rotate``
  applies (as ``q (0, v) q*``, term by term in the order of LIGGGHTS'
  ``vec_quat_rotate``; the origin is taken off and put back only where it is not
  0, as there), and each node moves at ``omega a x (X - p)`` (``MeshMoverRotate``).
* riggle (as rotate, and an amplitude ``alpha`` in rad): the nodes turn at the rate
  ``w = omega alpha cos(omega t)`` (``MeshMoverRiggle``), each step by ``w dt`` from
  where they are (the same quaternion rotation), and move at ``w a x (X - p)``.

The motions of a step are applied by one compiled kernel (:func:`move_meshes`), called
from Python for single steps and from the compiled step loops (``stepper.py``) for
the rest, so that both give the same bits.  The meshes' motions are packed into
arrays (:func:`pack`): ``kind`` (LINEAR, WIGGLE, ROTATE or RIGGLE), ``par`` (the
velocity or the amplitude vector; or the origin, unit axis, and the amplitude in
rad; and omega), ``t`` (as above), and each mesh's first triangle and triangle
count.

Units: m, s, rad/s.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit_borrow

LINEAR, WIGGLE, ROTATE, RIGGLE = 0, 1, 2, 3
KINDS = {"linear": LINEAR, "wiggle": WIGGLE, "rotate": ROTATE, "riggle": RIGGLE}


class MeshMotion:
    """One ``fix move/mesh`` on one mesh, of ``kind`` "linear" (``velocity`` (3,) m/s),
    "wiggle" (``amplitude`` (3,) m, ``omega`` rad/s), "rotate" (about the line through
    ``origin`` (3,) m along the unit ``axis`` (3,) at ``omega`` rad/s) or "riggle" (as
    rotate, swinging ``amplitude`` rad either way at ``omega`` rad/s)."""

    __slots__ = ("kind", "velocity", "origin", "axis", "omega", "amplitude")

    def __init__(self, kind, velocity=None, origin=None, axis=None, omega=0.0, amplitude=None):
        if kind not in KINDS:
            raise ValueError(f"unknown mesh motion {kind!r}")
        self.kind = kind
        self.velocity = velocity
        self.origin = origin
        self.axis = axis
        self.omega = float(omega)
        self.amplitude = amplitude


def pack(motions):
    """``(kind, par, t, first, count)`` arrays of ``motions``: (first triangle, triangle
    count, :class:`MeshMotion`) triples; ``t`` starts at 0 (a setup).  ``par``: the
    velocity (linear) or amplitude vector (wiggle) in 0:3, else the origin in 0:3, the
    axis in 3:6 and the amplitude in rad (riggle) in 7; omega in 6."""
    k = len(motions)
    kind = np.zeros(k, np.int64)
    par = np.zeros((k, 8))
    t = np.zeros(k)
    first = np.zeros(k, np.int64)
    count = np.zeros(k, np.int64)
    for i, (f0, n, m) in enumerate(motions):
        first[i], count[i] = f0, n
        kind[i] = KINDS[m.kind]
        par[i, 6] = m.omega
        if m.kind == "linear":
            par[i, :3] = m.velocity
        elif m.kind == "wiggle":
            par[i, :3] = m.amplitude
        else:
            par[i, :3] = m.origin
            par[i, 3:6] = m.axis
            if m.kind == "riggle":
                par[i, 7] = m.amplitude
    return kind, par, t, first, count


@njit_borrow
def move_meshes(kind, par, t, first, count, dt, orig, tri, tvel, tnorm, tedge, tlen):
    """Advance every motion by ``dt`` and place its mesh's nodes (``orig``: their
    positions at the setup, the start of a rotate's turn) and node velocities; a
    turning mesh's normals and edge vectors and lengths follow from its nodes (a
    translating mesh's keep their values: they are computed afresh at a list build)."""
    advance(t, dt)
    place_meshes(kind, par, t, first, count, dt, orig, tri, tvel, tnorm, tedge, tlen, np.int64(0),
                 np.int64(1))


@njit_borrow
def advance(t, dt):
    """Every motion's time since the setup, one step on."""
    for k in range(t.size):
        t[k] += dt


@njit_borrow
def place_meshes(kind, par, t, first, count, dt, orig, tri, tvel, tnorm, tedge, tlen, part, nparts):
    """:func:`move_meshes`' placement at the motions' times ``t`` (the step just
    begun; ``dt`` its length, for the motions that move step by step), for share ``part`` of
    ``nparts`` of each moving mesh's triangles (a triangle's arithmetic does not depend
    on the share it falls in: the same bits however the meshes are shared out)."""
    for k in range(kind.size):
        tk = t[k]
        n = count[k]
        i0 = first[k] + n * part // nparts
        i1 = first[k] + n * (part + 1) // nparts
        if kind[k] == LINEAR or kind[k] == WIGGLE:
            # a step's displacement added to the nodes: node += v dt
            if kind[k] == LINEAR:
                vx = par[k, 0]
                vy = par[k, 1]
                vz = par[k, 2]
            else:
                cosine = par[k, 6] * math.cos(par[k, 6] * tk)
                vx = par[k, 0] * cosine
                vy = par[k, 1] * cosine
                vz = par[k, 2] * cosine
            dx = vx * dt
            dy = vy * dt
            dz = vz * dt
            for i in range(i0, i1):
                for j in range(3):
                    tri[i, j, 0] = tri[i, j, 0] + dx
                    tri[i, j, 1] = tri[i, j, 1] + dy
                    tri[i, j, 2] = tri[i, j, 2] + dz
                    tvel[i, j, 0] = vx
                    tvel[i, j, 1] = vy
                    tvel[i, j, 2] = vz
            continue
        px = par[k, 0]
        py = par[k, 1]
        pz = par[k, 2]
        om = par[k, 6]
        if kind[k] == ROTATE:
            # the whole turn since the setup, from the nodes at the setup
            phi = om * tk
            rate = om
            src = orig
        else:
            # RIGGLE: this step's turn, from the nodes as they are
            rate = om * par[k, 7] * math.cos(om * tk)
            phi = rate * dt
            src = tri
        sh = math.sin(phi * 0.5)
        w = math.cos(phi * 0.5)
        x = par[k, 3] * sh
        y = par[k, 4] * sh
        z = par[k, 5] * sh
        ox = par[k, 3] * rate  # omega a
        oy = par[k, 4] * rate
        oz = par[k, 5] * rate
        shift = px != 0.0 or py != 0.0 or pz != 0.0
        for i in range(i0, i1):
            for j in range(3):
                v0 = src[i, j, 0]
                v1 = src[i, j, 1]
                v2 = src[i, j, 2]
                if shift:
                    v0 = v0 - px
                    v1 = v1 - py
                    v2 = v2 - pz
                # q (0, v) q*, term by term
                t0 = w * 0.0 - x * v0 - y * v1 - z * v2
                t1 = w * v0 + 0.0 * x + y * v2 - z * v1
                t2 = w * v1 + 0.0 * y + z * v0 - x * v2
                t3 = w * v2 + 0.0 * z + x * v1 - y * v0
                r0 = t0 * -x + w * t1 + t2 * -z - t3 * -y
                r1 = t0 * -y + w * t2 + t3 * -x - t1 * -z
                r2 = t0 * -z + w * t3 + t1 * -y - t2 * -x
                if shift:
                    r0 = r0 + px
                    r1 = r1 + py
                    r2 = r2 + pz
                tri[i, j, 0] = r0
                tri[i, j, 1] = r1
                tri[i, j, 2] = r2
                # omega a x (X - p)
                a0 = r0 - px
                a1 = r1 - py
                a2 = r2 - pz
                tvel[i, j, 0] = oy * a2 - oz * a1
                tvel[i, j, 1] = oz * a0 - ox * a2
                tvel[i, j, 2] = ox * a1 - oy * a0
            _refresh_triangle(tri, i, tnorm, tedge, tlen)


@njit_borrow
def _refresh_triangle(tri, i, tnorm, tedge, tlen):
    """Unit normal, unit edge vectors and edge lengths of triangle ``i`` from its nodes
    (the formulas of ``walls.triangle_normals`` / ``walls.triangle_edges``)."""
    e1x = tri[i, 1, 0] - tri[i, 0, 0]
    e1y = tri[i, 1, 1] - tri[i, 0, 1]
    e1z = tri[i, 1, 2] - tri[i, 0, 2]
    e2x = tri[i, 2, 0] - tri[i, 0, 0]
    e2y = tri[i, 2, 1] - tri[i, 0, 1]
    e2z = tri[i, 2, 2] - tri[i, 0, 2]
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    tnorm[i, 0] = nx / nn
    tnorm[i, 1] = ny / nn
    tnorm[i, 2] = nz / nn
    for j in range(3):
        j1 = (j + 1) % 3
        vx = tri[i, j1, 0] - tri[i, j, 0]
        vy = tri[i, j1, 1] - tri[i, j, 1]
        vz = tri[i, j1, 2] - tri[i, j, 2]
        ln = math.sqrt(vx * vx + vy * vy + vz * vz)
        tlen[i, j] = ln
        tedge[i, j, 0] = vx / ln
        tedge[i, j, 1] = vy / ln
        tedge[i, j, 2] = vz / ln


@njit_borrow
def moved_far(first, count, tri, tri_build, halfsq):
    """Whether a node of a moving mesh moved more than ``sqrt(halfsq)`` (skin/2) since
    the last list build (LIGGGHTS ``decideRebuild``)."""
    for k in range(first.size):
        for i in range(first[k], first[k] + count[k]):
            for j in range(3):
                dx = tri[i, j, 0] - tri_build[i, j, 0]
                dy = tri[i, j, 1] - tri_build[i, j, 1]
                dz = tri[i, j, 2] - tri_build[i, j, 2]
                if dx * dx + dy * dy + dz * dz > halfsq:
                    return True
    return False

