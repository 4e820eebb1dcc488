"""The same scene on both engines, started from the same settled bed.

LIGGGHTS fills and settles the tiny hopper and saves the bed; both engines
load it (LIGGGHTS through read_data) and discharge for 0.2 s.  With the same
initial state, the same contact law and integrator, the two runs agree at
first to a few parts in 1e5 and then drift apart as tiny differences (order
of floating-point operations) amplify chaotically in a dense granular flow, as
in any two DEM codes; the bulk flow must still agree.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from helpers import case_dict
from wrapper.runs import run_scene
from wrapper.scene import scene_from_dict

pytestmark = pytest.mark.liggghts


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    out = tmp_path_factory.mktemp("cross")
    d = case_dict("tiny_hopper")
    d["name"] = "tiny_bed"
    d["stages"] = d["stages"][:2] + [{"kind": "save"}]
    bed_run = run_scene(scene_from_dict(d), "liggghts", out=out)
    assert bed_run.ok, bed_run.meta["error"]
    bed = Path(bed_run.meta["run_dir"]) / "bed.dump"
    d2 = case_dict("tiny_hopper")
    d2["name"] = "tiny_from_bed"
    d2["stages"] = [{"kind": "load", "file": str(bed)}] + d2["stages"][2:]
    scene = scene_from_dict(d2)
    return {e: run_scene(scene, e, out=out) for e in ("liggghts", "reference")}


def test_both_ok(both):
    for e, r in both.items():
        assert r.ok, (e, r.meta["error"])
        assert r.meta["variables"]["inserted"] == [200.0]


def test_same_state_at_start(both):
    a, b = both["liggghts"].thermo, both["reference"].thermo
    m = a.merge(b, on="step", suffixes=("_l", "_r"))
    first = m.iloc[0]
    assert first["step"] == 0 and first["atoms_l"] == first["atoms_r"] == 200
    # 1e-6: LIGGGHTS prints thermo values with 8 significant digits.
    assert first["ke_r"] == pytest.approx(first["ke_l"], rel=1e-6)
    early = m[(m["step"] > 0) & (m["step"] <= 400)]
    assert len(early) >= 2
    # 1e-6 over the first 400 steps: the engines now agree to LIGGGHTS' printed 8
    # digits (measured 4e-10 after 174 steps, 3e-8 after 348, still <= 4e-8 after
    # 1740 steps); before a separated pair kept its shear history as LIGGGHTS does,
    # this was 3e-5 / 4e-4, and a wrong force law or a missed wall contact gives
    # percent-level differences.
    rel = ((early["ke_r"] - early["ke_l"]).abs() / early["ke_l"]).max()
    assert rel < 1e-6, rel


def test_bulk_flow_agrees(both):
    a, b = both["liggghts"].discharge, both["reference"].discharge
    na, nb = a["count_out"].iloc[-1], b["count_out"].iloc[-1]
    assert na > 100 and nb > 100
    # 10 %: after ~1000 steps the two runs are different realisations of the same
    # flow; their discharged counts after 0.2 s differed by 1-5 % in repeated
    # trials here, and a systematic physics difference (e.g. friction or a wall
    # leak) shifts it by more.
    assert abs(na - nb) / na < 0.10, (na, nb)


def test_a_compare_rerun_says_its_runs_are_earlier_ones(tmp_path):
    """A compare (and make demo) into a folder holding its finished runs shows those runs'
    figures, their speed too: it says so, per engine, as lgh run does."""
    import warnings

    from helpers import mini_hopper
    from wrapper.compare import compare_scene

    scene = scene_from_dict(mini_hopper(), source="mini_hopper")
    with warnings.catch_warnings(record=True) as first:
        warnings.simplefilter("always")
        compare_scene(scene, tmp_path, progress=False)
    assert not [w for w in first if "not run again" in str(w.message)]
    with warnings.catch_warnings(record=True) as again:
        warnings.simplefilter("always")
        compare_scene(scene, tmp_path, progress=False)
    said = sorted(str(w.message).split(":")[0] for w in again if "not run again" in str(w.message))
    assert said == ["liggghts", "reference"], [str(w.message) for w in again]
    assert all("particle_steps_per_s too, are from then" in str(w.message) for w in again
               if "not run again" in str(w.message))


def test_compare_jobs_runs_side_by_side_to_the_same_bits(tmp_path):
    """lgh compare --jobs 2 runs its runs two at a time, each in its own process: every
    run is deterministic, so each discharge curve is the one --jobs 1 gives, byte for
    byte; run.json and the speed row say the runs shared the machine."""
    import json
    import subprocess

    import pandas as pd

    from helpers import lgh_command, mini_hopper, to_toml

    case = tmp_path / "mini.toml"
    case.write_text(to_toml(mini_hopper()))
    outs = {}
    for jobs in (1, 2):
        outs[jobs] = tmp_path / f"jobs{jobs}"
        done = subprocess.run(lgh_command() + ["compare", str(case), "--seeds", "1,2", "--threads", "1",
                                               "--jobs", str(jobs), "--out", str(outs[jobs])],
                              capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        assert (jobs == 2) == ("seed 2 reference:" in done.stdout), done.stdout
    names = sorted(p.name for p in (outs[1] / "runs").iterdir() if p.is_dir())
    assert len(names) == 4 and names == sorted(p.name for p in (outs[2] / "runs").iterdir() if p.is_dir())
    for name in names:
        one, two = (outs[j] / "runs" / name for j in (1, 2))
        assert (one / "discharge.csv").read_bytes() == (two / "discharge.csv").read_bytes(), name
        assert "side_by_side" not in json.loads((one / "run.json").read_text())
        assert json.loads((two / "run.json").read_text())["side_by_side"] == 2
    speed = {j: pd.read_csv(outs[j] / "comparison.csv").set_index("metric").loc["particle_steps_per_s", "reason"]
             for j in (1, 2)}
    assert speed[1].endswith("one run each on this machine")
    assert speed[2].startswith("not a speed measurement: the runs went 2 at a time"), speed[2]
