"""Speed against error: sweep the knobs that trade accuracy for speed, on both engines.

Knobs, one at a time around the case's own setting (the *base* point):

``dt_fraction``   time step as a fraction of the Rayleigh time (both engines);
``skin``          neighbour skin in units of the largest particle radius (both);
``youngs_scale``  the particle material's Young's modulus times this factor, the time
                  step staying the same fraction of the (now longer) Rayleigh time:
                  the usual DEM speed trick, and what it costs (both engines);
``strategy``      the reference solver's force strategy (owner / pair).

Every point is an ordinary scene run through :mod:`wrapper.sweep` (hash-named
run directories: a rerun skips finished points, a failed one is recorded with
its engine's error line).  A point whose scene validation refuses it (time step
beyond the stability limit, a modulus LIGGGHTS rejects, too large an overlap)
is recorded as ``refused`` with the validation message, for each engine.

Errors are measured against a reference that does not depend on the knobs:

* impact cases (``impact:<case>``, the Chung & Ooi benchmarks of
  :mod:`wrapper.verify`): Hertz theory of the *true* material -- maximum
  overlap, maximum force, contact duration -- and the restitution of an elastic
  impact (1), whose energy error ``|1 - e^2|`` is the energy drift;
* discharge cases (a scene file with an outlet): the finest time step of the
  sweep (same engine), for the steady discharge rate and the settled bed's
  packing fraction, beside the seed-to-seed spread of the base setting
  (``--seeds``), so that noise is not mistaken for error.

``accuracy.csv`` has one row per (point, metric): engine, knob, knob_value,
wall_s (engine wall time; the reference solver's numba compile time is taken
off), loop_s (the time-stepping loop alone: what the knobs change; on a tiny
impact scene the wall time is mostly process start-up, so the Pareto front and
the recommendation use the loop time), metric, metric_value, error (relative, against the reference), status
(ok / failed / refused), note (the engine's error line or the refusal), then
reference_value, noise, dangerous_builds, warned (LIGGGHTS warned about the time
step), run_dir.  ``pareto.png`` and ``report.html`` show it; :func:`recommend`
picks the cheapest setting within a stated error.
"""
from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import LghError, SceneError
from .result import Result, write_csv_atomic
from .scene import Scene, load_scene, scene_from_dict
from .runs import liggghts_settings, reference_settings
from .sweep import Point, Sweep, run_local, with_seed

ENGINES = ("liggghts", "reference")
DEFAULT_KNOBS = {
    "dt_fraction": (0.025, 0.05, 0.1, 0.2, 0.4, 0.6),
    "skin": (0.005, 0.02, 0.1, 0.25, 0.5, 1.0, 2.0),
    "youngs_scale": (1.0, 0.5, 0.2, 0.05),
    "strategy": ("owner", "pair"),
}
# The headline error a point is judged by (the largest of these relative errors).
HEADLINE = {"impact": ("max_overlap_m", "max_force_N", "contact_time_s", "energy_drift"),
            "discharge": ("discharge_rate_kg_s", "packing_fraction")}
# Default stated errors for the recommendation.  Impact: 1 % of Hertz theory
# (a tenth of what a 5 %-accurate contact force model would be trusted to);
# discharge: 5 %, the order of the seed-to-seed spread of a 200-bead hopper.
DEFAULT_MAX_ERROR = {"impact": 0.01, "discharge": 0.05}
CSV_COLUMNS = ["engine", "knob", "knob_value", "wall_s", "loop_s", "metric", "metric_value", "error", "status",
               "note", "reference_value", "noise", "dangerous_builds", "warned", "run_dir"]


@dataclass(frozen=True)
class Case:
    """What is swept: a scene, its kind (impact / discharge) and, for impacts, the benchmark."""

    name: str
    scene: Scene
    kind: str
    impact: object | None = None  # wrapper.verify.Impact


