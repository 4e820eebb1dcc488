"""Speedup curves: the report's OpenMP study, for both engines, on any scene.

Method (the report's, made repeatable):
1. the scene's fill and settle stages run once (LIGGGHTS, cached by hash) and
   save the settled bed;
2. every point (engine, strategy, workers) starts from that same bed and runs
   the rest of the process (the plug removed, discharge) for a fixed number of
   steps, ``repeats`` times, round robin (every point once, then again), so that
   a slow spell of a shared machine slows a round, not one point;
3. loop time excludes start-up and, for the reference solver, numba compile
   time (reported apart); speedup, efficiency and the Karp-Flatt serial
   fraction come from the medians, and the efficiency also round by round
   (:func:`round_ratio`: each run against its round's 1-worker run); the
   Amdahl prediction uses the measured single-worker profile (which phases
   run in parallel, which do not);
4. before and after the runs, and before every round after the first,
   :mod:`wrapper.machine_check` measures how many cores the machine delivers at
   each worker count (the curve's ceiling; each run's round's figure is its
   ``machine_eff``, and the time of one copy alone, the machine's own speed,
   its ``machine_loop_s``);
5. for the reference solver, the chunks' own cycle stamps split each
   multi-thread point's lost time into waiting, slower work and time outside
   the parallel regions (:func:`add_loss_budget`).
"""
from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import EngineNotFound, LghError, SceneError
from .machine_check import (ROUND, cpu_ticks, machine_check, outer_checks, report_line, round_figures,
                            steal_note, steal_pct)
from .result import write_csv_atomic
from .runs import run_scene
from .scene import (DischargeStage, LoadStage, OpenStage, RiggleStage, RotateStage, Scene, SettleStage,
                    WiggleStage, scene_from_dict)

# Phases that run serially in each engine, from how each is parallelised:
# LIGGGHTS (MPI domain decomposition) parallelises everything but its output;
# the reference solver's Python step loop, error checks and output are serial.
SERIAL_PHASES = {"liggghts": {"output"}, "reference": {"output", "other"}}

# The report's measured curve and its Amdahl bound (SEED.md): 2.92x on 8
# threads; contact force (80 %) parallel only -> 3.3x bound on 8 threads.
REPORT_SPEEDUP = {8: 2.92}
REPORT_PARALLEL_FRACTION = 0.80


@dataclass(frozen=True)
class Point:
    engine: str
    strategy: str  # "mpi" for LIGGGHTS
    workers: int


#: stages that a study times where the scene has one after a settle (a drum turning, a
#: cup shaking): the first of them, from the bed settled just before it
TIMED_MOTIONS = (WiggleStage, RotateStage, RiggleStage)


def _last_settle(scene: Scene) -> int:
    """The index of the settle stage the timed runs start after: the last one before the
    scene's first wiggle, rotate or riggle stage that follows a settle, else its last."""
    settles = [i for i, s in enumerate(scene.stages) if isinstance(s, SettleStage)]
    if not settles:
        raise SceneError(f"{scene.name}: stages: scaling needs a settle stage (the timed runs "
                         "start from the settled bed)")
    for i, s in enumerate(scene.stages):
        if isinstance(s, TIMED_MOTIONS) and settles[0] < i:
            return max(j for j in settles if j < i)
    return settles[-1]


def settled_bed(scene: Scene, out: Path, progress=None) -> Path:
    """Run the scene's stages up to its last settle (LIGGGHTS) and save the bed; its path."""
    data = scene.model_dump(mode="json")
    stages = list(data["stages"])
    last = _last_settle(scene)
    data["stages"] = stages[:last + 1] + [{"kind": "save"}]
    data["name"] = f"{scene.name}_bed"
    bed_scene = scene_from_dict(data, source_dir=scene.source_dir)
    res = run_scene(bed_scene, "liggghts", out=out, np=1, progress=progress)
    if not res.ok:
        raise RuntimeError(f"making the settled bed failed: {res.meta['error']}")
    return Path(res.meta["run_dir"]) / "bed.dump"


