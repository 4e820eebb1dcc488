"""Throughput of both engines on dense beds (10k, 100k, 900k particles).

Each point is a separate ``lgh run`` process (so its peak memory is its own),
from the same lattice bed (wrapper.bedgen), repeated round robin (every point
once, then again), with the machine check before and after the runs and before every
round after the first; the table reports medians.  Particle-steps per second = particles x steps / loop time (compile
and setup excluded); contact-steps per second uses the bed's contact count.
"""
from __future__ import annotations

import json
import os
import platform
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from .bedgen import count_contacts, lattice_bed, write_bed
from .launch import die_with_parent
from .machine_check import (cpu_ticks, machine_check, outer_checks, report_line, round_figures,
                            steal_note, steal_pct)
from .result import write_csv_atomic
from .scaling import machine_round_note, round_name, round_ratio, run_warnings, spread, warnings_note

RADIUS = 0.0015  # m
# Contact models of the same bed, from the full one to the leanest (what "modelling only
# what a scene needs" saves): friction, rolling friction and cohesion as the deck and the
# reference solver get them.  "sliding" is the classic bench (the default); "cohesive" is
# sliding plus SJKR cohesion (what the cohesion term costs).
MODELS = {
    "full": dict(friction=0.5, wall_friction=0.4, rolling=0.1, cohesion=None),  # + cdt
    "sliding": dict(friction=0.5, wall_friction=0.4, rolling=None, cohesion=None),
    "frictionless": dict(friction=0.0, wall_friction=0.0, rolling=None, cohesion=None),
    "cohesive": dict(friction=0.5, wall_friction=0.4, rolling=None, cohesion=3e5),  # J/m^3
}
#: a point's process: runs its command and prints the command's peak memory; it and the
#: command die with their parent (launch.die_with_parent: prctl PR_SET_PDEATHSIG = 1, SIGTERM
#: = 15), so a bench killed alone (`kill PID`) leaves no point running on (it did: a 900k
#: point ran on for minutes, writing into its run directory).  The prctl is written out, not
#: imported from wrapper.launch: importing the wrapper package (pandas) takes ~1 s a point
MEM_WRAPPER = ("import ctypes, resource, subprocess, sys\n"
               "def die_with_parent():\n"
               "    try:\n"
               "        ctypes.CDLL(None, use_errno=True).prctl(1, 15)\n"
               "    except (OSError, AttributeError):\n"
               "        pass\n"
               "p = subprocess.run(sys.argv[1:], preexec_fn=die_with_parent)\n"
               "print('LGH_MAXRSS_KB', resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
               "print('LGH_EXIT', p.returncode)\n"
               "sys.exit(p.returncode)")


def measured(cmd: list[str]) -> subprocess.CompletedProcess:
    """Run ``cmd`` in a point's process (MEM_WRAPPER): its output, exit code, a line
    ``LGH_MAXRSS_KB n`` with its peak memory and a line ``LGH_EXIT n`` with its exit
    status (negative: the signal that killed it)."""
    return subprocess.run([sys.executable, "-c", MEM_WRAPPER, *cmd], capture_output=True,
                          text=True, preexec_fn=die_with_parent)