def load_case(spec: str) -> Case:
    """``impact:<verify case>`` (e.g. ``impact:t1_glass``) or a scene file with an outlet."""
    if spec.startswith("impact:"):
        from .verify import benchmarks, impact_scene

        name = spec.split(":", 1)[1]
        found = [b for b in benchmarks() if b.case == name]
        if not found:
            elastic = [b.case for b in benchmarks() if b.restitution == 1.0 and b.friction == 0.0]
            raise LghError(f"{spec}: no impact benchmark '{name}'; elastic ones: {', '.join(elastic)}")
        imp = found[0]
        if imp.restitution != 1.0 or imp.friction != 0.0:
            raise LghError(f"{spec}: accuracy needs an elastic frictionless impact (Hertz theory applies)")
        return Case(name, impact_scene(imp), "impact", imp)
    scene = load_scene(spec)
    if scene.measure.outlet is None:
        raise LghError(f"{spec}: measure.outlet: an accuracy sweep of a scene file needs a discharge "
                       "(an outlet); for impacts use impact:<case>, e.g. impact:t1_glass")
    return Case(scene.name, scene, "discharge")


def variant(scene: Scene, *, dt_fraction: float, skin: float, youngs_scale: float = 1.0,
            stretch_runs: bool = False) -> Scene:
    """``scene`` with the time step a fraction of the Rayleigh time, the skin in units of the
    largest radius and the particle modulus scaled; validated again (SceneError if refused).

    The thermo interval is raised to the time step where it was shorter (impact scenes
    print every 50 steps of their own time step).  ``stretch_runs`` lengthens the run
    stages as a Hertz contact lengthens with a softer material (t_c ~ E^-0.4), so that an
    impact scene still ends after the rebound."""
    data = scene.model_dump(mode="json")
    pm = scene.particles.material
    data["materials"][pm]["youngs_modulus"] = scene.particle_material.youngs_modulus * youngs_scale
    data["numerics"]["timestep"] = None
    data["numerics"]["timestep_rayleigh_fraction"] = float(dt_fraction)
    data["numerics"]["skin"] = float(skin) * scene.max_radius
    tr = scene.rayleigh_time() / math.sqrt(youngs_scale)  # t_R scales as E^-1/2
    if stretch_runs:
        for st in data["stages"]:
            if st["kind"] == "run":
                st["duration"] = st["duration"] * youngs_scale ** -0.4
    data["measure"]["thermo_interval"] = max(data["measure"]["thermo_interval"], dt_fraction * tr)
    label = f"{scene.name} (dt {dt_fraction:g} t_R, skin {skin:g} r_max, E x {youngs_scale:g})"
    return scene_from_dict(data, source=label, source_dir=scene.source_dir)


def base_setting(scene: Scene) -> dict:
    return {"dt_fraction": round(scene.timestep / scene.rayleigh_time(), 6),
            "skin": round(scene.skin / scene.max_radius, 6), "youngs_scale": 1.0, "strategy": "owner"}


@dataclass
class Planned:
    """One (engine, knob, value) of the sweep: its point, or why validation refused it."""

    engine: str
    knob: str
    value: object
    setting: dict
    point: Point | None
    refusal: str | None = None


