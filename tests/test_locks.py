"""A run directory has one writer: a second run of the same scene into the same folder,
started while the first still runs, is refused and names the first; it wipes nothing."""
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
