"""Die filling: how full and how uniform a die gets as a feed shoe passes over it.

A die-fill scene has one ``die_table`` wall (the table with the die cavity), one
``shoe`` wall (the box of powder) and ``move`` stages that take the shoe over the
die and back.  Two states are measured, both from particle files the runs write
(``save`` stages, the same in both engines):

- ``bed.dump`` after the last settle: the powder at rest in the shoe, before it
  moves.  Its bulk density is the reference density ``rho_bulk``.
- ``final.dump`` at the end: what is in the die, in the shoe, and spilled.

Definitions (SI units):

- ``rho_bulk`` (kg/m^3): the poured bulk density of the settled powder in the
  shoe: particle material inside the shoe's inner footprint, from the table up
  to one largest diameter below the free surface (the 95th percentile of
  particle tops), over that volume.  The footprint's walls are included, as the
  die's are.  Neither engine taps the powder, so this is the *poured* (untapped)
  density of the same powder under the same gravity; it stands in for the tapped
  bulk density of the die-filling literature, which a DEM bed only reaches with
  vibration.  A fill ratio of 1 means the die is as dense as the poured bed.
- ``mass_in_die`` (kg): particle material inside the cavity (below the table
  top, inside the opening), counting each sphere's volume where it lies
  (fixed sub-sampling of each sphere, 0.1 % accurate), times the particle density.
- ``fill_ratio`` = mass_in_die / (die volume x rho_bulk).
- density map: the die cut into ``nx x nz`` cells in x and z (the full width in
  y); each cell's bulk density over rho_bulk; its mean and its spread
  (coefficient of variation, std / mean over cells).
- ``mass_in_shoe``: material inside the shoe's footprint where the shoe ended,
  above the table; ``mass_spilled`` the rest.
- critical shoe speed: the speed at which the fill ratio of a speed sweep falls
  below ``threshold`` (default 0.95), linearly interpolated between the fastest
  speed that still filled and the next one; ``nan`` when every speed filled,
  ``0`` when none did.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import LghError
from .scene import DieTableWall, MoveStage, SaveStage, Scene, SettleStage, ShoeWall, scene_from_dict

FINAL_NAME = "final"
DEFAULT_THRESHOLD = 0.95
DEFAULT_CELLS = (6, 3)


# ------------------------------------------------------------------ scenes
def die_walls(scene: Scene) -> tuple[DieTableWall, ShoeWall] | None:
    """(table, shoe) of a die-fill scene, None when the scene is not one."""
    tables = [w for w in scene.walls if isinstance(w, DieTableWall)]
    shoes = [w for w in scene.walls if isinstance(w, ShoeWall)]
    if len(tables) != 1 or len(shoes) != 1:
        return None
    return tables[0], shoes[0]


def _walls(scene: Scene) -> tuple[DieTableWall, ShoeWall]:
    walls = die_walls(scene)
    if walls is None:
        raise LghError(f"{scene.name}: a die-fill study needs exactly one die_table and one shoe wall")
    return walls


def _require(scene: Scene) -> tuple[DieTableWall, ShoeWall]:
    walls = _walls(scene)
    if not any(isinstance(s, MoveStage) and s.wall == walls[1].name for s in scene.stages):
        raise LghError(f"{scene.name}: no move stage moves the shoe '{walls[1].name}'")
    if not any(isinstance(s, SettleStage) for s in scene.stages):
        raise LghError(f"{scene.name}: a die-fill study needs a settle stage (the bed it measures "
                       "the bulk density of)")
    return walls


def with_die_saves(scene: Scene) -> Scene:
    """``scene`` with ``save`` stages after its last settle (bed.dump) and at the end
    (final.dump), so both states can be measured; unchanged when it has them."""
    _require(scene)
    data = scene.model_dump(mode="json")
    names = [s.name for s in scene.stages if isinstance(s, SaveStage)]
    if "bed" not in names:
        last = max(i for i, s in enumerate(scene.stages) if isinstance(s, SettleStage))
        data["stages"].insert(last + 1, {"kind": "save", "name": "bed"})
    if FINAL_NAME not in names:
        data["stages"].append({"kind": "save", "name": FINAL_NAME})
    return scene_from_dict(data, source=scene.name, source_dir=scene.source_dir)


def speed_scene(scene: Scene, speed: float) -> Scene:
    """``scene`` with every move of the shoe at ``speed`` (m/s) in its own direction,
    over the same distance (duration = distance / speed); named ``<name>_v<mm/s>``."""
    _, shoe = _require(scene)
    if not (speed > 0 and math.isfinite(speed)):
        raise LghError(f"shoe speed must be a positive number of m/s, got {speed}")
    data = scene.model_dump(mode="json")
    for st, s in zip(data["stages"], scene.stages):
        if isinstance(s, MoveStage) and s.wall == shoe.name:
            v = math.sqrt(sum(c * c for c in s.velocity))
            st["velocity"] = [c / v * speed for c in s.velocity]
            st["duration"] = s.duration * v / speed
    data["name"] = f"{scene.name}_v{int(round(speed * 1000)):04d}"
    return scene_from_dict(data, source=f"{scene.name} (shoe at {speed:g} m/s)", source_dir=scene.source_dir)


def shoe_speed(scene: Scene) -> float:
    """Speed (m/s) of the shoe's first move stage."""
    _, shoe = _require(scene)
    s = next(s for s in scene.stages if isinstance(s, MoveStage) and s.wall == shoe.name)
    return math.sqrt(sum(c * c for c in s.velocity))