def plan(case: Case, knobs: dict | None = None, engines=ENGINES, seeds=()) -> list[Planned]:
    """Every (engine, knob, value) with its point; the base setting appears under each knob."""
    knobs = {**DEFAULT_KNOBS, **(knobs or {})}
    base = base_setting(case.scene)
    planned = []
    scenes: dict = {}

    def scene_for(s):
        key = (s["dt_fraction"], s["skin"], s["youngs_scale"], s.get("seed"))
        if key not in scenes:
            try:
                sc = variant(case.scene, dt_fraction=s["dt_fraction"], skin=s["skin"],
                             youngs_scale=s["youngs_scale"], stretch_runs=case.kind == "impact")
                if case.kind == "discharge":
                    from .compare import with_saved_bed

                    sc = with_saved_bed(sc)
                if s.get("seed") is not None:
                    sc = with_seed(sc, s["seed"])
                scenes[key] = (sc, None)
            except SceneError as err:
                scenes[key] = (None, str(err))
        return scenes[key]

    for engine in engines:
        for knob, values in knobs.items():
            if knob == "strategy" and engine != "reference":
                continue
            for v in values:
                s = dict(base, **{knob: v})
                sc, refusal = scene_for(s)
                pt = None
                if sc is not None:
                    settings = (liggghts_settings(1) if engine == "liggghts"
                                else reference_settings(1, s["strategy"]))
                    pt = Point(sc, settings, {"engine": engine, **s})
                planned.append(Planned(engine, knob, v, s, pt, refusal))
        if case.kind == "discharge":
            for seed in seeds:
                s = dict(base, seed=int(seed))
                sc, refusal = scene_for(s)
                pt = None
                if sc is not None:
                    settings = liggghts_settings(1) if engine == "liggghts" else reference_settings(1)
                    pt = Point(sc, settings, {"engine": engine, **s})
                planned.append(Planned(engine, "seed", int(seed), s, pt, refusal))
    return planned


# ------------------------------------------------------------------ metrics
def impact_metrics(case: Case, res: Result) -> dict[str, tuple[float, float]]:
    """metric -> (measured, relative error against Hertz theory of the true material)."""
    from .dumpparse import read_dump
    from .verify import hertz, measure

    trace = read_dump(Path(res.meta["run_dir"]) / "trace.dump")
    m = measure(case.impact, trace, float(res.meta["timestep"]))
    h = hertz(case.impact)
    out = {q: (m[q], abs(m[q] - h[q]) / h[q]) for q in ("max_overlap_m", "max_force_N", "contact_time_s")}
    out["restitution"] = (m["restitution"], abs(m["restitution"] - 1.0))
    out["energy_drift"] = (1.0 - m["restitution"] ** 2, abs(1.0 - m["restitution"] ** 2))
    return out


def discharge_values(scene: Scene, res: Result) -> dict[str, float]:
    """Steady discharge rate (kg/s) and settled packing fraction of a discharge run."""
    from .analysis import steady_rate
    from .compare import _bed_metrics

    out = {}
    try:
        out["discharge_rate_kg_s"] = steady_rate(res.discharge).rate
    except ValueError:
        out["discharge_rate_kg_s"] = float("nan")
    out["packing_fraction"] = _bed_metrics(scene, res).get("packing_fraction", float("nan"))
    if out["packing_fraction"] != out["packing_fraction"]:
        out["packing_fraction"] = whole_bed_packing(scene, Path(res.meta["run_dir"]) / "bed.dump")
    return out


def whole_bed_packing(scene: Scene, bed_path: Path) -> float:
    """Solid fraction of a hopper's whole settled bed: bead volume with centres below the free
    surface (95th percentile of bead tops) over the hopper's volume below it.

    Used where the bed is too shallow for the interior measure of
    :func:`wrapper.analysis.bed_packing_fraction` (a 200-bead hopper fills only its cone).
    Wall layers lower it, so it is for comparing runs of one scene, not for absolute values.
    NaN without a hopper wall or a saved bed."""
    from .bed import read_bed
    from .scene import HopperWall

    hop = next((w for w in scene.walls if isinstance(w, HopperWall)), None)
    if hop is None or not bed_path.is_file():
        return float("nan")
    bed = read_bed(bed_path)
    top = float(np.quantile(bed.x[:, 2] + bed.radius, 0.95))
    h = top - hop.z_orifice
    r0, big, hc = hop.orifice_diameter / 2, hop.barrel_diameter / 2, hop.cone_height
    if h <= 0:
        return float("nan")
    if h <= hc:
        rh = r0 + (big - r0) * h / hc
        volume = math.pi * h / 3 * (r0**2 + r0 * rh + rh**2)
    else:
        volume = math.pi * hc / 3 * (r0**2 + r0 * big + big**2) + math.pi * big**2 * (h - hc)
    inside = (bed.x[:, 2] < top) & (bed.x[:, 2] > hop.z_orifice)
    return float((4.0 / 3.0 * math.pi * bed.radius[inside] ** 3).sum() / volume)


