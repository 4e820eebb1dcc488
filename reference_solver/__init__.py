"""Reference DEM solver: numba kernels that reproduce LIGGGHTS-PUBLIC 3.8 step for step.

Models: ``pair_style gran model hertz tangential history`` (optionally
``rolling_friction cdt``), ``fix wall/gran`` with the same models on primitive
planes/cylinders and triangle meshes, ``fix nve/sphere``, ``fix gravity``.

>>> from reference_solver import Simulation, SimulationError
>>> import reference_solver
>>> res = reference_solver.run("cases/hopper_small.toml", threads=2)  # doctest: +SKIP
"""
from __future__ import annotations

from pathlib import Path

from .errors import SimulationError
from .sim import Simulation

__all__ = ["Simulation", "SimulationError", "run"]


def run(scene, threads: int = 1, strategy: str = "owner", *, out: str | Path = "runs",
        force: bool = False, progress: bool | None = None):
    """Run a scene (a ``wrapper.Scene``, or the path of its case file) on this solver, as
    ``lgh run CASE --engine reference --threads N`` does: the run directory under ``out``
    (``run.json``, ``thermo.csv``, ``discharge.csv``, ``timings.csv``, and VTK dumps when
    the scene asks for them, in the same schema as a LIGGGHTS run's), the very directory
    that command makes; returns its ``wrapper.Result``.  An identical earlier run that
    finished ok is returned as it is unless ``force``."""
    from wrapper.runs import run_scene
    from wrapper.scene import load_scene
    from wrapper.workers import allow_threads

    if isinstance(scene, (str, Path)):
        scene = load_scene(scene)
    allow_threads(threads)
    return run_scene(scene, "reference", out=Path(out), threads=threads, strategy=strategy,
                     force=force, progress=progress)
