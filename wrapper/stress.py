"""Hard cases: numerical stability on scenes that break naive DEM codes, on both engines.

Each case file in ``cases/hard/`` is an ordinary scene; what is checked about it lives
here, in :data:`CHECKS`, keyed by the file's stem.  A case ends in one of

``ok``        it ran and every check held (a stable, correct run);
``refused``   scene validation refused it before anything ran -- the same for both
              engines, and the message names what to change;
``failed``    the engine stopped with an error (its own error line is recorded);
``wrong``     it ran to the end but a check failed (the outcome that must never be
              silent: this is what the table is for).

A case passes when its outcome is the one expected of it (``ok`` or ``refused``).
Runs go through :mod:`wrapper.sweep` (hash-named run directories, finished ones are
skipped on a rerun).  Writes ``stress.csv`` (case, engine, expected, outcome, passed,
checked, figures, message, wall_s, run_dir), ``stress.md`` and ``report.html``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from .errors import LghError, SceneError
from .result import Result, write_csv_atomic
from .scene import Scene, load_scene
from .runs import liggghts_settings, reference_settings
from .sweep import Point, Sweep, run_local

ENGINES = ("liggghts", "reference")
CSV_COLUMNS = ["case", "engine", "expected", "outcome", "passed", "checked", "figures", "message",
               "wall_s", "run_dir"]


@dataclass(frozen=True)
class HardCase:
    expect: str  # "ok" or "refused"
    checked: str  # what is checked, in words
    check: Callable[[Scene, Result], tuple[bool, str]] | None = None  # -> (held, figures)


# ------------------------------------------------------------------ helpers over Results
def _run_dir(res: Result) -> Path:
    return Path(res.meta["run_dir"])


def _inserted(res: Result) -> int:
    return int(sum(res.meta.get("variables", {}).get("inserted", [0])))


def _final_atoms(res: Result) -> int:
    return int(res.thermo["atoms"].iloc[-1])


def _count_out(res: Result) -> int:
    if "count_out" in res.thermo and len(res.thermo):
        return int(round(float(res.thermo["count_out"].iloc[-1])))
    return 0


def _none_lost(res: Result) -> tuple[bool, str]:
    """LIGGGHTS drops particles that leave the box silently (thermo_modify lost ignore): the
    atom count must equal what was inserted less what the outlet counted."""
    n0, n1, out = _inserted(res), _final_atoms(res), _count_out(res)
    return n1 == n0 - out, f"particles {n0} inserted, {n1} at the end, {out} counted out"


def _penetration(res: Result, floor: float = 0.0) -> tuple[float, float]:
    """(largest penetration below ``floor`` over own radius, lowest centre z) of the saved bed."""
    from .bed import read_bed

    bed = read_bed(_run_dir(res) / "bed.dump")
    pen = (floor - (bed.x[:, 2] - bed.radius)) / bed.radius
    return float(pen.max()), float(bed.x[:, 2].min())


# ------------------------------------------------------------------ the checks
# Penetration limit 5 % of a bead's radius: a static Hertz overlap under these beds'
# weight is below 0.1 % of the radius, a bead through the wall is 100 % and more.
PENETRATION_LIMIT = 0.05


def check_size_ratio(scene: Scene, res: Result) -> tuple[bool, str]:
    from .bed import read_bed

    lost_ok, lost = _none_lost(res)
    pen, zmin = _penetration(res)
    bed = read_bed(_run_dir(res) / "bed.dump")
    half = scene.domain.hi[0]
    side = float(((np.abs(bed.x[:, :2]) + bed.radius[:, None]) - half).max() / bed.radius.min())
    total = res.thermo["ke"] + res.thermo.get("rke", 0.0)
    ke, peak = float(total.iloc[-1]), float(total.max())
    fine = int((bed.radius < 0.001).sum())
    # Stable and settling: 99 % of the fall's kinetic energy (translation + rotation)
    # dissipated; an unstable integration gains energy instead.
    held = lost_ok and pen <= PENETRATION_LIMIT and side <= PENETRATION_LIMIT and ke < 1e-2 * peak
    return held, (f"{lost}; {fine} fine + {bed.n - fine} coarse; deepest floor penetration "
                  f"{pen:.2%} of r; side walls {max(side, 0):.2%} of r_fine; final KE {ke:.2e} J = {ke / peak:.1e} "
                  "of the peak")


# Elastic frictionless gas: KE may dip while beads are in contact (elastic energy is not
# counted) but must never rise above the start.  1e-3: the per-collision energy error of
# velocity Verlet at 0.1 t_R measured on a Hertz impact is ~5e-5 and of either sign; a
# secular gain over thousands of collisions would exceed 1e-3 quickly.
ENERGY_GROWTH_LIMIT = 1e-3


def check_elastic(scene: Scene, res: Result) -> tuple[bool, str]:
    th = res.thermo
    run = th[th["stage"].astype(str) == "run"]
    e = (run["ke"] + run.get("rke", 0.0)).to_numpy(float)
    e0 = e[0]
    growth = float(e.max() / e0 - 1.0)
    end = float(e[-1] / e0 - 1.0)
    lost_ok, lost = _none_lost(res)
    held = lost_ok and growth <= ENERGY_GROWTH_LIMIT
    return held, (f"KE start {e0:.4e} J, largest {growth:+.2e}, end {end:+.2e} relative, "
                  f"over {len(e)} rows / {scene.steps(1.0)} steps; {lost}")


def check_high_speed(scene: Scene, res: Result) -> tuple[bool, str]:
    from .dumpparse import read_dump
    from .verify import Impact, hertz, measure

    p = scene.stages[0].particles[0]
    imp = Impact(1, scene.name, "glass", p.radius, 2 * abs(p.velocity[0]))
    m = measure(imp, read_dump(_run_dir(res) / "trace.dump"), scene.timestep)
    h = hertz(imp)
    e_ov = abs(m["max_overlap_m"] / h["max_overlap_m"] - 1)
    e_f = abs(m["max_force_N"] / h["max_force_N"] - 1)
    e_e = abs(m["restitution"] - 1)
    steps = h["contact_time_s"] / scene.timestep
    # 9 steps per contact: the sampled peak of a half-sine lies within 1 - cos(pi/18) = 1.5 %
    # of the true one; 3 % covers it and the O(dt^2) integration error.  Restitution 1e-2:
    # measured 2e-3 at 6 steps per contact (lgh accuracy impact:t1_glass), 5x margin.
    held = e_ov <= 0.03 and e_f <= 0.03 and e_e <= 1e-2 and m["momentum_change"] <= 1e-12
    return held, (f"{steps:.1f} steps per contact; max overlap {m['max_overlap_m'] * 1e6:.2f} um "
                  f"(Hertz {h['max_overlap_m'] * 1e6:.2f}, {e_ov:.2%}), max force {e_f:.2%} off, "
                  f"restitution {m['restitution']:.5f}, momentum change {m['momentum_change']:.1e}")


def check_dense_bed(scene: Scene, res: Result) -> tuple[bool, str]:
    from .dumpparse import read_dump

    lost_ok, lost = _none_lost(res)
    pen, zmin = _penetration(res)
    th = res.thermo
    run_start = int(th[th["stage"].astype(str) == "run"]["step"].min())
    tr = read_dump(_run_dir(res) / "trace.dump")
    tr = tr[tr["step"] >= run_start]
    com = tr.groupby("step")["z"].mean()
    low = tr.groupby("step")["z"].min()  # lowest centre per frame (one radius here)
    r = scene.particles.max_radius
    span = (com.index[-1] - com.index[0]) * scene.timestep if len(com) >= 2 else 0.0
    creep = float((com.iloc[-1] - com.iloc[0]) / r) if len(com) >= 2 else float("nan")
    sink = float((low.iloc[0] - low.iloc[-1]) / r) if len(low) >= 2 else float("nan")
    # Creep through the floor shows as the lowest beads sinking: 1e-3 r over 0.3 s is far
    # above rounding and the static overlap (3e-4 r) yet 1000x below a bead through the floor.
    # The centre of mass may still drop a little as the bed compacts: reported, not judged.
    held = lost_ok and pen <= PENETRATION_LIMIT and len(com) >= 2 and sink <= 1e-3
    return held, (f"{lost}; deepest floor penetration {pen:.3%} of r; lowest beads sank {sink:+.1e} r, "
                  f"centre of mass moved {creep:+.1e} r over the last {span:.2f} s ({len(com)} frames)")


def check_plate(scene: Scene, res: Result) -> tuple[bool, str]:
    from .dumpparse import read_dump

    lost_ok, lost = _none_lost(res)
    pen, zmin = _penetration(res)
    bed = read_dump(_run_dir(res) / "bed.dump")
    bed = bed[bed["step"] == bed["step"].max()]
    # Every bead hits the same flat plate at the same speed: a hit on a vertex, an edge or a
    # diagonal must rebound exactly like one on a face.  1e-6 m (1e-3 r) spread of the
    # heights at the end: rounding differences are ~1e-15 m, a mishandled vertex or edge
    # contact gives millimetres.
    spread = float(bed["z"].max() - bed["z"].min())
    odd = bed[(bed["z"] - bed["z"].median()).abs() > 1e-6]
    held = lost_ok and zmin > 0 and pen <= PENETRATION_LIMIT and spread <= 1e-6
    odd_txt = "; ".join(f"bead {int(r.id)} at ({r.x * 1e3:g}, {r.y * 1e3:g}) mm ended at z = {r.z * 1e3:.4f} mm"
                        for r in odd.itertuples())
    return held, (f"{lost}; lowest centre z = {zmin * 1e3:.4f} mm (plate at 0, r = 1 mm); height spread "
                  f"{spread:.1e} m (median {bed['z'].median() * 1e3:.4f} mm)" + (f"; {odd_txt}" if odd_txt else ""))


def check_mass_exit(scene: Scene, res: Result) -> tuple[bool, str]:
    n = len(scene.stages[0].particles)
    r = scene.particles.max_radius
    m = scene.particle_material.density * 4.0 / 3.0 * math.pi * r**3
    out = _count_out(res)
    mass = float(res.thermo["mass_out"].iloc[-1])
    atoms = _final_atoms(res)
    first = res.thermo[res.thermo["count_out"] > 0]
    t = first["time"]
    together = int(first["count_out"].iloc[0]) if len(first) else 0
    every = scene.steps(scene.measure.thermo_interval)
    # 1e-6: LIGGGHTS prints thermo numbers with 6-8 significant digits.
    held = out == n and atoms == 0 and abs(mass / (n * m) - 1) <= 1e-6
    return held, (f"{out} of {n} counted, mass {mass:.6e} kg (expected {n * m:.6e}), {atoms} left; "
                  f"first counted at t = {float(t.min()) * 1e3 if len(t) else float('nan'):.3f} ms, "
                  f"{together} of them by that thermo row ({every} step{'s' if every > 1 else ''} after the one before)")


CHECKS: dict[str, HardCase] = {
    "dt_unstable": HardCase("refused", "time step 0.9 t_R: refused up front, naming the limit"),
    "size_ratio10_soft": HardCase("refused", "size ratio 10, soft: coarse-on-fine overlap ~70 % of r_fine: "
                                  "refused, naming the fix"),
    "size_ratio10": HardCase("ok", "size ratio 10 bed settles: none lost, none through floor or side walls "
                             "(5 % of r), KE below 1e-2 of its peak",
                             check_size_ratio),
    "high_speed_impact": HardCase("ok", "40 m/s head-on, 9 steps per contact: Hertz overlap and force within 3 %, "
                                  "elastic restitution within 1 %, momentum exact", check_high_speed),
    "high_speed_soft": HardCase("refused", "overlap 40 % of r at 20 m/s: refused, naming the fix"),
    "elastic_long": HardCase("ok", "e = 1, mu = 0, 1 s in a closed box: kinetic energy never grows "
                             f"(limit {ENERGY_GROWTH_LIMIT:g} relative)", check_elastic),
    "dense_stiff_bed": HardCase("ok", "E = 1e9 bed settled, then 0.3 s: no floor penetration, no creep "
                                "(lowest beads sink under 1e-3 r)", check_dense_bed),
    "thin_mesh_plate": HardCase("ok", "zero-thickness mesh hit at 5 m/s on vertices, edges and diagonals: "
                                "no leak, none lost, every bead rebounds alike (heights within 1e-6 m)",
                                check_plate),
    "mass_exit": HardCase("ok", "100 beads through the outlet in one step: all counted once, mass exact",
                          check_mass_exit),
    "overlap_place": HardCase("refused", "beads placed overlapping: refused, naming them"),
    "overlap_bed": HardCase("refused", "bed file with overlapping beads: refused, naming them"),
}


def hard_cases(folder: Path) -> list[Path]:
    return sorted(Path(folder).glob("*.toml"))


def run_stress(cases: list[Path], out: Path, *, engines=ENGINES, timeout: float | None = None,
               progress: bool | None = None, force: bool = False) -> pd.DataFrame:
    """Run every case on the engines; write stress.csv, stress.md and report.html into ``out``."""
    out = Path(out)
    rows, planned = [], []
    for path in cases:
        name = Path(path).stem
        spec = CHECKS.get(name, HardCase("ok", "runs to its end; no particle lost"))
        try:
            scene = load_scene(path)
        except SceneError as err:
            for e in engines:
                rows.append(dict(case=name, engine=e, expected=spec.expect, outcome="refused",
                                 passed=spec.expect == "refused", checked=spec.checked,
                                 figures="refused by scene validation, before either engine started",
                                 message=str(err), wall_s=np.nan, run_dir=None))
            continue
        for e in engines:
            settings = liggghts_settings(1) if e == "liggghts" else reference_settings(1)
            planned.append((name, spec, e, Point(scene, settings, {"case": name, "engine": e})))
    if planned:
        run_local(Sweep([p for *_, p in planned], out / "runs"), timeout=timeout, progress=progress,
                  force=force)
    for name, spec, e, point in planned:
        run_dir, _ = point.locate(out / "runs")
        row = dict(case=name, engine=e, expected=spec.expect, checked=spec.checked, run_dir=str(run_dir))
        try:
            res = Result.read(run_dir)
        except (OSError, ValueError):
            rows.append(dict(row, outcome="failed", passed=False, figures="", message="no run.json",
                             wall_s=np.nan))
            continue
        row["wall_s"] = res.meta.get("wall_s")
        if not res.ok:
            rows.append(dict(row, outcome="failed", passed=False, figures="", message=res.meta.get("error")))
            continue
        try:
            held, figures = (spec.check or (lambda s, r: _none_lost(r)))(point.scene, res)
        except (OSError, ValueError, KeyError, IndexError) as err:
            held, figures = False, f"check could not be evaluated: {type(err).__name__}: {err}"
        outcome = "ok" if held else "wrong"
        rows.append(dict(row, outcome=outcome, passed=outcome == spec.expect, figures=figures,
                         message="; ".join(res.meta.get("warnings", []))))
    table = pd.DataFrame(rows, columns=CSV_COLUMNS)
    write_csv_atomic(table, out / "stress.csv")
    write_summary(table, out)
    return table


def summary_markdown(table: pd.DataFrame) -> str:
    from .bench import machine_line

    lines = [f"Machine: {machine_line()}", "",
             "| case | engine | outcome | expected | pass | what was checked | figures / message |",
             "|---|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        detail = r.figures if r.outcome in ("ok", "wrong") else r.message
        lines.append(f"| {r.case} | {r.engine} | {r.outcome} | {r.expected} | {'yes' if r.passed else 'NO'} | "
                     f"{r.checked} | {str(detail).replace('|', '/')} |")
    return "\n".join(lines) + "\n"


def write_summary(table: pd.DataFrame, out: Path) -> Path:
    from .htmlpage import page

    md = "# Hard cases (lgh stress)\n\n" + summary_markdown(table)
    (out / "stress.md").write_text(md)
    body = "<h1>Hard cases (lgh stress)</h1>" + table.drop(columns=["run_dir"]).to_html(index=False, na_rep="–")
    path = out / "report.html"
    path.write_text(page("lgh stress", body))
    return path


def resolve_cases(names: list[str], folder: Path) -> list[Path]:
    """Case names (stems in ``folder``) or paths -> case files; LghError for an unknown one."""
    if not names:
        found = hard_cases(folder)
        if not found:
            raise LghError(f"{folder}: no hard cases (*.toml) there")
        return found
    paths = []
    for n in names:
        p = Path(n)
        if not p.suffix:
            p = Path(folder) / f"{n}.toml"
        if not p.is_file():
            raise LghError(f"{n}: no such hard case (looked for {p})")
        paths.append(p)
    return paths
