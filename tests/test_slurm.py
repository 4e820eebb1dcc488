"""lgh submit / status / collect against a real one-node Slurm on localhost.

The cluster (munged, slurmctld, slurmd from Debian's slurm-wlm) is started by a
module fixture in a temporary folder and stopped at the end (tests/slurm_cluster.py).
These tests skip only where Slurm is not installed and we are not root to
install it; as root (CI), a missing Slurm is a failure: `make engine` installs it.
"""
from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from helpers import lgh_command, mini_hopper, to_toml
from slurm_cluster import PARTITION, SlurmCluster, missing_programs
from wrapper.batch import BatchPoint, render_batch_script
from wrapper.errors import LghError, SchedulerError
from wrapper.jobs import collect, status, submit
from wrapper.logparse import parse_log_file
from wrapper.profiles import SlurmProfile
from wrapper.result import Result
from wrapper.runs import run_dir_for, run_scene
from wrapper.scene import load_scene
from wrapper.slurm import Slurm
from wrapper.sweep import Sweep, grid_points, run_local

pytestmark = [pytest.mark.slurm, pytest.mark.liggghts]
# A tiny job needs ~1 s to be scheduled and ~1-3 s of LIGGGHTS on a loaded,
# shared 2-core machine; 45 s bounds the wait without hiding a hung job.
JOB_TIMEOUT_S = 45.0
PROFILE = SlurmProfile(kind="slurm", partition=PARTITION, time="00:05:00")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    missing = missing_programs()
    if missing:
        if os.geteuid() != 0:
            pytest.skip(f"Slurm is not installed ({', '.join(missing)} missing) and this is not root: "
                        "apt-get install -y slurm-wlm munge, or run make engine as root")
        pytest.fail(f"Slurm is not installed ({', '.join(missing)} missing): run 'make engine' "
                    "(installs slurm-wlm and munge when missing, as root)")
    c = SlurmCluster(tmp_path_factory.mktemp("slurm"))
    old = os.environ.get("SLURM_CONF")
    try:
        c.start()
    except RuntimeError as err:
        c.stop()
        pytest.fail(f"one-node Slurm did not start: {err}")
    os.environ["SLURM_CONF"] = str(c.conf)
    yield c
    c.stop()
    if old is None:
        os.environ.pop("SLURM_CONF", None)
    else:
        os.environ["SLURM_CONF"] = old


@pytest.fixture(scope="module")
def mini_case(tmp_path_factory):
    path = tmp_path_factory.mktemp("case") / "mini_hopper.toml"
    path.write_text(to_toml(mini_hopper()))
    return path


@pytest.fixture()
def profiles(tmp_path):
    p = tmp_path / "profiles.toml"
    p.write_text(f'[profiles.test]\nkind = "slurm"\npartition = "{PARTITION}"\ntime = "00:05:00"\n'
                 '[profiles.later]\nkind = "slurm"\n'
                 f'partition = "{PARTITION}"\nextra_sbatch = ["--begin=now+600"]\n')
    return p


def wait_collected(path: Path, timeout: float = JOB_TIMEOUT_S):
    deadline = time.monotonic() + timeout
    while True:
        rows, summary = collect(path)
        if all(r.status != "submitted" for r in rows):
            return rows, summary
        if time.monotonic() > deadline:
            pytest.fail(f"jobs not finished after {timeout:.0f} s: {[(r.job_id, r.slurm_state) for r in rows]}")
        time.sleep(0.5)


def test_slurmd_sees_this_machine(cluster):
    proc = subprocess.run(["slurmd", "-C"], capture_output=True, text=True)
    assert proc.returncode == 0 and f"CPUs={cluster.cpus} " in proc.stdout


def test_sbatch_accepts_our_directives(cluster, tmp_path):
    # sbatch parses every #SBATCH line here without running anything.
    text = render_batch_script(PROFILE, "test", [BatchPoint(tmp_path / "a", 1), BatchPoint(tmp_path / "b", 2)],
                               scene_name="t", log_dir=tmp_path)
    (tmp_path / "job.sh").write_text(text)
    answer = Slurm().submit(tmp_path / "job.sh", test_only=True)
    assert "to start at" in answer, answer


