"""Real LIGGGHTS runs on tiny scenes: stages, discharge, MPI, failures, skip, run-deck."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from helpers import TEST_CASES, case_dict, endless_hopper, lgh_command, to_toml
from wrapper.logparse import parse_log_file
from wrapper.runs import run_deck, run_scene
from wrapper.scene import load_scene, scene_from_dict

pytestmark = pytest.mark.liggghts
TUTORIALS = Path("/usr/share/doc/liggghts/examples/LIGGGHTS/Tutorials_public")


@pytest.fixture(scope="module")
def tiny():
    return load_scene(TEST_CASES / "tiny_hopper.toml")


@pytest.fixture(scope="module")
def serial_run(tiny, tmp_path_factory):
    return run_scene(tiny, "liggghts", out=tmp_path_factory.mktemp("runs"), np=1)


def check_hopper_run(res, scene):
    assert res.ok, res.meta["error"]
    run_dir = Path(res.meta["run_dir"])
    for f in ("run.json", "scene.json", "in.lgh", "log.liggghts", "thermo.csv", "discharge.csv",
              "timings.csv", "meshes/hopper.stl", "meshes/lgh_outlet.stl"):
        assert (run_dir / f).is_file(), f
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["status"] == "ok" and meta["exit_code"] == 0
    assert meta["engine_version"] == "3.8.0"
    assert meta["loop_s"] > 0 and meta["wall_s"] >= meta["loop_s"]
    # Stages appear in the scene's order in the thermo table.
    stages = list(dict.fromkeys(res.thermo["stage"]))
    assert stages == ["fill", "settle", "discharge"]  # 'open' runs no steps
    assert meta["variables"]["inserted"] == [200.0]
    d = res.discharge
    assert d["mass_out"].is_monotonic_increasing and d["count_out"].is_monotonic_increasing
    n_out = int(d["count_out"].iloc[-1])
    assert 50 < n_out <= 200
    # Every particle has the same mass: mass = count * m.  rtol 1e-6: LIGGGHTS prints
    # thermo with 8 significant digits.
    m = 2500.0 * 4 / 3 * np.pi * 0.0015**3
    assert d["mass_out"].iloc[-1] == pytest.approx(n_out * m, rel=1e-6)
    # Nothing leaves before the plug is removed.
    t_open = res.thermo.loc[res.thermo["stage"] == "discharge", "time"].min()
    assert d.loc[d["time"] < t_open, "count_out"].max() == 0
    return d, t_open


def test_serial_fill_settle_open_discharge(serial_run, tiny):
    d, t_open = check_hopper_run(serial_run, tiny)
    # A steady rate: over the middle of the discharge the mass rises linearly
    # (R^2 > 0.95; the flow of ~150 beads through 5 diameters is intermittent at the
    # grain scale, so a perfect line is not expected).
    w = d[(d["time"] > t_open + 0.04) & (d["time"] < t_open + 0.14)]
    slope, icpt = np.polyfit(w["time"], w["mass_out"], 1)
    resid = w["mass_out"] - (slope * w["time"] + icpt)
    r2 = 1 - (resid**2).sum() / ((w["mass_out"] - w["mass_out"].mean()) ** 2).sum()
    assert slope > 0 and r2 > 0.95, (slope, r2)
    # The settle stage ended below its threshold or at its cap, and KE is small then.
    ke_settled = serial_run.meta["variables"]["settled_ke"][0]
    assert ke_settled < 1e-5


def test_timing_breakdown(serial_run):
    t = serial_run.timings
    assert set(t["phase"]) == {"pair", "neigh", "comm", "output", "other"}
    # 0.01: LIGGGHTS prints each phase's seconds with 6 digits; the sum is the loop time.
    assert t["fraction"].sum() == pytest.approx(1.0, abs=0.01)


def test_thermo_table_matches_log(serial_run):
    log = parse_log_file(Path(serial_run.meta["run_dir"]) / "log.liggghts")
    last = log.thermo.iloc[-1]
    row = serial_run.thermo.iloc[-1]
    assert int(row["step"]) == int(last["step"]) and row["ke"] == last["ke"]
    assert row["time"] == pytest.approx(int(last["step"]) * serial_run.meta["timestep"], rel=1e-12)


def test_rerun_is_skipped(serial_run, tiny):
    run_dir = Path(serial_run.meta["run_dir"])
    stamp = (run_dir / "run.json").stat().st_mtime_ns
    again = run_scene(tiny, "liggghts", out=run_dir.parent, np=1)
    assert again.meta.get("skipped") is True
    assert (run_dir / "run.json").stat().st_mtime_ns == stamp


def test_mpirun_np2(tiny, tmp_path):
    res = run_scene(tiny, "liggghts", out=tmp_path, np=2)
    check_hopper_run(res, tiny)
    assert "mpirun -np 2" in res.meta["command"]
    log = parse_log_file(Path(res.meta["run_dir"]) / "log.liggghts")
    assert (log.runs["procs"] == 2).all()
    # The deck's grid (processors * * 1) cuts the symmetric hopper through its axis, so
    # the settled bed is shared (measured: 105 / 95 beads); LIGGGHTS' own choice cut this
    # tall box across z, and one rank held all 200 (the other 0).  0.7 / 0.3: half the
    # beads, with room for the bed's asymmetry (5 %) several times over.
    settled = log.runs.iloc[dict(log.stages)["open"] - 1]  # the last settle run
    assert settled.atoms == 200
    assert settled.atoms_per_rank_max <= 0.7 * settled.atoms
    assert settled.atoms_per_rank_min >= 0.3 * settled.atoms
    # the run record keeps the balance of the longest run (the discharge)
    apr = res.meta["atoms_per_rank"]
    assert apr["procs"] == 2 and apr["min"] <= apr["max"] and apr["min"] + apr["max"] == apr["atoms"]


def test_engine_error_recorded(tmp_path):
    data = case_dict("tiny_hopper")
    scene = scene_from_dict(data)
    from wrapper import deck as deckmod

    # Break the rendered deck the way a bad template would: LIGGGHTS must refuse it,
    # and the run must be recorded as failed with LIGGGHTS' own error line.
    src = tmp_path / "deck"
    d = deckmod.render_deck(scene)
    d.text = d.text.replace(" vec_side 0. 0. -1.", "")
    d.write(src)
    res = run_deck(src / "in.lgh", out=tmp_path / "runs")
    assert not res.ok
    assert res.meta["error"].startswith("ERROR: Fix massflow/mesh (id outlet): expecting keyword 'vec_side'")
    assert json.loads((Path(res.meta["run_dir"]) / "run.json").read_text())["status"] == "failed"


def endless_case(tmp_path) -> Path:
    path = tmp_path / "endless_hopper.toml"
    path.write_text(to_toml(endless_hopper()))
    return path


def test_timeout_recorded(tmp_path):
    scene = load_scene(endless_case(tmp_path))
    res = run_scene(scene, "liggghts", out=tmp_path, timeout=0.5)
    assert not res.ok and res.meta["error"].startswith("timed out after")
    # A failed run is not skipped on rerun.
    again = run_scene(scene, "liggghts", out=tmp_path, timeout=0.5)
    assert not again.meta.get("skipped")


def test_run_deck_tutorial_packing(tmp_path):
    deck = TUTORIALS / "packing" / "in.packing"
    if not deck.exists():
        pytest.fail("liggghts-doc is not installed (make test installs it)")
    res = run_deck(deck, out=tmp_path)
    assert res.ok, res.meta["error"]
    log_text = (Path(res.meta["run_dir"]) / "log.liggghts").read_text()
    # The tutorial runs 1 + 50000 + 20000 steps; the table's last step is the log's.
    assert int(res.thermo["step"].iloc[-1]) == 70001
    # Pick a thermo row straight from the log text and find it in the table.
    rows = [ln.split() for ln in log_text.splitlines()
            if ln.split() and ln.split()[0] == "52000" and len(ln.split()) == 5]
    assert rows, "row of step 52000 not in the log"
    step, atoms, ke = int(rows[0][0]), int(rows[0][1]), float(rows[0][2])
    row = res.thermo[res.thermo["step"] == step].iloc[0]
    assert int(row["atoms"]) == atoms and row["ke"] == ke
    assert res.meta["timestep"] == 1e-05


def test_cli_run_prints_run_dir_last(tmp_path):
    proc = subprocess.run([*lgh_command(), "run", str(TEST_CASES / "tiny_hopper.toml"),
                           "--out", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    assert Path(last).is_dir() and (Path(last) / "run.json").is_file()


def test_cli_failure_one_line(tmp_path):
    proc = subprocess.run([*lgh_command(), "run", str(endless_case(tmp_path)),
                           "--out", str(tmp_path), "--timeout", "0.5"], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "timed out" in lines[0] and str(tmp_path) in lines[0]


def test_render_dry_run_and_out(tmp_path):
    dry = subprocess.run([*lgh_command(), "render", str(TEST_CASES / "tiny_hopper.toml"), "--dry-run"],
                         capture_output=True, text=True)
    assert dry.returncode == 0 and "pair_style      gran model hertz tangential history" in dry.stdout
    assert not list(tmp_path.iterdir())
    out = subprocess.run([*lgh_command(), "render", str(TEST_CASES / "tiny_hopper.toml"), "-o",
                          str(tmp_path / "deck")], capture_output=True, text=True)
    assert out.returncode == 0
    assert Path(out.stdout.strip().splitlines()[-1]) == tmp_path / "deck" / "in.lgh"
    assert (tmp_path / "deck" / "meshes" / "hopper.stl").is_file()


def test_doctor():
    proc = subprocess.run([*lgh_command(), "doctor"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout
    assert "LIGGGHTS-PUBLIC 3.8.0" in proc.stdout
    assert "no OpenMP granular styles" in proc.stdout
    if (os.cpu_count() or 1) > 1:
        assert re.search(r"cores free now +\d+ workers \d+ %", proc.stdout), proc.stdout
    # the machine's own speed, as lgh scaling and lgh bench record it per round
    assert re.search(r"one core now +\d+ ms for one copy", proc.stdout), proc.stdout
    assert re.search(r"steal since boot \d+\.\d\d %", proc.stdout), proc.stdout