def timed_scene(scene: Scene, bed: Path, steps: int, source: str = "<dict>") -> Scene:
    """The scene after its settle, started from ``bed``, running ``steps`` steps in all
    (discharging, or turning or shaking its first turned or shaken wall; a :class:`SceneError` names ``source`` and the bed's problem: missing, unreadable,
    outside the domain, overlapping)."""
    data = scene.model_dump(mode="json")
    last = _last_settle(scene)
    rest = []
    for s in scene.stages[last + 1:]:
        if isinstance(s, OpenStage):
            rest.append(s.model_dump(mode="json"))
    # a scene that turns or shakes a wall after its settle (a drum, a cup) is timed doing
    # it: its first such stage, for the timed steps
    turn = next((s for s in scene.stages[last + 1:] if isinstance(s, TIMED_MOTIONS)), None)
    if turn is not None:
        rest.append({**turn.model_dump(mode="json"), "duration": steps * scene.timestep})
    else:
        rest.append({"kind": "discharge" if scene.measure.outlet else "run",
                     "duration": steps * scene.timestep})
    data["stages"] = [{"kind": "load", "file": str(Path(bed).resolve())}] + rest
    data["name"] = f"{scene.name}_timed"
    # Thermo output at its usual interval; no dumps in timed runs.
    data["measure"] = {**data["measure"], "dump_interval": None, "trace_every": None}
    return scene_from_dict(data, source=source, source_dir=scene.source_dir)


def refuse_spinning_workers() -> None:
    """Stop, before anything runs, a study whose reference runs would leave spinning workers.

    The reference points run in this process, one after another with the LIGGGHTS
    points and the machine check; with ``OMP_WAIT_POLICY=ACTIVE`` numba's idle
    OpenMP workers spin on their cores after the first reference run for the rest
    of the study, and every later run is timed beside them
    (:func:`reference_solver._jit.idle_workers_spin`)."""
    from reference_solver._jit import idle_workers_spin

    if idle_workers_spin():
        raise LghError(
            f"OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']}: after the first reference run, "
            "numba's idle OpenMP workers would spin on their cores for the rest of this study, "
            "beside every later run and the machine check (measured: LIGGGHTS on 2 ranks 31 % "
            "efficient instead of 95 %); unset OMP_WAIT_POLICY (libgomp's default spins a moment "
            "at a barrier, then sleeps) and rerun; nothing was run")


def need_one_worker(engines: dict[str, list[int]]) -> None:
    """Stop a study, before anything runs, whose worker list for an engine lacks 1: every
    speedup, efficiency, Karp-Flatt fraction and Amdahl figure is against that run (without
    it the study ran and printed NaN for all of them)."""
    for engine, workers in engines.items():
        if 1 not in workers:
            option = "--np" if engine == "liggghts" else "--threads"
            listed = ",".join(map(str, sorted(set(workers))))
            raise LghError(f"{option} {listed}: a speedup study of {engine} needs its 1-worker "
                           f"run, against which every speedup and efficiency is measured; "
                           f"add it (e.g. {option} 1,{listed}); nothing was run")


#: what a study writes into its folder besides the runs (removed when the next one starts)
STUDY_FILES = ("scaling.csv", "profile.csv", "machine_check.csv", "speedup.png", "report.md",
               "report.html")


