"""Shaking and swinging meshes (wiggle and riggle stages), their decks, the vibrated
compaction measurement, and a tiny vibrated cup on both real engines."""
from __future__ import annotations

import math
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from helpers import CASES, TEST_CASES, assert_refused_in_one_line, case_dict, mutate, write_case
from wrapper.compaction import bed_states, cup_wall, measure_bed, run_compaction, solid_profile
from wrapper.compare import _of_run, _seed_metric, compare_scene
from wrapper.deck import render_deck
from wrapper.errors import LghError
from wrapper.runs import run_scene
from wrapper.scaling import timed_scene
from wrapper.scene import load_scene, scene_from_dict

HAVE_LIGGGHTS = shutil.which("liggghts") is not None


# ------------------------------------------------------------------ validation
# tiny_cup's stages: 0 fill, 1 settle, 2 save, 3 wiggle, 4 settle, 5 save
BAD_WIGGLES = [
    ("stages.3.wall", "lid", ["stages[3].wall", "no wall named 'lid'"]),
    ("stages.3.amplitude", [0.0, 0.0, 0.0], ["stages.3.wiggle.amplitude", "must not be zero"]),
    ("stages.3.period", 0.0, ["stages.3.wiggle.period", "greater than 0"]),
    # 0.5 mm at 2 pi / 0.4 ms: 0.14 mm a step, the skin is 1 mm
    ("stages.3.period", 0.0004, ["stages[3].period", "tenth of the skin"]),
    # 15 mm up from a table at z = 0 under a domain top at 16 mm: the table's top leaves it
    ("stages.3.amplitude", [0.0, 0.0, 0.017], ["stages[3]", "out of the domain", "deletes mesh elements"]),
    ("stages.3.frequency", 30.0, ["stages.3.wiggle.frequency", "Extra inputs"]),
]


@pytest.mark.parametrize("path,value,expect", BAD_WIGGLES, ids=[f"{b[0]}={b[1]}" for b in BAD_WIGGLES])
def test_bad_wiggle_stage_named_with_reason(tmp_path, path, value, expect):
    assert_refused_in_one_line(write_case(tmp_path, mutate(case_dict("tiny_cup"), path, value)), expect)


def riggled_drum(**stage) -> dict:
    """tiny_drum with its first rotate stage (stages[2]) made a riggle."""
    data = case_dict("tiny_drum")
    data["stages"][2] = {"kind": "riggle", "wall": "drum", "period": 0.2, "duration": 0.1,
                         "amplitude_deg": 10.0, **stage}
    return data


BAD_RIGGLES = [
    ({"amplitude_deg": None}, ["stages.2.riggle.amplitude_deg", "Field required"]),
    ({"amplitude_deg": 200.0}, ["stages.2.riggle.amplitude_deg", "less than or equal to 180"]),
    ({"amplitude_deg": 0.0}, ["stages.2.riggle.amplitude_deg", "greater than 0"]),
    # 20 mm from the axis at 180 deg x 2 pi / 5 ms: 1.4 mm a step
    ({"amplitude_deg": 180.0, "period": 0.005}, ["stages[2].period", "tenth of the skin"]),
    # +-90 degrees about a line 15 mm off the drum's axis: the far side swings out
    ({"amplitude_deg": 90.0, "origin": [0.015, 0.0, 0.0]},
     ["stages[2]", "swinging 'drum' sweeps its nodes out of the domain"]),
]


@pytest.mark.parametrize("stage,expect", BAD_RIGGLES, ids=[str(b[0]) for b in BAD_RIGGLES])
def test_bad_riggle_stage_named_with_reason(tmp_path, stage, expect):
    data = riggled_drum(**stage)
    data["stages"][2] = {k: v for k, v in data["stages"][2].items() if v is not None}
    assert_refused_in_one_line(write_case(tmp_path, data), expect)


def test_riggle_sweeps_an_arc_not_a_circle(tmp_path):
    """A cup swung 2 degrees about a horizontal line through its rim stays in the domain
    (its floor's corners, 21 mm from the line, move 0.7 mm); turned all the way round
    they would sweep 21 mm out, past the domain's 10 mm: a rotate is refused."""
    data = case_dict("tiny_cup")
    data["stages"][3] = {"kind": "riggle", "wall": "cup", "period": 0.05, "duration": 0.1,
                         "amplitude_deg": 2.0, "origin": [0.0, 0.0, 0.0], "axis": [0.0, 1.0, 0.0]}
    scene = scene_from_dict(data)
    assert scene.rotation(scene.stages[3]) == ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    data["stages"][3] = {k: v for k, v in data["stages"][3].items() if k != "amplitude_deg"}
    data["stages"][3]["kind"] = "rotate"
    assert_refused_in_one_line(write_case(tmp_path, data),
                               ["stages[3]", "turning 'cup' sweeps its nodes out of the domain"])
    # an STL or die_table wall has no axis of its own: a riggle must give one
    data["stages"][3] = {"kind": "riggle", "wall": "cup", "period": 0.05, "duration": 0.1,
                         "amplitude_deg": 2.0}
    assert_refused_in_one_line(write_case(tmp_path, data),
                               ["stages[3].origin", "needed to turn a die_table wall"])