def bench_case(n: int, folder: Path, steps: int, model: str = "sliding") -> Path:
    """Write a bed of ``n`` spheres and a box scene that loads it and runs ``steps`` steps,
    with the contact model ``model`` (a key of MODELS)."""
    mod = MODELS[model]
    extra = "" if mod["rolling"] is None else f"rolling_friction = {mod['rolling']!r}\n"
    if mod["cohesion"] is not None:
        extra += f"cohesion_energy_density = {mod['cohesion']!r}\n"
    folder.mkdir(parents=True, exist_ok=True)
    pos, lo, hi = lattice_bed(n, RADIUS)
    write_bed(folder / "bed.dump", pos, RADIUS, lo, hi)
    lo, hi = lo.tolist(), hi.tolist()  # Python floats: their repr is valid TOML
    (folder / "contacts.json").write_text(json.dumps({"contacts": count_contacts(pos, RADIUS)}))
    walls = [("floor", "z", 0.0), ("xlo", "x", 0.0), ("xhi", "x", hi[0]),
             ("ylo", "y", 0.0), ("yhi", "y", hi[1])]
    wall_toml = "".join(f'\n[[walls]]\nkind = "plane"\nname = "{nm}"\nmaterial = "steel"\naxis = "{ax}"\n'
                        f"position = {pos_!r}\n" for nm, ax, pos_ in walls)
    dt = 1.1486275619633289e-05  # 0.2 Rayleigh time of these beads
    case = f'''# Benchmark: {n} glass beads on a lattice in a box (written by lgh bench)
name = "bench_{n}"

[domain]
lo = [{lo[0] - 2 * RADIUS!r}, {lo[1] - 2 * RADIUS!r}, {lo[2] - 2 * RADIUS!r}]
hi = [{hi[0] + 2 * RADIUS!r}, {hi[1] + 2 * RADIUS!r}, {hi[2]!r}]

[materials.glass]
density = 2500.0
youngs_modulus = 5.0e7
poisson_ratio = 0.25

[materials.steel]
density = 7800.0
youngs_modulus = 2.0e8
poisson_ratio = 0.3

[[contacts]]
materials = ["glass", "glass"]
restitution = 0.6
friction = {mod["friction"]!r}
{extra}
[[contacts]]
materials = ["glass", "steel"]
restitution = 0.6
friction = {mod["wall_friction"]!r}
{extra}
[particles]
material = "glass"
size = {{ kind = "constant", radius = {RADIUS!r} }}
{wall_toml}
[[stages]]
kind = "load"
file = "bed.dump"

[[stages]]
kind = "run"
duration = {steps * dt!r}

[measure]
thermo_interval = {steps * dt / 4!r}

[numerics]
timestep = {dt!r}
skin = 0.00075
# A resting bed: the worst-case free fall through this tall box that the check
# assumes never happens here.
max_overlap = 0.25
'''
    path = folder / (f"bench_{n}.toml" if model == "sliding" else f"bench_{n}_{model}.toml")
    path.write_text(case)
    return path


def run_point(case: Path, engine: str, workers: int, strategy: str, out: Path) -> dict:
    lgh = Path(sys.executable).parent / "lgh"
    cmd = [str(lgh), "run", str(case), "--engine", engine, "--out", str(out), "--force"]
    cmd += ["--np", str(workers)] if engine == "liggghts" else ["--threads", str(workers), "--strategy", strategy]
    ticks = cpu_ticks()
    proc = measured(cmd)
    stolen = steal_pct(ticks, cpu_ticks())
    rss = next((int(line.split()[1]) for line in proc.stdout.splitlines()
                if line.startswith("LGH_MAXRSS_KB")), None)
    run_dirs = [Path(line) for line in proc.stdout.splitlines() if line.startswith(str(out))]
    meta = json.loads((run_dirs[-1] / "run.json").read_text()) if run_dirs else {}
    status = meta.get("status", "failed")
    error = meta.get("error") or ("" if status == "ok" else point_error(proc))
    return {"status": status, "error": error,
            "loop_s": meta.get("loop_s"), "wall_s": meta.get("wall_s"), "compile_s": meta.get("compile_s", 0.0),
            "steps": meta.get("steps"), "steal_pct": stolen,
            # owner strategy: the share of the bed on the threads' boundary (sim.parallel_profile)
            "boundary_share": (meta.get("parallel") or {}).get("boundary_share"),
            "peak_rss_mb": rss / 1024 if rss else None,
            "run_dir": str(run_dirs[-1]) if run_dirs else None, "warnings": run_warnings(meta)}


def point_error(proc: subprocess.CompletedProcess) -> str:
    """Why a point whose run recorded no error failed: how its ``lgh run`` ended (a signal:
    the out-of-memory killer's is SIGKILL, and leaves no line of its own), then the end of
    its stderr.  Only where the run failed: a finished run's stderr holds its warnings."""
    code = next((int(line.split()[1]) for line in proc.stdout.splitlines()
                 if line.startswith("LGH_EXIT ")), proc.returncode)
    how = (f"lgh run killed by {signal.Signals(-code).name}"
           + (" (as the kernel's out-of-memory killer kills)" if code == -signal.SIGKILL else "")
           if code < 0 else f"lgh run exit code {code}")
    tail = proc.stderr.strip()[-300:]
    return f"{how}: {tail}" if tail else how


#: what a bench writes into its folder besides its beds and runs (lgh bench writes the last
#: two; removed when the next bench starts, as scaling.STUDY_FILES)
BENCH_FILES = ("bench.csv", "machine_check.csv", "bench.md", "bench.png")