def run_scaling(scene: Scene, out: Path, *, engines: dict[str, list[int]], strategies=("owner",),
                repeats: int = 3, steps: int = 2000, progress=None,
                bed: Path | None = None, round_checks: bool = True) -> pd.DataFrame:
    """Measure every point; write scaling.csv and speedup.png into ``out``; return the table.

    The machine check runs before and after the runs, and with ``round_checks`` before
    every round after the first too (each run's ``machine_eff``: its round's figure).

    Every run starts from one settled bed: LIGGGHTS makes it from the scene's stages
    up to its last settle (:func:`settled_bed`), or ``bed`` names one already made
    (a ``bed.dump`` of an earlier study or of a save stage), which is checked
    against the scene before anything runs; then no LIGGGHTS run is needed for a
    reference-only study.  Every run is measured anew, also where ``out`` holds an earlier
    study of the same points; only the settled bed is reused.  The earlier study's tables and
    report are removed when the runs start, and ``scaling.csv`` holds the runs so far after
    each one, so an interrupted study leaves what it measured and nothing of the last one."""
    out = Path(out)
    need_one_worker(engines)
    if "reference" in engines:
        refuse_spinning_workers()
    if bed is None:
        try:
            made = settled_bed(scene, out / "bed", progress=progress)
        except EngineNotFound as err:
            raise EngineNotFound(f"{err}; or start from a bed made earlier with --bed FILE "
                                 "(then --engine reference runs without LIGGGHTS)") from None
        timed = timed_scene(scene, made, steps)
        bed_note = f"settled by LIGGGHTS: {made}"
    else:
        if not Path(bed).is_file():
            raise SceneError(f"--bed {bed}: no such file")
        timed = timed_scene(scene, Path(bed), steps, source=f"--bed {bed} for {scene.name}")
        bed_note = f"given with --bed: {Path(bed).resolve()}"
    points = []
    for engine, workers in engines.items():
        for strat in (strategies if engine == "reference" else ("mpi",)):
            for w in workers:
                points.append(Point(engine, strat, w))
    rows, profiles = [], []
    # an earlier study's tables and report would sit beside this one's runs (which replace
    # its runs, point by point) until this one ends, and for good if it is interrupted
    for name in STUDY_FILES:
        (out / name).unlink(missing_ok=True)
    counts = sorted({p.workers for p in points})
    checks = [machine_check(counts, "before")]
    # repeats outermost (round robin over the points): a slow spell of a shared machine
    # then slows every point of one round instead of all repeats of one point
    each_round = round_checks and max(counts) > 1  # one worker: its figure is 1 by definition
    for r in range(repeats):
        if r and each_round:
            # the machine's ceiling in this round (machine_round_note): on this project's
            # 2-vCPU VM the two-copy check read 82 % and 100 % within an hour (session 24)
            checks.append(machine_check(counts, round_name(r)))
        ceiling, alone = round_figures(checks[-1] if r == 0 or each_round else None)
        for p in points:
            pdir = out / "points" / f"{p.engine}-{p.strategy}-{p.workers}-r{r}"
            kw = dict(np=p.workers) if p.engine == "liggghts" else dict(threads=p.workers, strategy=p.strategy)
            ticks = cpu_ticks()
            # force: every run measured now, in its round, never an earlier study's run of
            # the same point found in ``out`` (other code, perhaps, and another machine state)
            res = run_scene(timed, p.engine, out=pdir, progress=progress, force=True, **kw)
            stolen = steal_pct(ticks, cpu_ticks())
            m = res.meta
            row = dict(engine=p.engine, strategy=p.strategy, workers=p.workers, repeat=r,
                       status=m.get("status"), error=m.get("error"), wall_s=m.get("wall_s"),
                       loop_s=m.get("loop_s"), compile_s=m.get("compile_s", 0.0),
                       steps=m.get("steps"), steal_pct=stolen, run_dir=m.get("run_dir"),
                       machine_eff=ceiling.get(p.workers, np.nan), machine_loop_s=alone,
                       warnings=run_warnings(m))
            apr = m.get("atoms_per_rank")
            # LIGGGHTS' MPI load: the most atoms a rank held over the mean (1 = even split)
            row["mpi_imbalance"] = (apr["max"] * apr["procs"] / apr["atoms"]
                                    if apr and apr["atoms"] else np.nan)
            # the reference solver's parallel regions, for the loss budget (add_loss_budget)
            par = m.get("parallel") or {}
            row["compiled_steps"] = par.get("compiled_steps", np.nan)
            row["chunks"] = par.get("chunks", np.nan)
            row["busy_s"] = sum(par["busy_s"].values()) if par else np.nan
            row["region_s"] = sum(par["region_s"].values()) if par else np.nan
            # owner strategy: the share of the bed on the splits' boundary (sim.parallel_profile)
            share = par.get("boundary_share")
            row["boundary_share"] = np.nan if share is None else share
            n = res.thermo["atoms"].mean() if len(res.thermo) else float("nan")
            row["particle_steps_per_s"] = (row["steps"] or 0) * n / row["loop_s"] if row["loop_s"] else np.nan
            rows.append(row)
            # the runs so far (as lgh bench does): an interrupted study keeps what it measured
            write_csv_atomic(pd.DataFrame(rows), out / "scaling.csv")
            if res.ok:
                for _, t in res.timings.iterrows():
                    profiles.append(dict(engine=p.engine, strategy=p.strategy, workers=p.workers,
                                         repeat=r, phase=t["phase"], seconds=t["seconds"]))
    checks.append(machine_check(counts, "after"))
    check = pd.concat(checks, ignore_index=True)
    table = pd.DataFrame(rows)
    prof = pd.DataFrame(profiles)
    table = add_scaling_metrics(table, prof)
    table["machine"] = f"{platform.node()} {platform.machine()} {os.cpu_count()} cores"
    table["cores"] = os.cpu_count() or 1  # speedup.png marks the points beyond it
    table["bed"] = bed_note
    write_csv_atomic(table, out / "scaling.csv")
    write_csv_atomic(prof, out / "profile.csv")
    write_csv_atomic(check, out / "machine_check.csv")
    from .plots_scaling import speedup_plot

    speedup_plot(table, prof, out / "speedup.png", title=f"{scene.name}: speedup", check=check)
    write_scaling_report(scene, table, out, check)
    table.attrs["machine_check"] = check
    return table


#: repeats of one point that spread by more than this (max - min over the median) are named
#: in the report: the machine's speed changed between the runs (seen on a shared 2-vCPU VM:
#: 2-thread hopper runs of 0.44 and 0.55-0.63 s in one study, the 1-thread runs within 6 %)
SPREAD_NOTE = 0.10


