"""Run one scene on both engines and compare what they measured.

Writes ``comparison.csv`` (metric, engine_a, engine_b, value_a, value_b,
rel_err, tolerance, passed, reason), ``discharge.png``, ``thermo.png``,
``timings.png``, ``comparison.png``, ``render/montage.png`` (slab pictures,
when the scene dumps particles), ``report.md`` and a self-contained
``report.html`` (every figure embedded as base64) into the output directory.
"""
from __future__ import annotations

import math
import os
import signal
import sys
import time
import warnings
from pathlib import Path

import pandas as pd

from .analysis import open_time, steady_rate
from .errors import LghError
from .htmlpage import markdown_to_html, page
from .locks import claimed, holder
from .plots import comparison_plot, discharge_plot, thermo_plot, timings_plot
from .result import Result, write_csv_atomic
from .runs import engine_settings, mark_failed, reused_line, run_dir_for, run_scene
from .scene import Scene


def compare_scene(scene: Scene, out: Path, *, np: int = 1, threads: int = 1, strategy: str = "owner",
                  force: bool = False, timeout: float | None = None, progress: bool | None = None,
                  seeds: list[int] | None = None, jobs: int = 1) -> tuple[Path, pd.DataFrame]:
    """Run both engines on ``scene`` and write the report; returns the report.html path and
    the comparison table (comparison.csv) of these runs.

    With ``seeds`` (two or more), each engine runs once per insertion seed and
    the discharge rates are compared as seed means, with a tolerance from the
    seed-to-seed spread; figures show the first seed.  ``jobs`` > 1 runs that
    many runs at a time, each in a process of its own (a seed study's rates are
    the same, each run being deterministic; its speeds are then no measurement).
    """
    from .sweep import with_seed

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from .diefill import die_walls, with_die_saves

    # a die-fill scene also keeps its final state (final.dump) for the die metrics
    base = with_die_saves(scene) if die_walls(scene) else with_saved_bed(scene)
    kw = {"liggghts": dict(np=np, force=force, timeout=timeout),
          "reference": dict(threads=threads, strategy=strategy, force=force)}
    tasks = [(i, engine, base if seed is None else with_seed(base, seed))
             for i, seed in enumerate(seeds or [None]) for engine in ("liggghts", "reference")]
    per_seed = [{} for _ in seeds or [None]]
    if jobs <= 1:
        for i, engine, sc in tasks:
            per_seed[i][engine] = run_scene(sc, engine, out=out / "runs", progress=progress, **kw[engine])
    else:
        for i, engine, res in _side_by_side(tasks, out / "runs", kw, jobs):
            per_seed[i][engine] = res
    for res in per_seed:
        for engine, r in res.items():
            if r.meta.get("skipped"):
                # its figures, the speed too, are that run's: say so, as lgh run does
                warnings.warn(f"{engine}: {reused_line(r.meta)}; its figures, particle_steps_per_s "
                              "too, are from then")
    seed_rates = seed_values = None
    if seeds and len(seeds) > 1:
        seed_rates = {e: [_rate_or_none(res[e]) for res in per_seed] for e in ("liggghts", "reference")}
        seed_rates["seeds"] = list(seeds)
        own = _seed_metric(scene)
        if own:
            metric, caption, value = own
            seed_values = {e: [_of_run(value, res[e]) for res in per_seed] for e in ("liggghts", "reference")}
            seed_values.update(seeds=list(seeds), metric=metric, caption=caption)
    # Two compares into one folder (say, of different seeds) run side by side, each run
    # directory claimed by its writer (runs.run_scene); their reports are written one
    # after the other, each whole, and each returns the table it wrote.
    with claimed(out, wait=True, what="its report"):
        report = write_report(scene, per_seed[0], out, progress=progress, seed_rates=seed_rates,
                              seed_values=seed_values)
        return report, pd.read_csv(out / "comparison.csv")


def with_saved_bed(scene: Scene) -> Scene:
    """The scene with a ``save`` stage after its last settle, so the settled bed can be measured."""
    from .scene import SaveStage, SettleStage, scene_from_dict

    settles = [i for i, s in enumerate(scene.stages) if isinstance(s, SettleStage)]
    if not settles or any(isinstance(s, SaveStage) for s in scene.stages):
        return scene
    data = scene.model_dump(mode="json")
    data["stages"].insert(settles[-1] + 1, {"kind": "save"})
    return scene_from_dict(data, source=scene.name, source_dir=scene.source_dir)