def test_submit_status_collect_one_run(cluster, mini_case, profiles, tmp_path):
    out = tmp_path / "runs"
    proc = subprocess.run([*lgh_command(), "submit", str(mini_case), "--profile", "test", "--profiles",
                           str(profiles), "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    run_dir = Path(proc.stdout.strip().splitlines()[-1])
    scene = load_scene(mini_case)
    # Exactly the directory run_scene would use for this scene on one rank.
    assert run_dir == run_dir_for(scene, {"engine": "liggghts", "np": 1}, out)[0]
    meta = json.loads((run_dir / "run.json").read_text())
    job = json.loads((run_dir / "job.json").read_text())
    assert meta["status"] == "submitted" and meta["job_id"] == job["job_id"]
    assert job["job_id"].isdigit() and job["command"][0] == "liggghts"
    st = subprocess.run([*lgh_command(), "status", str(out)], capture_output=True, text=True)
    assert st.returncode == 0 and st.stdout.split()[0] == "submitted", st.stdout

    rows, _ = wait_collected(out)
    assert [(r.status, r.slurm_state) for r in rows] == [("ok", "COMPLETED")], rows[0].error
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["status"] == "ok" and meta["error"] is None
    assert meta["engine_version"] == "3.8.0" and meta["exit_code"] == 0 and meta["workers"] == 1
    assert meta["loop_s"] > 0 and meta["wall_s"] >= meta["loop_s"]
    for f in ("scene.json", "in.lgh", "meshes/hopper.stl", "log.liggghts", "thermo.csv",
              "discharge.csv", "timings.csv", "engine_exit.json", f"slurm-{job['job_id']}.out"):
        assert (run_dir / f).is_file(), f
    # The same files as a local run of the same scene, byte for byte where the engine plays no part.
    local = run_scene(scene, "liggghts", out=tmp_path / "local", np=1)
    local_dir = Path(local.meta["run_dir"])
    assert local_dir.name == run_dir.name
    for f in ("scene.json", "in.lgh", "meshes/hopper.stl"):
        assert (local_dir / f).read_bytes() == (run_dir / f).read_bytes(), f
    # Deterministic engine, same deck, one rank: the same thermo table, exactly, but for
    # the CPU-time column.
    batch, here = Result.read(run_dir), Result.read(local_dir)
    assert "cpu" in batch.thermo and len(batch.thermo) > 10
    assert batch.thermo.drop(columns="cpu").equals(here.thermo.drop(columns="cpu"))
    assert batch.discharge.equals(here.discharge)
    # A second collect changes nothing; status reads run.json only.
    stamp = (run_dir / "run.json").stat().st_mtime_ns
    collect(out)
    assert (run_dir / "run.json").stat().st_mtime_ns == stamp
    # Submitting it again is skipped: it finished ok.
    again = submit(grid_points(scene, np=[1]), PROFILE, "test", out=out)
    assert again.job_id is None and again.outcomes[0].skipped


def test_job_array_of_two_points(cluster, mini_case, profiles, tmp_path):
    out = tmp_path / "runs"
    proc = subprocess.run([*lgh_command(), "submit", str(mini_case), "--profile", "test", "--profiles",
                           str(profiles), "--out", str(out), "--np", "1,2"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    sweep_dir = Path(proc.stdout.strip().splitlines()[-1])
    manifest = json.loads((sweep_dir / "sweep.json").read_text())
    assert [p["point"] for p in manifest["points"]] == ["np=1", "np=2"]
    job_ids = [json.loads((Path(p["run_dir"]) / "job.json").read_text())["job_id"] for p in manifest["points"]]
    base = job_ids[0].split("_")[0]
    assert job_ids == [f"{base}_0", f"{base}_1"]
    assert "#SBATCH --array=0-1" in (sweep_dir / "job.sh").read_text()

    proc = subprocess.run([*lgh_command(), "collect", str(sweep_dir), "--wait", str(JOB_TIMEOUT_S)],
                          capture_output=True, text=True, timeout=JOB_TIMEOUT_S + 30)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert [ln.split()[:3] for ln in lines[:2]] == [["ok", "COMPLETED", j] for j in job_ids], lines
    assert lines[-1] == str(sweep_dir / "sweep.csv")
    table = pd.read_csv(sweep_dir / "sweep.csv")
    assert list(table["status"]) == ["ok", "ok"] and list(table["np"]) == [1, 2]
    assert list(table["job_id"]) == job_ids
    logs = [parse_log_file(Path(d) / "log.liggghts") for d in table["run_dir"]]
    assert [set(log.runs["procs"]) for log in logs] == [{1}, {2}]
    # The np=2 point ran under mpirun inside the allocation.
    two = json.loads((Path(table["run_dir"][1]) / "run.json").read_text())
    assert two["command"].startswith("mpirun -np 2 liggghts") and two["workers"] == 2
    # The array's points are the run directories a local sweep would use: it skips both.
    outcomes = run_local(Sweep(grid_points(load_scene(mini_case), np=[1, 2]), out))
    assert [o.skipped for o in outcomes] == [True, True]


def test_cancelled_job_is_collected_as_failed(cluster, mini_case, profiles, tmp_path):
    scene = load_scene(mini_case)
    prof = SlurmProfile(kind="slurm", partition=PARTITION, extra_sbatch=("--begin=now+600",))
    sub = submit(grid_points(scene, np=[1]), prof, "later", out=tmp_path)
    run_dir = sub.outcomes[0].run_dir
    rows = status(tmp_path)
    assert rows[0].slurm_state == "PENDING"
    # An uncollected job is not submitted twice.
    with pytest.raises(LghError, match=f"already submitted as Slurm job {sub.job_id} and not collected"):
        submit(grid_points(scene, np=[1]), prof, "later", out=tmp_path)
    Slurm().cancel(sub.job_id)
    rows, _ = wait_collected(tmp_path)
    assert rows[0].status == "failed" and rows[0].slurm_state == "CANCELLED"
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["status"] == "failed"
    assert meta["error"].startswith(f"Slurm job {sub.job_id} ended CANCELLED")


def test_engine_error_line_comes_back(cluster, mini_case, tmp_path):
    scene = load_scene(mini_case)
    prof = SlurmProfile(kind="slurm", partition=PARTITION, extra_sbatch=("--begin=now+600",))
    sub = submit(grid_points(scene, np=[1]), prof, "later", out=tmp_path)
    run_dir = sub.outcomes[0].run_dir
    # While the job waits for its begin time, break the deck the way a bad template
    # would, then let it start: LIGGGHTS must refuse it under Slurm too.
    deck = run_dir / "in.lgh"
    deck.write_text(deck.read_text().replace(" vec_side 0. 0. -1.", ""))
    subprocess.run(["scontrol", "update", f"JobId={sub.job_id}", "StartTime=now"], check=True)
    rows, _ = wait_collected(tmp_path)
    assert rows[0].status == "failed" and rows[0].slurm_state == "FAILED"
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["error"].startswith("ERROR: Fix massflow/mesh (id outlet): expecting keyword 'vec_side'")
    assert meta["exit_code"] != 0


def test_an_unreachable_controller_is_an_error_not_a_lost_job(cluster, tmp_path):
    # "Could not ask" must never read as "Slurm forgot the job" (collect would mark it failed).
    # The test cluster's config with the controller on port 1, where nothing listens.
    # MessageTimeout=1 s: the refusal comes at once, but keep scontrol from retrying long.
    conf = tmp_path / "dead.conf"
    text = "".join(line if not line.startswith("SlurmctldPort=") else "SlurmctldPort=1\n"
                   for line in cluster.conf.read_text().splitlines(keepends=True))
    conf.write_text(text + "MessageTimeout=1\n")
    with pytest.raises(SchedulerError, match="scontrol failed .*Unable to contact slurm controller"):
        Slurm(env={**os.environ, "SLURM_CONF": str(conf)}).query(["1"])