def spread(values) -> float:
    """``(max - min) / median`` of a point's repeats (0 for one repeat, NaN for none)."""
    v = pd.Series(values, dtype=float).dropna()
    if v.empty:
        return float("nan")
    return float((v.max() - v.min()) / v.median())


def round_ratio(table: pd.DataFrame, by: list[str], base: dict, rate: pd.Series) -> pd.Series:
    """Each row's ``rate`` over that of its *own round's* base run: the ok row with the
    same ``by`` columns and ``repeat``, and the values of ``base`` in its columns (e.g.
    ``{"workers": 1}``); NaN where either run failed or did not run.

    A study runs its points round robin, so a point and its base run minutes apart at
    most; a drift of the machine's speed between rounds, which moves the medians of
    different points differently, cancels in the ratio.  (On this project's VM the
    efficiency of the medians read 107.8 % for LIGGGHTS' 2 ranks on hopper_medium in
    one study and 99.7 % round by round, its rounds 92-108 %.)"""
    keys = [*by, "repeat"]
    ok = (table.status == "ok").to_numpy()
    sel = ok.copy()
    for col, val in base.items():
        sel &= (table[col] == val).to_numpy()
    ref = pd.Series(rate.to_numpy()[sel],
                    index=pd.MultiIndex.from_frame(table.loc[sel, keys]))
    ref = ref[~ref.index.duplicated()]  # ``by`` too coarse for one base run a round: the first
    look = pd.MultiIndex.from_frame(table[keys])
    out = rate.to_numpy() / ref.reindex(look).to_numpy()
    return pd.Series(np.where(ok, out, np.nan), index=table.index)


def median_table(table: pd.DataFrame) -> pd.DataFrame:
    """One row per (engine, strategy, workers): medians of the ok repeats, how many, and
    the spread of their loop times (:func:`spread`)."""
    ok = table[table.status == "ok"]
    cols = ["loop_s", "compile_s", "particle_steps_per_s", "speedup", "efficiency", "karp_flatt",
            "amdahl_speedup", "mpi_imbalance"] + [
        c for c in ("round_efficiency", "round_vs_liggghts", "steal_pct", "boundary_share",
                    *LOSSES) if c in ok]
    g = ok.groupby(["engine", "strategy", "workers"])
    med = g[cols].median()
    med.insert(0, "repeats_ok", g.size())
    med.insert(2, "loop_spread", g["loop_s"].agg(spread))
    for col, short in (("round_efficiency", "round_eff"), ("round_vs_liggghts", "round_vs_liggghts")):
        if col in ok:
            at = med.columns.get_loc(col) + 1
            med.insert(at, f"{short}_min", g[col].min())
            med.insert(at + 1, f"{short}_max", g[col].max())
    return med.reset_index()


def spread_note(med: pd.DataFrame, limit: float = SPREAD_NOTE) -> str:
    """A sentence naming the points whose repeats spread by more than ``limit``, or ''."""
    wide = med[med.loop_spread > limit]
    if wide.empty:
        return ""
    names = ", ".join(f"{r.engine} {r.strategy} x{r.workers} ({100 * r.loop_spread:.0f} %)"
                      for r in wide.itertuples())
    return (f"Repeats spread by more than {100 * limit:.0f} % (max - min over the median loop "
            f"time): {names}. The runs' speed varied (a shared machine, or loops too short to time "
            "well); the medians carry that, and scaling.csv holds every repeat.")


#: where the efficiency of the medians and the median of the rounds' efficiencies differ by
#: more than this, the report says so: the reports print whole per cents, and in the calmer
#: studies on this project's VM the two agreed within 1 point (4-11 in the noisy ones)
ROUND_NOTE = 0.03