def _bed_metrics(scene: Scene, r) -> dict:
    """Packing fraction, bulk density (kg/m^3) and mass of the saved settled bed of run ``r``."""
    from .analysis import bed_packing_fraction
    from .bed import read_bed

    path = Path(r.meta.get("run_dir", "")) / "bed.dump"
    if not r.ok or not path.is_file():
        return {}
    bed = read_bed(path)
    phi = bed_packing_fraction(scene, bed.x, bed.radius)
    rho = scene.particle_material.density
    return {"packing_fraction": phi, "bulk_density": phi * rho,
            "mass": float(rho * (4.0 / 3.0 * math.pi * bed.radius**3).sum())}


def _side_by_side(tasks, out: Path, kw: dict, jobs: int):
    """Yield ``(i, engine, Result)`` of every task, ``jobs`` runs at a time, each run in a
    spawned process of its own that dies with lgh; a line per finished run.

    Ctrl-C or SIGTERM reaches every run under way (each is recorded as failed, as a run
    one at a time is) and nothing more starts.  A run that cannot start (its run
    directory held by another process, say) stops the study once the runs under way
    have ended; finished runs are kept, and a rerun skips them.  A run whose process
    ended without recording it (killed, out of memory, or not ended a minute after an
    interrupt) is recorded as failed here, with what became of its process."""
    import multiprocessing
    from multiprocessing.connection import wait

    ctx = multiprocessing.get_context("spawn")
    todo, live, stop = list(tasks), {}, None
    try:
        while live or (todo and stop is None):
            while todo and stop is None and len(live) < jobs:
                i, engine, sc = todo.pop(0)
                settings = engine_settings(engine, **{k: v for k, v in kw[engine].items()
                                                      if k in ("np", "threads", "strategy")})
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_one_run, args=(send, sc, engine, out, kw[engine], jobs))
                proc.start()
                send.close()
                live[recv] = (proc, i, engine, sc, f"seed {sc.numerics.seed} {engine}",
                              run_dir_for(sc, settings, out)[0])
            for conn in wait(list(live)):
                proc, i, engine, sc, name, run_dir = live.pop(conn)
                run_dir_said, skipped, error = _hear(conn, proc, run_dir)
                if error:  # said now: the study ends only when the runs under way have
                    print(f"{name}: {error}", flush=True)
                    stop = stop or LghError(f"{name}: {error}")
                    continue
                res = Result.read(run_dir_said)
                res.meta["skipped"] = skipped
                rate = _rate_or_none(res)
                what = (f"{rate * 1e3:.2f} g/s" if rate is not None
                        else res.meta["status"] if not res.ok
                        else "no steady rate" if sc.measure.outlet is not None else "ok")
                when = "kept from before" if skipped else f"{res.meta.get('wall_s') or 0:.1f} s"
                print(f"{name}: {what} ({when})", flush=True)
                yield i, engine, res
    except BaseException:
        for proc, *_ in live.values():  # each records its run as failed, then ends
            if proc.is_alive():
                os.kill(proc.pid, signal.SIGINT)
        deadline = time.monotonic() + _GRACE_S
        for conn, (proc, *_, name, run_dir) in live.items():
            proc.join(max(0.0, deadline - time.monotonic()))
            hung = proc.is_alive()
            if hung:
                proc.kill()
            _, _, error = _hear(conn, proc, run_dir, "interrupted by the user", hung=hung)
            if error != _INTERRUPTED:  # not the run's own word that it recorded its end
                print(f"lgh: {name}: {error}", file=sys.stderr, flush=True)
        raise
    if stop is not None:
        raise stop


#: what a run of lgh compare --jobs says when an interrupt ended it and it recorded that
_INTERRUPTED = "interrupted; the run is recorded as failed"
#: seconds the runs under way have, after an interrupt, to record their end
_GRACE_S = 60.0