def test_wiggling_a_primitive_wall_refused(tmp_path):
    data = case_dict("tiny_cup")
    data["walls"].append({"kind": "plane", "name": "lid", "material": "steel", "axis": "z",
                          "position": 0.012})
    data["stages"][3]["wall"] = "lid"
    assert_refused_in_one_line(write_case(tmp_path, data),
                               ["stages[3].wall", "'lid' is a plane wall; only mesh walls",
                                "can wiggle"])


# ------------------------------------------------------------------ decks and features
def test_wiggle_and_riggle_decks():
    scene = load_scene(TEST_CASES / "tiny_cup.toml")
    text = render_deck(scene).text
    assert ("fix             wig_wiggle all move/mesh mesh mesh_cup wiggle amplitude 0.0 0.0 0.0005 "
            f"period 0.0333333333333333\nrun             {scene.steps(0.266666666666667)}\n"
            "unfix           wig_wiggle\n") in text
    assert scene.features()["moving walls"] == "on: cup (fix move/mesh wiggle: 30 Hz, 1.81 g)"
    # the progress bar's total counts the shaking: fill 1, settles at their caps, wiggle
    chunk = scene.steps(0.02)
    assert scene.planned_steps() == 1 + 15 * chunk + scene.steps(0.266666666666667) + 10 * chunk
    drum = scene_from_dict(riggled_drum())
    text = render_deck(drum).text
    assert ("fix             rig_riggle all move/mesh mesh mesh_drum riggle origin 0.0 0.0 0.0 "
            f"axis 0.0 1.0 0.0 period 0.2 amplitude 10.0\nrun             {drum.steps(0.1)}\n"
            "unfix           rig_riggle\n") in text
    assert drum.features()["moving walls"] == ("on: drum (fix move/mesh rotate: 60 rpm), "
                                               "drum (fix move/mesh riggle: 10 deg at 5 Hz)")


