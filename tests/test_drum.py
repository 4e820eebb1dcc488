"""Rotating drums: the drum wall and the rotate stage, their decks, the angle of repose,
and a tiny drum on both real engines."""
from __future__ import annotations

import math
import shutil
from collections import Counter

import numpy as np
import pandas as pd
import pytest

from helpers import CASES, TEST_CASES, assert_refused_in_one_line, case_dict, mutate, write_case
from wrapper import geometry
from wrapper.compare import compare_scene
from wrapper.deck import render_deck
from wrapper.drum import flow_saves, run_angle, surface
from wrapper.errors import LghError, SceneError
from wrapper.runs import run_scene
from wrapper.scaling import timed_scene
from wrapper.scene import load_scene, scene_from_dict

HAVE_LIGGGHTS = shutil.which("liggghts") is not None


# ------------------------------------------------------------------ validation
# (mutation of tiny_drum, substrings the one error line must contain)
BAD_ROTATES = [
    ("stages.2.wall", "lid", ["stages[2].wall", "no wall named 'lid'"]),
    ("stages.2.period", 0.0, ["stages.2.rotate.period", "greater than 0"]),
    # 20 mm from the axis at 2 pi / 0.005 rad/s: 0.43 mm a step, the skin is 1 mm
    ("stages.2.period", 0.005, ["stages[2].period", "tenth of the skin"]),
    ("stages.2.axis", [0.0, 0.0, 0.0], ["stages.2.rotate.axis", "zero vector"]),
    # about a line 15 mm off the drum's axis: the far side sweeps out of the domain
    ("stages.2.origin", [0.015, 0.0, 0.0], ["stages[2]", "out of the domain", "deletes mesh elements"]),
    ("stages.2.rpm", 60, ["stages.2.rotate.rpm", "Extra inputs"]),
    # a fill region through the closed drum's mantle (its corners 21 mm from the axis)
    ("stages.0.region.hi", [0.015, 0.0085, 0.015],
     ["stages[0].region", "through the wall of the closed drum 'drum'", "0.019 m of its axis"]),
    ("walls.0.radius", 0.025, ["walls[0]", "drum does not fit inside the domain"]),
]


@pytest.mark.parametrize("path,value,expect", BAD_ROTATES, ids=[f"{b[0]}={b[1]}" for b in BAD_ROTATES])
def test_bad_rotate_stage_named_with_reason(tmp_path, path, value, expect):
    assert_refused_in_one_line(write_case(tmp_path, mutate(case_dict("tiny_drum"), path, value)), expect)


def test_rotating_a_primitive_wall_or_an_axisless_mesh_refused(tmp_path):
    data = case_dict("tiny_drum")
    data["walls"].append({"kind": "plane", "name": "lid", "material": "steel", "axis": "z",
                          "position": 0.02})
    data["stages"][2]["wall"] = "lid"
    with pytest.raises(SceneError, match=r"stages\[2\]\.wall: 'lid' is a plane wall; only mesh "
                                         r"walls .* can turn"):
        load_scene(write_case(tmp_path, data))
    # an STL wall has no axis of its own: the stage must give one
    data = case_dict("hopper_small")
    data["stages"].append({"kind": "rotate", "wall": "hopper", "period": 1.0, "duration": 0.1})
    with pytest.raises(SceneError, match=r"stages\[4\]\.origin: needed to turn a hopper wall"):
        load_scene(write_case(tmp_path, data))
    data["stages"][-1].update(origin=[0.0, 0.0, 0.0], axis=[0.0, 0.0, 1.0])
    scene = scene_from_dict(data)
    assert scene.rotation(scene.stages[-1]) == ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))


# ------------------------------------------------------------------ mesh and deck
def test_drum_mesh_is_closed_with_inward_normals():
    scene = load_scene(TEST_CASES / "tiny_drum.toml")
    w = scene.wall("drum")
    tri = geometry.drum_triangles(w)
    assert tri.shape == (4 * w.segments, 3, 3)
    # closed: every edge is shared by exactly two triangles, traversed once each way
    edges = Counter()
    for t in np.round(tri * 1e9).astype(np.int64):
        for i in range(3):
            edges[(tuple(t[i]), tuple(t[(i + 1) % 3]))] += 1
    assert all(n == 1 for n in edges.values())
    assert all((b, a) in edges for a, b in edges)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", n, np.asarray(w.center) - tri.mean(axis=1))
    assert np.all(inward > 0)
    # the mantle's nodes on the radius (rounding of cos/sin), the caps at +-length/2
    pts = tri.reshape(-1, 3)
    r = np.hypot(pts[:, 0], pts[:, 2])
    on_axis = r < 1e-12
    assert np.allclose(r[~on_axis], w.radius, atol=1e-15)
    assert set(np.round(pts[:, 1], 12)) == {-w.length / 2, w.length / 2}


def test_rotate_stage_deck():
    scene = load_scene(TEST_CASES / "tiny_drum.toml")
    text = render_deck(scene).text
    assert ("fix             rot_rotate_1 all move/mesh mesh mesh_drum rotate origin 0.0 0.0 0.0 "
            f"axis 0.0 1.0 0.0 period 1.0\nrun             {scene.steps(0.4)}\n"
            "unfix           rot_rotate_1\n") in text
    assert text.count("move/mesh") == 3 and text.count("unfix           rot_") == 3
    assert "moving walls" in scene.features()
    assert scene.features()["moving walls"] == "on: drum (fix move/mesh rotate: 60 rpm)"