def round_note(med: pd.DataFrame, limit: float = ROUND_NOTE) -> str:
    """A sentence giving, round by round (median and range of :func:`round_ratio`), each
    multi-worker point's efficiency against the same round's 1-worker run and each
    reference point's throughput against the same round's LIGGGHTS 1-rank run, naming
    the points whose efficiency differs from that of the medians by more than ``limit``."""
    if "round_efficiency" not in med:
        return ""
    rows = med[(med.workers > 1) & med.round_efficiency.notna()]
    pct = lambda v: f"{100 * v:.0f} %"  # noqa: E731
    parts = [f"{r.engine} {r.strategy} x{r.workers} {pct(r.round_efficiency)} "
             f"({100 * r.round_eff_min:.0f}-{pct(r.round_eff_max)})" for r in rows.itertuples()]
    vs = (med[(med.engine == "reference") & med.round_vs_liggghts.notna()]
          if "round_vs_liggghts" in med else med.iloc[0:0])
    against = [f"{r.strategy} x{r.workers} {r.round_vs_liggghts:.2f}x ({r.round_vs_liggghts_min:.2f}-"
               f"{r.round_vs_liggghts_max:.2f}x)" for r in vs.itertuples()]
    clauses = ([f"efficiency against the 1-worker run {', '.join(parts)}"] if parts else []) + \
        ([f"the reference solver's throughput against LIGGGHTS on 1 rank {', '.join(against)}"]
         if against else [])
    if not clauses:
        return ""
    text = ("Round by round (each run against a run of its own round, minutes apart at most, "
            "so that a drift of the machine's speed between rounds cancels; median and range "
            "over the rounds; scaling.csv: round_efficiency, round_vs_liggghts): "
            + "; ".join(clauses) + ".")
    off = rows[(rows.round_efficiency - rows.efficiency).abs() > limit]
    if len(off):
        names = ", ".join(f"{r.engine} {r.strategy} x{r.workers} ({pct(r.efficiency)} from the "
                          f"medians, {pct(r.round_efficiency)} round by round)" for r in off.itertuples())
        text += (f" The efficiency of the medians and the round-by-round one differ by more "
                 f"than {100 * limit:.0f} points for {names}: the "
                 "machine's speed changed between the rounds, which the round-by-round figure "
                 "cancels and the medians do not (a change within a round shows in neither "
                 "but in the range).")
    return text


def point_name(key) -> str:
    """How the reports name a point from its group key, the worker count last:
    ``reference owner x2``, or with a bench's bed first, ``500 sliding reference owner x2``."""
    return " ".join(str(k) for k in key[:-1]) + f" x{key[-1]}"


#: how a run's warnings (run.json) are joined in the ``warnings`` column of scaling.csv
#: and bench.csv
WARNING_SEP = " | "


def run_warnings(meta: dict) -> str:
    """A run's warnings (its run.json's list) as one ``warnings`` cell."""
    return WARNING_SEP.join(meta.get("warnings") or ())


def warnings_note(table: pd.DataFrame, by=()) -> str:
    """A sentence giving each warning the runs recorded (column ``warnings``) and the
    points (``by`` + engine, strategy, workers) whose runs gave it, or ''.  ``lgh run``
    prints a run's warnings; a study's runs print nothing, so without this an
    oversubscribed point (more workers than cores) or an engine's warning was in the
    run directories only."""
    if "warnings" not in table:
        return ""
    seen: dict[str, list[str]] = {}
    for key, g in table.groupby([*by, "engine", "strategy", "workers"], sort=False):
        name = point_name(key)
        cells = g["warnings"].fillna("").astype(str)
        for w in dict.fromkeys(x for c in cells if c for x in c.split(WARNING_SEP)):
            hits = int(cells.map(lambda c: w in c.split(WARNING_SEP)).sum())
            seen.setdefault(w, []).append(f"{name} ({hits} of {len(g)} runs)")
    if not seen:
        return ""
    return ("The runs warned (each run's run.json; column warnings): "
            + "; ".join(f"{', '.join(points)}: {w}" for w, points in seen.items()) + ".")


def fastest_note(med: pd.DataFrame) -> str:
    """A sentence ranking the points at each worker count by their median throughput, the
    fastest first (which engine and strategy to run a long job with), or '' for one point."""
    parts = []
    for w, g in med.groupby("workers"):
        g = g[g.particle_steps_per_s.notna()].sort_values("particle_steps_per_s", ascending=False)
        if len(g) < 2:
            continue
        ranked = [f"{r.engine} {r.strategy} {r.particle_steps_per_s / 1e6:.2f} M" for r in g.itertuples()]
        parts.append(f"{w} worker{'s' if w > 1 else ''}: " + " > ".join(ranked))
    if not parts:
        return ""
    return ("Fastest first, in particle-steps per second (medians of this study, this machine): "
            + "; ".join(parts) + " (points closer than their repeats' spread may swap places "
            "in a rerun).")


#: a round whose machine check read at least this at a point's worker count gave that point
#: its cores (machine_round_note): the issue's own target for 2 threads
MACHINE_FULL = 0.95