def run_bench(out: Path, sizes=(10_000, 100_000, 900_000), workers=None, repeats: int = 3,
              engines=("liggghts", "reference"), strategies=("owner", "pair"),
              pstep_budget: float = 2e7, models=("sliding",), steps: int | None = None,
              round_checks: bool = True) -> pd.DataFrame:
    """Time every point (engine, strategy, workers) on each bed, ``repeats`` rounds;
    ``steps`` timed steps a run, or ``pstep_budget`` particle-steps over the bed size.

    The machine check runs before and after the runs, and with ``round_checks`` before
    every round after the first too (a round: every point of one bed and model once);
    each run's ``machine_eff`` is its round's figure at its worker count (1 for one
    worker, NaN where its round had no check)."""
    out = Path(out)
    workers = sorted(set(workers or (1, os.cpu_count() or 1)))
    # the last bench's table, report and plot would sit beside this one's runs until it ends,
    # and for good if it is interrupted (bench.csv then holds the runs so far)
    for name in BENCH_FILES:
        (out / name).unlink(missing_ok=True)
    checks = [machine_check(workers, "before")]
    each_round = round_checks and max(workers) > 1  # one worker: its figure is 1 by definition
    rows, done = [], 0
    for n in sizes:
        nsteps = steps or max(20, int(pstep_budget / n))
        for model in models:
            case = bench_case(n, out / f"bed_{n}", nsteps, model)
            contacts = json.loads((case.parent / "contacts.json").read_text())["contacts"]
            # repeats outermost (round robin over the points): a slow spell of a shared
            # machine then slows every point of a round, not all repeats of one point
            points = [(engine, strat, w) for engine in engines
                      for strat in (strategies if engine == "reference" else ("mpi",))
                      for w in workers]
            for r in range(repeats):
                if done and each_round:
                    # the machine's ceiling in this round (scaling.machine_round_note)
                    checks.append(machine_check(workers, round_name((n, model, r))))
                ceiling, alone = round_figures(checks[-1] if done == 0 or each_round else None)
                done += 1
                for engine, strat, w in points:
                    tag = f"{n}-{model}-{engine}-{strat}-{w}-r{r}" if model != "sliding" else \
                        f"{n}-{engine}-{strat}-{w}-r{r}"
                    res = run_point(case, engine, w, strat, out / "points" / tag)
                    loop = res["loop_s"] or float("nan")
                    rows.append(dict(particles=n, model=model, contacts=contacts, engine=engine,
                                     strategy=strat, workers=w, repeat=r, **res,
                                     machine_eff=ceiling.get(w, np.nan), machine_loop_s=alone,
                                     particle_steps_per_s=n * (res["steps"] or 0) / loop,
                                     contact_steps_per_s=contacts * (res["steps"] or 0) / loop))
                    print(f"bench {n:>7} {model:<12} {engine:<9} {strat:<5} x{w} r{r}: {res['status']} "
                          f"{rows[-1]['particle_steps_per_s'] / 1e6:6.2f} M p-steps/s", file=sys.stderr)
                    write_csv_atomic(pd.DataFrame(rows), out / "bench.csv")
    checks.append(machine_check(workers, "after"))
    check = pd.concat(checks, ignore_index=True)
    write_csv_atomic(check, out / "machine_check.csv")
    table = add_round_columns(pd.DataFrame(rows))
    table["machine"] = machine_line()
    write_csv_atomic(table, out / "bench.csv")
    table.attrs["machine_check"] = check
    return table


#: a bench's rounds: each bed's (and contact model's) repeats
ROUNDS_BY = ["particles", "model"]


def add_round_columns(table: pd.DataFrame) -> pd.DataFrame:
    """``round_ratio`` and ``round_efficiency``: each run against its own round's LIGGGHTS
    1-rank run and 1-worker run (the rounds are a bed's points one after the other: a
    drift of the machine between rounds cancels)."""
    table = table.copy()
    if "model" not in table:
        table["model"] = "sliding"
    rate = table.particle_steps_per_s
    table["round_ratio"] = round_ratio(table, ROUNDS_BY,
                                       {"engine": "liggghts", "strategy": "mpi", "workers": 1}, rate)
    table["round_efficiency"] = round_ratio(table, [*ROUNDS_BY, "engine", "strategy"],
                                            {"workers": 1}, rate) / table.workers
    return table


#: what identifies a point of a bench (its medians are over its rounds)
POINT = ["particles", "model", "engine", "strategy", "workers"]


def median_efficiency(table: pd.DataFrame) -> pd.Series:
    """Each multi-worker point's efficiency from the medians: its median rate over n times
    the median rate of the same bed, model, engine and strategy on 1 worker (indexed by
    POINT; NaN where no 1-worker point ran).  bench.md's table and bench.png's lower
    panel both read it."""
    ok = table[(table.status == "ok")] if "status" in table else table
    if "model" not in ok:
        ok = ok.assign(model="sliding")
    rate = ok.groupby(POINT, sort=False).particle_steps_per_s.median()
    workers = rate.index.get_level_values("workers")
    one = rate[workers == 1].droplevel("workers")
    many = rate[workers > 1]
    base = one.reindex(many.index.droplevel("workers")).to_numpy()
    return many / base / many.index.get_level_values("workers")