def _hear(conn, proc, run_dir: Path, why: str | None = None, *, hung: bool = False) -> tuple:
    """(run_dir, skipped, error) that the run's process said, once it has ended; where it
    said nothing (it was killed: ``hung``, by lgh after an interrupt) or its run is still
    "running" in run.json and no process holds it, the run is recorded as failed, the
    error saying how its process ended (after ``why``, an interrupt)."""
    try:
        said = conn.recv() if conn.poll() else None
    except (EOFError, OSError):  # it died before it could say
        said = None
    proc.join()
    if said is None:
        code = proc.exitcode
        how = (f"had not ended {_GRACE_S:.0f} s later and was killed" if hung
               else f"ended (killed by {signal.Signals(-code).name})" if code is not None and code < 0
               else f"ended (exit code {code})")
        said = (None, False, (f"{why}; " if why else "") + f"its process {how} before it recorded the run")
    if said[2] and holder(run_dir) is None:  # a claim refused leaves another's run alone
        lost = ("interrupted by the user; its process ended without recording it"
                if said[2] == _INTERRUPTED else said[2])
        if mark_failed(run_dir, lost):
            said = (*said[:2], lost)
    return said


def _one_run(send, scene, engine: str, out: Path, kw: dict, jobs: int) -> None:
    """One run of ``lgh compare --jobs``, in its own process: says (run_dir, skipped, error)."""
    from .launch import die_with_parent

    die_with_parent()

    def interrupt(signum, frame):
        # once: Ctrl-C reaches it both from the terminal and from lgh, and the second must
        # not cut short the recording of the first
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    try:
        res = run_scene(scene, engine, out=out, progress=False, side_by_side=jobs, **kw)
        said = (res.meta["run_dir"], bool(res.meta.get("skipped")), None)
    except KeyboardInterrupt:
        said = (None, False, _INTERRUPTED)
    except Exception as err:  # noqa: BLE001 -- whatever it was, the study must hear of it
        said = (None, False, str(err) if isinstance(err, LghError) else f"{type(err).__name__}: {err}")
    try:
        send.send(said)
    except OSError:
        pass  # lgh itself is gone (killed): the run directory says what happened


def _seed_metric(scene):
    """(metric, caption, measure of a run directory) of the scene's own figure that
    ``--seeds`` averages: a drum's angle of repose, a shaken cup's Hausner ratio; None
    for others."""
    from .compaction import cup_wall, run_compaction
    from .drum import drum_wall, run_angle

    if drum_wall(scene):
        return ("repose_angle_seed_mean_deg", "Dynamic angle of repose per insertion seed (degrees)",
                lambda run_dir: run_angle(scene, run_dir).angle_deg)
    if cup_wall(scene):
        return ("hausner_ratio_seed_mean", "Hausner ratio (shaken over poured packing) per insertion seed",
                lambda run_dir: run_compaction(scene, run_dir).hausner)
    return None


def _of_run(measure, r):
    """``measure`` of run ``r``'s directory, None where the run failed or has no such figure."""
    try:
        return measure(Path(r.meta["run_dir"])) if r.ok else None
    except LghError:
        return None


def _rate_or_none(r):
    try:
        return steady_rate(r.discharge).rate if r.ok and len(r.discharge) else None
    except ValueError:
        return None


def seed_mean_row(seed_rates: dict, metric: str = "discharge_rate_seed_mean_kg_s") -> dict | None:
    """Seed means of the two engines' values (rates, or a scene's own figure); tolerance =
    2 sigma of their difference."""
    a = [x for x in seed_rates["liggghts"] if x is not None]
    b = [x for x in seed_rates["reference"] if x is not None]
    if len(a) < 2 or len(b) < 2:
        return None
    ma, mb = sum(a) / len(a), sum(b) / len(b)
    va = sum((x - ma) ** 2 for x in a) / (len(a) - 1)
    vb = sum((x - mb) ** 2 for x in b) / (len(b) - 1)
    tol = 2 * math.sqrt(va / len(a) + vb / len(b)) / ma
    rel = abs(mb - ma) / ma
    return dict(metric=metric, engine_a="liggghts", engine_b="reference",
                value_a=ma, value_b=mb, rel_err=rel, tolerance=tol, passed=bool(rel <= tol),
                reason=f"2 sigma of the difference of the seed means ({len(a)} and {len(b)} seeds); "
                       f"seed-to-seed spread {math.sqrt(va) / ma:.1%} (LIGGGHTS), "
                       f"{math.sqrt(vb) / mb:.1%} (reference)")


