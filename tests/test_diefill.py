"""Die filling: the scene's move stages and die/shoe walls, their decks, the metrics,
and a tiny die fill on both real engines."""
from __future__ import annotations

import math
import shutil
from collections import Counter

import numpy as np
import pytest

from helpers import CASES, TEST_CASES, assert_refused_in_one_line, case_dict, mutate, write_case
from wrapper import geometry
from wrapper.deck import render_deck
from wrapper.diefill import (critical_speed, die_fill_metrics, run_diefill, speed_scene,
                             volume_in_boxes, with_die_saves)
from wrapper.errors import SceneError
from wrapper.scene import load_scene

HAVE_LIGGGHTS = shutil.which("liggghts") is not None


# ------------------------------------------------------------------ validation
# (mutation of tiny_die, substrings the one error line must contain)
BAD_MOVES = [
    ("stages.2.wall", "lid", ["stages[2].wall", "no wall named 'lid'"]),
    ("stages.2.velocity", [0.0, 0.0, 0.0], ["stages.2.move.velocity", "must not be zero"]),
    ("stages.2.velocity", [10.0, 0.0, 0.0], ["stages[2].velocity", "tenth of the skin"]),
    ("stages.2.duration", 1.0, ["stages[2]", "out of the domain"]),
    ("stages.2.duration", -0.1, ["stages.2.move.duration", "greater than 0"]),
]


@pytest.mark.parametrize("path,value,expect", BAD_MOVES, ids=[f"{b[0]}={b[1]}" for b in BAD_MOVES])
def test_bad_move_stage_named_with_reason(tmp_path, path, value, expect):
    assert_refused_in_one_line(write_case(tmp_path, mutate(case_dict("tiny_die"), path, value)), expect)


def test_move_of_a_primitive_wall_refused(tmp_path):
    data = case_dict("tiny_die")
    data["walls"].append({"kind": "plane", "name": "lid", "material": "steel", "axis": "z",
                          "position": 0.02})
    data["stages"][2]["wall"] = "lid"
    with pytest.raises(SceneError, match=r"bad\.toml: .*stages\[2\]\.wall: 'lid' is a plane wall; "
                                         r"only mesh walls .* can move"):
        load_scene(write_case(tmp_path, data))


def test_removing_one_of_two_meshes_refused(tmp_path):
    data = case_dict("tiny_die")
    data["stages"].append({"kind": "open", "remove": ["shoe"]})
    with pytest.raises(SceneError, match=r"stages\[5\]\.remove: 'shoe' is one of 2 mesh walls"):
        load_scene(write_case(tmp_path, data))


def test_die_outside_table_refused(tmp_path):
    data = mutate(case_dict("tiny_die"), "walls.0.die_hi", [0.03, 0.003])
    with pytest.raises(SceneError, match=r"walls\.0\.die_table: .*die opening must lie strictly inside"):
        load_scene(write_case(tmp_path, data))


def test_unknown_move_key_rejected(tmp_path):
    data = case_dict("tiny_die")
    data["stages"][2]["speed"] = 0.1
    with pytest.raises(SceneError, match=r"stages\.2\.move\.speed: Extra inputs are not permitted"):
        load_scene(write_case(tmp_path, data))


# ------------------------------------------------------------------ geometry and deck
def _edges(tri):
    key = lambda p: tuple(np.round(p, 12))
    return Counter(tuple(sorted((key(t[a]), key(t[b])))) for t in tri for a, b in ((0, 1), (1, 2), (2, 0)))


def test_die_table_mesh_is_conforming_and_complete():
    scene = load_scene(TEST_CASES / "tiny_die.toml")
    w = scene.wall("table")
    tri = geometry.die_table_triangles(w)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    (x0, y0), (x1, y1) = w.lo, w.hi
    (a0, b0), (a1, b1) = w.die_lo, w.die_hi
    expect = ((x1 - x0) * (y1 - y0)                   # top less the opening, plus the floor
              + 2 * w.die_depth * ((a1 - a0) + (b1 - b0)))  # the four cavity walls
    assert area == pytest.approx(expect, rel=1e-12)  # rounding of the triangle areas only
    counts = _edges(tri)
    # every edge is shared by two triangles except the table's outer boundary (12 segments
    # of the 3 x 3 grid): no T-junction, no hole
    assert sorted(Counter(counts.values()).items()) == [(1, 12), (2, len(counts) - 12)]
    shoe = geometry.shoe_triangles(scene.wall("shoe"))
    assert shoe.shape == (8, 3, 3)


def test_move_stage_deck():
    scene = load_scene(TEST_CASES / "tiny_die.toml")
    text = render_deck(scene).text
    assert "fix             mv_move_1 all move/mesh mesh mesh_shoe linear 0.2 0.0 0.0\n" \
           f"run             {scene.steps(0.08)}\nunfix           mv_move_1\n" in text
    assert "linear -0.2 0.0 0.0" in text
    # two mesh walls: one fix wall/gran for both (LIGGGHTS 3.8 refuses a second)
    assert text.count("wall/gran") == 1
    assert "meshes mesh_table mesh_shoe" in text