# ------------------------------------------------------------------ volumes
def _unit_ball_points(n_side: int = 12) -> np.ndarray:
    """A regular grid of points inside the unit ball (each stands for an equal volume)."""
    g = (np.arange(n_side) + 0.5) / n_side * 2.0 - 1.0
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return p[np.einsum("ij,ij->i", p, p) <= 1.0]


_BALL = _unit_ball_points()


def volume_in_boxes(x: np.ndarray, radius: np.ndarray, lo, hi, shape=(1, 1, 1)) -> np.ndarray:
    """Sphere volume (m^3) inside each cell of the box lo..hi cut into ``shape`` cells.

    Each sphere is represented by a fixed grid of ~900 points filling it (sub-sampling:
    0.1 % of a sphere's volume per point), so a sphere cut by a cell boundary counts
    where its volume lies.  Returns an array of ``shape``.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    out = np.zeros(shape)
    if len(radius) == 0:
        return out
    # only spheres that reach the box
    near = np.all((x + radius[:, None] > lo) & (x - radius[:, None] < hi), axis=1)
    x, radius = x[near], radius[near]
    pts = (x[:, None, :] + radius[:, None, None] * _BALL[None, :, :]).reshape(-1, 3)
    w = np.repeat(4.0 / 3.0 * math.pi * radius**3 / len(_BALL), len(_BALL))
    inside = np.all((pts >= lo) & (pts < hi), axis=1)
    idx = np.floor((pts[inside] - lo) / (hi - lo) * np.asarray(shape)).astype(int)
    idx = np.minimum(idx, np.asarray(shape) - 1)
    np.add.at(out, tuple(idx.T), w[inside])
    return out


# ------------------------------------------------------------------ metrics
@dataclass
class DieFill:
    """Die-fill metrics of one run (SI units; see the module docstring)."""

    bulk_density: float          # kg/m^3, poured bed in the shoe
    bulk_packing_fraction: float
    mass_in_die: float           # kg
    fill_ratio: float
    die_packing_fraction: float
    mass_in_shoe: float          # kg
    mass_spilled: float          # kg
    mass_total: float            # kg
    cell_density: np.ndarray     # (nx, nz) kg/m^3
    density_mean_ratio: float    # mean of the cells' density / bulk_density
    density_cv: float            # std / mean of the cells' densities
    cell_edges_x: np.ndarray     # m
    cell_edges_z: np.ndarray     # m

    def row(self) -> dict:
        return {"fill_ratio": self.fill_ratio, "mass_in_die_kg": self.mass_in_die,
                "mass_in_shoe_kg": self.mass_in_shoe, "mass_spilled_kg": self.mass_spilled,
                "bulk_density_kg_m3": self.bulk_density, "bulk_packing_fraction": self.bulk_packing_fraction,
                "die_packing_fraction": self.die_packing_fraction,
                "density_mean_ratio": self.density_mean_ratio, "density_cv": self.density_cv}


def die_fill_metrics(scene: Scene, bed_x, bed_r, final_x, final_r, cells=DEFAULT_CELLS) -> DieFill:
    """Metrics of one run from its settled bed and its final particles (positions m, radii m)."""
    table, shoe = _walls(scene)
    rho = scene.particle_material.density
    bed_x, bed_r = np.asarray(bed_x, float), np.asarray(bed_r, float)
    final_x, final_r = np.asarray(final_x, float), np.asarray(final_r, float)
    d = 2 * float(bed_r.max())
    # poured bulk density: the shoe's footprint where the bed settled, table to surface - d
    in_shoe = ((bed_x[:, 0] > shoe.lo[0]) & (bed_x[:, 0] < shoe.hi[0])
               & (bed_x[:, 1] > shoe.lo[1]) & (bed_x[:, 1] < shoe.hi[1]))
    if not in_shoe.any():
        raise LghError(f"{scene.name}: no settled particles in the shoe")
    top = float(np.quantile(bed_x[in_shoe, 2] + bed_r[in_shoe], 0.95)) - d
    if top <= table.z + d:
        raise LghError(f"{scene.name}: the settled bed in the shoe is under two diameters deep")
    lo = (shoe.lo[0], shoe.lo[1], table.z)
    hi = (shoe.hi[0], shoe.hi[1], top)
    vol = float(np.prod(np.subtract(hi, lo)))
    phi_bulk = float(volume_in_boxes(bed_x, bed_r, lo, hi).sum()) / vol
    rho_bulk = phi_bulk * rho
    # the die, cut into cells
    dlo = (table.die_lo[0], table.die_lo[1], table.z - table.die_depth)
    dhi = (table.die_hi[0], table.die_hi[1], table.z)
    nx, nz = cells
    cellv = volume_in_boxes(final_x, final_r, dlo, dhi, (nx, 1, nz))[:, 0, :]
    v_die = table.die_volume
    v_cell = v_die / (nx * nz)
    mass_in_die = float(cellv.sum()) * rho
    cell_density = cellv / v_cell * rho
    # the shoe where it ended
    off = scene.wall_offset(shoe.name)
    slo = (shoe.lo[0] + off[0], shoe.lo[1] + off[1], table.z)
    shi = (shoe.hi[0] + off[0], shoe.hi[1] + off[1], shoe.z_bottom + off[2] + shoe.height + d)
    mass_in_shoe = float(volume_in_boxes(final_x, final_r, slo, shi).sum()) * rho
    mass_total = float(np.sum(4.0 / 3.0 * math.pi * final_r**3)) * rho
    mean = float(cell_density.mean())
    return DieFill(
        bulk_density=rho_bulk, bulk_packing_fraction=phi_bulk, mass_in_die=mass_in_die,
        fill_ratio=mass_in_die / (v_die * rho_bulk), die_packing_fraction=mass_in_die / rho / v_die,
        mass_in_shoe=mass_in_shoe, mass_spilled=max(0.0, mass_total - mass_in_die - mass_in_shoe),
        mass_total=mass_total, cell_density=cell_density, density_mean_ratio=mean / rho_bulk,
        density_cv=float(cell_density.std() / mean) if mean > 0 else float("nan"),
        cell_edges_x=np.linspace(dlo[0], dhi[0], nx + 1), cell_edges_z=np.linspace(dlo[2], dhi[2], nz + 1))


def run_metrics(scene: Scene, run_dir: Path, cells=DEFAULT_CELLS) -> DieFill:
    """Die-fill metrics of a finished run directory (its bed.dump and final.dump)."""
    from .bed import saved_bed

    bed, final = (saved_bed(run_dir, n, "(run the scene through with_die_saves)")
                  for n in ("bed", FINAL_NAME))
    return die_fill_metrics(scene, bed.x, bed.radius, final.x, final.radius, cells)


def critical_speed(speeds, fill_ratios, threshold: float = DEFAULT_THRESHOLD) -> float:
    """Speed (m/s) where the fill ratio first falls below ``threshold`` as the speed rises,
    interpolated linearly between the neighbouring sweep points; nan if it never does,
    0 if it already does at the slowest speed."""
    pts = sorted((float(v), float(f)) for v, f in zip(speeds, fill_ratios) if f == f)
    if not pts:
        return float("nan")
    if pts[0][1] < threshold:
        return 0.0
    for (v0, f0), (v1, f1) in zip(pts, pts[1:]):
        if f1 < threshold:
            return v0 + (f0 - threshold) / (f0 - f1) * (v1 - v0)
    return float("nan")


# ------------------------------------------------------------------ the study
def sweep_points(scene: Scene, speeds, engines, threads: int = 1):
    """Sweep points (wrapper.sweep.Point) for every speed x engine, the die saves added."""
    from .runs import liggghts_settings
    from .sweep import Point

    base = with_die_saves(scene)
    points = []
    for v in speeds:
        sc = speed_scene(base, v)
        for e in engines:
            if e == "liggghts":
                settings = liggghts_settings(1)
            elif e == "reference":
                settings = {"engine": "reference", "threads": int(threads), "strategy": "owner"}
            else:
                raise LghError(f"unknown engine '{e}': use liggghts or reference")
            points.append(Point(sc, settings, {"engine": e, "speed_m_s": float(v)}))
    return points


def run_diefill(scene: Scene, speeds, out: Path, *, engines=("liggghts", "reference"),
                threshold: float = DEFAULT_THRESHOLD, cells=DEFAULT_CELLS, timeout: float | None = None,
                force: bool = False, progress: bool | None = None) -> Path:
    """Speed sweep on the engines, metrics, plots and report; returns report.html.

    Every (speed, engine) run goes through :mod:`wrapper.sweep` (one run directory
    each under ``out/runs``, finished runs skipped, ``sweep.csv``); the runs at the
    case file's own speed are compared like the hopper (:func:`wrapper.compare.write_report`:
    comparison.csv with the die-fill rows, thermo and timing plots, the montage).
    Writes ``diefill.csv`` (engine, speed, metrics, run_dir, wall_s), ``fill_ratio.png``,
    ``density_maps.png`` and ``report.md``/``report.html`` into ``out``.
    """
    from .result import Result, write_csv_atomic
    from .sweep import Sweep, run_local

    _require(scene)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base_speed = shoe_speed(scene)
    speeds = sorted({float(v) for v in speeds} | {base_speed})
    if scene.measure.thermo_interval is None:
        raise LghError("measure.thermo_interval is needed")
    points = sweep_points(scene, speeds, engines)
    sweep = Sweep(points, out / "runs")
    # the reference runs on the threads its settings name (run_local passes np only)
    outcomes = run_local(sweep, timeout=timeout, force=force, progress=progress)
    rows, maps = [], {}
    for p, o in zip(points, outcomes):
        row = {"engine": p.params["engine"], "speed_m_s": p.params["speed_m_s"], "status": o.status,
               "error": o.error, "run_dir": str(o.run_dir)}
        if o.status == "ok":
            res = Result.read(o.run_dir)
            m = run_metrics(p.scene, o.run_dir, cells)
            row.update(m.row())
            inserted = res.meta.get("variables", {}).get("inserted", [None])[0]
            # LIGGGHTS drops beads flung out of the domain (thermo_modify lost ignore);
            # the reference solver stops instead: a lost bead is a warning sign
            n_end = int(res.thermo["atoms"].iloc[-1]) if len(res.thermo) else None
            row.update(wall_s=res.meta.get("wall_s"), loop_s=res.meta.get("loop_s"),
                       steps=res.meta.get("steps"), inserted=inserted,
                       particles_lost=(inserted - n_end) if inserted is not None and n_end is not None
                       else None)
            maps[(row["engine"], row["speed_m_s"])] = m
        rows.append(row)
    table = pd.DataFrame(rows)
    crit = {}
    for e in engines:
        t = table[(table.engine == e) & (table.status == "ok")] if "fill_ratio" in table else table.iloc[0:0]
        crit[e] = critical_speed(t.speed_m_s, t.fill_ratio, threshold) if len(t) else float("nan")
    table["critical_speed_m_s"] = table.engine.map(crit)
    table["threshold"] = threshold
    write_csv_atomic(table, out / "diefill.csv")

    from .plots import density_map_plot, fill_ratio_plot

    fr_png = fill_ratio_plot(table, threshold, crit, out / "fill_ratio.png",
                             f"{scene.name}: fill ratio against shoe speed")
    map_png = density_map_plot(maps, out / "density_maps.png",
                               f"{scene.name}: bulk density in the die / poured bulk density") if maps else None
    # the case file's own speed, both engines: the hopper's comparison report
    compare_md = None
    at_base = {p.params["engine"]: Result.read(o.run_dir) for p, o in zip(points, outcomes)
               if p.params["speed_m_s"] == base_speed and o.status in ("ok", "failed")
               and (Path(o.run_dir) / "run.json").is_file()}
    if set(at_base) == {"liggghts", "reference"}:
        from .compare import write_report

        base_scene = next(p.scene for p in points if p.params["speed_m_s"] == base_speed)
        write_report(base_scene, at_base, out / "compare", progress=progress)
        compare_md = out / "compare" / "report.md"
    return write_diefill_report(scene, table, crit, threshold, fr_png, map_png, compare_md, out)


def write_diefill_report(scene: Scene, table: pd.DataFrame, crit: dict, threshold: float,
                         fr_png: Path, map_png: Path | None, compare_md: Path | None, out: Path) -> Path:
    """report.md and a self-contained report.html of a die-fill sweep (reads results only)."""
    from .htmlpage import markdown_table, markdown_to_html, page

    cols = ["engine", "speed_m_s", "fill_ratio", "mass_in_die_kg", "mass_in_shoe_kg", "mass_spilled_kg",
            "bulk_density_kg_m3", "die_packing_fraction", "density_mean_ratio", "density_cv",
            "particles_lost", "wall_s", "status", "error"]
    shown = table[[c for c in cols if c in table]]
    crit_lines = [f"- {e}: critical shoe speed "
                  + (f"{v:.3g} m/s" if v == v and v > 0 else
                     ("below the slowest speed" if v == 0 else "above the fastest speed (every speed filled)"))
                  for e, v in crit.items()]
    head = (f"# {scene.name}: die filling against shoe speed\n\n{scene.description}\n\n"
            f"Fill ratio = powder mass in the die / (die volume x rho_bulk); rho_bulk is the *poured* "
            f"(untapped: neither engine taps) bulk density of the same powder settled in the shoe before "
            f"it moves (the shoe's footprint, walls included, from the table to one diameter under the "
            f"surface). The die counts as filled when the fill ratio is at least {threshold:g}; the "
            f"critical speed is where the fill ratio crosses {threshold:g} (linear between sweep "
            f"points). Density map: the die in cells (x by z, full width in y), each cell's bulk "
            f"density over rho_bulk; spread = std / mean over cells.\n\n")
    md = head + "\n".join(crit_lines) + "\n\n" + markdown_table(shown) + "\n\n"
    md += f"![fill ratio]({Path(fr_png).name})\n\n"
    if map_png is not None:
        md += f"![density maps]({Path(map_png).name})\n\n"
    montage = out / "compare" / "render" / "montage.png"
    if compare_md is not None:
        md += (f"Both engines at the case file's speed, compared like the hopper: "
               f"[compare/report.md](compare/report.md) ([html](compare/report.html)).\n\n")
        if montage.is_file():
            md += "![the shoe passing over the die](compare/render/montage.png)\n"
    (out / "report.md").write_text(md)
    path = out / "report.html"
    path.write_text(page(f"{scene.name} die filling", markdown_to_html(md, out)))
    return path