def write_report(scene: Scene, results: dict, out: Path, *, pictures: bool = True,
                 progress: bool | None = None, seed_rates: dict | None = None,
                 seed_values: dict | None = None) -> Path:
    """Tables, figures and the report of ``results`` ({"liggghts": Result, "reference": Result})
    in ``out``; returns the report.html path.  Reads Results only, runs nothing."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rates = {}
    for k, r in results.items():
        try:
            rates[k] = steady_rate(r.discharge) if r.ok and len(r.discharge) else None
        except ValueError:
            rates[k] = None
    rows = _metrics(results, rates, scene)
    if seed_rates:
        row = seed_mean_row(seed_rates)
        if row:
            rows.insert(3, row)
    if seed_values:
        row = seed_mean_row(seed_values, seed_values["metric"])
        if row:
            rows.insert(3, row)
    table = pd.DataFrame(rows)
    write_csv_atomic(table, out / "comparison.csv")
    png = None
    if any(len(r.discharge) for r in results.values()):
        png = discharge_plot([(_run_label(k, r), r, rates[k])
                              for k, r in results.items() if len(r.discharge)],
                             out / "discharge.png", f"{scene.name}: discharged mass")
    figures = _figures(scene, results, table, out, pictures=pictures, progress=progress)
    md = _markdown(scene, results, rates, table, png, figures, out, seed_rates, seed_values)
    (out / "report.md").write_text(md)
    path = out / "report.html"
    path.write_text(page(f"{scene.name} report", markdown_to_html(md, out)))
    return path


def _run_label(k: str, r) -> str:
    w = r.meta.get("workers")
    unit = ("rank" if k == "liggghts" else "thread") + ("" if w == 1 else "s")
    return f"{k} ({w} {unit})"


def _figures(scene, results, table, out: Path, *, pictures: bool,
             progress) -> list[tuple[str, Path | None, str]]:
    """(heading, png or None, caption) of every figure after the discharge curve."""
    figs = []
    with_thermo = [(_run_label(k, r), r) for k, r in results.items() if len(r.thermo)]
    if with_thermo:
        figs.append(("Kinetic energy and particles per stage",
                     thermo_plot(with_thermo, out / "thermo.png", f"{scene.name}: thermo output"),
                     "thermo.csv: translational (solid) and rotational (dashed) kinetic energy, "
                     "particles in the domain; dotted lines mark where each stage starts"))
    with_timings = [(_run_label(k, r), r) for k, r in results.items() if len(r.timings)]
    if with_timings:
        figs.append(("Where the loop time goes",
                     timings_plot(with_timings, out / "timings.png", f"{scene.name}: loop time by phase"),
                     "timings.csv: seconds per phase of the time-stepping loop; labels are shares "
                     "of each run's loop time"))
    cmp_png = comparison_plot(table, out / "comparison.png",
                              f"{scene.name}: LIGGGHTS against the reference")
    if cmp_png is not None:
        figs.append(("Relative differences", cmp_png,
                     "comparison.csv: relative difference of each metric with its tolerance"))
    figs += _own_figures(scene, results, out)
    if pictures and scene.measure.dump_interval is not None:
        figs.append(_montage(scene, results, out, progress))
    return figs


def _own_figures(scene, results, out: Path) -> list:
    """The scene's own figure, when it is a drum (its cross-section with the fitted
    surface) or a shaken cup (its solid-fraction profiles), of both runs."""
    from .compaction import compaction_plot, cup_wall
    from .drum import drum_plot, drum_wall

    runs = {k: Path(r.meta["run_dir"]) for k, r in results.items() if r.ok and r.meta.get("run_dir")}
    kinds = [
        (drum_wall, drum_plot, "drum.png", "Dynamic angle of repose",
         "the last flowing state of each run: beads two diameters or more from the end caps, "
         "each bin's surface (its third highest bead top) and the least-squares line through "
         "the middle 60 % of the surface (wrapper/drum.py)"),
        (cup_wall, compaction_plot, "compaction.png", "Vibrated compaction",
         "solid fraction against height over the cup's floor (each bead cut exactly by slabs "
         "of a quarter diameter), the poured and the shaken bed of each run; the dotted lines "
         "are the bed heights (the surface's half-solid point) the bulk packings use "
         "(wrapper/compaction.py)"),
    ]
    figs = []
    for is_one, plot, name, heading, caption in kinds:
        if not is_one(scene) or not runs:
            continue
        try:
            figs.append((heading, plot(scene, runs, out / name), caption))
        except (LghError, OSError) as err:
            figs.append((heading, None, f"not drawn: {err}"))
    return figs


def _montage(scene, results, out: Path, progress) -> tuple[str, Path | None, str]:
    """Slab pictures of the finished runs' dumps (both engines, one row each), or why not."""
    from .pictures import render_pictures, slab_text

    run_dirs = [Path(r.meta["run_dir"]) for r in results.values() if r.ok and r.meta.get("run_dir")]
    stage = "discharge" if "discharge" in scene.stage_names() else None
    heading = "Slab cross-sections over time"
    try:
        if not run_dirs:
            raise LghError("no run finished")
        pics = render_pictures(run_dirs, out / "render", count=6, stage=stage, progress=progress)
    except LghError as err:
        return heading, None, f"pictures not drawn: {err}"
    return heading, pics.montage, (
        f"particles with {slab_text(pics.y0, pics.half_width)} at their true radius, coloured by "
        f"radius; walls where the slab cuts them (`lgh render {out}` draws others)")


