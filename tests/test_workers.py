"""Counts and lists on the command line: refused before anything runs when they are not
what the option takes, and worker counts above the core count honoured (oversubscribed, with
a warning)."""
from __future__ import annotations

import json
import os
import subprocess

import numba
import pytest

from helpers import TEST_CASES, lgh_command, mini_hopper, to_toml
from wrapper.errors import LghError
from wrapper.workers import allow_threads

TINY = str(TEST_CASES / "tiny_hopper.toml")


@pytest.mark.parametrize("args, option", [
    (["run", TINY, "--engine", "reference", "--threads", "0"], "--threads"),
    (["run", TINY, "--np", "-2"], "--np"),
    (["scaling", TINY, "--threads", "1,two"], "--threads"),
    (["scaling", TINY, "--np", "1,0"], "--np"),
    (["bench", "--workers", "0,1"], "--workers"),
    (["compare", TINY, "--threads", "1.5"], "--threads"),
    (["sweep", TINY, "--np", "0"], "--np"),
    (["submit", TINY, "--np", "2,-1"], "--np"),
    (["run-deck", "in.x", "--np", "0"], "--np"),
    (["bench", "--sizes", "10k"], "--sizes"),
    (["bench", "--repeats", "0"], "--repeats"),
    (["scaling", TINY, "--repeats", "0"], "--repeats"),
    (["scaling", TINY, "--steps", "0"], "--steps"),
])
def test_bad_counts_are_refused_before_anything_runs(tmp_path, args, option):
    """Before, --sizes 10k and --repeats 0 ended in tracebacks (--repeats 0 after the settled
    bed was made), --steps 0 in a scene error that named no option."""
    out = tmp_path / "out"
    p = subprocess.run(lgh_command() + args + ["--out", str(out)], capture_output=True, text=True,
                       cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert f"argument {option}" in p.stderr and "whole number >= 1" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    assert not out.exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("args, message", [
    (["compare", TINY, "--seeds", "1,a"], "--seeds: expected comma-separated integers"),
    (["beverloo", TINY, "--orifices", "0.01,big"], "--orifices: expected comma-separated numbers"),
    (["diefill", TINY, "--speeds", "-0.1"], "--speeds: values must be positive numbers"),
    (["verify", "--tests", "one"], "--tests: expected comma-separated integers"),
    (["bench", "--strategies", "owner,fast"], "--strategies: unknown strategy 'fast'"),
])
def test_bad_lists_are_one_clear_line(tmp_path, args, message):
    p = subprocess.run(lgh_command() + args + ["--out", str(tmp_path / "out")], capture_output=True,
                       text=True, cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert f"lgh: error: {message}" in p.stderr, p.stderr
    assert not (tmp_path / "out").exists()


def test_more_threads_than_cores_run_oversubscribed_with_a_warning(tmp_path):
    """Before, numba's limit (the core count) made this a traceback from inside the solver."""
    threads = (os.cpu_count() or 1) + 1
    case = tmp_path / "mini.toml"
    case.write_text(to_toml(mini_hopper()))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    p = subprocess.run(lgh_command() + ["run", str(case), "--engine", "reference", "--threads", str(threads),
                                        "--out", str(tmp_path / "runs")],
                       capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    assert "oversubscribed" in p.stderr, p.stderr
    run_dir = p.stdout.strip().splitlines()[-1]
    meta = json.loads((tmp_path / "runs" / os.path.basename(run_dir) / "run.json").read_text())
    assert meta["status"] == "ok" and meta["workers"] == threads
    assert any("oversubscribed" in w for w in meta["warnings"]), meta["warnings"]


def test_a_lower_numba_limit_set_by_the_user_is_an_error(tmp_path):
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    p = subprocess.run(lgh_command() + ["run", TINY, "--engine", "reference", "--threads", "2",
                                        "--out", str(tmp_path / "runs")],
                       capture_output=True, text=True, env=env)
    assert p.returncode == 2  # the CLI's status for an error it explains in one line
    assert "NUMBA_NUM_THREADS=1 allows at most 1" in p.stderr, p.stderr
    assert not (tmp_path / "runs").exists()


def test_once_numba_started_its_limit_is_fixed():
    limit = numba.config.NUMBA_NUM_THREADS
    allow_threads(limit)  # within the limit: nothing to do
    with pytest.raises(LghError, match=f"at most {limit} in this process; set NUMBA_NUM_THREADS={limit + 1}"):
        allow_threads(limit + 1, "--threads")


@pytest.mark.liggghts
def test_more_ranks_than_cores_run_oversubscribed_with_a_warning(tmp_path):
    """As with threads (above): mpirun gets --oversubscribe, and the run says its ranks
    shared cores.  The deck's own deprecation warning (runs.DECK_WARNINGS) is in the
    engine's log, but is not one of the run's warnings."""
    ranks = (os.cpu_count() or 1) + 1
    case = tmp_path / "mini.toml"
    case.write_text(to_toml(mini_hopper()))
    p = subprocess.run(lgh_command() + ["run", str(case), "--np", str(ranks),
                                        "--out", str(tmp_path / "runs")],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert f"{ranks} ranks on {ranks - 1} cores" in p.stderr, p.stderr
    assert "thermo_temp" not in p.stderr, p.stderr
    run_dir = tmp_path / "runs" / os.path.basename(p.stdout.strip().splitlines()[-1])
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["status"] == "ok" and meta["workers"] == ranks
    assert "--oversubscribe" in meta["command"]
    assert [w for w in meta["warnings"] if "oversubscribe" in w], meta["warnings"]
    assert not [w for w in meta["warnings"] if "thermo_temp" in w], meta["warnings"]
    assert "Changing thermo_temp compute object" in (run_dir / "log.liggghts").read_text()