def _cost(meta: dict) -> float | None:
    w = meta.get("wall_s")
    if w is None:
        return None
    return float(w) - float(meta.get("compile_s") or 0.0)


def _warned(meta: dict) -> bool:
    """LIGGGHTS' fix check/timestep/gran warned that the time step is too large."""
    return any("time step" in w.lower() or "timestep" in w.lower() or "rayleigh" in w.lower()
               or "hertz" in w.lower() for w in meta.get("warnings") or [])


def evaluate(case: Case, planned: list[Planned], out: Path, base_dt: float | None = None) -> pd.DataFrame:
    """accuracy.csv rows from the run directories (reads Results only, runs nothing).

    ``base_dt``: the base setting's time step fraction (its run joins the seeds in the
    seed-to-seed spread of a discharge case)."""
    rows = []
    values: dict = {}  # (engine, knob, value) -> (meta, {metric: value})
    for p in planned:
        base = dict(engine=p.engine, knob=p.knob, knob_value=p.value, noise=np.nan, reference_value=np.nan,
                    dangerous_builds=np.nan, warned=False, run_dir=None)
        if p.point is None:
            rows.append(dict(base, wall_s=np.nan, metric="run", metric_value=np.nan, error=np.nan,
                             status="refused", note=p.refusal))
            continue
        run_dir, _ = p.point.locate(out)
        try:
            res = Result.read(run_dir)
        except (OSError, ValueError):
            rows.append(dict(base, wall_s=np.nan, metric="run", metric_value=np.nan, error=np.nan,
                             status="failed", note="no run.json: the point did not run", run_dir=str(run_dir)))
            continue
        meta = res.meta
        base.update(dangerous_builds=meta.get("dangerous_builds", np.nan), warned=_warned(meta),
                    run_dir=str(run_dir), wall_s=_cost(meta), loop_s=meta.get("loop_s"))
        if not res.ok:
            rows.append(dict(base, metric="run", metric_value=np.nan, error=np.nan, status="failed",
                             note=meta.get("error")))
            continue
        if case.kind == "impact":
            for q, (v, err) in impact_metrics(case, res).items():
                rows.append(dict(base, metric=q, metric_value=v, error=err, status="ok", note="Hertz theory, true material"
                                 if q not in ("restitution", "energy_drift") else "elastic: e = 1, energy conserved"))
        else:
            vals = discharge_values(p.point.scene, res)
            values[(p.engine, p.knob, p.value)] = vals
            for q, v in vals.items():
                rows.append(dict(base, metric=q, metric_value=v, error=np.nan, status="ok",
                                 note="against the finest time step of the sweep"))
    table = pd.DataFrame(rows, columns=CSV_COLUMNS)
    if case.kind == "discharge":
        table = _discharge_errors(table, values, base_dt)
    return table


def _discharge_errors(table: pd.DataFrame, values: dict, base_dt: float | None) -> pd.DataFrame:
    """Errors against each engine's finest time step; noise = seed-to-seed relative spread
    (standard deviation over the mean of the base run and the extra seeds' runs)."""
    table = table.copy()
    for engine in table.engine.unique():
        mine = table[(table.engine == engine) & (table.status == "ok")]
        fine = mine[mine.knob == "dt_fraction"]
        if fine.empty:
            continue
        ref = values.get((engine, "dt_fraction", fine.knob_value.astype(float).min()), {})
        for metric, rv in ref.items():
            sel = (table.engine == engine) & (table.metric == metric) & (table.status == "ok")
            table.loc[sel, "reference_value"] = rv
            table.loc[sel, "error"] = (table.loc[sel, "metric_value"].astype(float) - rv).abs() / abs(rv)
            m = mine[mine.metric == metric]
            sample = m[m.knob == "seed"].metric_value.astype(float).tolist()
            if base_dt is not None:
                mdt = m[m.knob == "dt_fraction"]
                sample += mdt[mdt.knob_value.astype(float) == float(base_dt)].metric_value.astype(float).tolist()
            sample = [x for x in sample if x == x]
            if len(sample) >= 2:
                table.loc[sel, "noise"] = float(np.std(sample, ddof=1) / abs(np.mean(sample)))
    return table