def _metrics(results, rates, scene=None) -> list[dict]:
    a, b = results["liggghts"], results["reference"]
    rows = []

    def add(metric, va, vb, tol=None, reason=""):
        rel = abs(vb - va) / abs(va) if va not in (None, 0) and vb is not None else float("nan")
        passed = None if tol is None or math.isnan(rel) else bool(rel <= tol)
        rows.append(dict(metric=metric, engine_a="liggghts", engine_b="reference", value_a=va,
                         value_b=vb, rel_err=rel, tolerance=tol, passed=passed, reason=reason))

    add("status_ok", float(a.ok), float(b.ok), 0.0, "both runs must finish")
    ins_a = a.meta.get("variables", {}).get("inserted", [None])[0]
    ins_b = b.meta.get("variables", {}).get("inserted", [None])[0]
    add("inserted_particles", ins_a, ins_b, 0.0, "both engines insert the requested number")
    ra, rb = rates["liggghts"], rates["reference"]
    if ra and rb:
        spread = math.hypot(ra.stderr, rb.stderr) / ra.rate
        add("discharge_rate_kg_s", ra.rate, rb.rate, 2 * spread,
            "2 sigma of the combined steady-window uncertainty of one seed per engine; "
            "random insertion differs between engines, so only statistical agreement is expected")
    from .diefill import die_walls

    # a die fill's shallow bed in the shoe has no room for the interior measuring volume of
    # bed_packing_fraction: its poured bulk density is measured by the die-fill rows instead
    generic_bed = scene is not None and not die_walls(scene)
    ba, bb = (_bed_metrics(scene, a), _bed_metrics(scene, b)) if generic_bed else ({}, {})
    if ba and bb:
        # 3 %: the interior measuring volume holds a few hundred to thousands of
        # beads; two random packings of the same beads differ by ~1-2 % in solid
        # fraction at that size (seed-to-seed), more in small beds.
        add("packing_fraction_settled", ba["packing_fraction"], bb["packing_fraction"], 0.03,
            "solid fraction inside the settled bed, 2 d away from walls and surface; two random "
            "packings of this size differ by ~1-2 %")
        add("bulk_density_kg_m3", ba["bulk_density"], bb["bulk_density"], 0.03,
            "packing fraction x particle density (same tolerance)")
    if scene is not None:
        rows += _die_rows(scene, a, b, add)
        _drum_rows(scene, a, b, add)
        _compaction_rows(scene, a, b, add)
    ta, tb = open_time(a.thermo), open_time(b.thermo)
    if ba and bb:
        from .analysis import time_to_empty

        ea = time_to_empty(a.discharge, ba["mass"], ta)
        eb = time_to_empty(b.discharge, bb["mass"], tb)
        add("time_to_empty_s", ea, eb, None,
            "informative: from opening until 99 % of the bed has left ('–': not empty by the end "
            "of the run)")
    da, db = a.discharge, b.discharge
    if len(da) and len(db):
        add("mass_out_final_kg", float(da["mass_out"].iloc[-1]), float(db["mass_out"].iloc[-1]), None,
            "informative: depends on when the flow started")
    if ta is not None and tb is not None:
        add("settle_end_time_s", ta, tb, None,
            "informative: the settle stage ends when KE drops below its threshold")
    for k, r in (("liggghts", a), ("reference", b)):
        steps = r.meta.get("steps") or 0
        loop = r.meta.get("loop_s") or float("nan")
        n = r.thermo["atoms"].mean() if len(r.thermo) else float("nan")
        r.meta["particle_steps_per_s"] = steps * n / loop if loop else float("nan")
    shared = max(a.meta.get("side_by_side") or 1, b.meta.get("side_by_side") or 1)
    add("particle_steps_per_s", a.meta["particle_steps_per_s"], b.meta["particle_steps_per_s"], None,
        "speed, mean atoms x steps / loop seconds; one run each on this machine" if shared == 1 else
        f"not a speed measurement: the runs went {shared} at a time (lgh compare --jobs) on this "
        "machine's cores")
    return rows


