"""Local sweeps with the real engine: failures recorded, reruns skip, kills resume.

The scene is tiny_hopper cut down (100 beads, 0.04 s settle and discharge):
about 0.6 s of LIGGGHTS per point, so a sweep of three points and its
interruption fit in a few seconds.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from helpers import lgh_command, mini_hopper, to_toml
from wrapper.cli import main
from wrapper.errors import Interrupted
from wrapper.profiles import LocalProfile
from wrapper.scene import load_scene
from wrapper.sweep import Sweep, grid_points, run_local

pytestmark = pytest.mark.liggghts
# A point takes ~0.6 s of engine time plus ~2 s of CLI start-up on a shared
# 2-core machine; 40 s is the bound for one to finish even under heavy load.
POINT_TIMEOUT_S = 40.0


@pytest.fixture(scope="module")
def mini_case(tmp_path_factory):
    path = tmp_path_factory.mktemp("case") / "mini_hopper.toml"
    path.write_text(to_toml(mini_hopper()))
    return path


def read_summary(sweep_dir: Path) -> pd.DataFrame:
    return pd.read_csv(sweep_dir / "sweep.csv", keep_default_na=False)


def run_json(run_dir) -> dict:
    return json.loads((Path(run_dir) / "run.json").read_text())


def test_failed_point_is_recorded_and_the_rest_go_on(mini_case, tmp_path):
    scene = load_scene(mini_case)
    # An option mpirun does not know makes the np=2 point fail for real; np=1 runs
    # without mpirun, so it must still finish ok after the failure.
    bad = LocalProfile(kind="local", mpi_args=("--no-such-option",))
    sweep = Sweep(grid_points(scene, np=[2, 1]), tmp_path)
    seen = []
    outcomes = run_local(sweep, mpi_args=bad.mpirun_args(), on_point=lambda i, o: seen.append(i))
    assert seen == [0, 1]
    assert [o.status for o in outcomes] == ["failed", "ok"]
    assert outcomes[0].error.startswith("exit code 1: ")
    assert outcomes[0].error.endswith('mpirun: Error: unknown option "--no-such-option"')
    assert run_json(outcomes[0].run_dir)["status"] == "failed"
    table = read_summary(sweep.dir)
    assert list(table["status"]) == ["failed", "ok"] and list(table["np"]) == [2, 1]
    assert table.loc[0, "error"] == outcomes[0].error
    assert float(table.loc[1, "wall_s"]) > 0
    # A rerun skips the point that finished ok and tries the failed one again.
    stamp = (outcomes[1].run_dir / "run.json").stat().st_mtime_ns
    again = run_local(sweep, mpi_args=())
    assert [o.status for o in again] == ["ok", "ok"]
    assert [o.skipped for o in again] == [False, True]
    assert (outcomes[1].run_dir / "run.json").stat().st_mtime_ns == stamp
    assert list(read_summary(sweep.dir)["skipped"]) == [False, True]


def start_sweep(mini_case, out: Path) -> subprocess.Popen:
    return subprocess.Popen([*lgh_command(), "sweep", str(mini_case), "--seeds", "1,2,3", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_point_ok(proc: subprocess.Popen, out: Path, index: int) -> tuple[Path, pd.DataFrame]:
    """Poll sweep.csv until point ``index`` is ok; returns (sweep dir, table)."""
    deadline = time.monotonic() + POINT_TIMEOUT_S
    while time.monotonic() < deadline:
        sweeps = list(out.glob("sweep-*/sweep.csv"))
        if sweeps:
            table = read_summary(sweeps[0].parent)  # never half-written: atomic rename
            if table.loc[index, "status"] == "ok":
                return sweeps[0].parent, table
        if proc.poll() is not None:
            pytest.fail(f"sweep ended early ({proc.returncode}): {proc.stderr.read()}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"point {index} not ok within {POINT_TIMEOUT_S} s")


def wait_point_running(proc: subprocess.Popen, sweep_dir: Path, index: int) -> None:
    """Poll until point ``index``'s run.json says running (its run has started)."""
    run_dir = Path(read_summary(sweep_dir).loc[index, "run_dir"])
    deadline = time.monotonic() + POINT_TIMEOUT_S
    while time.monotonic() < deadline:
        try:
            if run_json(run_dir)["status"] == "running":
                return
        except (OSError, ValueError):
            pass  # not written yet
        if proc.poll() is not None:
            pytest.fail(f"sweep ended early ({proc.returncode}): {proc.stderr.read()}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail(f"point {index} not running within {POINT_TIMEOUT_S} s")


def engines_in(folder: Path) -> list[int]:
    """Pids of processes whose working directory is under ``folder`` (orphaned engines)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                if str(proc.joinpath("cwd").resolve()).startswith(str(folder)):
                    pids.append(int(proc.name))
            except OSError:
                pass
    return pids


def test_killed_sweep_resumes_without_redoing_finished_points(mini_case, tmp_path):
    # 1. SIGTERM once the first point is ok and the second has started: the point in
    #    progress is stopped and recorded as interrupted, the rest stay pending, lgh
    #    exits 130.  (A signal between two points is the next test.)
    proc = start_sweep(mini_case, tmp_path)
    sweep_dir, _ = wait_point_ok(proc, tmp_path, 0)
    wait_point_running(proc, sweep_dir, 1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=POINT_TIMEOUT_S)
    table = read_summary(sweep_dir)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "lgh: interrupted; the run is recorded as failed"
    assert list(table["status"]) == ["ok", "failed", "pending"]
    assert table.loc[1, "error"] == "interrupted by the user (killed)"
    assert run_json(table.loc[1, "run_dir"])["status"] == "failed"
    first = Path(table.loc[0, "run_dir"])
    stamp = (first / "run.json").stat().st_mtime_ns

    # 2. Rerun, and SIGKILL it (no chance to clean up) once the second point is ok.
    proc = start_sweep(mini_case, tmp_path)
    _, table = wait_point_ok(proc, tmp_path, 1)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert bool(table.loc[0, "skipped"]) and not bool(table.loc[1, "skipped"])
    # The engine of a point in progress dies with lgh (PR_SET_PDEATHSIG) instead of
    # writing on into a directory the resumed sweep will recreate.  5 s: SIGTERM ends
    # LIGGGHTS at once; the bound only covers a loaded machine.
    deadline = time.monotonic() + 5
    while engines_in(tmp_path) and time.monotonic() < deadline:
        time.sleep(0.1)
    leftover = engines_in(tmp_path)
    for pid in leftover:  # ours: do not leave them running even when the check fails
        os.kill(pid, signal.SIGKILL)
    assert not leftover, "an engine outlived the killed sweep"
    second = Path(table.loc[1, "run_dir"])
    stamp2 = (second / "run.json").stat().st_mtime_ns

    # 3. Resume: the two finished points are skipped, untouched; the third runs.
    done = subprocess.run([*lgh_command(), "sweep", str(mini_case), "--seeds", "1,2,3", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=3 * POINT_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines[0].startswith("[1/3] np=1,seed=1: skipped (finished ok before)")
    assert lines[1].startswith("[2/3] np=1,seed=2: skipped (finished ok before)")
    assert lines[2].startswith("[3/3] np=1,seed=3: ok (")
    assert lines[-1] == str(sweep_dir / "sweep.csv")
    assert (first / "run.json").stat().st_mtime_ns == stamp
    assert (second / "run.json").stat().st_mtime_ns == stamp2
    final = read_summary(sweep_dir)
    assert list(final["status"]) == ["ok"] * 3
    assert list(final["skipped"]) == [True, True, False]
    assert list(final["seed"]) == [1, 2, 3]
    assert len(set(final["run_dir"])) == 3
    assert all(run_json(d)["status"] == "ok" for d in final["run_dir"])


def test_interrupt_between_points_records_nothing_as_failed(mini_case, tmp_path):
    # Ctrl-C after point 1 is written and before point 2 starts: nothing was running,
    # so no point may be called failed; the finished one is kept, the other is pending.
    scene = load_scene(mini_case)
    sweep = Sweep(grid_points(scene, seeds=[1, 2]), tmp_path)

    def interrupt(i, outcome):
        raise KeyboardInterrupt

    with pytest.raises(Interrupted, match="between two points"):
        run_local(sweep, on_point=interrupt)
    table = read_summary(sweep.dir)
    assert list(table["status"]) == ["ok", "pending"]
    assert not Path(table.loc[1, "run_dir"], "run.json").exists()


def test_dry_run_writes_nothing(mini_case, tmp_path):
    proc = subprocess.run([*lgh_command(), "sweep", str(mini_case), "--np", "1,2", "--seeds", "4",
                           "--out", str(tmp_path / "runs"), "--dry-run"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0].startswith("[1/2] np=1,seed=4: would run: ")
    assert not (tmp_path / "runs").exists()


def test_run_with_a_local_profile_hostfile_and_binding(mini_case, tmp_path):
    # A hostfile naming only this machine exercises the across-hosts path of mpirun
    # without ssh; the profile's np applies when --np is not given.
    (tmp_path / "hosts.txt").write_text("localhost slots=2\n")
    prof = tmp_path / "profiles.toml"
    prof.write_text('[profiles.pair]\nkind = "local"\nnp = 2\nhostfile = "hosts.txt"\nbind_to = "core"\n')
    proc = subprocess.run([*lgh_command(), "run", str(mini_case), "--profile", "pair", "--profiles", str(prof),
                           "--out", str(tmp_path / "runs")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    meta = run_json(proc.stdout.strip().splitlines()[-1])
    assert meta["status"] == "ok" and meta["workers"] == 2
    assert f"mpirun -np 2 --hostfile {tmp_path / 'hosts.txt'} --bind-to core " in meta["command"]
    assert meta["settings"] == {"engine": "liggghts", "np": 2}  # where it ran is not in the hash


def test_run_refuses_a_slurm_profile(mini_case, tmp_path, capsys):
    prof = tmp_path / "profiles.toml"
    prof.write_text('[profiles.c]\nkind = "slurm"\n')
    # In-process main(): the same code as the console script, without its start-up time.
    assert main(["run", str(mini_case), "--profile", "c", "--profiles", str(prof)]) == 2
    assert capsys.readouterr().err.strip() == ("lgh: error: profile 'c' is a slurm profile: "
                                               "use 'lgh submit CASE --profile c'")
