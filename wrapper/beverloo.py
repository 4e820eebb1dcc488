"""Beverloo sweep: discharge rate against orifice size for a flat-bottomed silo.

For each orifice the scene is run (fill, settle, save the bed, open,
discharge); the bulk density comes from that run's settled bed, the rate from
the steady window of its discharge curve.  Writes ``beverloo.csv`` and
``beverloo.png`` (measured rates with Beverloo's curve at the default C, k and
at the fitted C).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from .analysis import bed_bulk_density, beverloo_rate, fit_beverloo_c, steady_rate
from .bed import read_bed
from .errors import LghError
from .result import write_csv_atomic
from .runs import run_scene
from .scene import HopperWall, Scene, SettleStage, scene_from_dict


def orifice_scene(scene: Scene, orifice: float) -> Scene:
    data = scene.model_dump(mode="json")
    silo = [i for i, w in enumerate(scene.walls) if isinstance(w, HopperWall)]
    if not silo:
        raise LghError(f"{scene.name}: a Beverloo sweep needs a hopper wall (cone_height = 0: flat silo)")
    data["walls"][silo[0]]["orifice_diameter"] = orifice
    last = max(i for i, s in enumerate(scene.stages) if isinstance(s, SettleStage))
    data["stages"] = data["stages"][:last + 1] + [{"kind": "save"}] + data["stages"][last + 1:]
    data["name"] = f"{scene.name}_D{int(round(orifice * 1e4)):03d}"
    return scene_from_dict(data, source=f"{scene.name} (orifice {orifice:g} m)", source_dir=scene.source_dir)


def run_beverloo(scene: Scene, orifices: list[float], out: Path, *, engines=("liggghts",),
                 c: float = 0.58, k: float = 1.4, np_: int = 1, threads: int = 1) -> pd.DataFrame:
    out = Path(out)
    silo = next(w for w in scene.walls if isinstance(w, HopperWall))
    d = 2 * scene.particles.max_radius
    g = math.sqrt(sum(x * x for x in scene.domain.gravity))
    rows = []
    for o in orifices:
        sc = orifice_scene(scene, o)
        for e in engines:
            res = run_scene(sc, e, out=out / "runs", np=np_, threads=threads)
            row = dict(engine=e, orifice_m=o, orifice_over_d=o / d, status=res.meta["status"],
                       error=res.meta.get("error"), run_dir=res.meta["run_dir"])
            if res.ok:
                bed = read_bed(Path(res.meta["run_dir"]) / "bed.dump")
                area = math.pi * (silo.barrel_diameter / 2) ** 2
                rho_b = bed_bulk_density(0.95, bed.x, bed.radius, sc.particle_material.density, area,
                                         silo.z_orifice + silo.cone_height)
                try:
                    sr = steady_rate(res.discharge)
                    row.update(rate_kg_s=sr.rate, rate_stderr=sr.stderr)
                except ValueError as err:
                    n_out = int(res.discharge["count_out"].iloc[-1]) if len(res.discharge) else 0
                    row.update(rate_kg_s=np.nan, rate_stderr=np.nan,
                               error=f"no steady flow: {n_out} particles left, then it stopped "
                                     f"(clogged; {err})")
                row.update(bulk_density=rho_b, packing_fraction=rho_b / sc.particle_material.density,
                           beverloo_kg_s=beverloo_rate(o, d, rho_b, c, k, g))
            rows.append(row)
    table = pd.DataFrame(rows)
    ok = table.dropna(subset=["rate_kg_s"]) if "rate_kg_s" in table else table.iloc[0:0]
    table["fitted_c"] = np.nan
    for e, grp in ok.groupby("engine"):
        table.loc[table.engine == e, "fitted_c"] = fit_beverloo_c(grp.orifice_m, grp.rate_kg_s, d,
                                                                  grp.bulk_density.mean(), k, g)
    table["rel_err_vs_beverloo"] = (table.get("rate_kg_s") - table.get("beverloo_kg_s")) / table.get("beverloo_kg_s")
    write_csv_atomic(table, out / "beverloo.csv")
    from .plots import beverloo_plot

    png = beverloo_plot(table, d, c, k, g, out / "beverloo.png", title=f"{scene.name}: Beverloo's law")
    write_report(scene, table, png, out, c=c, k=k)
    return table


def write_report(scene: Scene, table: pd.DataFrame, png: Path, out: Path, *, c: float, k: float) -> Path:
    """report.md and a self-contained report.html (plot embedded) of a Beverloo sweep."""
    from .htmlpage import markdown_table, markdown_to_html, page

    cols = ["engine", "orifice_m", "orifice_over_d", "rate_kg_s", "rate_stderr", "beverloo_kg_s",
            "rel_err_vs_beverloo", "bulk_density", "packing_fraction", "fitted_c", "status", "error"]
    shown = table[[x for x in cols if x in table]]
    md = (f"# {scene.name}: discharge rate against orifice (Beverloo)\n\n"
          f"W = C rho_b sqrt(g) (D0 - k d)^2.5 with C = {c}, k = {k}; rho_b from each run's settled bed; "
          "rates from the steady window of each discharge curve (error: 1 sigma of 4 sub-windows).\n\n"
          + markdown_table(shown) + f"\n\n![Beverloo]({Path(png).name})\n")
    (out / "report.md").write_text(md)
    path = out / "report.html"
    path.write_text(page(f"{scene.name} Beverloo", markdown_to_html(md, out)))
    return path