def _die_rows(scene, a, b, add) -> list:
    """Die-fill metrics of both runs (wrapper.diefill), when the scene is a die fill."""
    from .diefill import die_walls, run_metrics

    if not die_walls(scene) or not (a.ok and b.ok):
        return []
    try:
        ma = run_metrics(scene, Path(a.meta["run_dir"]))
        mb = run_metrics(scene, Path(b.meta["run_dir"]))
    except LghError:
        return []
    # 5 %: the die holds ~300 beads and the engines start from different random
    # insertions.  Measured on cases/die_fill.toml over 3 seeds per engine, the fill
    # ratio's seed-to-seed std is 0.3-0.8 % well below the critical speed and up to
    # 1.7 % near and above it, so 5 % is about 3 sigma of the difference of two runs
    # there; a modelling error (wall velocity, motion, lists) changes it by far more.
    add("fill_ratio", ma.fill_ratio, mb.fill_ratio, 0.05,
        "die mass / (die volume x poured bulk density); one random bed per engine: seed-to-seed "
        "std 0.3-1.7 % (3 seeds, die_fill), so 5 % is ~3 sigma of a difference")
    add("poured_bulk_density_kg_m3", ma.bulk_density, mb.bulk_density, 0.03,
        "settled bed in the shoe before it moves; two random packings differ by ~1-2 %")
    add("mass_in_die_kg", ma.mass_in_die, mb.mass_in_die, 0.05, "as fill_ratio")
    add("mass_in_shoe_kg", ma.mass_in_shoe, mb.mass_in_shoe, None,
        "informative: what the shoe takes back")
    add("die_density_spread", ma.density_cv, mb.density_cv, None,
        "informative: std / mean of the die's cell densities (cells of ~30 beads: noisy)")
    return []


def _drum_rows(scene, a, b, add) -> None:
    """The dynamic angle of repose of both runs (wrapper.drum), when the scene is a drum."""
    from .drum import DRUM_REASON, DRUM_TOLERANCE, drum_wall, run_angle

    if not drum_wall(scene) or not (a.ok and b.ok):
        return
    try:
        ma = run_angle(scene, Path(a.meta["run_dir"]))
        mb = run_angle(scene, Path(b.meta["run_dir"]))
    except LghError:
        return
    add("repose_angle_deg", ma.angle_deg, mb.angle_deg, DRUM_TOLERANCE, DRUM_REASON)
    add("repose_angle_spread_deg", ma.spread_deg, mb.spread_deg, None,
        f"informative: std of the angle over the {len(ma.angles)} flowing states of a run")


