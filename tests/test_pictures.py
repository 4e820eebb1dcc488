"""Pictures and the report: dump reading (both engines), slab geometry, frame choice,
off-screen rendering at true radius, `lgh render RUN_DIR`, and report.html in headless Chromium."""
from __future__ import annotations

import io
import os
import shutil
import re
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from helpers import TEST_CASES, case_dict, lgh_command, mutate
from wrapper import geometry
from wrapper.dumps import DumpFile, ParticleFrame, list_dumps, read_dump
from wrapper.pictures import (
    PictureError,
    RunView,
    _PanelRenderer,
    choose_times,
    color_scale,
    cut_triangles,
    nearest_dump,
    removal_times,
    wall_cuts,
)
from wrapper.progress import TaskProgress
from wrapper.result import Result
from wrapper.scene import HopperWall, scene_from_dict


def png_pixels(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    return np.asarray(mpimg.imread(str(path)))


def assert_not_blank(img: np.ndarray, min_colours: int = 50) -> None:
    """Not all one colour, and more than a handful of colours (a real picture)."""
    rgb = img[..., :3].reshape(-1, 3)
    rgb = rgb if rgb.dtype == np.uint8 else (rgb * 255).astype(np.uint8)
    assert np.ptp(rgb) > 0, "image is all one colour"
    colours = np.unique(rgb[:: max(1, len(rgb) // 200_000)], axis=0)
    assert len(colours) >= min_colours, f"only {len(colours)} colours"


# ------------------------------------------------------------------ unit tests
def tiny_hopper_wall() -> HopperWall:
    return scene_from_dict(case_dict("tiny_hopper")).wall("hopper")


def test_cut_triangles_through_hopper_axis():
    w = tiny_hopper_wall()
    segs = cut_triangles(geometry.hopper_triangles(w), 0.0)
    x, z = segs[..., 0].ravel(), segs[..., 1].ravel()
    top = w.z_orifice + w.cone_height + w.barrel_height
    r0, r1 = w.orifice_diameter / 2, w.barrel_diameter / 2
    # The plane y = 0 passes through ring vertices at angles 0 and pi, so the outline reaches
    # the exact radii there; 1e-9 m: the 1e-12 m nudge of on-plane vertices, and rounding.
    assert x.max() == pytest.approx(r1, abs=1e-9) and x.min() == pytest.approx(-r1, abs=1e-9)
    assert z.min() == pytest.approx(w.z_orifice, abs=1e-9) and z.max() == pytest.approx(top, abs=1e-9)
    # The orifice edge: at z = z_orifice the outline is at |x| = r0 (same tolerance).
    at_bottom = np.abs(x[np.abs(z - w.z_orifice) < 1e-9])
    assert np.allclose(at_bottom, r0, atol=1e-9)
    # Mirror symmetric about the axis, as the hopper is.  Distinct points only: where the plane
    # runs through a vertex the cut has zero-length pieces, more on one side than the other.
    # Rounded to 1e-9 m as above.
    pts = {(round(a, 9), round(b, 9)) for a, b in zip(x, z)}
    assert pts == {(round(-a, 9) + 0.0, b) for a, b in pts}


def test_cut_triangles_off_axis_stays_inside_the_polygon():
    w = tiny_hopper_wall()
    y0 = 0.004
    segs = cut_triangles(geometry.hopper_triangles(w), y0)
    pts = segs.reshape(-1, 2)
    barrel = pts[pts[:, 1] > w.z_orifice + w.cone_height + 1e-6]
    r1 = w.barrel_diameter / 2
    rho = np.hypot(barrel[:, 0], y0)
    # Cut points lie on the 24-gon: between its inscribed radius r cos(pi/24) and r.
    assert np.all(rho <= r1 + 1e-12) and np.all(rho >= r1 * np.cos(np.pi / w.segments) - 1e-12)


def view_with(thermo: pd.DataFrame, scene: dict | None, dumps: list[DumpFile], tmp: Path) -> RunView:
    return RunView(tmp, {"engine": "liggghts", "engine_version": "3.8.0", "workers": 2}, scene, thermo, dumps)


def test_plug_is_removed_when_the_open_stage_runs(tmp_path):
    scene = {"walls": [{"kind": "plane", "name": "plug", "axis": "z", "position": 0.0,
                        "material": "steel"}],
             "stages": [{"kind": "fill"}, {"kind": "settle"}, {"kind": "open", "remove": ["plug"]},
                        {"kind": "discharge"}]}
    thermo = pd.DataFrame({"stage": ["fill", "fill", "settle", "settle", "discharge", "discharge"],
                           "time": [0.0, 0.001, 0.1, 0.2, 0.25, 0.3]})
    view = view_with(thermo, scene, [], tmp_path)
    assert removal_times(view) == {"plug": 0.2}
    (cut,) = wall_cuts(view, 0.0)
    assert cut.name == "plug" and cut.infinite == "x" and cut.removed_at == 0.2
    # Stage labels: a record closes the interval before it.
    assert view.stage_at(0.2) == "settle" and view.stage_at(0.2 + 1e-5) == "discharge"
    assert view.stage_window("discharge") == (0.2, 0.3)


def fake_dumps(times, dt=1e-3):
    return [DumpFile(Path(f"particles_{round(t / dt)}.vtk"), round(t / dt), round(t / dt) * dt, 10)
            for t in times]


def test_choose_times_count_times_and_stage(tmp_path):
    thermo = pd.DataFrame({"stage": ["settle", "settle", "discharge", "discharge"],
                           "time": [0.0, 0.2, 0.3, 0.5]})
    a = view_with(thermo, None, fake_dumps([0.1, 0.2, 0.3, 0.4, 0.5]), tmp_path)
    b = view_with(thermo, None, fake_dumps([0.1, 0.2, 0.3, 0.4]), tmp_path)
    # Evenly spaced over the dumps both runs have (0.1-0.4 s).
    assert choose_times([a, b], count=4) == pytest.approx([0.1, 0.2, 0.3, 0.4])
    # Never more frames than dumps.
    assert len(choose_times([a], count=50)) == 5
    # Within a stage: from the last record before it (0.2 s) to its last record (0.5 s).
    assert choose_times([a], count=4, stage="discharge") == pytest.approx([0.2, 0.3, 0.4, 0.5])
    assert nearest_dump(a, 0.26).step == 300
    with pytest.raises(PictureError, match="outside the dumps"):
        choose_times([a], times=[2.0])
    with pytest.raises(PictureError, match="no stage 'fill'"):
        choose_times([a], count=2, stage="fill")


def test_find_runs_in_a_compare_dir(tmp_path):
    import json

    from wrapper.pictures import find_runs

    def run(name, engine, status, finished, with_dumps=True):
        d = tmp_path / "runs" / name
        (d / "post").mkdir(parents=True)
        (d / "run.json").write_text(json.dumps({"engine": engine, "status": status, "finished": finished,
                                                "timestep": 1e-4}))
        if with_dumps:
            (d / "post" / "particles_100.vtk").write_text("# vtk DataFile Version 5.1\nx\nASCII\n"
                                                          "DATASET POLYDATA\nPOINTS 3 float\n")
            (d / "post" / "particles_boundingBox_100.vtk").write_text("not a dump")
        return d

    old = run("s-liggghts-1", "liggghts", "ok", "2026-01-01T00:00:00")
    new = run("s-liggghts-2", "liggghts", "ok", "2026-01-02T00:00:00")
    run("s-liggghts-3", "liggghts", "failed", "2026-01-03T00:00:00")  # newer, but failed
    ref = run("s-reference-1", "reference", "ok", "2026-01-01T00:00:00")
    run("s-reference-2", "reference", "ok", "2026-01-05T00:00:00", with_dumps=False)
    views = find_runs(tmp_path)
    # One row per engine, LIGGGHTS first: the newest finished run that has dumps.
    assert [v.run_dir for v in views] == [new, ref] and old != new
    assert [(d.step, d.time, d.count) for d in views[0].dumps] == [(100, pytest.approx(0.01), 3)]
    with pytest.raises(PictureError, match="neither a run directory"):
        find_runs(tmp_path / "runs")


def test_color_scale_discrete_classes_and_speed():
    f = ParticleFrame(1, 0.1, np.zeros((4, 3)), np.array([1.5e-3, 1.5e-3, 2.2e-3, 1.85e-3]),
                      np.array([[0, 0, -1.0], [0, 0, 0], [0.3, 0, 0.4], [0, 0, 0]]),
                      np.arange(1, 5), np.ones(4, int))
    s = color_scale("radius", [f])
    assert s.ticks == pytest.approx([1.5, 1.85, 2.2])  # mm, one colour per size class
    rgb = s.rgb(f.radius)
    assert (rgb[0] == rgb[1]).all() and len({tuple(c) for c in rgb}) == 3
    v = color_scale("speed", [f])
    # 99th percentile of |v| = 0, 0, 0.5, 1; three decades below it on a log scale.
    assert 0.5 < v.norm.vmax <= 1.0 and v.norm.vmin == pytest.approx(v.norm.vmax * 1e-3)
    # At rest: the lowest colour (a log scale has no 0).
    assert (v.rgb(np.array([0.0]))[0] == v.rgb(np.array([v.norm.vmin]))[0]).all()


def test_task_progress_reports_and_stays_quiet():
    out = io.StringIO()
    bar = TaskProgress("lgh render", 3, stream=out, enabled=True)
    for k in range(3):
        bar.start(f"rendering t = {k / 10:.1f} s")
    bar.close()
    text = out.getvalue()
    assert "frame 2/3" in text and "rendering t = 0.1 s" in text and "ETA" in text
    quiet = io.StringIO()  # not a terminal: silent
    bar = TaskProgress("lgh render", 3, stream=quiet)
    bar.start("x")
    bar.close()
    assert quiet.getvalue() == ""


def test_render_case_refuses_picture_options(tmp_path):
    proc = subprocess.run([*lgh_command(), "render", str(TEST_CASES / "tiny_hopper.toml"), "--count", "3"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "--count: only for pictures of a run or compare directory" in proc.stderr
    proc = subprocess.run([*lgh_command(), "render", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2 and "neither a run directory (run.json) nor a compare directory" in proc.stderr


def test_beads_are_drawn_at_true_radius():
    """The rendered panel covers exactly the discs of the beads: glyph scale and camera."""
    rng = np.random.default_rng(7)
    n = 12
    box = (-0.02, 0.02, 0.0, 0.03)  # x0, x1, z0, z1 (m)
    pos = np.stack([rng.uniform(-0.016, 0.016, n), np.zeros(n), rng.uniform(0.004, 0.026, n)], axis=1)
    rad = rng.uniform(0.001, 0.003, n)
    frame = ParticleFrame(0, 0.0, pos, rad, None, np.arange(1, n + 1), np.ones(n, int))
    r = _PanelRenderer(box, 0.0, 400)
    try:
        img = r.render(frame, np.tile(np.array([[200, 30, 30]], np.uint8), (n, 1)))
    finally:
        r.close()
    h, w = img.shape[:2]
    assert (w, h) == (400, 300)  # the box's aspect
    drawn = np.any(img < 245, axis=2)  # anything not white background
    xs = box[0] + (np.arange(w) + 0.5) * (box[1] - box[0]) / w
    zs = box[3] - (np.arange(h) + 0.5) * (box[3] - box[2]) / h  # image row 0 is the top
    X, Z = np.meshgrid(xs, zs)
    discs = np.zeros_like(drawn)
    for (x, _, z), rr in zip(pos, rad):
        discs |= (X - x) ** 2 + (Z - z) ** 2 <= rr * rr
    iou = (drawn & discs).sum() / (drawn | discs).sum()
    # 0.9: edge pixels (anti-aliasing, dark shaded rims) and the 16 x 10 sphere tessellation,
    # whose outline is up to 2 % inside the true circle, cost a few per cent; a wrong
    # radius (diameter for radius) or camera scale would give IoU < 0.5.
    assert iou > 0.9, iou


# --------------------------------------------------------- real LIGGGHTS runs
@pytest.fixture(scope="module")
def dump_scene():
    return scene_from_dict(mutate(case_dict("tiny_hopper"), "measure.dump_interval", 0.05))


@pytest.fixture(scope="module")
def dump_run(dump_scene, tmp_path_factory):
    from wrapper.runs import run_scene

    res = run_scene(dump_scene, "liggghts", out=tmp_path_factory.mktemp("runs"), np=1)
    assert res.ok, res.meta["error"]
    return res


@pytest.mark.liggghts
def test_list_dumps_skips_bounding_boxes_and_empty(dump_run):
    run_dir = Path(dump_run.meta["run_dir"])
    assert list((run_dir / "post").glob("particles_boundingBox_*.vtk"))  # LIGGGHTS writes them
    dumps = list_dumps(run_dir)
    # 0.4 s of simulated time, a dump every 0.05 s; the one at step 0 (before the fill) is empty.
    assert [round(d.time, 6) for d in dumps] == pytest.approx([0.05 * k for k in range(1, 8)], abs=1e-3)
    assert list_dumps(run_dir, include_empty=True)[0].count == 0
    f = read_dump(dumps[-1], need_velocity=True)
    assert len(f) == dumps[-1].count and f.radius == pytest.approx(0.0015)
    assert f.ids.dtype.kind == "i" and set(f.types) == {1}


@pytest.mark.liggghts
def test_reference_dump_has_liggghts_point_data(dump_run, tmp_path):
    import pyvista as pv

    from reference_solver.runner import write_dump

    lig = pv.read(str(list_dumps(Path(dump_run.meta["run_dir"]))[-1].path))
    n = 5
    sim = type("Sim", (), {})()
    sim.positions = np.random.default_rng(1).random((n, 3))
    sim.ids, sim.types = np.arange(1, n + 1), np.zeros(n, int)
    sim.radii = np.full(n, 1e-3)
    sim.velocities = sim.forces = sim.omegas = np.ones((n, 3))
    write_dump(sim, tmp_path / "post" / "particles_100.vtk")
    ref = pv.read(str(tmp_path / "post" / "particles_100.vtk"))
    names = {"id", "type", "v", "f", "radius", "omega"}
    assert set(ref.point_data.keys()) == set(lig.point_data.keys()) == names
    for name in ("id", "type"):
        assert ref.point_data[name].dtype.kind == lig.point_data[name].dtype.kind == "i"
    f = read_dump(list_dumps(tmp_path)[0], need_velocity=True)
    assert (f.types == 1).all() and f.positions == pytest.approx(sim.positions)


@pytest.mark.liggghts
def test_lgh_render_run_dir(dump_run, tmp_path):
    run_dir = dump_run.meta["run_dir"]
    dry = subprocess.run([*lgh_command(), "render", run_dir, "--count", "3", "--dry-run"],
                         capture_output=True, text=True)
    assert dry.returncode == 0, dry.stderr
    assert dry.stdout.count(" -> particles_") == 3 and not (Path(run_dir) / "render").exists()
    out = tmp_path / "pics"
    proc = subprocess.run([*lgh_command(), "render", run_dir, "--count", "3", "--stage", "discharge",
                           "--color", "speed", "-o", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    png = Path(proc.stdout.strip().splitlines()[-1])
    assert png == out / "montage.png"
    img = png_pixels(png)
    assert img.shape[1] > 800 and img.shape[0] > 250  # three panels side by side, one row
    assert_not_blank(img)
    bad = subprocess.run([*lgh_command(), "render", run_dir, "--times", "9"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("lgh: error: t = 9 s is outside the dumps")


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe:
        return exe
    if os.geteuid() != 0:
        pytest.skip("chromium is not installed and this is not root: `sudo apt-get install -y chromium` "
                    "(or `make engine` as root) to screenshot report.html")
    pytest.fail("chromium is missing: `make engine` installs it")


@pytest.mark.liggghts
def test_report_html_renders_in_headless_chromium(dump_scene, dump_run, tmp_path):
    from wrapper.compare import write_report

    exe = chromium()
    # The reference solver's result stands in as a failed run: the report must still
    # show LIGGGHTS' tables, plots and pictures (what compare shows when one engine fails).
    ref = Result(meta={"engine": "reference", "status": "failed", "workers": 1,
                       "error": "not run in this test"})
    report = write_report(dump_scene, {"liggghts": dump_run, "reference": ref}, tmp_path / "cmp")
    text = report.read_text()
    for heading in ("Kinetic energy and particles per stage", "Where the loop time goes",
                    "Slab cross-sections over time"):
        assert re.search(rf"<h2>{heading}</h2>\s*<img", text), heading
    assert text.count("data:image/png;base64,") == 5  # discharge, thermo, timings, comparison, montage
    shot = tmp_path / "report.png"
    proc = subprocess.run(
        [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp_path / 'chromium'}", "--hide-scrollbars", "--window-size=1200,2400",
         f"--screenshot={shot}", report.as_uri()],
        capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and shot.is_file(), proc.stderr[-2000:]
    img = png_pixels(shot)
    assert img.shape[:2] == (2400, 1200)
    assert_not_blank(img, min_colours=200)  # text, plots and bead shading: many colours
    # The page is not just text on white: the embedded figures colour a real share of it.
    coloured = np.mean(np.ptp(img[..., :3], axis=2) > 0.1)  # 0.1: clearly saturated pixels only
    assert coloured > 0.01, coloured


def test_report_markdown_becomes_escaped_html(tmp_path):
    from wrapper.htmlpage import markdown_to_html

    import matplotlib.pyplot as plt

    plt.imsave(tmp_path / "a.png", np.zeros((2, 2, 3)))
    md = ("# t <script>alert(1)</script>\n\nfirst line\nsame paragraph `code`\n\n- item one\n- item two\n\n"
          "| a | b |\n|---|---|\n| 1 | <b>2</b> |\n\n![pic](a.png)\n![gone](missing.png)\n")
    out = markdown_to_html(md, tmp_path)
    # user text (a scene's description) is escaped, never markup
    assert "<script>" not in out and "&lt;script&gt;" in out and "&lt;b&gt;2&lt;/b&gt;" in out
    assert "<p>first line same paragraph <code>code</code></p>" in out
    assert "<ul><li>item one</li><li>item two</li></ul>" in out
    assert '<div class="wide"><table><tr><th>a</th><th>b</th></tr><tr><td>1</td>' in out and "---" not in out
    assert out.count("data:image/png;base64,") == 1 and "(missing image missing.png)" in out


def test_report_links_are_relative_only(tmp_path):
    from wrapper.htmlpage import markdown_to_html

    out = markdown_to_html("see [the compare](compare/report.html) and [x](javascript:alert(1))", tmp_path)
    assert '<a href="compare/report.html">the compare</a>' in out
    assert "<a href=\"javascript" not in out and "[x](javascript:alert(1))" in out


def test_report_table_keeps_a_pipe_inside_a_cell(tmp_path):
    import pandas as pd

    from wrapper.htmlpage import markdown_table, markdown_to_html

    md = markdown_table(pd.DataFrame({"status": ["failed"], "error": ["ERROR: a | b (x.cpp:1)"]}))
    out = markdown_to_html(md, tmp_path)
    # one row of two cells, the engine's error line whole
    assert "<td>failed</td><td>ERROR: a | b (x.cpp:1)</td></tr></table>" in out