def test_speed_scene_keeps_the_stroke():
    scene = load_scene(TEST_CASES / "tiny_die.toml")
    fast = speed_scene(scene, 0.5)
    for a, b in zip(scene.stages, fast.stages):
        if a.kind == "move":
            assert math.isclose(abs(b.velocity[0]), 0.5) and math.copysign(1, b.velocity[0]) == \
                math.copysign(1, a.velocity[0])
            assert math.isclose(b.duration * 0.5, a.duration * 0.2)
    assert fast.name == "tiny_die_v0500"
    saved = with_die_saves(scene)
    assert [s.name for s in saved.stages if s.kind == "save"] == ["bed", "final"]
    assert scene.wall_offset("shoe") == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)


# ------------------------------------------------------------------ metrics
def test_volume_in_boxes_subsampling():
    r = np.array([0.001])
    inside = volume_in_boxes(np.array([[0.0, 0.0, 0.0]]), r, (-1, -1, -1), (1, 1, 1))
    # ~900 sub-sample points: the represented volume is within 1 % of the sphere's
    assert inside.sum() == pytest.approx(4 / 3 * math.pi * 1e-9, rel=1e-12)  # weights sum exactly
    half = volume_in_boxes(np.array([[0.0, 0.0, 0.0]]), r, (-1, -1, 0.0), (1, 1, 1))
    assert half.sum() == pytest.approx(0.5 * 4 / 3 * math.pi * 1e-9, rel=0.01)  # symmetric grid: ~exact
    cells = volume_in_boxes(np.array([[0.0, 0.0, 0.0]]), r, (-0.001, -0.001, -0.001),
                            (0.001, 0.001, 0.001), (2, 1, 2))
    assert np.allclose(cells, cells[0, 0, 0], rtol=1e-12)  # four symmetric quarters


def test_die_fill_metrics_of_a_full_and_an_empty_die():
    scene = load_scene(TEST_CASES / "tiny_die.toml")
    r = 0.001
    g = np.arange(-0.019, -0.0025, 2 * r)  # a simple-cubic bed filling the shoe from wall to wall
    bed = np.array([(x, y, z) for x in g for y in np.arange(-0.004, 0.0045, 2 * r)
                    for z in np.arange(r, 0.008, 2 * r)])
    die = np.array([(x, y, z) for x in np.arange(r, 0.010, 2 * r) for y in np.arange(-0.002, 0.0025, 2 * r)
                    for z in np.arange(-0.005 + r, 0.0, 2 * r)])
    radii = lambda a: np.full(len(a), r)
    full = die_fill_metrics(scene, bed, radii(bed), np.vstack([die, bed]), radii(np.vstack([die, bed])))
    # 5 x 3 x 2 whole spheres in the 10 x 6 x 5 mm die: their sub-sample weights sum to
    # their volume exactly (rounding only)
    assert len(die) == 30
    assert full.die_packing_fraction == pytest.approx(30 * 4 / 3 * math.pi * r**3 / 300e-9, rel=1e-9)
    assert full.fill_ratio == pytest.approx(full.die_packing_fraction / full.bulk_packing_fraction, rel=1e-12)
    assert full.mass_in_die + full.mass_in_shoe + full.mass_spilled == pytest.approx(full.mass_total, rel=1e-9)
    assert full.cell_density.shape == (6, 3)
    empty = die_fill_metrics(scene, bed, radii(bed), bed, radii(bed))
    assert empty.fill_ratio == 0.0 and empty.mass_spilled == pytest.approx(0.0, abs=1e-12)


def test_critical_speed_interpolates_the_crossing():
    assert critical_speed([0.1, 0.2, 0.4], [1.0, 0.97, 0.85], 0.95) == pytest.approx(0.2 + 0.02 / 0.12 * 0.2)
    assert math.isnan(critical_speed([0.1, 0.2], [1.0, 0.99], 0.95))
    assert critical_speed([0.1, 0.2], [0.9, 0.8], 0.95) == 0.0


# ------------------------------------------------------------------ both engines
@pytest.mark.liggghts
@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="LIGGGHTS binary not installed")
def test_tiny_die_fill_on_both_engines(tmp_path):
    scene = load_scene(TEST_CASES / "tiny_die.toml")
    report = run_diefill(scene, [0.2], tmp_path, engines=("liggghts", "reference"), progress=False)
    assert report.is_file()
    import pandas as pd

    t = pd.read_csv(tmp_path / "diefill.csv")
    assert list(t.status) == ["ok", "ok"], t.error.tolist()
    bead = lambda r: 4 / 3 * math.pi * r**3 * 2500
    for _, row in t.iterrows():
        # a bead caught between the moving shoe's edge and the die's edge can be shot out
        # of the open shoe and leave the domain; whether one is depends on the rounding of
        # the force sums (at 0.15-0.25 m/s one bead of 120 was lost in 1 of 3 runs with the
        # pair strategy of commit 3bb573c, in 2 of 3 with today's owner sums, never more)
        assert row.inserted == 120 and row.particles_lost <= 2
        # the size of each bead is drawn at random (half each by number on average)
        total = row.mass_in_die_kg + row.mass_in_shoe_kg + row.mass_spilled_kg
        assert 120 * bead(0.0009) < total < 120 * bead(0.0011)
        assert 0.5 < row.fill_ratio < 1.2
    a, b = t.fill_ratio
    # 0.2: the die holds ~40 beads (one is 2.5 % of it) and the engines start from
    # different random beds; 8 beads' difference is more than two random fills differ by
    assert abs(a - b) < 0.2
    cmp = pd.read_csv(tmp_path / "compare" / "comparison.csv")
    assert "fill_ratio" in set(cmp.metric)
    for png in ("fill_ratio.png", "density_maps.png", "compare/render/montage.png"):
        assert (tmp_path / png).stat().st_size > 5000


