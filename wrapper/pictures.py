"""Pictures of particle dumps: slab cross-sections through the hopper axis over time.

For a run directory (one engine) or a compare directory (both engines, one row
each), particles with ``|y - y0| < half_width`` are drawn as spheres of their
true radius (VTK glyphs, pyvista), seen along +y in parallel projection, and
coloured by radius or speed on one colour scale shared by every panel.  The
walls are drawn over them as the lines where the slab's mid-plane cuts them:
the STL meshes in the run's ``meshes/`` and the primitive walls of
``scene.json``; a wall an ``open`` stage removed is drawn only up to then.
Panels are composed with matplotlib into a montage with axes in millimetres,
a time over each panel, the engine on each row and one colour bar.

Headless rendering.  VTK wheels from PyPI (9.4 and later; 9.7 here) choose
their OpenGL window when the first one opens: X11, else EGL, else OSMesa.
Without a display we ask for EGL directly (``VTK_DEFAULT_OPENGL_WINDOW=
vtkEGLRenderWindow``, which also silences VTK's "bad X server connection"
warning); Debian's ``libegl1`` and ``libegl-mesa0`` serve it with Mesa's
llvmpipe software rasteriser, so no X server, Xvfb or GPU is needed.  OSMesa
would need ``libosmesa6`` and ``pyvista.start_xvfb()`` the ``xvfb`` package;
neither is needed where EGL works.  :func:`offscreen_backend` reports what
was found.
"""
from __future__ import annotations

import json
import math
import os
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .dumps import DumpFile, ParticleFrame, list_dumps, read_dump
from .errors import LghError
from .progress import TaskProgress

COLOR_BY = ("radius", "speed")
#: Radii closer than this (m) are one size class when deciding on a discrete colour scale.
_RADIUS_CLASS_TOL = 1e-9
_MAX_DISCRETE_CLASSES = 8
ENGINE_ORDER = ("liggghts", "reference")
WALL_COLOR = "#222222"


class PictureError(LghError):
    """Nothing to draw (no run, no dumps, a time outside the dumps) or the renderer failed."""


# ----------------------------------------------------------------- inputs
@dataclass
class RunView:
    """What the pictures need from one run directory (read only)."""

    run_dir: Path
    meta: dict
    scene: dict | None  # scene.json (resolved scene) when the run came from a case file
    thermo: pd.DataFrame
    dumps: list[DumpFile]

    @property
    def engine(self) -> str:
        return str(self.meta.get("engine", "run"))

    @property
    def label(self) -> str:
        """Engine, version and workers, as a row label."""
        m = self.meta
        version = str(m.get("engine_version") or "").split(" (")[0]
        settings = m.get("settings") or {}
        workers = m.get("workers") or settings.get("np") or settings.get("threads") or 1
        if self.engine == "liggghts":
            return f"LIGGGHTS {version}".strip() + f", {workers} rank{'s' if workers != 1 else ''}"
        if self.engine == "reference":
            return f"reference {version}".strip() + f", {workers} thread{'s' if workers != 1 else ''}"
        return f"{self.engine} {version}".strip()

    def stage_window(self, stage: str) -> tuple[float, float]:
        """(t_start, t_end) s of ``stage``: from the last record before it to its last record,
        so the dump at the moment the stage began is included."""
        th = self.thermo
        if not len(th) or "stage" not in th:
            raise PictureError(f"{self.run_dir}: no thermo table, so no stage '{stage}'")
        stages = th["stage"].astype(str)
        idx = np.flatnonzero(stages.to_numpy() == stage)
        if not len(idx):
            known = ", ".join(dict.fromkeys(s for s in stages if s))
            raise PictureError(f"{self.run_dir}: no stage '{stage}' in the thermo table (stages: {known})")
        t = th["time"].to_numpy(float)
        return float(t[idx[0] - 1] if idx[0] > 0 else t[idx[0]]), float(t[idx[-1]])

    def stage_at(self, t: float) -> str:
        """Stage running at time ``t`` (s).  A thermo record closes the interval before it,
        so that is the stage of the first record at or after ``t`` (of the last one past the end)."""
        th = self.thermo
        if not len(th) or "stage" not in th:
            return ""
        tt = th["time"].to_numpy(float)
        k = int(np.searchsorted(tt, t - 1e-12, side="left"))  # 1e-12 s: float noise of step*dt
        return str(th["stage"].iloc[min(k, len(th) - 1)])