def headline(table: pd.DataFrame, kind: str) -> pd.DataFrame:
    """One row per run: engine, knob, knob_value, wall_s, status, worst headline error, flags."""
    keys = ["engine", "knob", "knob_value"]
    rows = []
    for (engine, knob, value), g in table.groupby(keys, sort=False):
        first = g.iloc[0]
        h = g[g.metric.isin(HEADLINE[kind])]
        err = float(h.error.max()) if len(h) and h.error.notna().any() else np.nan
        noise = float(h.noise.max()) if len(h) and h.noise.notna().any() else np.nan
        # the run the errors are measured against (error 0 by definition): not a candidate
        is_ref = bool(kind == "discharge" and len(h) and (h.error == 0).all())
        rows.append(dict(engine=engine, knob=knob, knob_value=value, wall_s=first.wall_s, is_reference=is_ref,
                         loop_s=first.loop_s, status=first.status,
                         error=err, noise=noise, dangerous_builds=first.dangerous_builds, warned=bool(first.warned),
                         note=first.note if first.status != "ok" else "", run_dir=first.run_dir))
    return pd.DataFrame(rows)


def pareto_front(points: pd.DataFrame) -> pd.DataFrame:
    """The runs no other run beats in both loop time and error (sorted by loop time)."""
    ok = points[(points.status == "ok") & points.error.notna() & points.loop_s.notna()
                & (points.knob != "seed") & ~points.is_reference]
    ok = ok.sort_values(["loop_s", "error"])
    front, best = [], math.inf
    for idx, r in ok.iterrows():
        if r.error < best:
            front.append(idx)
            best = r.error
    return ok.loc[front]


def recommend(points: pd.DataFrame, max_error: float) -> dict[str, dict | None]:
    """Per engine: the cheapest ok run with error <= max_error and no dangerous builds."""
    out = {}
    for engine, g in points.groupby("engine", sort=False):
        ok = g[(g.status == "ok") & (g.error <= max_error) & ~(g.dangerous_builds.fillna(0) > 0)]
        ok = ok[(ok.knob != "seed") & ~ok.is_reference]
        out[engine] = ok.sort_values("loop_s").iloc[0].to_dict() if len(ok) else None
    return out


def recommendation_lines(rec: dict, max_error: float, kind: str, base: dict) -> list[str]:
    lines = []
    for engine, r in rec.items():
        if r is None:
            lines.append(f"{engine}: no setting of the sweep stays within {max_error:.1%}")
            continue
        setting = dict(base, **{r["knob"]: r["knob_value"]})
        desc = (f"dt = {setting['dt_fraction']:g} Rayleigh time, skin = {setting['skin']:g} r_max, "
                f"E x {setting['youngs_scale']:g}" + (f", strategy {setting['strategy']}" if engine == "reference" else ""))
        noise = ""
        if r.get("noise") == r.get("noise") and r.get("noise"):
            noise = f"; seed-to-seed spread {r['noise']:.1%}"
            if r["noise"] >= max_error:
                noise += (" (not smaller than the stated error: differences below the spread are noise, "
                          "so this choice is noise-limited; more seeds or a larger scene resolve it)")
        lines.append(f"{engine}: {desc}: error {r['error']:.2%} <= {max_error:.1%} in {r['loop_s']:.3g} s loop "
                     f"({r['wall_s']:.3g} s wall){noise}")
    return lines