def test_cli_names_file_field_and_reason(tmp_path):
    import subprocess

    from helpers import lgh_command

    p = write_case(tmp_path, mutate(case_dict("tiny_die"), "stages.3.wall", "table2"))
    proc = subprocess.run(lgh_command() + ["check", str(p)], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == [f"lgh: error: {p}: <scene>: stages[3].wall: no wall named 'table2'"]


def test_pictures_draw_a_moving_wall_where_it_is():
    from wrapper.pictures import WallCut

    seg = np.array([[[0.0, 0.0], [0.0, 0.01]]])
    cut = WallCut("shoe", seg, moves=[(0.1, 0.3, 0.2, 0.0), (0.3, 0.5, -0.2, 0.0)])
    assert cut.offset(0.05) == pytest.approx([0.0, 0.0])
    assert cut.offset(0.2) == pytest.approx([0.02, 0.0])     # 0.1 s at 0.2 m/s
    assert cut.offset(0.3) == pytest.approx([0.04, 0.0])     # at the far end
    assert cut.offset(0.45) == pytest.approx([0.01, 0.0])    # on its way back
    assert cut.offset(0.9) == pytest.approx([0.0, 0.0], abs=1e-15)


@pytest.mark.liggghts
@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="LIGGGHTS binary not installed")
def test_tiny_die_from_one_bed_on_both_engines(tmp_path):
    """LIGGGHTS settles the tiny die's powder and saves it; both engines load that bed and
    run the shoe's strokes: the same moving-mesh scene from the same state."""
    from wrapper.bed import read_bed
    from wrapper.runs import run_scene
    from wrapper.scene import scene_from_dict

    d = case_dict("tiny_die")
    d["name"] = "tiny_die_bed"
    d["stages"] = d["stages"][:2] + [{"kind": "save"}]
    bed_run = run_scene(scene_from_dict(d), "liggghts", out=tmp_path)
    assert bed_run.ok, bed_run.meta["error"]
    bed_path = tmp_path / bed_run.meta["run_dir"] / "bed.dump"
    d2 = case_dict("tiny_die")
    d2["name"] = "tiny_die_from_bed"
    d2["stages"] = [{"kind": "load", "file": str(bed_path)}] + d2["stages"][2:] + [
        {"kind": "save", "name": "final"}]
    scene = scene_from_dict(d2)
    res = {e: run_scene(scene, e, out=tmp_path) for e in ("liggghts", "reference")}
    for e, r in res.items():
        assert r.ok, (e, r.meta["error"])
    m = res["liggghts"].thermo.merge(res["reference"].thermo, on="step", suffixes=("_l", "_r"))
    # 1e-6 at the start: the same bed, LIGGGHTS prints 8 significant digits
    assert m["ke_r"].iloc[0] == pytest.approx(m["ke_l"].iloc[0], rel=1e-6)
    # 1e-6 over the first 1000 steps (the shoe sets off and shoves the bed); measured
    # 2.5e-8, about LIGGGHTS' 8 printed digits.  Per-step traces (measure.trace_every = 1)
    # agree to rounding: 1e-14 N per bead at first (LIGGGHTS recomputes the moving mesh's
    # edge vectors from moved nodes), which the shoved bed amplifies to 1e-11 N (1e-9 N
    # in single steps where a contact starts one step apart) by step 900.  A modelling difference is far above: a pair that separates and touches again
    # restarting from zero shear history (LIGGGHTS keeps it) gave 4.4e-3 here, and a wall
    # velocity missing from the contact or a stale candidate list is a different shove.
    early = m[(m["step"] > 0) & (m["step"] <= 1000)]
    assert len(early) >= 2
    rel = ((early["ke_r"] - early["ke_l"]).abs() / early["ke_l"]).max()
    print("early KE relative difference", rel)
    assert rel < 1e-6, rel
    bed = read_bed(bed_path)
    fills = {}
    for e, r in res.items():
        final = read_bed(tmp_path / r.meta["run_dir"] / "final.dump")
        fills[e] = die_fill_metrics(scene, bed.x, bed.radius, final.x, final.radius).fill_ratio
    # 0.15: the same start, but the strokes last ~10^4 steps, long enough for the
    # two runs to become different realisations of the same fill (~40 beads in the die)
    assert abs(fills["liggghts"] - fills["reference"]) < 0.15, fills