def read_run_view(run_dir: Path) -> RunView:
    run_dir = Path(run_dir)
    try:
        meta = json.loads((run_dir / "run.json").read_text())
    except (OSError, ValueError) as err:
        raise PictureError(f"{run_dir}: not a run directory (run.json: {err})") from None
    scene = None
    if (run_dir / "scene.json").is_file():
        scene = json.loads((run_dir / "scene.json").read_text())
    thermo = pd.read_csv(run_dir / "thermo.csv") if (run_dir / "thermo.csv").is_file() and \
        (run_dir / "thermo.csv").stat().st_size else pd.DataFrame(columns=["stage", "time"])
    return RunView(run_dir, meta, scene, thermo, list_dumps(run_dir))


def is_run_dir(path: Path) -> bool:
    return (Path(path) / "run.json").is_file()


def is_compare_dir(path: Path) -> bool:
    runs = Path(path) / "runs"
    return runs.is_dir() and any(is_run_dir(p) for p in runs.iterdir())


def find_runs(path: Path) -> list[RunView]:
    """The runs to draw: the run directory itself, or per engine the newest run of a
    compare directory that has dumps (a finished one before a failed one)."""
    path = Path(path)
    if is_run_dir(path):
        view = read_run_view(path)
        if not view.dumps:
            raise PictureError(f"{path}: no particle dumps in post/ (set measure.dump_interval in the case)")
        return [view]
    if not is_compare_dir(path):
        raise PictureError(f"{path}: neither a run directory (run.json) nor a compare directory (runs/)")
    views = [read_run_view(p) for p in sorted((path / "runs").iterdir()) if is_run_dir(p)]
    views = [v for v in views if v.dumps]
    if not views:
        raise PictureError(f"{path}: no run under runs/ has particle dumps "
                           "(set measure.dump_interval in the case)")
    best: dict[str, RunView] = {}
    for v in views:
        key = (v.meta.get("status") == "ok", str(v.meta.get("finished") or v.meta.get("started") or ""))
        old = best.get(v.engine)
        if old is None or key > (old.meta.get("status") == "ok",
                                 str(old.meta.get("finished") or old.meta.get("started") or "")):
            best[v.engine] = v
    order = [e for e in ENGINE_ORDER if e in best] + sorted(e for e in best if e not in ENGINE_ORDER)
    return [best[e] for e in order]


# ------------------------------------------------------------- selection
def choose_times(runs: list[RunView], *, times: list[float] | None = None, count: int | None = None,
                 stage: str | None = None) -> list[float]:
    """Times (s) to draw: ``times`` as given (checked against every run's dumps), or ``count``
    evenly spaced over the dumps all runs have (within ``stage`` if given)."""
    if times is not None and count is not None:
        raise PictureError("give --times or --count, not both")
    spans = []
    for r in runs:
        dumps = _timed(r)
        if stage is not None:
            lo, hi = r.stage_window(stage)
            dumps = [d for d in dumps if lo - 1e-12 <= d.time <= hi + 1e-12]  # 1e-12 s: step*dt rounding
            if not dumps:
                raise PictureError(f"{r.run_dir}: no dump during stage '{stage}' "
                                   f"(t = {lo:.4g}-{hi:.4g} s)")
        spans.append((r, dumps))
    if times is not None:
        if not times:
            raise PictureError("--times: give at least one time")
        for r, dumps in spans:
            first, last = dumps[0].time, dumps[-1].time
            gap = _spacing(dumps)
            for t in times:
                if t < first - gap or t > last + gap:
                    raise PictureError(f"t = {t:g} s is outside the dumps of {r.label} "
                                       f"(t = {first:.4g}-{last:.4g} s, every {gap:.4g} s)")
        return sorted(float(t) for t in times)
    count = 6 if count is None else int(count)
    if count < 1:
        raise PictureError("--count must be at least 1")
    lo = max(d[0].time for _, d in spans)
    hi = min(d[-1].time for _, d in spans)
    if hi < lo:
        raise PictureError("the runs' dumps do not overlap in time")
    n_common = min(sum(1 for x in d if lo - 1e-12 <= x.time <= hi + 1e-12) for _, d in spans)
    count = max(1, min(count, n_common))  # never the same dump twice
    return [float(t) for t in (np.linspace(lo, hi, count) if count > 1 else [hi])]


def _timed(run: RunView) -> list[DumpFile]:
    dumps = [d for d in run.dumps if d.time is not None]
    if not dumps:
        raise PictureError(f"{run.run_dir}: the run's time step is unknown (run.json), "
                           "so the dump times are unknown")
    return dumps


