"""lgh accuracy: knob variants, refusals, Pareto front, recommendation, and a real sweep.

The real sweep is an impact (two glass spheres, Chung & Ooi test 1) on both engines:
a run takes about half a second, so the whole module stays near 15 s.  The hopper
sweep (tens of runs) is for the CLI, not for tests.
"""
import json
import math

import numpy as np
import pandas as pd
import pytest

from wrapper.accuracy import (CSV_COLUMNS, load_case, pareto_front, plan, recommend, run_accuracy,
                              variant, whole_bed_packing)
from wrapper.errors import LghError, SceneError
from wrapper.scene import load_scene

from helpers import TEST_CASES


def test_variant_sets_the_knobs_and_revalidates():
    scene = load_scene(TEST_CASES / "tiny_hopper.toml")
    v = variant(scene, dt_fraction=0.05, skin=0.5, youngs_scale=0.5)
    assert v.timestep / v.rayleigh_time() == pytest.approx(0.05, rel=1e-12)
    assert v.skin == pytest.approx(0.5 * scene.max_radius, rel=1e-12)
    assert v.particle_material.youngs_modulus == pytest.approx(2.5e7, rel=1e-12)
    # the Rayleigh time grows as E^-1/2: a softer material is the speed trick
    assert v.rayleigh_time() == pytest.approx(scene.rayleigh_time() * math.sqrt(2), rel=1e-12)
    assert v.case_hash() != scene.case_hash()
    with pytest.raises(SceneError, match="youngs_modulus: must be > 5e\\+06"):
        variant(scene, dt_fraction=0.2, skin=1.0, youngs_scale=0.05)


def test_plan_records_refusals_for_both_engines():
    case = load_case(str(TEST_CASES / "tiny_hopper.toml"))
    planned = plan(case, {"dt_fraction": (0.2, 0.9), "skin": (1.0,), "youngs_scale": (1.0, 0.05),
                          "strategy": ("owner",)}, seeds=(3,))
    refused = [p for p in planned if p.point is None]
    assert {(p.engine, p.knob, p.value) for p in refused} == {
        (e, k, v) for e in ("liggghts", "reference") for k, v in (("dt_fraction", 0.9), ("youngs_scale", 0.05))}
    assert all("Rayleigh" in p.refusal or "youngs_modulus" in p.refusal for p in refused)
    # the base setting is one scene under every knob (one run directory, run once)
    base = {p.point.locate("x")[0] for p in planned
            if p.point is not None and p.engine == "liggghts" and p.knob != "seed" and p.value in (0.2, 1.0)}
    assert len(base) == 1
    with pytest.raises(LghError, match="needs a discharge"):
        load_case(str(TEST_CASES.parent.parent / "cases" / "packing_box.toml"))
    with pytest.raises(LghError, match="no impact benchmark"):
        load_case("impact:nope")


def _points(rows):
    cols = ["engine", "knob", "knob_value", "loop_s", "wall_s", "error", "status", "dangerous_builds",
            "is_reference", "noise"]
    return pd.DataFrame([dict(zip(cols, r)) for r in rows])


def test_pareto_front_and_recommendation():
    pts = _points([
        ("liggghts", "dt_fraction", 0.025, 10.0, 10.5, 0.0, "ok", 0, True, np.nan),  # the reference run
        ("liggghts", "dt_fraction", 0.05, 5.0, 5.5, 0.010, "ok", 0, False, np.nan),
        ("liggghts", "dt_fraction", 0.1, 2.5, 3.0, 0.020, "ok", 0, False, np.nan),
        ("liggghts", "skin", 0.1, 2.0, 2.5, 0.030, "ok", 0, False, np.nan),  # dominated? no: cheaper
        ("liggghts", "skin", 2.0, 3.0, 3.5, 0.025, "ok", 0, False, np.nan),  # dominated by dt 0.1
        ("liggghts", "skin", 0.005, 1.0, 1.5, 0.004, "ok", 5, False, np.nan),  # dangerous builds
        ("liggghts", "seed", 1, 0.5, 1.0, 0.001, "ok", 0, False, np.nan),  # noise sample, no setting
        ("liggghts", "dt_fraction", 0.6, np.nan, np.nan, np.nan, "refused", np.nan, False, np.nan),
    ])
    front = pareto_front(pts)
    assert list(zip(front.knob, front.knob_value)) == [("skin", 0.005)]  # cheapest and most accurate
    rec = recommend(pts, max_error=0.025)
    # skin 0.005 had dangerous builds, the seed run is no setting, the reference run is the yardstick
    assert (rec["liggghts"]["knob"], rec["liggghts"]["knob_value"]) == ("dt_fraction", 0.1)
    assert recommend(pts, max_error=1e-4)["liggghts"] is None
    no_danger = pts[pts.dangerous_builds == 0]
    assert list(zip(pareto_front(no_danger).knob, pareto_front(no_danger).knob_value)) == [
        ("skin", 0.1), ("dt_fraction", 0.1), ("dt_fraction", 0.05)]


