"""lgh stress: the hard cases' refusals (no engine needed) and the fast ones on both engines.

The long hard cases (elastic_long, dense_stiff_bed, size_ratio10, thin_mesh_plate: 10-40 s
each per engine on this machine) are for ``lgh stress``; here run the cases that take a
second or two.
"""
import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from wrapper.bed import worst_overlap
from wrapper.errors import LghError
from wrapper.scene import load_scene, scene_from_dict
from wrapper.stress import CHECKS, hard_cases, resolve_cases, run_stress

from helpers import CASES, case_dict, mutate

HARD = CASES / "hard"


def test_every_hard_case_has_a_check_and_every_check_a_case():
    stems = {p.stem for p in hard_cases(HARD)}
    assert stems == set(CHECKS)
    assert {"ok", "refused"} == {c.expect for c in CHECKS.values()}
    with pytest.raises(LghError, match="no such hard case"):
        resolve_cases(["nope"], HARD)


REFUSALS = {
    "dt_unstable": "above 0.8 the integration is unstable: use at most 0.3",
    "high_speed_soft": "raise youngs_modulus or numerics.max_overlap",
    "size_ratio10_soft": "raise youngs_modulus, narrow the size range or lower the drop height",
    "overlap_place": "overlaps particle 0 at the start; place them apart",
    "overlap_bed": "bed particles 1 and 2 (in id order) overlap by 60%",
}


def test_refusals_are_recorded_for_both_engines_and_name_the_fix(tmp_path):
    table = run_stress([HARD / f"{c}.toml" for c in REFUSALS], tmp_path)
    assert len(table) == 2 * len(REFUSALS)
    assert (table.outcome == "refused").all() and table.passed.all()
    for case, fix in REFUSALS.items():
        rows = table[table.case == case]
        assert set(rows.engine) == {"liggghts", "reference"}
        for msg in rows.message:
            assert msg.startswith(f"{HARD / case}.toml: ") and fix in msg and "\n" not in msg
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").glob("*-*-*"))  # nothing ran
    md = (tmp_path / "stress.md").read_text()
    assert "| dt_unstable | liggghts | refused | refused | yes |" in md


def test_worst_overlap_finds_the_pair():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 0.1, (500, 3))
    r = np.full(500, 1e-4)  # dilute: the closest random pair decides
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1)) + np.eye(500)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    x[j] = x[i] + [1.5e-4, 0, 0]  # overlap 0.5e-4 = 50 % of r
    frac, a, b = worst_overlap(x, r)
    assert {a, b} == {i, j} and frac == pytest.approx(0.5, rel=1e-9)
    assert worst_overlap(x[:1], r[:1]) == (0.0, -1, -1)


def test_coarse_on_fine_overlap_is_checked():
    data = case_dict("packing_box")
    # radius ratio 10, soft: refused, naming the fix
    bad = mutate(data, "particles.size", {"kind": "discrete", "radii": [0.0005, 0.005],
                                          "fractions": [0.97, 0.03], "basis": "number"})
    with pytest.raises(LghError, match="held by the bed overlaps .* beyond half of it"):
        scene_from_dict(bad, source="bad.toml")
    # ratio 2 with a 15.5 % upper bound: a warning only (the estimate is a fall over the whole
    # box) while the guard is 10 %; the shipped case raises its guard to 20 % and loads quietly
    with pytest.warns(UserWarning, match="upper bound"):
        scene_from_dict(mutate(data, "numerics.max_overlap", 0.1), source="guard10.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_scene(CASES / "packing_box.toml")
    # nothing moves (no gravity, no speed): no Hertz time to divide by
    still = mutate(mutate(data, "domain.gravity", [0.0, 0.0, 0.0]), "stages.0.velocity", [0.0, 0.0, 0.0])
    s = scene_from_dict(still, source="still.toml")
    assert s.hertz_time() == math.inf and s.hertz_overlap() == 0.0


@pytest.mark.liggghts
def test_fast_hard_cases_run_correct_on_both_engines(tmp_path):
    table = run_stress([HARD / "mass_exit.toml", HARD / "high_speed_impact.toml"], tmp_path)
    assert len(table) == 4
    bad = table[~table.passed]
    assert bad.empty, bad[["case", "engine", "outcome", "figures", "message"]].to_string()
    assert (table.outcome == "ok").all()
    fig = table.set_index(["case", "engine"]).figures
    for e in ("liggghts", "reference"):
        assert "100 of 100 counted" in fig[("mass_exit", e)]
        assert "100 of them by that thermo row (1 step after the one before)" in fig[("mass_exit", e)]
    assert pd.read_csv(tmp_path / "stress.csv").shape[0] == 4


@pytest.mark.liggghts
def test_cylinder_wall_holds_beads_in_both_engines(tmp_path):
    """A regression: the reference runner handed add_cylinder an axis vector (a TypeError)."""
    from wrapper.runs import run_scene

    data = case_dict("hard/dense_stiff_bed")
    data["stages"] = [{"kind": "fill", "count": 30, "region": data["stages"][0]["region"]},
                      {"kind": "run", "duration": 0.02}, {"kind": "save"}]
    data["measure"] = {"thermo_interval": 0.005}
    scene = scene_from_dict(data, source="cyl.toml")
    from wrapper.bed import read_bed

    for engine in ("liggghts", "reference"):
        res = run_scene(scene, engine, out=tmp_path)
        assert res.ok, res.meta["error"]
        bed = read_bed(Path(res.meta["run_dir"]) / "bed.dump")
        rho = np.hypot(bed.x[:, 0], bed.x[:, 1]) + bed.radius
        # inside the 12 mm barrel up to the Hertz overlap (well under 1 % of r at 1 m/s, E = 1e9)
        assert rho.max() < 0.012 + 0.01 * bed.radius.max() and bed.n == 30
