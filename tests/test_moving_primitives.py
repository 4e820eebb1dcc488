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


@pytest.mark.liggghts
def test_liggghts_spins_a_y_cylinder_along_its_radius(tmp_path):
    # why a y-cylinder's spin is refused: in.sheared_walls with its y cylinder spun (shear x
    # 10) instead of slid, against the same deck with that cylinder at rest.  Bead 4 sits at
    # the cylinder's bottom, where a wall turning about y moves along x (-spin d = -0.15 m/s):
    # LIGGGHTS' swapped offset makes it move along z, into the bead, instead: the bead gets
    # no x velocity at all, and a normal push the wall at rest does not give.  Should a later
    # LIGGGHTS drag it round, this fails, and the refusal (wrapper.scene) can go.
    import test_reference_liggghts as ref

    deck = (ref.DATA / "in.sheared_walls").read_text()
    bead4 = {}
    for name, words in (("spun", "shear x 10.0"), ("still", "")):
        text = deck.replace("ycylinder 0.02 0.05 -0.06 shear y 0.3", f"ycylinder 0.02 0.05 -0.06 {words}")
        assert text != deck
        run = tmp_path / name
        run.mkdir()
        # the deck's own runner, its text replaced by this variant
        frames = ref.run_liggghts("in.sheared_walls", run, (("in.sheared_walls", text),))
        bead4[name] = np.array([frames[s][3] for s in sorted(frames)])  # rows sorted by id
    assert np.all(bead4["spun"][:, 4] == 0.0)  # vx: never dragged round
    # vz at the end (m/s): both are thrown up by the deck's initial overlap; the spun wall
    # pushes harder (measured 0.408 against 0.342 m/s; equal to rounding were the spin ignored)
    print("vz at the end, spun and still:", bead4["spun"][-1, 6], bead4["still"][-1, 6])
    assert bead4["spun"][-1, 6] > 1.1 * bead4["still"][-1, 6], (bead4["spun"][-1, 6], bead4["still"][-1, 6])


def test_the_solver_api_refuses_what_the_scene_refuses():
    # reference_solver used directly (the Python API) refuses the same motions, by argument
    from reference_solver import Simulation

    sim = Simulation(1e-6, [0, 0, 0], [-0.1] * 3, [0.1] * 3, 0.001, [5e7], [0.3], [[0.5]], [[0.5]])
    with pytest.raises(ValueError, match="velocity: a plane slides along itself only"):
        sim.add_plane([0, 0, 0], [0, 0, 1], 0, velocity=[0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match="either slides or spins"):
        sim.add_cylinder("z", [0, 0], 0.05, 0, slide=0.1, spin=2.0)
    with pytest.raises(ValueError, match="spins a y cylinder wrongly"):
        sim.add_cylinder("y", [0, 0], 0.05, 0, spin=2.0)
    with pytest.raises(ValueError, match="must be finite"):
        sim.add_cylinder("x", [0, 0], 0.05, 0, spin=float("inf"))
    sim.add_cylinder("y", [0, 0], 0.05, 0, slide=0.1)  # a y cylinder may slide


def test_lgh_check_names_each_moving_primitive():
    feats = load_scene(CASE).features()
    assert feats["moving walls"] == (
        "on: belt (fix wall/gran shear: sliding at 0.15 m/s along x), "
        "spinner (fix wall/gran shear: spinning at 12 rad/s), "
        "slider (fix wall/gran shear: sliding at -0.2 m/s along x)")
    assert feats["primitive walls"] == "on: belt, spinner, slider"
