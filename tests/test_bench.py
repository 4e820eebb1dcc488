"""`lgh bench` end to end, as a user runs it, with both real engines on a 500-sphere bed.

One repeat, one worker, 200 timed steps: what is checked is the benchmark's bookkeeping
(a row per point, finished runs with no error text, rates from the runs' own loop times,
the markdown table's ratio column, the plot), not the speed of a 500-sphere bed.
"""
from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from helpers import lgh_command

pytestmark = pytest.mark.liggghts

STEPS = 200


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    proc = subprocess.run([*lgh_command(), "bench", "--sizes", "500", "--workers", "1",
                           "--repeats", "1", "--steps", str(STEPS), "--strategies", "owner",
                           "--out", str(out)], capture_output=True, text=True, timeout=900)
    return out, proc


def test_bench_runs_both_engines_and_writes_its_files(bench):
    out, proc = bench
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    table = pd.read_csv(out / "bench.csv", keep_default_na=False)
    assert sorted(zip(table.engine, table.strategy)) == [("liggghts", "mpi"), ("reference", "owner")]
    assert set(table.status) == {"ok"}
    assert set(table.steps) == {STEPS}
    # LIGGGHTS prints a deprecation WARNING on every run of this deck (thermo_temp): a
    # finished run's stderr is not its error
    assert set(table.error) == {""}, table.error.tolist()
    # nor a run's warning (runs.DECK_WARNINGS), so bench.md names no warnings
    assert set(table.warnings) == {""}, table.warnings.tolist()
    assert "The runs warned" not in (out / "bench.md").read_text()
    # each run's steal time (wrapper.machine_check) is a share of the machine's CPU time
    assert table.steal_pct.between(0.0, 100.0).all(), table.steal_pct.tolist()
    assert "Steal time (/proc/stat" in (out / "bench.md").read_text()
    # one worker: the owner strategy has no boundary between threads; LIGGGHTS has no such figure
    share = pd.read_csv(out / "bench.csv").set_index("engine").boundary_share
    assert share["reference"] == 0.0 and math.isnan(share["liggghts"])
    for path in ("bench.md", "bench.png", "machine_check.csv"):
        assert (out / path).stat().st_size > 0, path
    # bench.md shows the plot beside its table, by a path relative to it
    assert "![throughput and efficiency](bench.png)" in (out / "bench.md").read_text()


def test_bench_rates_come_from_the_runs_own_loop_times(bench):
    out, _ = bench
    table = pd.read_csv(out / "bench.csv")
    for _, r in table.iterrows():
        meta = json.loads((Path(r.run_dir) / "run.json").read_text())
        assert meta["steps"] == STEPS and meta["loop_s"] == pytest.approx(r.loop_s, rel=1e-12)
        # exact bookkeeping: only float rounding separates the two computations
        assert r.particle_steps_per_s == pytest.approx(500 * STEPS / r.loop_s, rel=1e-12)
        assert r.contact_steps_per_s == pytest.approx(r.contacts * STEPS / r.loop_s, rel=1e-12)
        assert r.loop_s < r.wall_s  # start-up and compile are outside the timed loop
    md = (out / "bench.md").read_text()
    rows = [line for line in md.splitlines() if line.startswith("| 500 |")]
    assert len(rows) == 2
    ratio = {line.split("|")[3].strip(): line.split("|")[8].strip() for line in rows}
    assert ratio["liggghts"] == "1.00"
    measured = table.set_index("engine").particle_steps_per_s
    assert float(ratio["reference"]) == pytest.approx(measured["reference"] / measured["liggghts"],
                                                      abs=0.006)  # the table rounds to 2 decimals
    # round by round (wrapper.scaling.round_ratio): with one repeat, the round's own ratio
    rounds = {line.split("|")[3].strip(): line.split("|")[10].strip() for line in rows}
    assert rounds["liggghts"] == "base / –"
    paired = measured["reference"] / measured["liggghts"]
    assert rounds["reference"] == f"{paired:.2f} ({paired:.2f}-{paired:.2f}) / –"


