"""Reference DEM solver: numba kernels that reproduce LIGGGHTS-PUBLIC 3.8 step for step.

Models: ``pair_style gran model hertz tangential history`` (optionally
``rolling_friction cdt``), ``fix wall/gran`` with the same models on primitive
planes/cylinders and triangle meshes, ``fix nve/sphere``, ``fix gravity``.

>>> from reference_solver import Simulation, SimulationError
"""
from .errors import SimulationError
from .sim import Simulation

__all__ = ["Simulation", "SimulationError"]
