"""Primitive walls whose surfaces move (``fix wall/gran ... shear``): a plane or a cylinder
sliding along itself, a cylinder spinning about its axis.  The scene says it, the deck
writes LIGGGHTS' keyword, the reference solver moves the wall's surface in the contact; a
bad motion is refused by name before anything runs.  The step-by-step check against
LIGGGHTS is ``test_reference_liggghts``'s ``sheared_walls`` case."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import mutate
from wrapper.deck import render_deck
from wrapper.dumpparse import read_dump
from wrapper.errors import SceneError
from wrapper.runs import run_scene
from wrapper.scene import load_scene, scene_from_dict

CASE = Path(__file__).parent / "data" / "moving_primitives.toml"


def _data():
    import tomllib

    return tomllib.loads(CASE.read_text())


@pytest.mark.parametrize("path, value, words", [
    ("walls.0.shear", {"axis": "z", "speed": 0.1}, ["walls.0.plane: shear.axis", "normal of this z-plane"]),
    ("walls.0.shear", {"axis": "x", "speed": 0.0}, ["walls.0.plane.shear.speed", "must not be zero"]),
    ("walls.0.shear", {"axis": "x", "speed": float("nan")}, ["walls.0.plane.shear.speed", "finite"]),
    ("walls.1.shear", {"axis": "x", "speed": 0.1}, ["walls.1.cylinder: shear.axis", "its own axis only"]),
    ("walls.1.shear", {"axis": "z", "speed": 0.1}, ["walls.1.cylinder: spin", "slides (shear) or spins"]),
    ("walls.1.axis", "y", ["walls.1.cylinder: spin", "y-cylinder wrongly", "x or z cylinder"]),
])
def test_a_bad_wall_motion_is_refused_by_name(path, value, words):
    with pytest.raises(SceneError) as err:
        scene_from_dict(mutate(_data(), path, value), source="moving.toml")
    msg = str(err.value)
    assert msg.startswith("moving.toml: "), msg
    for w in words:
        assert w in msg, msg


def test_the_deck_gives_each_moving_wall_its_shear_keyword():
    text = render_deck(load_scene(CASE)).text
    lines = [line for line in text.splitlines() if "wall/gran" in line]
    # the plane: its surface's velocity; the z cylinder's spin (rad/s) under another
    # dimension (x), as LIGGGHTS reads it; the x cylinder's slide under its own axis
    assert lines[0].endswith("primitive type 2 zplane 0.0 shear x 0.15"), lines
    assert lines[1].endswith("primitive type 2 zcylinder 0.012 0.035 0.035 shear x 12.0"), lines
    assert lines[2].endswith("primitive type 2 xcylinder 0.012 -0.035 0.04 shear x -0.2"), lines
    at_rest = _data()
    for w in at_rest["walls"]:
        w.pop("shear", None)
        w.pop("spin", None)
    assert "shear" not in "\n".join(line for line in render_deck(scene_from_dict(at_rest)).text.splitlines()
                                    if "wall/gran" in line)


@pytest.mark.liggghts
def test_both_engines_move_the_walls_alike(tmp_path):
    scene = load_scene(CASE)
    res = {e: run_scene(scene, e, out=tmp_path) for e in ("liggghts", "reference")}
    for e, r in res.items():
        assert r.ok, (e, r.meta["error"])
    end = {e: read_dump(Path(r.meta["run_dir"]) / "end.dump").sort_values("id") for e, r in res.items()}
    cols = ["x", "y", "z", "vx", "vy", "vz", "omegax", "omegay", "omegaz"]
    a, b = (end[e][cols].to_numpy() for e in ("liggghts", "reference"))
    # the same formulas in the same order: measured identical to the last bit after the
    # 2612 steps; 1e-12 (m, m/s, rad/s) leaves room for a last-bit change in a sum, far
    # below what a wrong wall velocity gives (mm, and tens of percent of each speed)
    assert np.abs(a - b).max() <= 1e-12, np.abs(a - b).max()
    # physics, not only agreement: a bead dropped from rest on a surface sliding at U
    # slides until it rolls, at 2U/7 (friction's impulse spins it as it drags it);
    # bead 1 on the belt (U = 0.15 m/s along x), bead 4 at the bottom of the sliding
    # cylinder (U = -0.2 m/s); bead 2 on the belt, thrown across it at 0.05 m/s, keeps 5/7
    # of that.  0.5 %: measured 0.06 % (the tangential spring's elastic slip); a wall
    # velocity of the wrong size or sign is off by tens of percent or more
    v = end["reference"].set_index("id")
    assert v.loc[1, "vx"] == pytest.approx(2 / 7 * 0.15, rel=5e-3)
    assert v.loc[4, "vx"] == pytest.approx(2 / 7 * -0.2, rel=5e-3)
    assert v.loc[2, "vy"] == pytest.approx(5 / 7 * 0.05, rel=5e-3)
    # the spinning cylinder (12 rad/s, anticlockwise seen from +z) drags the bead thrown
    # at it in +y at the contact on its +x side
    assert v.loc[3, "vy"] > 0.005