def test_bench_checks_the_machine_before_every_round(tmp_path):
    # a real reference-only bench of 2 rounds on 1 and 2 threads: the check runs before
    # the runs, before the second round and after them; each run records its own round's
    # figure at its worker count (1 for one worker), and bench.md gives the rounds' range
    out = tmp_path / "bench"
    proc = subprocess.run([*lgh_command(), "bench", "--sizes", "500", "--workers", "1,2",
                           "--repeats", "2", "--steps", str(STEPS), "--engine", "reference",
                           "--strategies", "owner", "--out", str(out)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    check = pd.read_csv(out / "machine_check.csv")
    # the round check is labelled as the note names the round
    assert list(dict.fromkeys(check.label)) == ["before", "round 1 of 500 sliding", "after"]
    eff = check[check.workers == 2].set_index("label").efficiency
    table = pd.read_csv(out / "bench.csv")
    assert (table[table.workers == 1].machine_eff == 1.0).all()
    two = table[table.workers == 2].set_index("repeat").machine_eff
    # the same float written and read back: only the CSV's decimal digits separate them
    assert two[0] == pytest.approx(eff["before"], rel=1e-12)
    assert two[1] == pytest.approx(eff["round 1 of 500 sliding"], rel=1e-12)
    # each round's machine speed: its check's time for one copy alone, on every run of it
    alone = check[check.workers == 1].set_index("label").loop_s
    for r, label in ((0, "before"), (1, "round 1 of 500 sliding")):
        assert table[table.repeat == r].machine_loop_s.to_numpy() == pytest.approx(alone[label], rel=1e-12)
    md = (out / "bench.md").read_text()
    assert "Machine check before each round (bench.csv: machine_eff" in md
    assert "500 sliding reference owner x2" in md
    # the checks before and after keep their own sentence, without the round's
    outer = next(line for line in md.splitlines() if line.startswith("Machine check (machine_check.csv"))
    assert "before: 2 workers" in outer and "after: 2 workers" in outer and "round 1" not in outer


def test_bench_round_checks_can_be_left_out_from_the_command_line(monkeypatch, tmp_path):
    # --no-round-checks reaches run_bench (run_bench stands in for the bench here; the
    # test above runs the checks for real)
    from wrapper.cli import bench as cli
    from wrapper.cli import main

    seen = []
    table = pd.DataFrame([dict(particles=500, model="sliding", contacts=1, engine="reference",
                               strategy="owner", workers=1, repeat=0, status="ok", loop_s=1.0,
                               particle_steps_per_s=1e6, contact_steps_per_s=1e6,
                               peak_rss_mb=100.0, compile_s=0.0, steal_pct=0.0)])
    monkeypatch.setattr(cli, "run_bench", lambda *a, **k: seen.append(k["round_checks"]) or table)
    args = ["bench", "--sizes", "500", "--engine", "reference", "--out", str(tmp_path)]
    assert main([*args, "--no-round-checks"]) == 0
    assert main(args) == 0
    assert seen == [False, True]


def test_an_interrupted_bench_leaves_no_earlier_report_beside_its_runs(tmp_path, monkeypatch):
    """The last bench's bench.md and bench.png stayed beside a new bench's runs when that one
    was interrupted; they are removed when its runs start."""
    import wrapper.bench as bench_mod

    out = tmp_path / "bench"
    out.mkdir()
    for name in ("bench.csv", "bench.md", "bench.png", "machine_check.csv"):
        (out / name).write_text("an earlier bench's\n")

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(bench_mod, "run_point", interrupted)
    with pytest.raises(KeyboardInterrupt):
        bench_mod.run_bench(out, sizes=(500,), workers=(1,), repeats=1, steps=20,
                            engines=("reference",), strategies=("owner",))
    assert not [p.name for p in out.iterdir() if p.suffix in (".csv", ".md", ".png")]


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _running(pid: int) -> bool:
    """Alive and not a zombie (a dead child its parent, here init, has not reaped yet)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux's /proc")
def test_a_bench_killed_alone_leaves_no_point_running():
    # a parent standing in for `lgh bench`: it runs a point's process (bench.measured) around
    # `sleep 300`; SIGKILL to the parent alone (no Ctrl-C to the group) must take the point's
    # process and its command down with it, as it did not (a 900k point ran on for minutes)
    import os
    import signal
    import sys
    import time

    parent = subprocess.Popen([sys.executable, "-c",
                               "from wrapper.bench import measured; measured(['sleep', '300'])"],
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 30  # the parent's imports (pandas, numpy) take ~1-2 s
        sleeper = None
        while sleeper is None and time.monotonic() < deadline:
            for pid in (g for point in _children(parent.pid) for g in _children(point)):
                if Path(f"/proc/{pid}/cmdline").read_bytes() == b"sleep\x00300\x00":
                    sleeper = pid
            time.sleep(0.05)
        assert sleeper is not None, "the point's command never started"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        # the kernel sends SIGTERM at once; 10 s only bounds a loaded machine's scheduling
        deadline = time.monotonic() + 10
        while _running(sleeper) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _running(sleeper), "the point's command outlived the killed bench"
    finally:
        if parent.poll() is None:
            os.killpg(parent.pid, signal.SIGKILL)


def test_a_point_killed_outright_says_how_it_ended():
    # the out-of-memory killer's SIGKILL leaves no error line of the run's own and an empty
    # stderr: bench.csv said status failed with a blank error; now it names the signal
    import sys

    from wrapper.bench import measured, point_error

    proc = measured([sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"])
    assert "LGH_EXIT -9" in proc.stdout.splitlines(), proc.stdout
    assert point_error(proc) == "lgh run killed by SIGKILL (as the kernel's out-of-memory killer kills)"
    proc = measured([sys.executable, "-c", "import sys; sys.exit('lgh: no such case')"])
    assert point_error(proc) == "lgh run exit code 1: lgh: no such case"
