"""lgh: a LIGGGHTS workflow wrapper and validation harness.

Python API (mirrors the CLI)::

    from wrapper import load_scene, render_deck, run_scene, run_deck
    scene = load_scene("cases/hopper_small.toml")
    result = run_scene(scene, engine="liggghts", np=2, out="runs")
"""
from .deck import render_deck
from .errors import EngineNotFound, LghError, RunFailed, SceneError
from .result import Result
from .runs import run_deck, run_scene
from .scene import Scene, load_scene

__all__ = ["load_scene", "render_deck", "run_scene", "run_deck", "Result", "Scene",
           "LghError", "SceneError", "EngineNotFound", "RunFailed"]
__version__ = "0.1.0"
