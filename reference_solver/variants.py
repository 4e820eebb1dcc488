"""Kernel variants: what decides which kernels a run compiles, and compiling them ahead.

numba compiles a kernel once for every tuple of argument *types*, and the solver
passes ``None`` for what a scene lacks (rolling friction, cohesion, friction, a
moving mesh; one particle type or several, one size or several) so that a kernel
holds no code path the scene does not need.  Each such tuple is a variant of its
own: the step kernel (``stepper.one_region``) took 12-65 s to compile cold on the
project's 2-vCPU VM, a variant, with its callees.  :class:`KernelFeatures` names
the features that pick a run's variants (``Simulation._features``), and
:func:`compile_kernels` compiles (or loads from numba's cache) a feature set's
kernels on a tiny scene of its own at rest, which is also what a run's warm-up
does (``Simulation._warmup``), so that compile time is reported apart.

Where ``REFERENCE_SOLVER_VARIANT_LOG`` names a file, every warm-up appends its
feature set to it as one JSON line: the test suite's set is recorded this way
(``make kernel-variants``) for ``tests/warm_kernels.py``, which compiles them in
several processes before the tests run.
"""
from __future__ import annotations

import json
import os
from typing import NamedTuple

import numba
import numpy as np

#: the environment variable naming a file that records each warm-up's feature set
VARIANT_LOG = "REFERENCE_SOLVER_VARIANT_LOG"


class KernelFeatures(NamedTuple):
    """A run's kernel variant: the argument types of its kernels and which kernels it calls."""

    ntypes: int        #: material types (particles and walls)
    rolling: bool      #: rolling friction (``cdt``)
    cohesion: bool     #: cohesion (``sjkr``)
    strategy: str      #: "owner" or "pair"
    walls: bool        #: primitive walls (planes, cylinders)
    meshes: bool       #: triangle meshes
    outlet: bool       #: a counting plane
    one_type: bool     #: every particle of one type (the pair kernels' constants ``pc``)
    one_size: bool     #: every particle of one size and mass (``mono``)
    one_region: bool   #: one parallel region a compiled call (else two a step)
    friction: bool     #: any sliding or rolling friction (else the normal law alone)


def compile_kernels(features: KernelFeatures, threads: int = 1) -> None:
    """Compile, or load from numba's cache, every kernel of ``features``' variant.

    Runs two steps of a tiny scene at rest (its mesh, if any, creeping at a nanometre a
    second): no gravity, nothing touching, but a skin so large that every pair and wall
    element is a list candidate, so that every kernel of the feature set is called
    (compiled) without any physics.
    Threads do not change a variant (they are run-time data); ``threads`` is the
    number numba is left set to."""
    from .sim import Simulation

    f = KernelFeatures(*features)
    n = int(f.ntypes)
    lo, hi = -np.ones(3), np.ones(3)
    s = 0.02  # a hundredth of the box, as the spheres' scale
    mu = 0.5 if f.friction else 0.0
    w = Simulation(1e-6, np.zeros(3), lo, hi, 4.0 * s, [5e6] * n, [0.3] * n,
                   [[0.5] * n] * n, [[mu] * n] * n,
                   rolling_friction=[[0.1] * n] * n if f.rolling else None,
                   cohesion=[[1e4] * n] * n if f.cohesion else None,
                   threads=threads, strategy=f.strategy, overlap_fraction=1e9,
                   one_region=f.one_region)
    w._warm = True  # its own run must not warm up again
    c = np.zeros(3)
    if f.walls:  # one of each kind: a plane below the spheres, a cylinder about them
        w.add_plane(c - [0.0, 0.0, 0.6 * s], [0, 0, 1], 0)
        w.add_cylinder("z", [0.0, 0.0], 3.0 * s, 0)
    if f.meshes:
        h = -0.6 * s
        mesh = w.add_mesh(np.array([[c + [-s, -s, h], c + [2 * s, -s, h], c + [-s, 2 * s, h]]]), 0)
        # a motion too (a nanometre a second), or a moving scene would first call the
        # mesh motion's kernels in its loop (a static one calls the same step kernels)
        w.set_mesh_velocity(mesh, [1e-9, 0.0, 0.0])
    if f.outlet:
        w.set_outlet(lo[2], -1)
    w.add_particles([c, c + [1.1 * s, 0, 0]], np.zeros((2, 3)), np.zeros((2, 3)),
                    [0.5 * s, 0.5 * s if f.one_size else 0.4 * s], [1000.0, 1000.0],
                    [0, 0] if f.one_type else [0, 1])
    try:
        w.run(2)
        w.kinetic_energy()
    finally:
        numba.set_num_threads(threads)


def record(features: KernelFeatures, environ=os.environ) -> None:
    """Append ``features`` as one JSON line to the file ``REFERENCE_SOLVER_VARIANT_LOG``
    names, where it names one (lines are short: one write, whole, per warm-up)."""
    path = environ.get(VARIANT_LOG)
    if path:
        with open(path, "a") as fh:
            fh.write(json.dumps(KernelFeatures(*features)._asdict()) + "\n")