def machine_round_note(table: pd.DataFrame, full: float = MACHINE_FULL, by=(),
                       source: str = "scaling.csv") -> str:
    """A sentence on the machine check of each round (``machine_eff``): its range at
    each multi-worker count, and each multi-worker point's round-by-round efficiency
    (``round_efficiency``) over the rounds whose check read at least ``full`` there (the
    rounds in which the machine delivered the cores), or '' where fewer than two rounds
    have a check (one round, or the round checks left out).

    A round is a ``repeat``, within each value of the ``by`` columns (``lgh bench``:
    its rounds are each bed's repeats, ``by=["particles", "model"]``); ``source`` is the
    file the columns are in."""
    if "machine_eff" not in table or "round_efficiency" not in table:
        return ""
    by = list(by)
    ok = table[(table.status == "ok") & (table.workers > 1) & table.machine_eff.notna()]
    rounds = [*by, "repeat"]
    if ok.groupby(rounds).ngroups < 2:  # one round's check (or none): the check before the runs says it
        return ""
    per_round = ok.groupby(["workers", *rounds]).machine_eff.first()
    ranges = [f"{w} workers {100 * g.min():.0f}-{100 * g.max():.0f} % (median {100 * g.median():.0f} %)"
              for w, g in per_round.groupby(level="workers")]
    parts = []
    for key, g in ok.groupby([*by, "engine", "strategy", "workers"], sort=False):
        name = point_name(key)
        good = g[g.machine_eff >= full].round_efficiency.dropna()
        if good.empty:
            parts.append(f"{name}: no such round")
        else:
            parts.append(f"{name} {100 * good.median():.0f} % "
                         f"({100 * good.min():.0f}-{100 * good.max():.0f} %, {good.size} of "
                         f"{g.round_efficiency.notna().sum()} rounds)")
    return (f"Machine check before each round ({source}: machine_eff; the first round's is "
            "the check before the runs): " + ", ".join(ranges) + ". Round by round, in the "
            f"rounds whose check read at least {100 * full:.0f} % at the point's worker count: "
            + "; ".join(parts) + ". (A round's check runs before it, minutes from its last "
            "run: it tells a round the machine slowed in, not by how much each run lost.)"
            + machine_speed_clause(table, rounds))


#: a round whose check's one copy alone took longer than the rounds' median by more than
#: this is named (machine_speed_clause): as for the repeats' spread (SPREAD_NOTE); on this
#: project's VM the copy took 77-86 ms in most rounds of a bench and 143 ms in one (session 25)
SLOW_ROUND = 0.10


def round_name(key) -> str:
    """``round 2`` (lgh scaling) or ``round 2 of 100000 sliding`` (lgh bench: the ``by``
    columns' values after it) from a group key ending in the repeat: the label of the
    check run before that round in machine_check.csv."""
    key = key if isinstance(key, tuple) else (key,)
    return f"{ROUND}{key[-1]}" + (" of " + " ".join(str(k) for k in key[:-1]) if len(key) > 1 else "")


def round_machine_speed(table: pd.DataFrame, rounds: list[str]) -> pd.Series:
    """Each round's ``machine_loop_s`` (the check's one copy alone before it), indexed by
    the ``rounds`` columns; empty where the table has none."""
    if "machine_loop_s" not in table:
        return pd.Series(dtype=float)
    return table.groupby(rounds).machine_loop_s.first().dropna()


def slow_rounds(table: pd.DataFrame, rounds: list[str], limit: float = SLOW_ROUND) -> pd.Series:
    """The rounds whose machine ran slower than the rounds' median by more than ``limit``
    (machine_speed_clause's rule), as their time over the median; empty with fewer than
    two rounds' figures."""
    per_round = round_machine_speed(table, rounds)
    if per_round.size < 2:
        return per_round.iloc[0:0]
    ratio = per_round / per_round.median()
    return ratio[ratio > 1 + limit]


def machine_speed_clause(table: pd.DataFrame, rounds: list[str], limit: float = SLOW_ROUND) -> str:
    """A sentence on the machine's own speed round by round (``machine_loop_s``: the
    check's loop time for one copy alone): its range, and the rounds slower than the
    median by more than ``limit``; '' where fewer than two rounds have a figure."""
    per_round = round_machine_speed(table, rounds)
    if per_round.size < 2:
        return ""
    med = per_round.median()
    text = (f" The check's one copy alone took {1e3 * per_round.min():.0f}-{1e3 * per_round.max():.0f} ms "
            f"(median {1e3 * med:.0f} ms; machine_loop_s)")
    slow = slow_rounds(table, rounds, limit)
    if slow.empty:
        return text + f": no round's machine was more than {100 * limit:.0f} % slower than the median."
    names = ", ".join(f"{round_name(key)} ({ratio:.2f}x)" for key, ratio in slow.items())
    return (text + f"; slower than the median by more than {100 * limit:.0f} % before {names}: the "
            "whole machine ran slower then, which the efficiencies (runs against runs of the same "
            "round) do not show and the throughputs of those rounds do.")