def _spacing(dumps: list[DumpFile]) -> float:
    t = np.array([d.time for d in dumps])
    return float(np.max(np.diff(t))) if len(t) > 1 else 0.0


def nearest_dump(run: RunView, t: float) -> DumpFile:
    dumps = _timed(run)
    return min(dumps, key=lambda d: abs(d.time - t))


# ------------------------------------------------------------- geometry
@dataclass
class WallCut:
    """Where the plane y = y0 cuts one wall: segments (k, 2, 2) of (x, z) in m."""

    name: str
    segments: np.ndarray
    removed_at: float | None = None  # s; the wall is drawn for frames at or before this
    infinite: str | None = None  # "x" or "z": a primitive spanning the view along that axis
    # move stages of this wall: (t_start s, t_end s, vx m/s, vz m/s); drawn where it is at t
    moves: list = field(default_factory=list)

    def offset(self, t: float | None) -> np.ndarray:
        """(dx, dz) m of the wall at time ``t`` from where the scene file puts it."""
        d = np.zeros(2)
        for t0, t1, vx, vz in self.moves:
            if t is not None and t > t0:
                d += (min(t, t1) - t0) * np.array([vx, vz])
        return d


def cut_triangles(triangles: np.ndarray, y0: float) -> np.ndarray:
    """Segments (k, 2, 2) of (x, z) where the plane y = y0 cuts (m, 3, 3) triangles (m)."""
    tri = np.asarray(triangles, dtype=float).reshape(-1, 3, 3)
    d = tri[:, :, 1] - y0
    # A vertex exactly on the plane is nudged to one side so each edge crossing
    # is counted once (1e-12 m, far below any mesh feature).
    d = np.where(d == 0.0, 1e-12, d)
    segs = []
    for tr, dd in zip(tri, d):
        pts = []
        for a, b in ((0, 1), (1, 2), (2, 0)):
            if dd[a] * dd[b] < 0:
                s = dd[a] / (dd[a] - dd[b])
                p = tr[a] + s * (tr[b] - tr[a])
                pts.append((p[0], p[2]))
        if len(pts) == 2:
            segs.append(pts)
    return np.asarray(segs, dtype=float).reshape(-1, 2, 2)


def _stage_labels(stages: list[dict]) -> list[str]:
    kinds = [s.get("kind") for s in stages]
    names, seen = [], {}
    for k in kinds:  # Scene.stage_names: the kind, numbered only when repeated
        seen[k] = seen.get(k, 0) + 1
        names.append(k if kinds.count(k) == 1 else f"{k}_{seen[k]}")
    return names


def move_windows(run: RunView) -> dict[str, list[tuple[float, float, float, float]]]:
    """Wall name -> its move stages as (t_start, t_end, vx, vz): from the end of the stage
    before (the last thermo record) for the stage's whole steps."""
    if not run.scene:
        return {}
    stages = run.scene.get("stages", [])
    names = _stage_labels(stages)
    dt = float((run.scene.get("resolved") or {}).get("timestep") or 0.0)
    th = run.thermo
    out: dict[str, list] = {}
    for i, s in enumerate(stages):
        if s.get("kind") != "move":
            continue
        before = th[th["stage"].astype(str).isin(names[:i])] if len(th) else th
        t0 = float(before["time"].max()) if len(before) else 0.0
        steps = max(1, int(round(float(s["duration"]) / dt))) if dt > 0 else 0
        vx, _, vz = (float(v) for v in s["velocity"])
        out.setdefault(s["wall"], []).append((t0, t0 + steps * dt, vx, vz))
    return out


def removal_times(run: RunView) -> dict[str, float]:
    """Wall name -> time (s) an ``open`` stage removed it (the end of the stage before)."""
    if not run.scene:
        return {}
    stages = run.scene.get("stages", [])
    kinds = [s.get("kind") for s in stages]
    names, seen = [], {}
    for k in kinds:  # Scene.stage_names: the kind, numbered only when repeated
        seen[k] = seen.get(k, 0) + 1
        names.append(k if kinds.count(k) == 1 else f"{k}_{seen[k]}")
    th = run.thermo
    out = {}
    for i, s in enumerate(stages):
        if s.get("kind") != "open":
            continue
        before = th[th["stage"].astype(str).isin(names[:i])] if len(th) else th
        t = float(before["time"].max()) if len(before) else 0.0
        for w in s.get("remove", []):
            out.setdefault(w, t)
    return out


