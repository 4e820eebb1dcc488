from pathlib import Path

from ..diefill import DEFAULT_THRESHOLD, run_diefill
from ..scene import load_scene
from .args import positive_floats

HELP = "die filling: shoe-speed sweep on both engines, fill ratio, density map, critical speed"


def add_arguments(p):
    p.add_argument("case", help="die-fill scene (one die_table wall, one shoe wall moved by move stages)")
    p.add_argument("--speeds", default="0.05,0.1,0.2,0.4",
                   help="shoe speeds in m/s (the case file's own speed is always added)")
    p.add_argument("--engine", action="append", choices=["liggghts", "reference"],
                   help="engines (default both; the reference runs on 1 thread)")
    p.add_argument("--threshold", type=float, default=DEFAULT_THRESHOLD,
                   help=f"fill ratio counted as a complete fill (default {DEFAULT_THRESHOLD})")
    p.add_argument("--seed", type=int, default=None,
                   help="insertion seed instead of the case file's numerics.seed (another random bed)")
    p.add_argument("--out", default=None,
                   help="output directory (default runs/diefill-<scene>, with -seed<N> for --seed)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit per LIGGGHTS run (s)")
    p.add_argument("--force", action="store_true", help="rerun finished runs")


def main(args) -> int:
    import pandas as pd

    scene = load_scene(args.case)
    if args.seed is not None:
        from ..sweep import with_seed

        scene = with_seed(scene, args.seed)
    speeds = list(positive_floats(args.speeds, "--speeds"))
    out = Path(args.out or f"runs/diefill-{scene.name}" + (f"-seed{args.seed}" if args.seed else ""))
    report = run_diefill(scene, speeds, out, engines=tuple(args.engine or ("liggghts", "reference")),
                         threshold=args.threshold, timeout=args.timeout, force=args.force)
    table = pd.read_csv(out / "diefill.csv")
    for _, r in table.iterrows():
        fill = f"fill {r.fill_ratio:.3f}, in shoe {r.mass_in_shoe_kg * 1e3:.2f} g, spread {r.density_cv:.1%}" \
            if r.status == "ok" else f"{r.status}: {r.error}"
        print(f"{r.engine:<9} {r.speed_m_s:6.3f} m/s  {fill}")
    for e, grp in table.groupby("engine"):
        v = grp.critical_speed_m_s.iloc[0]
        print(f"{e:<9} critical shoe speed (fill ratio < {args.threshold:g}): "
              + (f"{v:.3g} m/s" if v == v else "not reached"))
    print(report)
    return 0 if (table.status == "ok").all() else 1