# ------------------------------------------------------------------ the measurement
def poisson_bed(n, top, seed=1, r=0.001):
    """``n`` bead centres uniform over the vibrated cup's footprint (a radius from its
    sides) and from a radius over its floor to ``top`` m over it; overlaps allowed, so
    the solid-fraction profile is flat inside and ramps over one diameter at each end,
    through half at the centres' limits."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-0.01 + r, 0.01 - r, n), rng.uniform(-0.01 + r, 0.01 - r, n),
                         -0.03 + rng.uniform(r, top, n)])
    return x, np.full(n, r)


def test_bed_height_and_packing_of_a_known_bed():
    scene = load_scene(CASES / "vibrated_cup.toml")
    poured, shaken = bed_states(scene)
    assert [scene.stages[i].name for i in (poured, shaken)] == ["poured", "shaken"]
    x, r = poisson_bed(4000, 0.016)
    bed = measure_bed(scene, poured, x, r)
    # the half-solid point of the ramp is the centres' top, 16 mm: the profile's noise
    # (4000 beads, slabs of 0.5 mm) moves it by ~0.05 mm; 0.2 mm is 1/10 of a diameter,
    # and a surface at the highest bead tops reads 17 mm
    assert bed.height == pytest.approx(0.016, abs=2e-4)
    volume = 4000 * 4 / 3 * math.pi * 1e-9
    assert bed.packing == pytest.approx(volume / (4e-4 * bed.height), rel=1e-12)
    assert bed.count == 4000 and bed.spilled == 0
    # the profile holds the beads' whole volume (each sphere cut exactly by the slabs)
    zc, phi = solid_profile(bed, 0.0005)
    assert phi.sum() * 0.0005 * 4e-4 == pytest.approx(volume, rel=1e-9)
    # beads off the footprint or over the rim spilled, and do not count
    out = np.array([[0.012, 0.0, -0.02], [0.0, 0.0, 0.002]])
    bed2 = measure_bed(scene, poured, np.vstack([x, out]), np.concatenate([r, [0.001, 0.001]]))
    assert (bed2.count, bed2.spilled, bed2.height) == (4000, 2, bed.height)
    # a bed of the same density (beads per height) 10 mm deep reads 10 mm; its bulk packing
    # is lower by the floor's bead-free first radius, 1/10 of it instead of 1/16
    low = measure_bed(scene, poured, *poisson_bed(2400, 0.010, seed=2))
    assert low.height == pytest.approx(0.010, abs=2e-4)
    assert low.packing == pytest.approx(bed.packing * (1 - 0.001 / 0.010) / (1 - 0.001 / 0.016), rel=0.02)


def test_measurement_needs_a_cup_and_a_bed():
    scene = load_scene(CASES / "vibrated_cup.toml")
    poured, _ = bed_states(scene)
    x, r = poisson_bed(4000, 0.016)
    with pytest.raises(LghError, match="not a compaction scene"):
        measure_bed(load_scene(CASES / "die_fill.toml"), 0, x, r)
    with pytest.raises(LghError, match="too few"):
        measure_bed(scene, poured, x[:10], r[:10])
    with pytest.raises(LghError, match="too shallow"):
        measure_bed(scene, poured, *poisson_bed(1000, 0.006))
    assert bed_states(load_scene(CASES / "drum.toml")) is None
    # a cup that is also swung is no compaction scene: its footprint would not be where
    # its translations put it
    data = case_dict("tiny_cup")
    data["stages"].insert(4, {"kind": "riggle", "wall": "cup", "period": 0.05, "duration": 0.05,
                              "amplitude_deg": 2.0, "origin": [0.0, 0.0, 0.0], "axis": [0.0, 1.0, 0.0]})
    assert cup_wall(scene_from_dict(data)) is None and cup_wall(load_scene(TEST_CASES / "tiny_cup.toml"))


# ------------------------------------------------------------------ both engines
@pytest.mark.liggghts
@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="LIGGGHTS binary not installed")
def test_tiny_cup_on_both_engines(tmp_path):
    """The tiny cup shaken at 1.8 g on both engines: the shaking compacts the bed in both
    (measured: Hausner ratios 1.068 and 1.049; a cup that does not shake reads 1.000, the
    bed settling again unchanged), and the engines agree within the seed tolerance."""
    scene = load_scene(TEST_CASES / "tiny_cup.toml")
    report, table = compare_scene(scene, tmp_path, threads=1, progress=False)
    rows = table.set_index("metric")
    assert rows.loc["status_ok", "value_a"] == rows.loc["status_ok", "value_b"] == 1.0
    assert rows.loc["inserted_particles", "value_a"] == rows.loc["inserted_particles", "value_b"] == 200
    runs = {("liggghts" if "-liggghts-" in p.name else "reference"): p
            for p in (tmp_path / "runs").iterdir() if p.is_dir()}
    for engine, run in runs.items():
        c = run_compaction(scene, run)
        assert c.hausner > 1.02, (engine, c.hausner)
        assert c.shaken.height < c.poured.height and c.shaken.spilled == 0
        assert 0.45 < c.poured.packing < c.shaken.packing < 0.66, (engine, c)
    assert rows.loc["hausner_ratio", "value_a"] == pytest.approx(run_compaction(scene, runs["liggghts"]).hausner)
    assert rows.loc["hausner_ratio", "passed"] and rows.loc["shaken_packing", "passed"]
    assert (tmp_path / "compaction.png").stat().st_size > 5000
    assert "Vibrated compaction" in report.read_text()
    # what --seeds averages for a cup: its Hausner ratio, None for a failed run or one
    # without the saved beds
    metric, caption, measure = _seed_metric(scene)
    assert metric == "hausner_ratio_seed_mean" and "Hausner" in caption
    assert measure(runs["reference"]) == pytest.approx(rows.loc["hausner_ratio", "value_b"], rel=1e-12)
    assert _of_run(measure, SimpleNamespace(ok=False, meta={})) is None
    assert _of_run(measure, SimpleNamespace(ok=True, meta={"run_dir": str(tmp_path)})) is None
    # lgh scaling times a cup shaking: from the poured bed, its wiggle stage
    timed = timed_scene(scene, runs["liggghts"] / "poured.dump", 400)
    assert [s.kind for s in timed.stages] == ["load", "wiggle"]
    assert (timed.stages[1].amplitude, timed.stages[1].duration) == ((0.0, 0.0, 0.0005), 400 * scene.timestep)
    res = run_scene(timed, "reference", out=tmp_path / "timed", threads=1, progress=False)
    assert res.ok and res.meta["steps"] == 400
