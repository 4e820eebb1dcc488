"""Batch scripts and sweeps without a scheduler: golden scripts, quoting, Slurm output parsers,
point lists and run directories, dry runs that write nothing."""
from __future__ import annotations

import os
import subprocess

import jinja2
import pandas as pd
import pytest

from helpers import ROOT, TEST_CASES, case_dict, lgh_command, mutate
from make_golden import batch_golden_inputs
from wrapper.batch import BatchPoint, launch_command, render_batch_script
from wrapper.cli import main
from wrapper.deck import _environment
from wrapper.cli.args import parse_int_list
from wrapper.errors import LghError, SchedulerError
from wrapper.jobs import submit
from wrapper.profiles import SlurmProfile
from wrapper.runs import run_dir_for
from wrapper.scene import load_scene, scene_from_dict
from wrapper.slurm import (expand_task_ids, parse_duration, parse_sbatch_parsable, states_from_sacct,
                           states_from_scontrol)
from wrapper.sweep import (SUMMARY_COLUMNS, Outcome, Sweep, grid_points, summary_frame,
                           with_seed, write_summary)

GOLDEN = ROOT / "tests" / "golden" / "batch"
SLURM_DATA = ROOT / "tests" / "data" / "slurm"
PROFILE = SlurmProfile(kind="slurm", partition="debug", time="00:10:00")


@pytest.fixture(scope="module")
def tiny():
    return load_scene(TEST_CASES / "tiny_hopper.toml")


# ------------------------------------------------------------------ scripts
@pytest.mark.parametrize("name", sorted(batch_golden_inputs()))
def test_matches_golden_script(name):
    golden = GOLDEN / name
    assert golden.exists(), f"no golden script {name}: run `make golden` and review it"
    assert batch_golden_inputs()[name] == golden.read_text()


