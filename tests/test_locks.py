"""A run directory has one writer: a second run of the same scene into the same folder,
started while the first still runs, is refused and names the first; it wipes nothing.
And it says how its run ended: an interrupted run is recorded as failed, on either
engine and under ``lgh compare --jobs`` too, where lgh records a run whose own process
was killed; one whose process was killed outright is shown as interrupted by ``lgh status``."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from helpers import endless_hopper, lgh_command, to_toml
from wrapper.errors import LghError
from wrapper.locks import claimed, lock_path
from wrapper.runs import run_dir_for
from wrapper.scene import scene_from_dict


def test_a_held_claim_refuses_a_second_writer(tmp_path):
    folder = tmp_path / "runs" / "a-run"
    with claimed(folder, what="this run"):
        with pytest.raises(LghError, match=f"a-run: this run is being written by pid {os.getpid()} "):
            with claimed(folder, what="this run"):
                pass


def test_a_claim_is_free_again_once_released(tmp_path):
    folder = tmp_path / "runs" / "a-run"
    with claimed(folder):
        pass
    with claimed(folder):  # the same process, again: no stale claim
        assert "pid %d" % os.getpid() in lock_path(folder).read_text()


@pytest.mark.liggghts
def test_second_run_of_a_running_scene_is_refused_and_wipes_nothing(tmp_path):
    case = tmp_path / "endless.toml"
    case.write_text(to_toml(endless_hopper()))
    out = tmp_path / "runs"
    run_dir, _ = run_dir_for(scene_from_dict(endless_hopper()), {"engine": "liggghts", "np": 1}, out)
    cmd = lgh_command() + ["run", str(case), "--engine", "liggghts", "--out", str(out)]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
    try:
        # wait until LIGGGHTS writes its log in the run directory (the settle runs 30 s)
        log = run_dir / "log.liggghts"
        deadline = time.monotonic() + 60
        while not (log.is_file() and log.stat().st_size > 0):
            assert first.poll() is None, "the first run ended early"
            assert time.monotonic() < deadline, "the first run never started LIGGGHTS"
            time.sleep(0.2)
        second = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert second.returncode != 0
        assert str(run_dir) in second.stderr and f"pid {first.pid}" in second.stderr, second.stderr
        assert "being written by" in second.stderr, second.stderr
        # the first run's directory is still its own, and it still runs
        assert first.poll() is None
        assert json.loads((run_dir / "run.json").read_text())["status"] == "running"
        assert log.is_file()
        shown = subprocess.run(lgh_command() + ["status", str(out)], capture_output=True, text=True,
                               check=True).stdout
        assert shown.startswith("running ") and f"(pid {first.pid} on " in shown, shown
    finally:
        os.killpg(first.pid, signal.SIGKILL)  # as a batch system's kill would end it
        first.wait(timeout=30)
    # run.json still says running; no process holds it: lgh status says so
    shown = subprocess.run(lgh_command() + ["status", str(out)], capture_output=True, text=True,
                           check=True).stdout
    assert shown.startswith("interrupted ") and "no process runs it" in shown, shown
    assert shown.splitlines()[-1] == "1 interrupted", shown
    # a killed holder leaves no claim behind: the next writer gets it at once
    with claimed(run_dir):
        pass


def test_a_run_waiting_for_its_slurm_job_is_not_run_locally(tmp_path):
    # lgh submit writes the run directory with status "submitted"; its job writes there on
    # a node, holding no claim here.  A local run of the same scene would wipe it.
    from wrapper.runs import run_scene, start_run_dir

    scene = scene_from_dict(endless_hopper())
    out = tmp_path / "runs"
    run_dir, _, _ = start_run_dir(scene, {"engine": "liggghts", "np": 1}, out, status="submitted",
                                  extra={"job_id": "4242"})
    (run_dir / "in.lgh").write_text("# the job's deck\n")
    with pytest.raises(LghError, match="already submitted as Slurm job 4242 and not collected"):
        run_scene(scene, "liggghts", out=out)
    assert (run_dir / "in.lgh").read_text() == "# the job's deck\n"


def _wait_stepping(run_dirs, proc, deadline_s=300):
    # until every run has written two particle dumps: its engine is stepping (an interrupt
    # while numba loads its kernels can be lost in llvmlite's callback: not what is tested)
    deadline = time.monotonic() + deadline_s
    while True:
        dirs = run_dirs()
        if dirs and all(len(list((d / "post").glob("*"))) >= 2 for d in dirs):
            return
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, dirs
        time.sleep(0.1)


def _start_endless_lgh(tmp_path, command, *options):
    """``lgh <command> CASE <options> --out OUT`` on the endless hopper (a dump every ~430
    steps), SIGINT as a terminal's lgh has it; returns (the process, OUT).  A test run in
    the background (`make test &`, CI) inherits SIGINT ignored, and Python then never turns
    it into KeyboardInterrupt."""
    case = tmp_path / "endless.toml"
    data = endless_hopper()
    data["measure"]["dump_interval"] = 0.005  # s: a dump every ~430 steps
    case.write_text(to_toml(data))
    out = tmp_path / "out"
    proc = subprocess.Popen(lgh_command() + [command, str(case), *options, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, out


def _run_dirs(folder, want):
    """The run directories in ``folder`` once there are ``want`` of them, else []."""
    found = sorted(d for d in folder.glob("*") if d.is_dir()) if folder.is_dir() else []
    return found if len(found) == want else []


@pytest.mark.liggghts
@pytest.mark.parametrize("jobs", [None, 2])
def test_an_interrupted_run_is_recorded_as_failed(jobs, tmp_path):
    # None: lgh run on the reference solver (which left run.json "running" before);
    # 2: lgh compare --jobs 2, whose runs go in processes of their own: lgh hands the
    # interrupt on to both, and the second seed's runs never start
    if jobs is None:
        proc, out = _start_endless_lgh(tmp_path, "run", "--engine", "reference", "--threads", "1")
        want = 1
    else:
        proc, out = _start_endless_lgh(tmp_path, "compare", "--seeds", "1,2", "--jobs", "2")
        want = 2
        out = out / "runs"
    try:
        _wait_stepping(lambda: _run_dirs(out, want), proc)
        proc.send_signal(signal.SIGINT)  # to lgh alone, as `kill -INT` does
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "lgh: interrupted; the run is recorded as failed", err
    metas = {d.name: json.loads((d / "run.json").read_text()) for d in sorted(out.iterdir()) if d.is_dir()}
    assert len(metas) == want  # nothing started after the interrupt
    for name, meta in metas.items():
        assert meta["status"] == "failed", (name, meta["status"], meta.get("error"), err[-4000:])
        assert meta["error"].startswith("interrupted by the user"), (name, meta["error"])


@pytest.mark.liggghts
def test_a_run_whose_process_is_killed_under_compare_jobs_is_recorded_as_failed(tmp_path):
    # a run's own process killed outright (the kernel's out-of-memory killer, a kill -9)
    # records nothing: lgh compare --jobs records it as failed, with how its process ended,
    # says so at once, starts no further run; an interrupt then ends the run under way
    proc, out = _start_endless_lgh(tmp_path, "compare", "--seeds", "1,2", "--jobs", "2")
    runs = out / "runs"
    try:
        _wait_stepping(lambda: _run_dirs(runs, 2), proc)
        ref = next(d for d in _run_dirs(runs, 2) if "-reference-" in d.name)
        pid = int(lock_path(ref).read_text().split()[1])  # the claim names the run's process
        assert pid != proc.pid
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 60  # lgh hears of it within its next wait (< 1 s here)
        while json.loads((ref / "run.json").read_text())["status"] == "running":
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        said, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    lost = "its process ended (killed by SIGKILL) before it recorded the run"
    meta = json.loads((ref / "run.json").read_text())
    assert (meta["status"], meta["error"]) == ("failed", lost), meta
    assert f"seed 1 reference: {lost}" in said.splitlines(), said
    assert proc.returncode == 130, err
    dirs = _run_dirs(runs, 2)
    assert dirs  # no seed-2 run started
    other = json.loads(next(d for d in dirs if d != ref).joinpath("run.json").read_text())
    assert other["status"] == "failed" and other["error"].startswith("interrupted by the user"), other