def study_notes(table: pd.DataFrame, med: pd.DataFrame, check: pd.DataFrame | None) -> list[str]:
    """The sentences a study's report and ``lgh scaling`` both print, in order: the machine
    check before and after the runs, the runs' warnings, the repeats' spread, the efficiency round by round,
    the machine check round by round, the steal time, the ranking, the loss budget (empty
    ones left out)."""
    notes = [report_line(outer_checks(check)), warnings_note(table), spread_note(med), round_note(med),
             machine_round_note(table), steal_note(table), fastest_note(med), loss_note(med)]
    return [n for n in notes if n]


def write_scaling_report(scene: Scene, table: pd.DataFrame, out: Path,
                         check: pd.DataFrame | None = None) -> Path:
    """report.md and a self-contained report.html (speedup.png embedded) of a scaling study."""
    from .htmlpage import markdown_table, markdown_to_html, page

    med = median_table(table)
    machine = table["machine"].iloc[0] if len(table) else ""
    failed = table[table.status != "ok"]
    bed = f" ({table['bed'].iloc[0]})" if len(table) and "bed" in table else ""
    note = (f"Machine: {machine}. Medians of the repeats, each from the same settled bed{bed}; "
            "loop time excludes start-up and numba compile time (compile_s, apart). "
            f"Serial phases assumed by the Amdahl prediction: "
            + "; ".join(f"{e}: {', '.join(sorted(p))}" for e, p in SERIAL_PHASES.items()) + ".")
    note = "\n\n".join([note, *study_notes(table, med, check)])
    fails = "".join(f"\n- FAILED {r.engine} {r.strategy} x{r.workers} repeat {r.repeat}: {r.error}"
                    for r in failed.itertuples())
    md = (f"# {scene.name}: speedup\n\n{note}\n\n" + markdown_table(med)
          + (f"\n{fails}\n" if fails else "") + "\n\n![speedup](speedup.png)\n")
    (out / "report.md").write_text(md)
    path = out / "report.html"
    path.write_text(page(f"{scene.name} speedup", markdown_to_html(md, out)))
    return path


def karp_flatt(speedup: float, n: int) -> float:
    """Experimentally determined serial fraction e = (1/S - 1/n) / (1 - 1/n)."""
    if n <= 1:
        return float("nan")
    return (1.0 / speedup - 1.0 / n) / (1.0 - 1.0 / n)


def amdahl(parallel_fraction: float, n) -> np.ndarray:
    return 1.0 / ((1.0 - parallel_fraction) + parallel_fraction / np.asarray(n, float))


def parallel_fraction(prof: pd.DataFrame, engine: str, strategy: str) -> float:
    """Share of the single-worker loop time spent in phases that run in parallel."""
    p1 = prof[(prof.engine == engine) & (prof.strategy == strategy) & (prof.workers == 1)]
    if p1.empty:
        return float("nan")
    per_phase = p1.groupby("phase")["seconds"].median()
    total = per_phase.sum()
    serial = per_phase[per_phase.index.isin(SERIAL_PHASES.get(engine, set()))].sum()
    return float(1.0 - serial / total) if total > 0 else float("nan")


#: the loss budget's columns (add_loss_budget) and what each one is
LOSSES = {
    "loss_wait": "threads waiting at the ends of the parallel regions (an uneven split, "
                 "starting and ending a region)",
    "loss_work": "the threads' own work taking longer than the same work on one thread "
                 "(any cause: contention for caches or memory, data moving between cores, a "
                 "slower core or thread)",
    "loss_outside": "time outside the parallel regions not shared out (list rebuilds, the "
                    "steps run from Python after each rebuild, the serial part of each step)",
}


