"""Prescribed motion of a mesh wall (LIGGGHTS ``fix move/mesh``): ``linear`` and ``rotate``.

Both are timed from the setup of the run, as ``FixMoveMesh`` does: ``t`` is the
time since that setup, summed step by step, and the nodes are placed from their
positions at that setup (``node_orig``), not moved step by step.

* linear ``v``: ``X = X0 + v t``, every node moves at ``v``.
* rotate (origin ``p``, unit axis ``a``, ``omega = 2 pi / period``):
  ``X = p + R(omega t) (X0 - p)`` with ``R`` the rotation by the quaternion
  ``(cos(phi/2), a sin(phi/2))`` that ``MultiNodeMesh::rotate`` applies (as
  ``q (0, v) q*``, in LIGGGHTS' order of operations), and each node moves at
  ``omega a x (X - p)`` (``MeshMoverRotate``).

Units: m, s, rad/s.
"""
from __future__ import annotations

import math

import numpy as np


def quat_rotate(vec, q):
    """``vec`` (..., 3) rotated by the unit quaternion ``q`` = (w, x, y, z): the vector
    part of ``q (0, vec) q*``, two Hamilton products written out term by term in the
    order LIGGGHTS' ``vec_quat_rotate`` evaluates them (the same bits)."""
    w, x, y, z = q
    v0, v1, v2 = vec[..., 0], vec[..., 1], vec[..., 2]
    # t = q (0, v)
    t0 = w * 0.0 - x * v0 - y * v1 - z * v2
    t1 = w * v0 + 0.0 * x + y * v2 - z * v1
    t2 = w * v1 + 0.0 * y + z * v0 - x * v2
    t3 = w * v2 + 0.0 * z + x * v1 - y * v0
    # t q*, q* = (w, -x, -y, -z)
    out = np.empty(np.shape(vec))
    out[..., 0] = t0 * -x + w * t1 + t2 * -z - t3 * -y
    out[..., 1] = t0 * -y + w * t2 + t3 * -x - t1 * -z
    out[..., 2] = t0 * -z + w * t3 + t1 * -y - t2 * -x
    return out


def axis_quat(axis, phi):
    """The unit quaternion of a turn by ``phi`` rad about the unit vector ``axis``."""
    s = math.sin(phi * 0.5)
    return (math.cos(phi * 0.5), float(axis[0]) * s, float(axis[1]) * s, float(axis[2]) * s)


class MeshMotion:
    """One ``fix move/mesh`` on one mesh: ``velocity`` (3,) m/s for ``linear``, else a
    rotation about the line through ``origin`` (3,) m along the unit ``axis`` (3,) at
    ``omega`` rad/s.  ``t``: time (s) since the run's setup."""

    __slots__ = ("velocity", "origin", "axis", "omega", "t")

    def __init__(self, velocity=None, origin=None, axis=None, omega=0.0):
        self.velocity = velocity
        self.origin = origin
        self.axis = axis
        self.omega = float(omega)
        self.t = 0.0

    def rotated(self, orig):
        """Node positions (m,3,3) and velocities (m,3,3) at time ``t`` of nodes that sat
        at ``orig`` (m,3,3) at the setup (``MultiNodeMesh::rotate`` from
        ``node_orig``; the origin is taken off and put back only where it is not 0)."""
        q = axis_quat(self.axis, self.omega * self.t)
        shift = bool(np.any(self.origin != 0.0))
        nodes = quat_rotate(orig - self.origin if shift else orig, q)
        if shift:
            nodes += self.origin
        vel = np.cross(self.axis * self.omega, nodes - self.origin)
        return np.ascontiguousarray(nodes), np.ascontiguousarray(vel)
