"""`lgh scaling` end to end with the real engines on a cut-down tiny hopper.

One repeat of 1 and 2 workers on both engines, 1000 timed steps: what is checked
is the study's bookkeeping (same bed for every point, every column the issue
names, speedup/efficiency/Karp-Flatt consistent with the measured loop times,
the report), not the speed of a 100-bead scene, which means nothing.
"""
from __future__ import annotations

import base64
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from helpers import mini_hopper, to_toml
from wrapper.bed import read_bed
from wrapper.scaling import karp_flatt, run_scaling
from wrapper.scene import scene_from_dict

pytestmark = pytest.mark.liggghts

COLUMNS = ["engine", "strategy", "workers", "repeat", "wall_s", "loop_s", "particle_steps_per_s",
           "speedup", "efficiency", "karp_flatt", "amdahl_speedup", "compile_s", "machine"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    # the study replaces the discharge by its own timed steps: 1000, so that every run spans
    # several of /proc/stat's clock ticks (steal_pct is NaN where none passed: with 60 steps
    # a warm 2-thread reference run took 9 ms, and 1 of 60 such runs saw no tick, session 24)
    scene = scene_from_dict(mini_hopper(), source="mini_hopper")
    out = tmp_path_factory.mktemp("scaling")
    table = run_scaling(scene, out, engines={"liggghts": [1, 2], "reference": [1, 2]},
                        strategies=("owner",), repeats=1, steps=1000, progress=False)
    return out, table


def test_every_point_ran_from_the_same_bed(study):
    out, table = study
    assert list(table.status) == ["ok"] * 4, table[["engine", "workers", "error"]]
    assert set(COLUMNS) <= set(table.columns)
    assert set(table.steps) == {1000}
    disk = pd.read_csv(out / "scaling.csv")
    assert len(disk) == 4 and set(COLUMNS) <= set(disk.columns)


def test_speedup_efficiency_and_karp_flatt_follow_the_loop_times(study):
    _, table = study
    for (engine, strat), g in table.groupby(["engine", "strategy"]):
        t = g.set_index("workers")["loop_s"]
        s2 = t[1] / t[2]
        two = g[g.workers == 2].iloc[0]
        one = g[g.workers == 1].iloc[0]
        # exact bookkeeping: only float rounding separates the two computations
        assert one.speedup == 1.0 and one.efficiency == 1.0 and math.isnan(one.karp_flatt)
        assert two.speedup == pytest.approx(s2, rel=1e-12)
        assert two.efficiency == pytest.approx(s2 / 2, rel=1e-12)
        assert two.karp_flatt == pytest.approx(karp_flatt(s2, 2), rel=1e-12)
        # the Amdahl prediction from a measured profile lies between 1x and ideal
        assert 1.0 <= two.amdahl_speedup <= 2.0


def test_mpi_imbalance_is_the_fullest_rank_over_the_mean(study):
    # bookkeeping from the run record (the log's Nlocal line); that the deck's grid shares a
    # settled bed is tested on a settled hopper in test_liggghts_runs.py::test_mpirun_np2
    # (this study's 100 beads have not settled yet, so any grid shares them)
    _, table = study
    two = table[(table.engine == "liggghts") & (table.workers == 2)].iloc[0]
    apr = json.loads((Path(two.run_dir) / "run.json").read_text())["atoms_per_rank"]
    assert two.mpi_imbalance == apr["max"] * 2 / apr["atoms"] and two.mpi_imbalance >= 1.0
    assert table[(table.engine == "reference") | (table.workers == 1)].mpi_imbalance.isna().all()


def test_machine_check_before_and_after_the_runs(study):
    out, table = study
    check = pd.read_csv(out / "machine_check.csv")
    assert list(check.label) == ["before", "before", "after", "after"]
    assert list(check.workers) == [1, 2, 1, 2]
    assert (check[check.workers == 1].efficiency == 1.0).all()
    assert (check.efficiency > 0).all() and (check.loop_s > 0).all()
    assert "Machine check" in (out / "report.md").read_text()


def test_report_embeds_the_plot_and_names_the_machine(study):
    out, table = study
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html
    png = html.split("data:image/png;base64,")[1].split('"')[0]
    assert base64.b64decode(png)[:8] == b"\x89PNG\r\n\x1a\n"
    assert table.machine.iloc[0] in html
    md = (out / "report.md").read_text()
    assert md.count("\n| liggghts |") == 2 and md.count("\n| reference |") == 2
    # every run's steal time, a share of the machine's CPU time, and the report's sentence on it
    assert table.steal_pct.between(0.0, 100.0).all(), table.steal_pct.tolist()
    assert "Steal time (/proc/stat" in md and "steal_pct" in md
    assert "Fastest first, in particle-steps per second" in md
    # no run warned (1 and 2 workers on this machine's cores; LIGGGHTS' warning about the
    # deck's own thermo_temp change is not a run's warning: runs.DECK_WARNINGS)
    assert (table.warnings.fillna("") == "").all() == (os.cpu_count() >= 2), table.warnings.tolist()
    assert ("The runs warned" in md) == (os.cpu_count() < 2)


def test_default_worker_counts_follow_the_machine():
    from wrapper.cli.scaling import default_workers

    # nothing assumes two cores: powers of two, then every core
    assert default_workers(1) == [1]
    assert default_workers(2) == [1, 2]
    assert default_workers(12) == [1, 2, 4, 8, 12]
    assert default_workers(16) == [1, 2, 4, 8, 16]


def test_every_phase_has_its_own_colour_in_every_profile():
    """Colours came from the default cycle in column order: a study without LIGGGHTS drew the
    pair phase purple, one with it brown.  One table (plots.py) serves every phase plot."""
    from reference_solver.sim import TIMER_PHASES
    from wrapper.logparse import SCHEMA_PHASES
    from wrapper import plots, plots_scaling
    from wrapper.plots import PHASE_COLORS
    assert set(SCHEMA_PHASES) | set(TIMER_PHASES) <= set(PHASE_COLORS)
    assert len(set(PHASE_COLORS.values())) == len(PHASE_COLORS)
    assert plots_scaling.PHASE_COLORS is plots.PHASE_COLORS


def test_spread_of_the_repeats_is_printed_and_named_when_wide():
    """A point whose repeats disagree by more than SPREAD_NOTE is named in the report: on a
    shared machine a median alone hides that the machine changed under the study."""
    from wrapper.scaling import SPREAD_NOTE, median_table, spread, spread_note

    assert spread([1.0]) == 0.0 and math.isnan(spread([]))
    assert spread([0.44, 0.55, 0.63]) == pytest.approx(0.19 / 0.55)
    rows = [dict(engine="reference", strategy="owner", workers=w, repeat=r, status="ok",
                 loop_s=t, compile_s=0.0, particle_steps_per_s=1.0, speedup=1.0, efficiency=1.0,
                 karp_flatt=math.nan, amdahl_speedup=1.0, mpi_imbalance=math.nan)
            for w, times in ((1, (0.85, 0.86, 0.87)), (2, (0.44, 0.55, 0.63)))
            for r, t in enumerate(times)]
    rows.append(dict(rows[-1], repeat=3, status="failed", loop_s=5.0))  # a failed run is out
    med = median_table(pd.DataFrame(rows))
    assert med.loop_spread.tolist() == pytest.approx([0.02 / 0.86, 0.19 / 0.55])
    assert 0.02 / 0.86 < SPREAD_NOTE < 0.19 / 0.55
    note = spread_note(med)
    assert "reference owner x2 (35 %)" in note and "x1" not in note
    assert spread_note(med[med.workers == 1]) == ""


def test_fastest_note_ranks_each_worker_count_by_its_median_rate():
    from wrapper.scaling import fastest_note

    med = pd.DataFrame([dict(engine=e, strategy=st, workers=w, particle_steps_per_s=r)
                        for e, st, w, r in [("liggghts", "mpi", 1, 3.0e6), ("reference", "owner", 1, 6.4e6),
                                            ("reference", "pair", 1, 6.3e6), ("liggghts", "mpi", 2, 5.4e6),
                                            ("reference", "owner", 2, 10.3e6), ("reference", "pair", 2, 11.2e6),
                                            ("reference", "owner", 4, 19.0e6)]])
    note = fastest_note(med)
    assert ("1 worker: reference owner 6.40 M > reference pair 6.30 M > liggghts mpi 3.00 M; "
            "2 workers: reference pair 11.20 M > reference owner 10.30 M > liggghts mpi 5.40 M (") in note
    assert "4 workers" not in note  # one point alone ranks nothing
    assert fastest_note(med[med.workers == 4]) == ""


def test_report_and_command_line_show_the_spread(study):
    out, _ = study
    assert "loop_spread" in (out / "report.md").read_text()


def budget_rows():
    """Made-up repeats whose loss budget is known (test_loss_budget_splits_the_lost_time_exactly):
    one reference owner point on 1 thread, three on 2, LIGGGHTS on 1 and 2 ranks."""
    def row(engine, workers, repeat, loop, busy, region):
        return dict(engine=engine, strategy="mpi" if engine == "liggghts" else "owner",
                    workers=workers, repeat=repeat, status="ok", steps=1000, loop_s=loop,
                    compiled_steps=1000 if busy else math.nan, busy_s=busy or math.nan,
                    chunks=workers if busy else math.nan,
                    region_s=region or math.nan, compile_s=0.0, particle_steps_per_s=1.0,
                    speedup=1.0, efficiency=1.0 if workers == 1 else 1.0 / 1.2,
                    karp_flatt=math.nan, amdahl_speedup=1.0, mpi_imbalance=math.nan)

    return [row("reference", 1, 0, 1.0, 0.95, 0.96),
            # the median of three repeats is the middle one (1.0 s busy, 0.55 s in regions)
            row("reference", 2, 0, 0.6, 1.0, 0.55), row("reference", 2, 1, 0.5, 0.9, 0.45),
            row("reference", 2, 2, 0.7, 1.1, 0.65),
            row("liggghts", 1, 0, 2.0, None, None), row("liggghts", 2, 0, 1.2, None, None)]


def test_loss_budget_splits_the_lost_time_exactly():
    """add_loss_budget's arithmetic on made-up medians whose answer is known: per step,
    2 threads x 0.6 ms = 1.2 ms against 1.0 ms on one thread; of the 0.2 ms lost,
    2 x 0.55 - 1.00 = 0.10 ms waited, 1.00 - 0.95 = 0.05 ms of extra work, and the rest,
    2 x (0.60 - 0.55) - (1.00 - 0.95) = 0.05 ms, outside the regions."""
    from wrapper.scaling import LOSSES, add_loss_budget, loss_note, median_table

    rows = budget_rows()
    table = add_loss_budget(pd.DataFrame(rows))
    two = table[(table.engine == "reference") & (table.workers == 2)]
    assert two.loss_wait.tolist() == pytest.approx([0.10 / 1.2] * 3, rel=1e-12)
    assert two.loss_work.tolist() == pytest.approx([0.05 / 1.2] * 3, rel=1e-12)
    assert two.loss_outside.tolist() == pytest.approx([0.05 / 1.2] * 3, rel=1e-12)
    # with the efficiency, the losses account for all the time of the two threads
    assert (two.efficiency + two.loss_wait + two.loss_work + two.loss_outside).tolist() == \
        pytest.approx([1.0] * 3, rel=1e-12)
    # one worker has nothing to lose; LIGGGHTS has no chunk timings
    rest = table[(table.engine == "liggghts") | (table.workers == 1)]
    assert rest[list(LOSSES)].isna().all().all()
    # dynamic chunks (chunks_per_thread > 1): a chunk's stamps include earlier chunks
    dynamic = pd.DataFrame(rows).assign(chunks=lambda t: 2 * t.workers)
    assert add_loss_budget(dynamic)[list(LOSSES)].isna().all().all()
    note = loss_note(median_table(table))
    assert "owner x2: efficiency 83 % = 100 - 8 (waiting) - 4 (slower work) - 4 (outside" in note
    assert "x1" not in note and "mpi" not in note
    # a share measured below zero (here: less time outside the regions than on one thread)
    # adds to the efficiency, and reads so
    med = median_table(table).assign(loss_outside=lambda m: m.loss_outside.where(
        m.loss_outside.isna(), -0.012), efficiency=lambda m: m.efficiency + 0.054)
    assert "efficiency 89 % = 100 - 8 (waiting) - 4 (slower work) + 1 (outside the regions)" in \
        loss_note(med)


def test_loss_budget_of_a_real_study_adds_up(study):
    # the study's 2-thread reference point: run.json's chunk and region times are
    # consistent (a chunk is never busy longer than its region; the regions fit in the
    # loop) and the budget accounts for exactly the time efficiency misses
    out, table = study
    ref = table[table.engine == "reference"].set_index("workers")
    for w, r in ref.iterrows():
        par = json.loads((Path(r.run_dir) / "run.json").read_text())["parallel"]
        assert par["chunks"] == w and par["compiled_steps"] == r.compiled_steps
        assert 0 < r.compiled_steps <= r.steps
        assert 0 < r.busy_s <= w * r.region_s * (1 + 1e-9)
        assert r.region_s < r.loop_s
    two = ref.loc[2]
    total = two.efficiency + two.loss_wait + two.loss_work + two.loss_outside
    assert total == pytest.approx(1.0, rel=1e-9)
    assert 0 <= two.loss_wait < 1
    assert table[table.engine == "liggghts"].loss_wait.isna().all()
    md = (out / "report.md").read_text()
    assert "Where the reference solver's efficiency went" in md
    # the owner strategy's boundary share, run.json's, and named beside its budget: none on
    # one thread; on two, some of this 100-bead bed and less than all of it
    assert ref.loc[1].boundary_share == 0.0
    assert 0 < two.boundary_share < 1
    run = json.loads((Path(two.run_dir) / "run.json").read_text())
    assert two.boundary_share == run["parallel"]["boundary_share"]
    assert table[table.engine == "liggghts"].boundary_share.isna().all()
    assert f"{100 * two.boundary_share:.0f} % of the particles on the boundary" in md


def test_round_checks_can_be_left_out_from_the_command_line(monkeypatch, capsys):
    # --no-round-checks (benchmarks/device_scaling.sh: five thread counts make each check
    # ~12 s) reaches run_scaling; without it the checks run (run_scaling stands in for the
    # study, which test_a_given_bed_runs_a_reference_study_without_liggghts runs for real)
    from wrapper.cli import main
    from wrapper.cli import scaling as cli
    from wrapper.scaling import add_loss_budget

    seen = []
    table = add_loss_budget(pd.DataFrame(budget_rows())).assign(steal_pct=0.0)
    monkeypatch.setattr(cli, "run_scaling", lambda *a, **k: seen.append(k["round_checks"]) or table)
    case = str(Path(__file__).parent / "cases" / "tiny_hopper.toml")
    assert main(["scaling", case, "--engine", "reference", "--no-round-checks"]) == 0
    assert main(["scaling", case, "--engine", "reference"]) == 0
    assert seen == [False, True]


def test_machine_round_note_keeps_the_rounds_the_machine_gave_its_cores():
    # made-up rounds: the machine check read 99 %, 82 %, 97 % at 2 workers; the 2-thread
    # run's efficiency in them 96 %, 75 %, 94 %: the note gives the check's range and the
    # median of the two rounds at 95 % or more (95 %), leaving out the 82 % round
    from wrapper.scaling import machine_round_note

    rows = []
    for r, (check, eff) in enumerate(((0.99, 0.96), (0.82, 0.75), (0.97, 0.94))):
        rows.append(dict(engine="reference", strategy="owner", workers=1, repeat=r, status="ok",
                         machine_eff=1.0, round_efficiency=1.0))
        rows.append(dict(engine="reference", strategy="owner", workers=2, repeat=r, status="ok",
                         machine_eff=check, round_efficiency=eff))
    table = pd.DataFrame(rows)
    note = machine_round_note(table)
    assert "2 workers 82-99 % (median 97 %)" in note
    assert "reference owner x2 95 % (94-96 %, 2 of 3 rounds)" in note
    # no round at 95 %: said so; one round only: no note (the check before the runs says it)
    low = table.assign(machine_eff=lambda t: t.machine_eff.where(t.workers == 1, 0.9))
    assert "reference owner x2: no such round" in machine_round_note(low)
    assert machine_round_note(table[table.repeat == 0]) == ""
    # the machine's own speed (machine_loop_s): made-up one-copy times of 80, 84 and 150 ms
    # name the third round, 1.79x the median; at 80, 84, 88 ms (within 10 %) none
    timed = table.assign(machine_loop_s=table.repeat.map({0: 0.080, 1: 0.084, 2: 0.150}))
    note = machine_round_note(timed)
    assert "one copy alone took 80-150 ms (median 84 ms" in note
    assert "more than 10 % before round 2 (1.79x)" in note
    even = table.assign(machine_loop_s=table.repeat.map({0: 0.080, 1: 0.084, 2: 0.088}))
    assert "no round's machine was more than 10 % slower" in machine_round_note(even)
    # --no-round-checks: the later rounds' multi-worker runs have no figure (NaN), so the
    # check before the runs is the only one, and there is no note either
    unchecked = table.assign(machine_eff=lambda t: t.machine_eff.where(
        (t.repeat == 0) | (t.workers == 1)))
    assert machine_round_note(unchecked) == ""


def test_machine_round_note_takes_a_bench_s_rounds_bed_by_bed():
    # lgh bench: a round is one bed's repeat (by particles and model), so the 10k bed's
    # round 0 and the 100k bed's round 0 are two rounds, each with its own check: made-up
    # checks 99 % and 90 % (10k), 97 % and 96 % (100k) at 2 workers
    from wrapper.scaling import machine_round_note

    rows = []
    for n, rounds in ((10000, ((0.99, 0.96), (0.90, 0.80))), (100000, ((0.97, 0.98), (0.96, 0.94)))):
        for r, (check, eff) in enumerate(rounds):
            rows.append(dict(particles=n, model="sliding", engine="reference", strategy="owner",
                             workers=2, repeat=r, status="ok", machine_eff=check, round_efficiency=eff))
    table = pd.DataFrame(rows)
    note = machine_round_note(table, by=["particles", "model"], source="bench.csv")
    assert "(bench.csv: machine_eff" in note
    assert "2 workers 90-99 % (median 96 %)" in note
    assert "10000 sliding reference owner x2 96 % (96-96 %, 1 of 2 rounds)" in note
    assert "100000 sliding reference owner x2 96 % (94-98 %, 2 of 2 rounds)" in note
    # a slow machine names the bed and its round (100 ms against a median of 80)
    timed = table.assign(machine_loop_s=[0.080, 0.080, 0.100, 0.080])
    assert "before round 0 of 100000 sliding (1.25x)" in machine_round_note(timed, by=["particles", "model"])
    # one bed of one round: a single check, no note
    assert machine_round_note(table[(table.particles == 10000) & (table.repeat == 0)],
                              by=["particles", "model"]) == ""


def test_command_line_prints_the_loss_budget(monkeypatch, capsys):
    # lgh scaling's terminal output carries the budget's sentence (run_scaling stands in
    # for the study here: the real one is checked above through its report)
    import argparse

    from wrapper.cli import scaling as cli
    from wrapper.scaling import add_loss_budget

    table = add_loss_budget(pd.DataFrame(budget_rows())).assign(steal_pct=[0, 0, 0, 2.5, 0, 0])
    monkeypatch.setattr(cli, "run_scaling", lambda *a, **k: table)
    args = argparse.Namespace(case=str(Path(__file__).parent / "cases" / "tiny_hopper.toml"),
                              engine=None, np=None, threads=None, strategy=None, repeats=3,
                              steps=100, out=None, bed=None, round_checks=True)
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "owner x2: efficiency 83 % = 100 - 8 (waiting) - 4 (slower work) - 4 (outside" in out
    assert "boundary (owner strategy" not in out  # these made-up rows have no boundary share
    # and the steal time's (the third 2-thread repeat ran while the hypervisor took 2.5 %)
    assert "at most 2.5 % (reference owner x2 repeat 2); 1 of 6 runs above 1 %" in out


def _study_bed(out: Path) -> Path:
    (bed,) = (out / "bed").rglob("bed.dump")
    return bed


def test_a_given_bed_runs_a_reference_study_without_liggghts(study, tmp_path, monkeypatch):
    """`--bed`: the runs start from a bed made earlier, with no LIGGGHTS run (here none is
    even on the PATH, as on a node that has only Python); the table says which bed, and
    the reference runs held the bed's particles."""
    out, _ = study
    bed = _study_bed(out)
    monkeypatch.setenv("PATH", "/nonexistent")  # no liggghts, no mpirun
    scene = scene_from_dict(mini_hopper(), source="mini_hopper")
    table = run_scaling(scene, tmp_path / "s", engines={"reference": [1, 2]}, strategies=("owner",),
                        repeats=2, steps=20, progress=False, bed=bed)
    assert list(table.status) == ["ok"] * 4, table.error.tolist()
    assert not (tmp_path / "s" / "bed").exists()  # nothing was settled
    # a machine check before the runs, before the second round, after the runs; each run
    # carries its round's figure at its worker count (1 for one worker, by definition)
    check = pd.read_csv(tmp_path / "s" / "machine_check.csv")
    assert list(check.label) == ["before", "before", "round 1", "round 1", "after", "after"]
    for r, label in ((0, "before"), (1, "round 1")):
        two = table[(table.repeat == r) & (table.workers == 2)].machine_eff.iloc[0]
        assert two == check[(check.label == label) & (check.workers == 2)].efficiency.iloc[0]
        assert table[(table.repeat == r) & (table.workers == 1)].machine_eff.iloc[0] == 1.0
        # and the machine's own speed: the round's check's time for one copy alone
        alone = check[(check.label == label) & (check.workers == 1)].loop_s.iloc[0]
        assert set(table[table.repeat == r].machine_loop_s) == {alone}
    report = (tmp_path / "s" / "report.md").read_text()
    assert "Machine check before each round" in report
    assert "The check's one copy alone took" in report
    said = f"given with --bed: {bed.resolve()}"
    assert set(pd.read_csv(tmp_path / "s" / "scaling.csv").bed) == {said}
    assert said in (tmp_path / "s" / "report.md").read_text()
    thermo = pd.read_csv(Path(table.run_dir.iloc[0]) / "thermo.csv")
    assert thermo.atoms.iloc[0] == read_bed(bed).n
    # the same study again into the same folder measures every run anew: before, it
    # reused the earlier runs' timings (made by other code, on another day's machine)
    # beside a fresh machine check, and said nothing
    first = {d: json.loads((Path(d) / "run.json").read_text())["started"] for d in table.run_dir}
    again = run_scaling(scene, tmp_path / "s", engines={"reference": [1, 2]}, strategies=("owner",),
                        repeats=2, steps=20, progress=False, bed=bed)
    assert sorted(again.run_dir) == sorted(first)
    for d in again.run_dir:
        meta = json.loads((Path(d) / "run.json").read_text())
        assert "skipped" not in meta and meta["started"] >= first[d], (d, meta["started"], first[d])
    assert (again.loop_s != table.loop_s).all(), "the timings are an earlier study's"
    # interrupted at its third run (Ctrl-C): its first two runs are in scaling.csv, and
    # nothing of the finished study before it is left beside them
    import wrapper.scaling as scaling_mod

    calls = []

    def interrupted(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_run_scene(*a, **k)
    real_run_scene = scaling_mod.run_scene
    monkeypatch.setattr(scaling_mod, "run_scene", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_scaling(scene, tmp_path / "s", engines={"reference": [1, 2]}, strategies=("owner",),
                    repeats=2, steps=20, progress=False, bed=bed)
    kept = pd.read_csv(tmp_path / "s" / "scaling.csv")
    assert len(kept) == 2 and set(kept.status) == {"ok"}
    assert not set(kept.loop_s) & set(again.loop_s)
    for name in ("report.md", "report.html", "speedup.png", "profile.csv", "machine_check.csv"):
        assert not (tmp_path / "s" / name).exists(), name


def test_a_bad_bed_is_refused_before_anything_runs(study, tmp_path, capsys):
    """A missing bed, and a bed whose particles lie outside the scene's domain, stop the
    study with one line naming --bed, the file and the reason; nothing is written."""
    from wrapper.cli import main

    out, _ = study
    case = tmp_path / "mini.toml"
    case.write_text(to_toml(mini_hopper()))
    missing = tmp_path / "nope.dump"
    assert main(["scaling", str(case), "--engine", "reference", "--threads", "1",
                 "--bed", str(missing), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert f"--bed {missing}: no such file" in err and not (tmp_path / "a").exists()
    # the same bed moved 1 m up: outside the domain
    text = _study_bed(out).read_text().splitlines()
    cols = next(ln for ln in text if ln.startswith("ITEM: ATOMS")).split()[2:]
    iz = cols.index("z")

    def up(line):
        v = line.split()
        if len(v) != len(cols) or line.startswith("ITEM"):
            return line
        v[iz] = repr(float(v[iz]) + 1.0)
        return " ".join(v)
    far = tmp_path / "far.dump"
    far.write_text("\n".join(up(ln) for ln in text) + "\n")
    assert read_bed(far).x[:, 2].min() > 1.0
    assert main(["scaling", str(case), "--engine", "reference", "--threads", "1",
                 "--bed", str(far), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert f"--bed {far}" in err and "outside the domain" in err, err
    assert not (tmp_path / "b").exists()


def test_without_liggghts_or_a_bed_the_study_says_how_to_go_on(tmp_path, monkeypatch, capsys):
    """No LIGGGHTS on the PATH and no --bed: one line that names the missing binary and
    --bed (the settle that could not start is recorded as failed, as every failed run is); a
    scene without a settle stage: one line saying scaling needs one, and nothing written."""
    from wrapper.cli import main

    monkeypatch.setenv("PATH", "/nonexistent")
    case = tmp_path / "mini.toml"
    case.write_text(to_toml(mini_hopper()))
    assert main(["scaling", str(case), "--engine", "reference", "--threads", "1",
                 "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "LIGGGHTS binary 'liggghts' not found" in err and "--bed FILE" in err, err
    unsettled = mini_hopper()
    unsettled["stages"] = [s for s in unsettled["stages"] if s["kind"] != "settle"]
    case.write_text(to_toml(unsettled))
    assert main(["scaling", str(case), "--engine", "reference", "--threads", "1",
                 "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "scaling needs a settle stage" in err, err
    assert not (tmp_path / "b").exists()


def test_round_efficiency_pairs_each_run_with_its_own_round():
    # each run against the 1-worker run of its own round (wrapper.scaling.round_ratio):
    # rounds at machine speeds 1, 0.5 and 0.8, every round 2 threads at exactly 90 %;
    # round 0's 1-thread run failed.  The efficiency of the medians then compares the
    # 1-thread median of the slow rounds 1 and 2 with the 2-thread median of all three
    # (far off), the round-by-round one uses rounds 1 and 2 only: 90 % to rounding.
    from wrapper.scaling import ROUND_NOTE, add_scaling_metrics, median_table, round_note

    rows = []
    for r, speed in enumerate((1.0, 0.5, 0.8)):
        for w in (1, 2):
            t1 = 10.0 / speed
            rows.append(dict(engine="reference", strategy="owner", workers=w, repeat=r,
                             status="failed" if (r, w) == (0, 1) else "ok",
                             loop_s=t1 if w == 1 else t1 / (2 * 0.9), compile_s=0.0, steps=100,
                             particle_steps_per_s=1.0, mpi_imbalance=float("nan")))
    table = add_scaling_metrics(pd.DataFrame(rows), pd.DataFrame())
    two = table[table.workers == 2].set_index("repeat")
    assert math.isnan(two.round_efficiency[0])  # its round's 1-thread run failed
    assert two.round_efficiency[1] == pytest.approx(0.9, rel=1e-12)
    assert two.round_efficiency[2] == pytest.approx(0.9, rel=1e-12)
    assert (table[table.workers == 1].round_efficiency.dropna() == 1.0).all()
    med = median_table(table)
    m2 = med[med.workers == 2].iloc[0]
    # medians: 1 thread (20 + 12.5) / 2 = 16.25 s, 2 threads 6.94 s -> 117 %
    assert m2.efficiency == pytest.approx(16.25 / (2 * 12.5 / 1.8), rel=1e-12)
    assert abs(m2.efficiency - m2.round_efficiency) > ROUND_NOTE
    note = round_note(med)
    assert "reference owner x2 90 % (90-90 %)" in note
    assert "(117 % from the medians, 90 % round by round)" in note
    # within the limit: no such clause
    assert "differ by more" not in round_note(med.assign(efficiency=0.91))


def test_round_efficiency_of_a_real_study(study):
    out, table = study
    ok = table[table.status == "ok"]
    for (engine, strat), g in ok.groupby(["engine", "strategy"]):
        t1 = g[g.workers == 1].set_index("repeat").loop_s
        for r in g.itertuples():
            assert r.round_efficiency == pytest.approx(t1[r.repeat] / (r.workers * r.loop_s),
                                                       rel=1e-12)
    assert "round_efficiency" in pd.read_csv(out / "scaling.csv")
    md = (out / "report.md").read_text()
    assert "Round by round (each run against a run of its own round" in md
    assert "throughput against LIGGGHTS on 1 rank owner x1" in md


def test_round_ratio_to_liggghts_pairs_each_reference_run_with_its_round():
    # the 2x target's figure round by round: LIGGGHTS' 1-rank run of each round against the
    # reference run of the same round; rounds at machine speeds 1 and 0.5, the reference
    # always exactly 2.2x; in round 1 LIGGGHTS' run failed (that round has no ratio)
    from wrapper.scaling import add_scaling_metrics, median_table, round_note

    rows = []
    for r, speed in enumerate((1.0, 0.5, 0.8)):
        for engine, strat, rate in (("liggghts", "mpi", 1e6), ("reference", "owner", 2.2e6)):
            rows.append(dict(engine=engine, strategy=strat, workers=1, repeat=r,
                             status="failed" if (r, engine) == (1, "liggghts") else "ok",
                             loop_s=1e6 / (rate * speed), compile_s=0.0, steps=100,
                             particle_steps_per_s=rate * speed, mpi_imbalance=float("nan")))
    table = add_scaling_metrics(pd.DataFrame(rows), pd.DataFrame())
    ref = table[table.engine == "reference"].set_index("repeat").round_vs_liggghts
    assert math.isnan(ref[1])
    assert ref[0] == pytest.approx(2.2, rel=1e-12) and ref[2] == pytest.approx(2.2, rel=1e-12)
    assert "against LIGGGHTS on 1 rank owner x1 2.20x (2.20-2.20x)" in round_note(median_table(table))


SPIN_PROBE = r"""
import os, sys, time
sys.path.insert(0, sys.argv[1])
from test_reference_core import load_bed

sim = load_bed(strategy="owner", threads=2)
sim.run(100)  # starts numba's OpenMP pool
time.sleep(0.5)  # what libgomp's default spins after a region is long over by now
t0, w0 = os.times(), time.monotonic()
time.sleep(1.0)
t1, w1 = os.times(), time.monotonic()
print((t1.user - t0.user + t1.system - t0.system) / (w1 - w0))
"""


@pytest.mark.parametrize("policy", ["ACTIVE", None])
def test_spinning_idle_workers_are_why_a_study_refuses_active(policy):
    """The premise of :func:`refuse_spinning_workers`, measured: after a 2-thread run,
    an idle process with OMP_WAIT_POLICY=ACTIVE keeps a core busy (its spinning worker:
    ~1 core-second a second), and with libgomp's default it does not (~0).  The bound,
    half a core, lies halfway between; if a libgomp stops spinning under ACTIVE this
    fails, and the refusal can go."""
    from reference_solver._jit import idle_workers_spin

    env = dict(os.environ)
    env.pop("OMP_WAIT_POLICY", None)
    env.pop("GOMP_SPINCOUNT", None)
    if policy:
        env["OMP_WAIT_POLICY"] = policy
    p = subprocess.run([sys.executable, "-c", SPIN_PROBE, str(Path(__file__).parent)],
                       capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    busy = float(p.stdout.split()[-1])
    assert (busy > 0.5) == (policy == "ACTIVE"), busy
    assert idle_workers_spin(env) == (policy == "ACTIVE")


def test_wait_policy_is_read_as_libgomp_reads_it():
    """One reader of OMP_WAIT_POLICY (reference_solver._jit.wait_policy) behind both
    predicates: libgomp ignores case and blanks, so a user's " passive " sleeps at the
    barriers as PASSIVE does (two regions a step, and the run's warning), and "active"
    spins (lgh scaling refuses it)."""
    from reference_solver._jit import idle_workers_spin, wait_policy, workers_sleep

    assert wait_policy({}) == ""
    assert workers_sleep({"OMP_WAIT_POLICY": " passive "}) and workers_sleep({"OMP_WAIT_POLICY": "PASSIVE"})
    assert not workers_sleep({"OMP_WAIT_POLICY": "ACTIVE"}) and not workers_sleep({})
    assert idle_workers_spin({"OMP_WAIT_POLICY": "active"}) and not idle_workers_spin({"OMP_WAIT_POLICY": "passive"})


def test_a_study_with_active_wait_policy_is_refused_before_anything_runs(tmp_path, monkeypatch,
                                                                       capsys):
    from reference_solver._jit import idle_workers_spin
    from wrapper.cli import main

    assert idle_workers_spin({"OMP_WAIT_POLICY": " active "})
    assert not idle_workers_spin({"OMP_WAIT_POLICY": "PASSIVE"}) and not idle_workers_spin({})
    monkeypatch.setenv("OMP_WAIT_POLICY", "active")
    case = tmp_path / "mini.toml"
    case.write_text(to_toml(mini_hopper()))
    assert main(["scaling", str(case), "--engine", "reference", "--threads", "1,2",
                 "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "OMP_WAIT_POLICY=active" in err and "unset OMP_WAIT_POLICY" in err, err
    assert "nothing was run" in err and not (tmp_path / "a").exists()


def test_bench_plot_draws_each_round_beside_its_machine_check(tmp_path):
    # made-up bench of one bed, 3 rounds: the 2-thread owner point's rates give 90 % from
    # the medians; round 1's check read 80 % (below MACHINE_FULL) and round 2's machine ran
    # 1.5x slower than the median round (beyond SLOW_ROUND): those two dots are drawn
    # hollow, round 0's filled, and each round's check is a dash at the bed's left
    import matplotlib.pyplot as plt

    from wrapper.bench import add_round_columns
    from wrapper.plots_scaling import bench_efficiency_panel, bench_plot

    rows = []
    for r, (one, two, check, alone) in enumerate(((10e6, 18e6, 0.99, 0.080), (10e6, 17e6, 0.80, 0.082),
                                                  (11e6, 19.8e6, 0.97, 0.123))):
        for w, rate in ((1, one), (2, two)):
            rows.append(dict(particles=1000, model="sliding", engine="reference", strategy="owner",
                             workers=w, repeat=r, status="ok", particle_steps_per_s=rate,
                             machine_eff=1.0 if w == 1 else check, machine_loop_s=alone))
    table = add_round_columns(pd.DataFrame(rows))
    configs = [("reference", "owner", 1), ("reference", "owner", 2)]
    fig, ax = plt.subplots()
    bench_efficiency_panel(ax, table, [(1000, "sliding")], configs, lambda i, j: i + 0.4 * j, 0.4)
    # one bar, the 2-thread point's: median 18 M over 2 x median 10 M
    assert [round(p.get_height(), 9) for p in ax.patches] == [90.0]
    points = {ln.get_label(): ln for ln in ax.lines}
    filled = next(ln for name, ln in points.items() if name.startswith("a round:"))
    hollow = next(ln for name, ln in points.items() if name.startswith("hollow"))
    assert list(filled.get_ydata()) == pytest.approx([90.0])          # round 0: 18 / (2 x 10)
    assert sorted(hollow.get_ydata()) == pytest.approx([85.0, 90.0])  # rounds 1 and 2
    dashes = next(ln for name, ln in points.items() if name.startswith("machine check"))
    assert sorted(dashes.get_ydata()) == pytest.approx([80.0, 97.0, 99.0])
    plt.close(fig)
    # --no-round-checks: the later rounds have no check (NaN) and no machine speed; their
    # dots are filled, not counted as rounds whose check read low
    unchecked = table.assign(machine_eff=table.machine_eff.where((table.repeat == 0) | (table.workers == 1)),
                             machine_loop_s=table.machine_loop_s.where(table.repeat == 0))
    fig, ax = plt.subplots()
    bench_efficiency_panel(ax, unchecked, [(1000, "sliding")], configs, lambda i, j: i + 0.4 * j, 0.4)
    assert [ln.get_label() for ln in ax.lines if ln.get_label().startswith("hollow")] == []
    plt.close(fig)
    # the whole plot: the panel is drawn only where a point has several workers
    assert bench_plot(table, tmp_path / "b.png", "t").stat().st_size > 0
    assert bench_plot(table[table.workers == 1], tmp_path / "one.png", "t").stat().st_size > 0


def test_runs_warnings_are_named_point_by_point():
    """A study's runs print nothing, so what a run warned of (run.json) must reach the
    report: each warning once, with the points and how many of their runs gave it."""
    from wrapper.scaling import WARNING_SEP, warnings_note

    over = "3 threads on 2 cores: the threads share cores (oversubscribed)"
    rows = [dict(engine="reference", strategy=s, workers=w, repeat=r,
                 warnings=over if w == 3 and (s == "owner" or r == 0) else "")
            for s in ("owner", "pair") for w in (1, 3) for r in (0, 1)]
    rows.append(dict(engine="liggghts", strategy="mpi", workers=1, repeat=0,
                     warnings=WARNING_SEP.join(["WARNING: a", "WARNING: b"])))
    note = warnings_note(pd.DataFrame(rows))
    assert note.count(over) == 1, note
    assert f"reference owner x3 (2 of 2 runs), reference pair x3 (1 of 2 runs): {over}" in note
    assert "liggghts mpi x1 (1 of 1 runs): WARNING: a; liggghts mpi x1 (1 of 1 runs): WARNING: b" in note
    assert "x1 (" not in note.replace("liggghts mpi x1 (", "")  # the quiet points are not named
    quiet = pd.DataFrame([dict(r, warnings="") for r in rows])
    assert warnings_note(quiet) == "" and warnings_note(quiet.drop(columns="warnings")) == ""
    # a bench's points are named with their bed
    bench = pd.DataFrame([dict(rows[2], particles=10000, model="sliding")])
    assert "10000 sliding reference owner x3 (1 of 1 runs)" in warnings_note(bench, by=["particles", "model"])


def test_speedup_plot_marks_the_points_beyond_the_core_count():
    import matplotlib.pyplot as plt

    from wrapper.plots_scaling import mark_cores

    table = pd.DataFrame(dict(workers=[1, 2, 4], cores=2, status="ok"))
    for ok, lines in ((table, [2.5]), (table[table.workers <= 2], []),
                      (table.drop(columns="cores"), [])):
        fig, ax = plt.subplots()
        mark_cores(ax, ok, ok)
        marks = [ln for ln in ax.lines if "cores: more workers share them" in ln.get_label()]
        assert [ln.get_xdata()[0] for ln in marks] == lines
        plt.close(fig)


def test_a_study_without_its_one_worker_run_is_refused_before_anything_runs(tmp_path, capsys):
    """Every speedup, efficiency and Karp-Flatt figure is against the 1-worker run: without it
    the study ran, printed NaN for all of them and a numpy warning ('All-NaN axis').
    This comes before numba's thread limit is checked (cli.main): in a process where numba
    runs already, 4 threads on 2 cores would otherwise be refused for that."""
    from numba.np.ufunc.parallel import _launch_threads

    from wrapper.cli import main

    _launch_threads()  # numba started with its limit, as in the suite's process

    case = tmp_path / "mini.toml"
    case.write_text(to_toml(mini_hopper()))
    for args, line in ((["--engine", "reference", "--threads", "4,2"], "--threads 2,4: a speedup study of "
                        "reference needs its 1-worker run"),
                       (["--np", "2", "--threads", "1,2"], "--np 2: a speedup study of liggghts needs")):
        out = tmp_path / "out"
        assert main(["scaling", str(case), *args, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert line in err and "nothing was run" in err, err
        assert not out.exists()


def test_loss_panel_bars_end_at_100_with_a_loss_below_zero():
    """A loss below zero (here outside the regions, -4 points: that part ran faster than on
    one thread) was drawn as nothing, so the bar rose to 104 %; it is drawn hatched, down
    from the others' top, and unfilled (a white fill hid the waiting it overlapped)."""
    import matplotlib.pyplot as plt

    from wrapper.plots_scaling import loss_panel

    ok = pd.DataFrame([dict(strategy="owner", workers=2, efficiency=0.95, loss_wait=0.08,
                            loss_work=0.01, loss_outside=-0.04)])
    fig, ax = plt.subplots()
    loss_panel(ax, ok)
    tops = [p.get_y() + p.get_height() for p in ax.patches]
    assert max(tops) == pytest.approx(104.0) and tops[-1] == pytest.approx(100.0)
    assert [p.get_hatch() for p in ax.patches] == [None, None, None, None, "///"]
    # unfilled: the losses it cancels stay visible under the hatching
    assert ax.patches[-1].get_facecolor()[3] == 0.0
    plt.close(fig)