def wall_cuts(run: RunView, y0: float) -> list[WallCut]:
    """The walls of ``run`` cut by the plane y = y0: meshes/*.stl and primitive walls."""
    from .geometry import read_stl

    removed = removal_times(run)
    moves = move_windows(run)
    cuts = []
    mesh_dir = run.run_dir / "meshes"
    for stl in sorted(mesh_dir.glob("*.stl")) if mesh_dir.is_dir() else ():
        if stl.stem == "lgh_outlet":  # the counting plane is not a wall
            continue
        segs = cut_triangles(read_stl(stl), y0)
        if len(segs):
            cuts.append(WallCut(stl.stem, segs, removed.get(stl.stem), moves=moves.get(stl.stem, [])))
    have = {c.name for c in cuts}
    for w in (run.scene or {}).get("walls", []):
        kind, name = w.get("kind"), w.get("name")
        if kind in ("hopper", "die_table", "shoe", "drum") and name not in have:
            # The reference solver writes no STL: rebuild the triangles from the scene
            # exactly as the deck does (a user STL wall has no such recipe).
            from . import geometry
            from .scene import DieTableWall, DrumWall, HopperWall, ShoeWall

            model, recipe = {"hopper": (HopperWall, geometry.hopper_triangles),
                             "die_table": (DieTableWall, geometry.die_table_triangles),
                             "shoe": (ShoeWall, geometry.shoe_triangles),
                             "drum": (DrumWall, geometry.drum_triangles)}[kind]
            segs = cut_triangles(recipe(model.model_validate(w)), y0)
            if len(segs):
                cuts.append(WallCut(name, segs, removed.get(name), moves=moves.get(name, [])))
        if kind == "plane":
            p = float(w["position"])
            if w["axis"] == "z":
                cuts.append(WallCut(name, np.array([[[0.0, p], [0.0, p]]]), removed.get(name), "x"))
            elif w["axis"] == "x":
                cuts.append(WallCut(name, np.array([[[p, 0.0], [p, 0.0]]]), removed.get(name), "z"))
        elif kind == "cylinder":
            r, (c1, c2) = float(w["radius"]), w["center"]
            if w["axis"] == "z" and abs(y0 - c2) < r:
                dx = math.sqrt(r * r - (y0 - c2) ** 2)
                for x in (c1 - dx, c1 + dx):
                    cuts.append(WallCut(name, np.array([[[x, 0.0], [x, 0.0]]]), removed.get(name), "z"))
            elif w["axis"] == "x" and abs(y0 - c1) < r:
                dz = math.sqrt(r * r - (y0 - c1) ** 2)
                for z in (c2 - dz, c2 + dz):
                    cuts.append(WallCut(name, np.array([[[0.0, z], [0.0, z]]]), removed.get(name), "x"))
            elif w["axis"] == "y":
                a = np.linspace(0, 2 * math.pi, 97)
                ring = np.stack([c1 + r * np.cos(a), c2 + r * np.sin(a)], axis=1)
                cuts.append(WallCut(name, np.stack([ring[:-1], ring[1:]], axis=1), removed.get(name)))
    return cuts


def slab_center(run: RunView, frame: ParticleFrame | None = None) -> float:
    """y0 (m): the hopper's (or a vertical cylinder's) axis, else the domain's middle,
    else the middle of the particles."""
    scene = run.scene or {}
    for kind in ("hopper", "cylinder"):
        for w in scene.get("walls", []):
            if w.get("kind") == kind and (kind == "hopper" or w.get("axis") == "z"):
                return float(w.get("center", (0.0, 0.0))[1])
    if "domain" in scene:
        return 0.5 * (scene["domain"]["lo"][1] + scene["domain"]["hi"][1])
    if frame is not None and len(frame):
        y = frame.positions[:, 1]
        return 0.5 * (float(y.min()) + float(y.max()))
    return 0.0


# ---------------------------------------------------------------- colour
@dataclass
class ColorScale:
    """One colour scale for every panel: what is coloured, its matplotlib cmap and norm."""

    by: str
    cmap: object
    norm: object
    label: str
    ticks: list[float] | None = None
    extend: str = "neither"
    single: str | None = None  # e.g. "r = 1.5 mm": one value only, so no colour bar
    to_display: float = 1.0  # multiply values by this for the colour bar (m -> mm)
    floor: float | None = None  # values below it take its colour (a log scale cannot show 0)

    def rgb(self, values: np.ndarray) -> np.ndarray:
        """(n, 3) uint8 colours of ``values`` (SI units)."""
        v = np.asarray(values, float) * self.to_display
        if self.floor is not None:
            v = np.maximum(v, self.floor)
        rgba = self.cmap(self.norm(v))
        return (np.asarray(rgba)[:, :3] * 255).round().astype(np.uint8)