# ------------------------------------------------------------------ the angle
def tilted_bed(angle_deg, n=6000, r=0.001, drum_r=0.02, length=0.02, seed=1):
    """``n`` bead centres at random, uniform in the drum's cross-section below the line
    w = -tan(angle) u - 5 mm - r (their tops below the line) and inside the drum, and
    along the axis; overlaps do not matter to the geometry."""
    rng = np.random.default_rng(seed)
    slope = -math.tan(math.radians(angle_deg))
    pts = []
    while len(pts) < n:
        u, w = rng.uniform(-drum_r, drum_r, 2)
        if math.hypot(u, w) + r <= drum_r and w + r <= slope * u - 0.005:
            pts.append((u, rng.uniform(-length / 2 + r, length / 2 - r), w))
    return np.array(pts), np.full(n, r)


@pytest.mark.parametrize("angle", [20.0, 35.0])
def test_surface_angle_of_a_known_slope(angle):
    scene = load_scene(TEST_CASES / "tiny_drum.toml")
    x, rad = tilted_bed(angle)
    s = surface(scene, x, rad)
    # each bin's third highest top lies a random depth under the line (~0.1 mm for this
    # many beads), the same on average in every bin: the slope is unbiased and its
    # scatter is the fit's standard error (measured 0.1-0.2 degrees here); 1 degree is
    # over 5 of them, and a bin rule biased by the slope (e.g. the bin's mean top) is
    # off by several degrees
    assert s.angle_deg == pytest.approx(angle, abs=1.0)
    assert s.angle_err_deg < 0.5
    assert s.slope < 0 and len(s.u) >= 4
    # two beads in flight 10 mm above a bin do not lift it (its third highest top counts:
    # the bed's own top there, 0.1 mm above the third), nor the angle beyond its error
    fly = np.array([[s.u[2], 0.0, s.top[2] + 0.01], [s.u[2] + 1e-4, 0.001, s.top[2] + 0.011]])
    s2 = surface(scene, np.vstack([x, fly]), np.concatenate([rad, [0.001, 0.001]]))
    assert s2.top[2] - s.top[2] < 0.5e-3
    assert abs(s2.angle_deg - s.angle_deg) < 2 * s.angle_err_deg


def test_surface_needs_a_drum_and_a_bed():
    drum = load_scene(TEST_CASES / "tiny_drum.toml")
    assert flow_saves(drum) == ["flow_1", "flow_2", "flow_3"]
    x, r = tilted_bed(30.0)
    with pytest.raises(LghError, match="not a drum scene"):
        surface(load_scene(CASES / "hopper_small.toml"), x, r)
    with pytest.raises(LghError, match="too few"):
        surface(drum, x[:10], r[:10])


# ------------------------------------------------------------------ both engines
@pytest.mark.liggghts
@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="LIGGGHTS binary not installed")
def test_tiny_drum_on_both_engines(tmp_path):
    """The tiny drum turned at 60 rpm about +y on both engines: the bed rides up the
    side the drum's bottom moves to (-x), in both, and the angles agree."""
    scene = load_scene(TEST_CASES / "tiny_drum.toml")
    report, table = compare_scene(scene, tmp_path, threads=1, progress=False)
    rows = table.set_index("metric")
    assert rows.loc["status_ok", "value_a"] == rows.loc["status_ok", "value_b"] == 1.0
    runs = sorted(p for p in (tmp_path / "runs").iterdir() if p.is_dir())
    angles = {}
    for run in runs:
        engine = "liggghts" if "-liggghts-" in run.name else "reference"
        from wrapper.bed import read_bed

        bed = read_bed(run / "flow_3.dump")
        # the bed rode up the rising side: its centre of mass moved to -x (a drum turned
        # the wrong way in either engine puts it at +x; at rest it is at 0 +- 0.3 mm)
        assert bed.x[:, 0].mean() < -0.002, (engine, bed.x[:, 0].mean())
        s = surface(scene, bed.x, bed.radius)
        assert s.slope < 0
        angles[engine] = run_angle(scene, run).angle_deg
    # both in the range of a rolling bed of frictional beads (measured: 21.7 and 20.8)
    assert all(12.0 < a < 35.0 for a in angles.values()), angles
    assert rows.loc["repose_angle_deg", "value_a"] == pytest.approx(angles["liggghts"])
    assert rows.loc["repose_angle_deg", "passed"]
    assert (tmp_path / "drum.png").stat().st_size > 5000
    assert "Dynamic angle of repose" in report.read_text()
    # lgh scaling times a drum turning: from a saved state, its first rotate stage
    timed = timed_scene(scene, runs[0] / "flow_3.dump", 400)
    assert [s.kind for s in timed.stages] == ["load", "rotate"]
    turn = timed.stages[1]
    assert (turn.period, turn.wall, turn.duration) == (1.0, "drum", 400 * scene.timestep)
    res = run_scene(timed, "reference", out=tmp_path / "timed", threads=1, progress=False)
    assert res.ok and res.meta["steps"] == 400