def add_loss_budget(table: pd.DataFrame) -> pd.DataFrame:
    """Where a reference point's parallel efficiency went, against its 1-thread point.

    Per step, from the medians of the repeats: ``T`` the loop time, ``R`` the two
    parallel regions' time and ``B`` the chunks' time in them summed over the
    chunks (run.json's ``parallel``, over the compiled steps), ``n`` the threads.
    The time ``n T - T1`` that ``n`` threads spend beyond one thread's loop
    splits exactly into waiting ``n R - B``, extra work ``B - B1`` and the rest
    ``n (T - R) - (T1 - B1)``, outside the regions; each over ``n T``, so that
    ``efficiency + loss_wait + loss_work + loss_outside = 1`` (given equal steps
    per point, as a study runs them).  LIGGGHTS rows and 1-thread rows get NaN, and
    so do rows whose run had other than one chunk per thread (``chunks_per_thread``
    > 1: a chunk's time from its region's start then includes the chunks its
    thread ran before it).
    """
    table = table.copy()
    for col in LOSSES:
        table[col] = np.nan
    if "busy_s" not in table:
        return table
    ok = table[(table.status == "ok") & (table.engine == "reference") & (table.busy_s > 0)]
    if "chunks" in ok:
        ok = ok[ok.chunks == ok.workers]
    for strat, g in ok.groupby("strategy"):
        per = pd.DataFrame({"workers": g.workers, "t": g.loop_s / g.steps,
                            "r": g.region_s / g.compiled_steps, "b": g.busy_s / g.compiled_steps})
        med = per.groupby("workers").median()
        if 1 not in med.index:
            continue
        t1, b1 = med.loc[1, "t"], med.loc[1, "b"]
        for w, m in med.iterrows():
            if w == 1:
                continue
            total = w * m.t
            sel = (table.engine == "reference") & (table.strategy == strat) & (table.workers == w)
            wait, work = (w * m.r - m.b) / total, (m.b - b1) / total
            table.loc[sel, "loss_wait"] = wait
            table.loc[sel, "loss_work"] = work
            table.loc[sel, "loss_outside"] = 1.0 - t1 / total - wait - work
    return table


def loss_note(med: pd.DataFrame) -> str:
    """The loss budget of each multi-thread reference point as sentences, or ''."""
    if "loss_wait" not in med:
        return ""
    rows = med[med.loss_wait.notna()]
    if rows.empty:
        return ""

    def less(share, what):
        # a share can be negative (a term measured faster than on one thread): "+ 1", not "- -1"
        points = round(100 * share)
        return f" {'-' if points >= 0 else '+'} {abs(points)} ({what})"

    parts = []
    for r in rows.itertuples():
        share = getattr(r, "boundary_share", np.nan)
        cut = (f", {100 * share:.0f} % of the particles on the boundary of a thread's share"
               if share == share else "")
        parts.append(f"{r.strategy} x{r.workers}: efficiency {100 * r.efficiency:.0f} % = 100"
                     + less(r.loss_wait, "waiting") + less(r.loss_work, "slower work")
                     + less(r.loss_outside, "outside the regions") + cut)
    legend = "; ".join(f"{k.removeprefix('loss_')}: {v}" for k, v in LOSSES.items())
    if "boundary_share" in rows and rows.boundary_share.notna().any():
        legend += ("; boundary (owner strategy, scaling.csv: boundary_share): particles that a "
                   "later thread's pairs also name: their sums are finished in the step's second "
                   "part, and both cores touch their data; the share grows as a bed is cut into "
                   "more, smaller pieces")
    return ("Where the reference solver's efficiency went, per step against its 1-thread run "
            "(scaling.csv: loss_wait, loss_work, loss_outside, from the chunks' own cycle "
            "counts): " + "; ".join(parts) + ". (" + legend + ".)")


def add_scaling_metrics(table: pd.DataFrame, prof: pd.DataFrame) -> pd.DataFrame:
    """Speedup, efficiency, Karp-Flatt and Amdahl prediction per row (from medians), and
    round by round (:func:`round_ratio`) each row's efficiency against its round's 1-worker
    run (``round_efficiency``) and its throughput against its round's LIGGGHTS 1-rank run
    (``round_vs_liggghts``)."""
    table = table.copy()
    for col in ("speedup", "efficiency", "karp_flatt", "amdahl_speedup", "parallel_fraction"):
        table[col] = np.nan
    ok = table[table.status == "ok"]
    for (engine, strat), g in ok.groupby(["engine", "strategy"]):
        med = g.groupby("workers")["loop_s"].median()
        if 1 not in med.index:
            continue
        pf = parallel_fraction(prof, engine, strat) if len(prof) else float("nan")
        for w, t in med.items():
            s = med[1] / t
            sel = (table.engine == engine) & (table.strategy == strat) & (table.workers == w)
            table.loc[sel, "speedup"] = s
            table.loc[sel, "efficiency"] = s / w
            table.loc[sel, "karp_flatt"] = karp_flatt(s, w)
            table.loc[sel, "parallel_fraction"] = pf
            table.loc[sel, "amdahl_speedup"] = float(amdahl(pf, w)) if pf == pf else np.nan
    table["round_efficiency"] = round_ratio(table, ["engine", "strategy"], {"workers": 1},
                                            1.0 / table["loop_s"]) / table["workers"]
    # throughput against LIGGGHTS' 1-rank run of the same round (the same bed and steps)
    table["round_vs_liggghts"] = round_ratio(
        table, [], {"engine": "liggghts", "strategy": "mpi", "workers": 1},
        table["particle_steps_per_s"])
    return add_loss_budget(table)