def color_scale(by: str, frames: list[ParticleFrame]) -> ColorScale:
    """A scale covering every particle of ``frames`` (radius in mm, speed in m/s)."""
    import matplotlib
    from matplotlib.colors import BoundaryNorm, ListedColormap, Normalize

    if by == "radius":
        r = np.concatenate([f.radius for f in frames]) if frames else np.array([1e-3])
        classes = np.unique(np.round(r / _RADIUS_CLASS_TOL) * _RADIUS_CLASS_TOL) * 1e3  # mm
        if len(classes) == 1:
            c = matplotlib.colormaps["viridis"](0.45)
            return ColorScale("radius", ListedColormap([c]), Normalize(classes[0] - 1, classes[0] + 1),
                              "particle radius (mm)", to_display=1e3, single=f"r = {classes[0]:.4g} mm")
        if len(classes) <= _MAX_DISCRETE_CLASSES:
            base = matplotlib.colormaps["viridis"]
            cmap = ListedColormap([base(x) for x in np.linspace(0.05, 0.9, len(classes))])
            mids = 0.5 * (classes[1:] + classes[:-1])
            edges = np.concatenate([[classes[0] - (mids[0] - classes[0])], mids,
                                    [classes[-1] + (classes[-1] - mids[-1])]])
            return ColorScale("radius", cmap, BoundaryNorm(edges, len(classes)), "particle radius (mm)",
                              ticks=[float(c) for c in classes], to_display=1e3)
        lo, hi = float(classes.min()), float(classes.max())
        if hi <= lo:
            lo, hi = lo * 0.9, hi * 1.1
        return ColorScale("radius", matplotlib.colormaps["viridis"], Normalize(lo, hi),
                          "particle radius (mm)", to_display=1e3)
    if by == "speed":
        from matplotlib.colors import LogNorm

        s = np.concatenate([f.speed for f in frames]) if frames else np.array([0.0])
        # The 99th percentile, not the maximum: a few fast beads in the free jet below the
        # orifice would otherwise set the scale.  Log scale over three decades: in a
        # draining hopper the jet moves at ~1 m/s, the flowing core at cm/s and the
        # stagnant zones at mm/s, and all three should be told apart.
        vmax = float(np.percentile(s, 99)) if len(s) else 1.0
        vmax = vmax if vmax > 1e-6 else 1e-3
        vmin = vmax * 1e-3
        return ColorScale("speed", matplotlib.colormaps["plasma"], LogNorm(vmin, vmax, clip=True),
                          "speed |v| (m/s, log scale)", floor=vmin,
                          extend="both" if s.min() < vmin else ("max" if s.max() > vmax else "neither"))
    raise PictureError(f"--color: use one of {', '.join(COLOR_BY)}, got '{by}'")