def bench_notes(table: pd.DataFrame) -> list[str]:
    """The sentences bench.md and ``lgh bench`` print above the table: the machine check
    before and after the runs, the runs' warnings, the check round by round, and the steal
    time (empty ones left out)."""
    notes = [report_line(outer_checks(table.attrs.get("machine_check"))),
             warnings_note(table, by=ROUNDS_BY),
             machine_round_note(add_round_columns(table), by=ROUNDS_BY, source="bench.csv"),
             steal_note(table)]
    return [n for n in notes if n]


def machine_line() -> str:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.node()}: {cpu or platform.processor()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def _num(value: float, fmt: str, unit: str = "") -> str:
    """A table cell: the number, or '–' where it was not measured (NaN)."""
    return "–" if not np.isfinite(value) else f"{value:{fmt}}{unit}"


def _spread_cell(value: float) -> str:
    """`` (12 %)``: the repeats' loop-time spread (scaling.spread), nothing where unknown."""
    return f" ({100 * value:.0f} %)" if value == value else ""


def _rounds_cell(r) -> str:
    """``1.86 (1.80-1.95) / 97 % (92-99 %)``: the ratio to LIGGGHTS' 1 rank and the
    efficiency round by round (median, range); ``base`` for LIGGGHTS' 1-rank row itself,
    '–' for what does not apply or did not run."""
    if r.engine == "liggghts" and r.workers == 1:
        ratio = "base"
    elif np.isfinite(r.round_ratio):
        ratio = f"{r.round_ratio:.2f} ({r.round_ratio_min:.2f}-{r.round_ratio_max:.2f})"
    else:
        ratio = "–"
    eff = (f"{100 * r.round_eff:.0f} % ({100 * r.round_eff_min:.0f}-{100 * r.round_eff_max:.0f} %)"
           if r.workers > 1 and np.isfinite(r.round_eff) else "–")
    return f"{ratio} / {eff}"


def markdown_table(table: pd.DataFrame) -> str:
    table = add_round_columns(table)
    ok = table[table.status == "ok"]
    med = ok.groupby(["particles", "model", "engine", "strategy", "workers"], sort=False).agg(
        particle_steps_per_s=("particle_steps_per_s", "median"),
        contact_steps_per_s=("contact_steps_per_s", "median"),
        peak_rss_mb=("peak_rss_mb", "max"), runs=("repeat", "count"),
        loop_spread=("loop_s", spread), compile_s=("compile_s", "median"),
        round_ratio=("round_ratio", "median"), round_ratio_min=("round_ratio", "min"),
        round_ratio_max=("round_ratio", "max"), round_eff=("round_efficiency", "median"),
        round_eff_min=("round_efficiency", "min"), round_eff_max=("round_efficiency", "max")).reset_index()
    lines = ["| particles | model | engine | strategy | workers | M particle-steps/s | M contact-steps/s | "
             "ratio to LIGGGHTS 1 rank | efficiency against 1 worker | round by round: ratio / "
             "efficiency (median, range) | gain over full model | "
             "peak RSS (MB) | runs (spread) | compile (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    effs = median_efficiency(table)

    def rate_of(r, **fixed):
        """Median rate of the row that matches ``r`` except in ``fixed`` (NaN if none ran)."""
        key = {k: r[k] for k in POINT}
        key.update(fixed)
        hit = med[np.logical_and.reduce([med[k] == v for k, v in key.items()])]
        return hit.particle_steps_per_s.iloc[0] if len(hit) else np.nan

    for _, r in med.iterrows():
        # the LIGGGHTS baseline is its 1-rank row, whatever this row's strategy
        ratio = r.particle_steps_per_s / rate_of(r, engine="liggghts", strategy="mpi", workers=1)
        gain = r.particle_steps_per_s / rate_of(r, model="full")
        eff = effs.get(tuple(r[k] for k in POINT), np.nan)
        lines.append(f"| {r.particles} | {r.model} | {r.engine} | {r.strategy} | {r.workers} | "
                     f"{r.particle_steps_per_s / 1e6:.2f} | {r.contact_steps_per_s / 1e6:.2f} | "
                     f"{_num(ratio, '.2f')} | {_num(100 * eff, '.0f', ' %')} | {_rounds_cell(r)} | "
                     f"{_num(gain, '.2f')} | "
                     f"{r.peak_rss_mb:.0f} | {r.runs}{_spread_cell(r.loop_spread)} | {r.compile_s:.1f} |")
    return "\n".join(lines)