def run_accuracy(spec: str, out: Path, *, knobs: dict | None = None, engines=ENGINES,
                 seeds=(1, 2), max_error: float | None = None, timeout: float | None = None,
                 progress: bool | None = None, force: bool = False) -> dict:
    """Run the sweep (skipping finished points), write accuracy.csv, pareto.png, report.html.

    Returns {"table", "points", "recommendation", "max_error", "lines", "dir"}."""
    out = Path(out)
    case = load_case(spec)
    planned = plan(case, knobs, engines, seeds if case.kind == "discharge" else ())
    pts = {}
    for p in planned:
        if p.point is not None:
            pts.setdefault(p.point.locate(out)[0], p.point)
    outcomes = (run_local(Sweep(list(pts.values()), out), timeout=timeout, progress=progress,
                          force=force) if pts else [])
    reused = reused_note(outcomes)
    base = base_setting(case.scene)
    table = evaluate(case, planned, out, base_dt=base["dt_fraction"])
    table["machine"] = machine_line()
    write_csv_atomic(table, out / "accuracy.csv")
    points = headline(table, case.kind)
    max_error = DEFAULT_MAX_ERROR[case.kind] if max_error is None else max_error
    rec = recommend(points, max_error)
    lines = recommendation_lines(rec, max_error, case.kind, base)
    from .plots_accuracy import pareto_plot

    png = pareto_plot(points, pareto_front, out / "pareto.png",
                      title=f"{case.name}: error against loop time ({case.kind}; {machine_line()})", max_error=max_error)
    write_report(case, table, points, lines, png, out, max_error, reused)
    return {"table": table, "points": points, "recommendation": rec, "max_error": max_error,
            "lines": lines, "dir": out, "reused": reused}


def reused_note(outcomes) -> str:
    """A sentence on the runs an earlier invocation left finished in the folder (a sweep
    keeps them and does not run them again), or '': their loop times, the cost axis, were
    measured when they ran, perhaps on other code or on another machine state."""
    old = [o for o in outcomes if o.skipped]
    if not old:
        return ""
    started = sorted(json.loads((Path(o.run_dir) / "run.json").read_text()).get("started") or ""
                     for o in old)
    when = started[0] if started[0] == started[-1] else f"{started[0]} to {started[-1]}"
    return (f"{len(old)} of {len(outcomes)} runs were found finished in this folder and not run "
            f"again (started {when}): their loop times are from then, perhaps of other code or "
            "another machine state; --force measures every run anew.")


def machine_line() -> str:
    from .bench import machine_line as ml

    return ml()


def write_report(case: Case, table: pd.DataFrame, points: pd.DataFrame, lines: list[str], png: Path,
                 out: Path, max_error: float, reused: str = "") -> Path:
    from .htmlpage import img_tag, page

    shown = points.drop(columns=["run_dir"]).copy()
    body = (f"<h1>{html.escape(case.name)}: speed against error</h1>"
            f"<p>Machine: {html.escape(machine_line())}. Cost is the loop time (wall clock of the "
            f"time-stepping loop, start-up and numba compile apart; wall_s in the table and CSV); "
            f"error is the largest of "
            f"{', '.join(HEADLINE[case.kind])} against "
            + ("Hertz theory of the true material" if case.kind == "impact"
               else "the finest time step of the same engine, beside the seed-to-seed spread (noise)")
            + "." + (f" {html.escape(reused)}" if reused else "") + "</p><h2>Recommendation</h2><pre>"
            + html.escape(f"cheapest setting within {max_error:.1%}:\n" + "\n".join(lines)) + "</pre>"
            + img_tag(png, "pareto") + "<h2>Runs</h2>" + shown.to_html(index=False, na_rep="–", float_format=lambda v: f"{v:.4g}"))
    path = out / "report.html"
    path.write_text(page(f"lgh accuracy {case.name}", body))
    return path
