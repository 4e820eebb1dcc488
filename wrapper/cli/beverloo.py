from pathlib import Path

from ..beverloo import run_beverloo
from ..scene import load_scene
from .args import count, positive_floats

HELP = "Beverloo sweep: discharge rate against orifice size (flat-bottomed silo)"


def add_arguments(p):
    p.add_argument("case", help="silo scene (a hopper wall with cone_height = 0)")
    p.add_argument("--orifices", default="0.012,0.015,0.018,0.021", help="orifice diameters in m")
    p.add_argument("--engine", action="append", choices=["liggghts", "reference"])
    p.add_argument("--c", type=float, default=0.58, help="Beverloo C (default 0.58)")
    p.add_argument("--k", type=float, default=1.4, help="Beverloo k (default 1.4)")
    p.add_argument("--np", type=count, default=1)
    p.add_argument("--threads", type=count, default=1)
    p.add_argument("--out", default=None)


def main(args) -> int:
    scene = load_scene(args.case)
    out = Path(args.out or f"runs/beverloo-{scene.name}")
    table = run_beverloo(scene, list(positive_floats(args.orifices, "--orifices")), out,
                         engines=tuple(args.engine or ("liggghts",)), c=args.c, k=args.k,
                         np_=args.np, threads=args.threads)
    for _, r in table.iterrows():
        print(f"{r.engine:<9} D0 = {r.orifice_m * 1e3:5.1f} mm ({r.orifice_over_d:4.1f} d): "
              f"{r.get('rate_kg_s', float('nan')) * 1e3:7.2f} g/s, Beverloo {r.get('beverloo_kg_s', float('nan')) * 1e3:7.2f} g/s, "
              f"rho_b {r.get('bulk_density', float('nan')):6.0f} kg/m3, fitted C {r.fitted_c:.3f}  {r.status}")
    print(out / "beverloo.csv")
    return 0 if (table.status == "ok").all() else 1