@pytest.mark.parametrize("name", sorted(batch_golden_inputs()))
def test_golden_scripts_are_valid_bash(name):
    proc = subprocess.run(["bash", "-n", str(GOLDEN / name)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_template_is_strict():
    with pytest.raises(jinja2.UndefinedError):
        _environment().get_template("batch/slurm.sh.j2").render(points=[])


def test_launch_commands():
    engine = ("liggghts", "-in", "in.lgh", "-log", "log.liggghts", "-nocite")
    assert launch_command(PROFILE, 1) == engine
    assert launch_command(PROFILE, 4) == ("mpirun", "-np", "4", *engine)
    srun = SlurmProfile(kind="slurm", launcher="srun", srun_mpi="pmix", mpi_args=("--cpu-bind=cores",),
                        liggghts="/opt/liggghts/bin/lmp_auto")
    assert launch_command(srun, 2) == ("srun", "--ntasks", "2", "--mpi=pmix", "--cpu-bind=cores",
                                       "/opt/liggghts/bin/lmp_auto", *engine[1:])


def test_paths_are_quoted_and_directive_paths_refused(tmp_path):
    odd = tmp_path / "it's here"
    text = render_batch_script(PROFILE, "p", [BatchPoint(odd / "a", 1), BatchPoint(odd / "b", 1)],
                               scene_name="s", log_dir=tmp_path / "sweep")
    assert f"RUN_DIR='{tmp_path}/it'\"'\"'s here/a';" in text  # shlex.quote of the quote
    assert subprocess.run(["bash", "-n"], input=text, text=True).returncode == 0
    # A path that must go into an #SBATCH line (read by Slurm, no shell) is refused instead.
    with pytest.raises(LghError, match="goes into an #SBATCH line"):
        render_batch_script(PROFILE, "p", [BatchPoint(odd / "a", 1)], scene_name="s", log_dir=odd / "a")


def test_array_requests_the_largest_point_and_checks_layout(tmp_path):
    text = render_batch_script(PROFILE, "p", [BatchPoint(tmp_path / f"r{n}", n) for n in (1, 2, 4)],
                               scene_name="s", log_dir=tmp_path)
    assert "#SBATCH --ntasks=4\n" in text and "#SBATCH --array=0-2\n" in text
    two_nodes = SlurmProfile(kind="slurm", nodes=2, ntasks_per_node=2)
    with pytest.raises(LghError, match="profile 'p2': np = 1 is fewer ranks than nodes = 2"):
        render_batch_script(two_nodes, "p2", [BatchPoint(tmp_path / "r", 1)], scene_name="s", log_dir=tmp_path)


# ------------------------------------------------------------------ Slurm output (captured, see README)
def test_parse_sbatch():
    assert parse_sbatch_parsable((SLURM_DATA / "sbatch_parsable.txt").read_text()) == "6"
    assert parse_sbatch_parsable("123;cluster2\n") == "123"
    with pytest.raises(SchedulerError):
        parse_sbatch_parsable("sbatch: error: Batch job submission failed: Invalid partition name specified\n")


def test_task_ids_and_durations():
    assert expand_task_ids("3") == [3]
    assert expand_task_ids("0-2") == [0, 1, 2]
    assert expand_task_ids("1,4-6%2") == [1, 4, 5, 6]
    assert expand_task_ids("[0-8:4]") == [0, 4, 8]
    assert parse_duration("00:00:03") == 3.0
    assert parse_duration("1-02:03:04") == 93784.0
    assert parse_duration("05:07") == 307.0
    assert parse_duration("UNLIMITED") is None


def test_scontrol_pending_array_expands_to_tasks():
    states = states_from_scontrol((SLURM_DATA / "array_pending.txt").read_text())
    assert sorted(states) == ["5_0", "5_1", "5_2"]
    assert all(s.state == "PENDING" and s.active and not s.finished for s in states.values())


def test_scontrol_running_array():
    states = states_from_scontrol((SLURM_DATA / "array_running.txt").read_text())
    assert {k: s.state for k, s in states.items()} == {"6_0": "COMPLETED", "6_1": "RUNNING", "6_2": "PENDING"}
    assert states["6_1"].nodes == "vm" and states["6_2"].nodes is None


def test_scontrol_finished_array_and_exit_codes():
    states = states_from_scontrol((SLURM_DATA / "array_finished.txt").read_text())
    assert {k: (s.state, s.exit_code) for k, s in states.items()} == {
        "6_0": ("COMPLETED", 0), "6_1": ("FAILED", 3), "6_2": ("COMPLETED", 0)}
    assert states["6_1"].reason == "NonZeroExitCode"
    assert states["6_0"].elapsed_s == 3.0


def test_scontrol_cancelled_and_single():
    cancelled = states_from_scontrol((SLURM_DATA / "array_cancelled.txt").read_text())
    assert {s.state for s in cancelled.values()} == {"CANCELLED"} and len(cancelled) == 3
    single = states_from_scontrol((SLURM_DATA / "single_completed.txt").read_text())
    assert list(single) == ["4"] and single["4"].state == "COMPLETED" and single["4"].exit_code == 0


def test_sacct_parsable_lines():
    # No real sacct output here: this cluster has no accounting storage (see
    # tests/data/slurm/sacct_disabled.txt).  The lines follow sacct's documented
    # -P format for the fields wrapper.slurm asks for.
    text = "12_0|COMPLETED|0:0|4|node1|None\n12_1|CANCELLED by 0|0:15|2|node1|None\n12_[2-3]|PENDING|0:0|0||Priority\n"
    s = states_from_sacct(text)
    assert {k: v.state for k, v in s.items()} == {"12_0": "COMPLETED", "12_1": "CANCELLED",
                                                  "12_2": "PENDING", "12_3": "PENDING"}
    assert s["12_1"].signal == 15 and s["12_3"].reason == "Priority" and s["12_0"].elapsed_s == 4.0


# ------------------------------------------------------------------ points and sweeps
def test_points_share_run_scene_directories(tiny, tmp_path):
    pts = grid_points(tiny, np=[1, 2])
    assert [p.label for p in pts] == ["np=1", "np=2"]
    for p in pts:
        assert p.locate(tmp_path) == run_dir_for(tiny, {"engine": "liggghts", "np": p.np}, tmp_path)


def test_seeds_change_the_hash_and_only_the_seed(tiny, tmp_path):
    pts = grid_points(tiny, np=[1, 2], seeds=[1, 2, 3])
    assert [p.label for p in pts][:3] == ["np=1,seed=1", "np=2,seed=1", "np=1,seed=2"]
    dirs = {p.locate(tmp_path)[0] for p in pts}
    assert len(dirs) == 6
    a, b = with_seed(tiny, 1), with_seed(tiny, 2)
    da, db = a.model_dump(), b.model_dump()
    assert da["numerics"].pop("seed") == 1 and db["numerics"].pop("seed") == 2
    assert da == db


def test_seed_sweep_refuses_stage_seeds():
    scene = scene_from_dict(mutate(case_dict("tiny_hopper"), "stages.0.seed", 7))
    with pytest.raises(LghError, match=r"stages\[0\].seed = 7 overrides numerics.seed"):
        with_seed(scene, 2)


def test_int_lists():
    assert parse_int_list("1,2, 4", "--np") == [1, 2, 4]
    with pytest.raises(LghError, match="--seeds: expected comma-separated integers"):
        parse_int_list("1,two", "--seeds")
    with pytest.raises(LghError, match="np values must be >= 1"):
        grid_points(load_scene(TEST_CASES / "tiny_hopper.toml"), np=[0])


def test_summary_columns_and_atomic_write(tmp_path):
    rows = [Outcome("np=1,seed=1", {"np": 1, "seed": 1}, tmp_path / "a", "ok", wall_s=1.5),
            Outcome("np=2,seed=1", {"np": 2, "seed": 1}, tmp_path / "b", "failed", error="ERROR: x")]
    frame = summary_frame(rows)
    assert list(frame.columns) == SUMMARY_COLUMNS + ["np", "seed"]
    path = write_summary(rows, tmp_path)
    assert path.read_text().splitlines()[0] == ",".join(SUMMARY_COLUMNS + ["np", "seed"])
    assert [p.name for p in tmp_path.iterdir()] == ["sweep.csv"]  # no temporary file left


def test_sweep_folder_is_stable(tiny, tmp_path):
    a = Sweep(grid_points(tiny, np=[1, 2]), tmp_path)
    b = Sweep(grid_points(tiny, np=[1, 2]), tmp_path)
    c = Sweep(grid_points(tiny, np=[1, 2], seeds=[5]), tmp_path)
    assert a.dir == b.dir != c.dir and a.dir.name.startswith("sweep-tiny_hopper-")


# ------------------------------------------------------------------ dry runs write nothing
def test_submit_dry_run_api_writes_nothing(tiny, tmp_path):
    sub = submit(grid_points(tiny, np=[1, 2]), PROFILE, "test", out=tmp_path / "runs", dry_run=True)
    assert "#SBATCH --array=0-1" in sub.script and sub.job_id is None and sub.script_path is None
    assert not (tmp_path / "runs").exists()


def profiles_file(tmp_path):
    p = tmp_path / "profiles.toml"
    p.write_text('[profiles.c]\nkind = "slurm"\npartition = "debug"\n')
    return p


def test_submit_dry_run_cli(tmp_path):
    proc = subprocess.run([*lgh_command(), "submit", str(TEST_CASES / "tiny_hopper.toml"), "--profile", "c",
                           "--profiles", str(profiles_file(tmp_path)), "--out", str(tmp_path / "runs"),
                           "--dry-run", "--seeds", "1,2"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("#!/bin/bash\n") and "#SBATCH --partition=debug" in proc.stdout
    assert proc.stdout.count("RUN_DIR=") == 2
    assert not (tmp_path / "runs").exists()


def test_submit_refuses_a_local_profile(tmp_path, capsys):
    # In-process main(): the same code as the console script, without its start-up time.
    code = main(["submit", str(TEST_CASES / "tiny_hopper.toml"), "--profile", "local",
                 "--profiles", str(profiles_file(tmp_path)), "--dry-run"])
    assert code == 2
    assert capsys.readouterr().err.strip() == ("lgh: error: profile 'local' is a local profile: run it with "
                                               "'lgh run --profile local' or 'lgh sweep --profile local'")


def test_sweep_refuses_a_slurm_profile(tmp_path, capsys):
    code = main(["sweep", str(TEST_CASES / "tiny_hopper.toml"), "--profile", "c",
                 "--profiles", str(profiles_file(tmp_path))])
    assert code == 2
    assert capsys.readouterr().err.strip() == ("lgh: error: profile 'c' is a slurm profile: use "
                                               "'lgh submit CASE --profile c' (a job array) instead")


def test_sweep_with_one_point_left_is_still_an_array(tiny, tmp_path):
    points = grid_points(tiny, np=[1, 2])
    done_dir, done_hash = points[0].locate(tmp_path)
    done_dir.mkdir(parents=True)
    (done_dir / "run.json").write_text(f'{{"status": "ok", "case_hash": "{done_hash}", "wall_s": 1.0}}')
    sub = submit(points, PROFILE, "test", out=tmp_path, dry_run=True)
    assert [o.skipped for o in sub.outcomes] == [True, False]
    assert "#SBATCH --array=0-0\n" in sub.script and sub.script.count("RUN_DIR=") == 1


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_atomic_writes_take_the_users_umask(tmp_path, mask):
    """mkstemp made every table and run.json private (0600), unreadable to the user's
    group on a shared project directory; they now get what any new file gets."""
    import stat

    from wrapper.result import write_csv_atomic, write_json_atomic

    old = os.umask(mask)
    try:
        write_json_atomic({"a": 1}, tmp_path / "run.json")
        write_csv_atomic(pd.DataFrame({"x": [1]}), tmp_path / "t.csv")
        (tmp_path / "plain.txt").write_text("x")  # what the umask gives any file
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
    assert modes == {"run.json": 0o666 & ~mask, "t.csv": 0o666 & ~mask, "plain.txt": 0o666 & ~mask}