def _compaction_rows(scene, a, b, add) -> None:
    """Poured and shaken bulk packing and the Hausner ratio of both runs
    (wrapper.compaction), when the scene shakes a cup."""
    from .compaction import COMPACTION_REASON, COMPACTION_TOLERANCE, cup_wall, run_compaction

    if not cup_wall(scene) or not (a.ok and b.ok):
        return
    try:
        ma = run_compaction(scene, Path(a.meta["run_dir"]))
        mb = run_compaction(scene, Path(b.meta["run_dir"]))
    except LghError:
        return
    add("hausner_ratio", ma.hausner, mb.hausner, COMPACTION_TOLERANCE["hausner"],
        COMPACTION_REASON["hausner"])
    add("poured_packing", ma.poured.packing, mb.poured.packing, COMPACTION_TOLERANCE["packing"],
        COMPACTION_REASON["packing"])
    add("shaken_packing", ma.shaken.packing, mb.shaken.packing, COMPACTION_TOLERANCE["packing"],
        COMPACTION_REASON["packing"])
    add("beads_spilled", ma.shaken.spilled, mb.shaken.spilled, None,
        "informative: beads outside the cup after the shaking")


def _fmt(v):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _markdown(scene, results, rates, table, png, figures=(), out=None, seed_rates=None,
              seed_values=None) -> str:
    lines = [f"# {scene.name}: LIGGGHTS against the reference solver", "", scene.description, ""]
    lines += ["| engine | status | workers | wall (s) | loop (s) | compile (s) | run directory |",
              "|---|---|---|---|---|---|---|"]
    for k, r in results.items():
        m = r.meta
        lines.append(f"| {k} {m.get('engine_version', '')} | {m.get('status')}"
                     f"{': ' + m['error'] if m.get('error') else ''} | {m.get('workers')} | "
                     f"{_fmt(m.get('wall_s'))} | {_fmt(m.get('loop_s'))} | {_fmt(m.get('compile_s'))} | "
                     f"`{m.get('run_dir')}` |")
    if scene.measure.outlet is not None:
        lines += ["", "## Steady discharge", ""]
    for k, rt in rates.items() if scene.measure.outlet is not None else ():
        if rt:
            lines.append(f"- {k}: {rt.rate * 1e3:.2f} ± {rt.stderr * 1e3:.2f} g/s over "
                         f"t = {rt.t_start:.3f}-{rt.t_end:.3f} s ({'emptied' if rt.emptied else 'still flowing'})")
        else:
            lines.append(f"- {k}: no steady window (run failed or nothing discharged)")
    if seed_values:
        lines += ["", f"{seed_values['caption']}:", "",
                  "| seed | liggghts | reference |", "|---|---|---|"]
        for i, seed in enumerate(seed_values["seeds"]):
            lines.append(f"| {seed} | {_fmt(seed_values['liggghts'][i])} | "
                         f"{_fmt(seed_values['reference'][i])} |")
    if seed_rates and scene.measure.outlet is not None:
        lines += ["", "Steady rate per insertion seed (g/s):", "", "| seed | liggghts | reference |", "|---|---|---|"]
        for i, seed in enumerate(seed_rates["seeds"]):
            a, b = seed_rates["liggghts"][i], seed_rates["reference"][i]
            lines.append(f"| {seed} | {_fmt(a * 1e3 if a else None)} | {_fmt(b * 1e3 if b else None)} |")
    lines += ["", "## Comparison", "", "| metric | liggghts | reference | rel. error | tolerance | passed | reason |",
              "|---|---|---|---|---|---|---|"]
    for _, row in table.iterrows():
        lines.append(f"| {row.metric} | {_fmt(row.value_a)} | {_fmt(row.value_b)} | {_fmt(row.rel_err)} | "
                     f"{_fmt(row.tolerance)} | {_fmt(row.passed)} | {row.reason} |")
    if png:
        lines += ["", f"![discharged mass]({Path(png).name})"]
    for heading, fig, caption in figures:
        lines += ["", f"## {heading}", ""]
        if fig is not None:
            rel = os.path.relpath(fig, out) if out is not None else Path(fig).name
            lines += [f"![{heading}]({rel})", ""]
        lines.append(caption)
    return "\n".join(lines) + "\n"