@pytest.mark.liggghts
def test_impact_sweep_on_both_engines(tmp_path):
    knobs = {"dt_fraction": (0.1, 0.4, 0.9), "skin": (0.0001,), "youngs_scale": (1.0, 0.1),
             "strategy": ("owner",)}
    res = run_accuracy("impact:t1_glass", tmp_path, knobs=knobs, max_error=0.01)
    table = pd.read_csv(tmp_path / "accuracy.csv")
    assert list(table.columns[:len(CSV_COLUMNS)]) == CSV_COLUMNS
    pts = res["points"].set_index(["engine", "knob", "knob_value"])
    for engine in ("liggghts", "reference"):
        # 0.9 t_R is beyond the stability limit: refused before either engine starts
        assert pts.loc[(engine, "dt_fraction", 0.9), "status"] == "refused"
        # 0.1 t_R gives ~36 steps per contact: Hertz overlap/force/duration and energy
        # within 1 % (duration is counted in whole steps: 1/36 = 2.8 % would be one step)
        assert pts.loc[(engine, "dt_fraction", 0.1), "error"] < 0.01
        # the coarser step costs accuracy: its worst error is larger
        assert pts.loc[(engine, "dt_fraction", 0.4), "error"] > pts.loc[(engine, "dt_fraction", 0.1), "error"]
        # a tenfold softer glass: the contact lasts 10^0.4 = 2.5x longer than the true one
        soft = table[(table.engine == engine) & (table.knob == "youngs_scale") & (table.metric == "contact_time_s")]
        assert soft[soft.knob_value.astype(float) == 0.1].error.iloc[0] == pytest.approx(10**0.4 - 1, rel=0.05)
    # a skin of 1 um (1e-4 r) against 1.2 um of travel per step: LIGGGHTS rebuilds every
    # step (dangerous builds), the reference solver stops with its own message, recorded
    assert pts.loc[("liggghts", "skin", 0.0001), "dangerous_builds"] > 0
    assert pts.loc[("reference", "skin", 0.0001), "status"] == "failed"
    assert "moved more than the neighbour skin" in pts.loc[("reference", "skin", 0.0001), "note"]
    # both engines are one physics: identical errors where both ran
    ok = res["points"][res["points"].status == "ok"]
    lig = ok[ok.engine == "liggghts"].set_index(["knob", "knob_value"]).error
    ref = ok[ok.engine == "reference"].set_index(["knob", "knob_value"]).error
    common = lig.index.intersection(ref.index)
    assert len(common) >= 4
    np.testing.assert_allclose(lig[common], ref[common], rtol=1e-6)  # same formulas and order
    assert res["recommendation"]["liggghts"] is not None and len(res["lines"]) == 2
    assert (tmp_path / "pareto.png").stat().st_size > 20_000
    assert "Recommendation" in (tmp_path / "report.html").read_text()
    assert res["reused"] == "" and "found finished" not in (tmp_path / "report.html").read_text()
    # a rerun skips every finished point (hash-named run directories), and says so: the
    # cost axis then holds the loop times of the first invocation
    again = run_accuracy("impact:t1_glass", tmp_path, knobs=knobs, max_error=0.01)
    sweep_csv = next(tmp_path.glob("sweep-*/sweep.csv"))
    summary = pd.read_csv(sweep_csv)
    assert summary[summary.status == "ok"].skipped.all()
    failed = summary[summary.status == "failed"]
    assert len(failed) == 1 and "skin" in json.dumps(list(failed.point))
    said = f"{int(summary.skipped.sum())} of {len(summary)} runs were found finished in this folder"
    assert again["reused"].startswith(said) and "--force measures every run anew" in again["reused"]
    assert said in (tmp_path / "report.html").read_text()


def test_whole_bed_packing_of_a_cone(tmp_path):
    """A bed whose every bead sits inside a hopper's cone: solid volume over cone volume."""
    from wrapper.bedgen import write_bed

    scene = load_scene(TEST_CASES / "tiny_hopper.toml")
    r = scene.particles.max_radius
    pos = np.array([[0.0, 0.0, 0.002 + 2 * r * k] for k in range(3)])  # tops below the cone's 12 mm
    write_bed(tmp_path / "bed.dump", pos, r, [-0.02, -0.02, -0.02], [0.02, 0.02, 0.09])
    hop = scene.walls[0]
    phi = whole_bed_packing(scene, tmp_path / "bed.dump")
    r0, big = hop.orifice_diameter / 2, hop.barrel_diameter / 2
    h = np.quantile(pos[:, 2] + r, 0.95)
    rh = r0 + (big - r0) * h / hop.cone_height
    vol = math.pi * h / 3 * (r0**2 + r0 * rh + rh**2)
    inside = (pos[:, 2] < h).sum()
    assert h < hop.cone_height
    assert phi == pytest.approx(inside * 4 / 3 * math.pi * r**3 / vol, rel=1e-12)


def test_cli_errors_are_one_line():
    import subprocess

    from helpers import lgh_command

    for args, text in ((["accuracy", "impact:nope"], "no impact benchmark 'nope'"),
                       (["accuracy", "impact:t1_glass", "--skin", "-1"], "--skin: values must be positive"),
                       (["stress", "nope"], "nope: no such hard case")):
        p = subprocess.run(lgh_command() + args, capture_output=True, text=True)
        assert p.returncode == 2 and text in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
