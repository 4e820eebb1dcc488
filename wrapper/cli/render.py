"""``lgh render TARGET``: a case file becomes a deck; a run or compare directory, pictures."""
from pathlib import Path

from ..deck import render_deck
from ..errors import LghError
from ..scene import load_scene

HELP = ("render a case file into a LIGGGHTS deck (and its meshes), or a run / compare "
        "directory into slab pictures of its particle dumps")


def add_arguments(p):
    p.add_argument("case", metavar="TARGET",
                   help="scene file (TOML): write its deck; run directory (run.json) or compare "
                        "directory (runs/): draw its dumps")
    p.add_argument("-o", "--out", default=None,
                   help="deck: directory to write it into (default: print it); pictures: output "
                        "directory (default TARGET/render)")
    p.add_argument("--dry-run", action="store_true",
                   help="deck: print it, write nothing; pictures: list the frames, write nothing")
    g = p.add_argument_group("pictures (run or compare directory)")
    g.add_argument("--times", default=None, metavar="T1,T2,...",
                   help="simulated times (s) to draw; the nearest dump of each engine is used")
    g.add_argument("--count", type=int, default=None, metavar="N",
                   help="N frames evenly spaced over the dumps (default 6)")
    g.add_argument("--stage", default=None,
                   help="only dumps during this stage (e.g. discharge; with --count)")
    g.add_argument("--color", choices=["radius", "speed"], default="radius",
                   help="colour beads by radius (mm) or speed (m/s)")
    g.add_argument("--slab", type=float, default=None, metavar="HALF_WIDTH",
                   help="slab half-width (m): beads with |y - y0| < HALF_WIDTH (default 2 x largest radius)")
    g.add_argument("--y0", type=float, default=None,
                   help="slab centre y (m) (default: the hopper axis)")
    g.add_argument("--width", type=int, default=420, help="pixels per panel, across (default 420)")
    g.add_argument("--frames", action="store_true", help="also write one figure per panel under frames/")


def main(args) -> int:
    target = Path(args.case)
    if target.is_dir():
        return _pictures(target, args)
    if target.suffix != ".toml" and not target.is_file():
        raise LghError(f"{target}: neither a case file (.toml) nor a run or compare directory")
    given = [f"--{k.replace('_', '-')}" for k in ("times", "count", "stage", "slab", "y0", "frames")
             if getattr(args, k) not in (None, False)]
    if given:
        raise LghError(f"{', '.join(given)}: only for pictures of a run or compare directory, "
                       f"not for the case file {target}")
    scene = load_scene(target)
    deck = render_deck(scene)
    if args.dry_run or args.out is None:
        print(deck.text, end="")
        for rel, tris in deck.meshes.items():
            print(f"# mesh {rel}: {len(tris)} triangles (not written: dry run)")
        return 0
    path = deck.write(Path(args.out))
    print(path)
    return 0


def _parse_times(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise LghError(f"--times: expected comma-separated seconds like 0.2,0.4, got '{text}'") from None


def _pictures(target: Path, args) -> int:
    from ..pictures import plan_pictures, render_pictures

    times = _parse_times(args.times)
    if args.dry_run:
        runs, ts, chosen = plan_pictures(target, times=times, count=args.count, stage=args.stage)
        for run, dumps in zip(runs, chosen):
            print(f"{run.label}: {run.run_dir}")
            for t, d in zip(ts, dumps):
                print(f"  t = {t:.4g} s -> {d.path.name} (t = {d.time:.4g} s, {d.count} particles, "
                      f"{run.stage_at(d.time) or '?'})")
        print(f"# would write {Path(args.out) if args.out else target / 'render'}/montage.png "
              "(not written: dry run)")
        return 0
    pics = render_pictures(target, args.out, times=times, count=args.count, stage=args.stage,
                           color=args.color, half_width=args.slab, y0=args.y0, width_px=args.width,
                           frames=args.frames)
    for f in pics.frames:
        print(f)
    print(f"{len(pics.panels)} panels, slab |y - {pics.y0:g}| < {pics.half_width:g} m, "
          f"rendered off-screen with {pics.backend}")
    print(pics.montage)
    return 0