# -------------------------------------------------------------- rendering
def _prepare_offscreen() -> None:
    """Ask VTK for an EGL window when there is no display (see the module docstring)."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def offscreen_backend() -> str:
    """'vtkEGLRenderWindow: llvmpipe (LLVM ...)' or the like, by opening a tiny window.
    Raises PictureError when no off-screen window can render."""
    _prepare_offscreen()
    import pyvista as pv

    pl = pv.Plotter(off_screen=True, window_size=(64, 48))
    try:
        pl.add_mesh(pv.Sphere(radius=0.4), color="red")
        img = pl.screenshot(return_img=True)
        info = pl.ren_win.ReportCapabilities() or ""
        name = pl.ren_win.GetClassName()
    except Exception as err:
        raise PictureError(f"off-screen rendering failed: {err}") from None
    finally:
        pl.close()
    renderer = next((ln.split(":", 1)[1].strip() for ln in info.splitlines()
                     if "renderer string" in ln.lower()), "?")
    if img is None or np.ptp(np.asarray(img)) == 0:
        raise PictureError(f"off-screen rendering with {name} gives a blank image: install "
                           "libegl1 libegl-mesa0 (Mesa EGL) or libosmesa6")
    return f"{name}: {renderer}"


class _PanelRenderer:
    """One off-screen pyvista window reused for every panel (opening one costs ~1 s)."""

    def __init__(self, box: tuple[float, float, float, float], y0: float, width_px: int):
        _prepare_offscreen()
        import pyvista as pv

        self.pv = pv
        x0, x1, z0, z1 = box
        self.size = (int(width_px), max(16, int(round(width_px * (z1 - z0) / (x1 - x0)))))
        self.box, self.y0 = box, y0
        self.plotter = pv.Plotter(off_screen=True, window_size=self.size)
        self.plotter.set_background("white")
        # Coarse spheres, smoothly shaded: a bead spans ~10 pixels in a panel.
        self.sphere = pv.Sphere(radius=1.0, theta_resolution=16, phi_resolution=10)

    def render(self, frame: ParticleFrame, rgb: np.ndarray) -> np.ndarray:
        """(h, w, 3) uint8 image of ``frame`` in the box, seen along +y."""
        pv, pl = self.pv, self.plotter
        pl.clear_actors()
        if len(frame):
            cloud = pv.PolyData(frame.positions.copy())
            cloud["radius"] = frame.radius.copy()
            cloud["rgb"] = rgb
            # scale by the radius array, unit sphere: each bead at its true radius.
            glyphs = cloud.glyph(geom=self.sphere, scale="radius", orient=False, factor=1.0)
            pl.add_mesh(glyphs, scalars="rgb", rgb=True, smooth_shading=True,
                        show_scalar_bar=False)
        x0, x1, z0, z1 = self.box
        xc, zc = 0.5 * (x0 + x1), 0.5 * (z0 + z1)
        depth = 10.0 * max(x1 - x0, z1 - z0)
        pl.camera_position = [(xc, self.y0 - depth, zc), (xc, self.y0, zc), (0.0, 0.0, 1.0)]
        pl.camera.parallel_projection = True
        # parallel_scale is half the viewport height: the image spans exactly z0..z1
        # (and x0..x1, the window having the box's aspect), so matplotlib can put
        # axes in metres on it and draw the wall lines exactly over it.
        pl.camera.parallel_scale = 0.5 * (z1 - z0)
        pl.camera.clipping_range = (depth * 0.5, depth * 1.5)
        img = pl.screenshot(return_img=True)
        img = np.asarray(img)[:, :, :3]
        if len(frame) and np.ptp(img) == 0:
            raise PictureError("off-screen rendering produced a blank image: check `lgh doctor` "
                               "(needs Mesa EGL: libegl1 libegl-mesa0, or libosmesa6)")
        return img

    def close(self) -> None:
        self.plotter.close()


# ---------------------------------------------------------------- montage
@dataclass
class Panel:
    run: RunView
    frame: ParticleFrame  # the slab only
    n_total: int  # particles in the whole dump
    stage: str
    image: np.ndarray | None = None


@dataclass
class Pictures:
    """What :func:`render_pictures` wrote: the montage, per-panel figures, and a table of
    panels (engine, step, time s, stage, particles, in_slab)."""

    montage: Path | None
    frames: list[Path] = field(default_factory=list)
    panels: pd.DataFrame = field(default_factory=pd.DataFrame)
    backend: str = ""
    y0: float = 0.0
    half_width: float = 0.0


def runs_of(target) -> list[RunView]:
    """RunViews of a run or compare directory, or of a list of run directories (in that order)."""
    if isinstance(target, (list, tuple)):
        views = [read_run_view(p) for p in target]
        views = [v for v in views if v.dumps]
        if not views:
            raise PictureError("no particle dumps in " + ", ".join(str(p) for p in target)
                               + " (set measure.dump_interval in the case)")
        return views
    return find_runs(Path(target))


def plan_pictures(target, *, times=None, count=None, stage=None) -> tuple[list[RunView], list[float],
                                                                         list[list[DumpFile]]]:
    """Runs, times and, per run, the dump nearest each time: what would be drawn (no dump read).
    ``target``: a run or compare directory, or a list of run directories."""
    runs = runs_of(target)
    ts = choose_times(runs, times=times, count=count, stage=stage)
    return runs, ts, [[nearest_dump(r, t) for t in ts] for r in runs]


def render_pictures(target, out: Path | None = None, *, times: list[float] | None = None,
                    count: int | None = None, stage: str | None = None, color: str = "radius",
                    half_width: float | None = None, y0: float | None = None, width_px: int = 420,
                    frames: bool = False, progress: bool | None = None) -> Pictures:
    """Draw the slab montage of ``target`` (a run or compare directory, or a list of run
    directories: one row each); returns what was written.

    ``times`` (s) or ``count`` (evenly spaced, default 6) choose the frames, optionally
    within ``stage``; ``half_width`` (m, default 2 x the largest radius) and ``y0`` (m,
    default the hopper axis) place the slab.  Writes ``montage.png`` (and with
    ``frames`` one figure per panel under ``frames/``) into ``out`` (default
    ``target/render``, or the first run directory's ``render/``).
    """
    if color not in COLOR_BY:
        raise PictureError(f"--color: use one of {', '.join(COLOR_BY)}, got '{color}'")
    runs, ts, chosen = plan_pictures(target, times=times, count=count, stage=stage)
    if out is None:
        out = (runs[0].run_dir if isinstance(target, (list, tuple)) else Path(target)) / "render"
    out = Path(out)
    n_panels = sum(len(c) for c in chosen)
    bar = TaskProgress("lgh render: reading", n_panels, noun="dump", enabled=progress)
    try:
        full: list[list[tuple[ParticleFrame, str]]] = []
        for run, dumps in zip(runs, chosen):
            row = []
            for d in dumps:
                bar.start(f"{run.engine} t = {d.time:.3f} s ({d.count} particles)")
                row.append((read_dump(d, need_velocity=(color == "speed")), run.stage_at(d.time)))
            full.append(row)
    finally:
        bar.close()
    if y0 is None:
        y0 = slab_center(runs[0], full[0][0][0] if full and full[0] else None)
    if half_width is None:
        rmax = max((float(f.radius.max()) for row in full for f, _ in row if len(f)), default=1e-3)
        half_width = 2.0 * rmax
    if half_width <= 0:
        raise PictureError(f"--slab: the half-width must be positive, got {half_width:g} m")
    grid: list[list[Panel]] = []
    for run, row in zip(runs, full):
        grid.append([Panel(run, f.select(np.abs(f.positions[:, 1] - y0) < half_width), len(f), st)
                     for f, st in row])
    scale = color_scale(color, [p.frame for row in grid for p in row])
    cuts = {id(run): wall_cuts(run, y0) for run in runs}
    box = _view_box(grid, cuts)
    bar = TaskProgress("lgh render: drawing", n_panels, noun="frame", enabled=progress)
    renderer = _PanelRenderer(box, y0, width_px)
    try:
        backend = renderer.plotter.ren_win.GetClassName()
        for row in grid:
            for p in row:
                bar.start(f"{p.run.engine} t = {p.frame.time:.3f} s ({len(p.frame)} beads in the slab)")
                values = p.frame.radius if color == "radius" else p.frame.speed
                p.image = renderer.render(p.frame, scale.rgb(values))
    finally:
        renderer.close()
        bar.close()
    out.mkdir(parents=True, exist_ok=True)
    scene_name = runs[0].meta.get("scene") or runs[0].run_dir.name
    title = (f"{scene_name}: slab {slab_text(y0, half_width)} through the "
             f"{'hopper ' if _has_hopper(runs[0]) else ''}axis, beads at true radius")
    montage = _compose(grid, cuts, box, scale, out / "montage.png", title)
    frame_paths = []
    if frames:
        for row in grid:
            for p in row:
                frame_paths.append(_compose([[p]], cuts, box, scale,
                                            out / "frames" / f"{p.run.engine}_{p.frame.step:09d}.png",
                                            title))
    table = pd.DataFrame([dict(engine=p.run.engine, run_dir=str(p.run.run_dir), step=p.frame.step,
                               time=p.frame.time, stage=p.stage, particles=p.n_total,
                               in_slab=len(p.frame)) for row in grid for p in row])
    return Pictures(montage, frame_paths, table, backend, y0, half_width)


def slab_text(y0: float, half_width: float) -> str:
    """'|y| < 4.4 mm' or '|y - 12 mm| < 4.4 mm' (arguments in m)."""
    slab = f"|y - {y0 * 1e3:.4g} mm|" if abs(y0) > 1e-12 else "|y|"
    return f"{slab} < {half_width * 1e3:.3g} mm"


def _has_hopper(run: RunView) -> bool:
    return any(w.get("kind") == "hopper" for w in (run.scene or {}).get("walls", []))


def _view_box(grid: list[list[Panel]], cuts: dict) -> tuple[float, float, float, float]:
    """(x0, x1, z0, z1) m: the beads of every panel and the finite walls, padded; the
    walls only up to a little above the highest bead (a tall empty barrel says nothing)."""
    xs, zs = [], []
    for row in grid:
        for p in row:
            if len(p.frame):
                r = p.frame.radius
                xs += [float((p.frame.positions[:, 0] - r).min()), float((p.frame.positions[:, 0] + r).max())]
                zs += [float((p.frame.positions[:, 2] - r).min()), float((p.frame.positions[:, 2] + r).max())]
    wx, wz = [], []
    for cl in cuts.values():
        for c in cl:
            if c.infinite is None:
                for t in [0.0] + [m[1] for m in c.moves]:  # everywhere a moving wall goes
                    seg = c.segments + c.offset(t)
                    wx += [float(seg[..., 0].min()), float(seg[..., 0].max())]
                    wz += [float(seg[..., 1].min()), float(seg[..., 1].max())]
    if not xs and not wx:
        raise PictureError("nothing to draw: no particles in the slab and no walls")
    x0, x1 = min(xs + wx), max(xs + wx)
    z_top_beads = max(zs) if zs else max(wz)
    z0 = min(zs + wz) if zs else min(wz)
    z1 = max(z_top_beads, z0 + 1e-6)
    pad_x, pad_z = 0.04 * (x1 - x0), 0.06 * (z1 - z0)
    return x0 - pad_x, x1 + pad_x, z0 - pad_z, z1 + pad_z


def _compose(grid: list[list[Panel]], cuts: dict, box, scale: ColorScale, path: Path, title: str) -> Path:
    """Panels in a grid (rows = runs) with axes in mm, walls, labels and one colour bar."""
    panel_px = next(p.image.shape[1] for row in grid for p in row if p.image is not None)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import LineCollection

    x0, x1, z0, z1 = (v * 1e3 for v in box)
    rows, cols = len(grid), max(len(r) for r in grid)
    aspect = (z1 - z0) / (x1 - x0)
    panel_w = 2.6 if cols > 1 else 4.5
    # Height: the panels at the box's aspect, plus per row its two-line title and axis labels
    # (~0.6 in), plus the suptitle; the width then fits the panels without slack.
    fig, axes = plt.subplots(rows, cols, figsize=(panel_w * cols + 1.2,
                                                  (panel_w * aspect + 0.6) * rows + 0.45),
                             squeeze=False, sharex=True, sharey=True, layout="constrained",
                             # about one figure pixel per rendered pixel: beads stay round
                             dpi=max(100, round(panel_px / panel_w)))
    for i, row in enumerate(grid):
        for j in range(cols):
            ax = axes[i][j]
            if j >= len(row):
                ax.set_visible(False)
                continue
            p = row[j]
            ax.imshow(p.image, extent=(x0, x1, z0, z1), origin="upper", interpolation="antialiased")
            for c in cuts[id(p.run)]:
                # Removed by an open stage before this frame (1e-12 s: step*dt rounding).
                if c.removed_at is not None and p.frame.time is not None and \
                        p.frame.time > c.removed_at + 1e-12:
                    continue
                segs = (c.segments + c.offset(p.frame.time)) * 1e3
                if c.infinite == "x":
                    segs = np.array([[[x0, s[0][1]], [x1, s[0][1]]] for s in segs])
                elif c.infinite == "z":
                    segs = np.array([[[s[0][0], z0], [s[0][0], z1]] for s in segs])
                ax.add_collection(LineCollection(segs, colors=WALL_COLOR, linewidths=1.6))
            ax.set_xlim(x0, x1)
            ax.set_ylim(z0, z1)
            ax.set_aspect("equal")
            stage = f" · {p.stage}" if p.stage else ""
            ax.set_title(f"t = {p.frame.time:.3f} s{stage}\n{p.n_total:,} particles", fontsize=8)
            ax.tick_params(labelsize=7)
            if i == rows - 1:
                ax.set_xlabel("x (mm)", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"{p.run.label}\nz (mm)", fontsize=8)
    if scale.single is None:
        mappable = ScalarMappable(norm=scale.norm, cmap=scale.cmap)
        cb = fig.colorbar(mappable, ax=axes, shrink=0.9 if rows == 1 else 0.7, extend=scale.extend,
                          ticks=scale.ticks)
        cb.set_label(scale.label, fontsize=8)
        cb.ax.tick_params(labelsize=7)
    else:
        title += f"; every bead {scale.single}"
    # Wrapped to the figure's width (~13 characters of 9-point text per inch).
    fig.suptitle(textwrap.fill(title, width=max(40, int(fig.get_figwidth() * 13))), fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)  # never a half-written picture under the real name
    return path
