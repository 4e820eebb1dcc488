from pathlib import Path

from ..accuracy import DEFAULT_KNOBS, ENGINES, run_accuracy
from .args import parse_int_list, positive_floats, strategies

HELP = ("speed against error: sweep time step, skin, Young's modulus and force strategy on both "
        "engines; accuracy.csv, pareto.png, report.html and a recommended setting")


def add_arguments(p):
    p.add_argument("case", help="a scene file with an outlet (discharge), or impact:<case> (e.g. impact:t1_glass)")
    p.add_argument("--dt", default=None, help="time steps as fractions of the Rayleigh time "
                   f"(default {','.join(map(str, DEFAULT_KNOBS['dt_fraction']))})")
    p.add_argument("--skin", default=None, help="skins in units of the largest radius "
                   f"(default {','.join(map(str, DEFAULT_KNOBS['skin']))})")
    p.add_argument("--youngs", default=None, help="factors on the particle Young's modulus "
                   f"(default {','.join(map(str, DEFAULT_KNOBS['youngs_scale']))})")
    p.add_argument("--strategy", default=None, help="reference force strategies (default owner,pair)")
    p.add_argument("--seeds", default="1,2", help="extra insertion seeds of the base setting, for the "
                   "seed-to-seed spread of a discharge (default 1,2)")
    p.add_argument("--engine", action="append", choices=list(ENGINES), help="engine(s) (default both)")
    p.add_argument("--max-error", type=float, default=None,
                   help="stated error for the recommendation (default 0.01 impact, 0.05 discharge)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit per run (s)")
    p.add_argument("--force", action="store_true", help="rerun finished points")
    p.add_argument("--out", default=None, help="output directory (default runs/accuracy-<case>)")


def main(args) -> int:
    knobs = {}
    if args.dt:
        knobs["dt_fraction"] = positive_floats(args.dt, "--dt")
    if args.skin:
        knobs["skin"] = positive_floats(args.skin, "--skin")
    if args.youngs:
        knobs["youngs_scale"] = positive_floats(args.youngs, "--youngs")
    if args.strategy:
        knobs["strategy"] = strategies(args.strategy, "--strategy")
    seeds = tuple(parse_int_list(args.seeds, "--seeds")) if args.seeds else ()
    name = args.case.replace(":", "-") if args.case.startswith("impact:") else Path(args.case).stem
    out = Path(args.out or f"runs/accuracy-{name}")
    res = run_accuracy(args.case, out, knobs=knobs, engines=tuple(args.engine or ENGINES), seeds=seeds,
                       max_error=args.max_error, timeout=args.timeout, force=args.force)
    pts = res["points"]
    for _, r in pts.iterrows():
        err = f"{r.error:.3e}" if r.error == r.error else "   -     "
        wall = f"{r.wall_s:8.2f} s" if r.wall_s == r.wall_s and r.wall_s is not None else "      -   "
        flags = ("  warned" if r.warned else "") + (f"  dangerous builds {int(r.dangerous_builds)}"
                                                     if r.dangerous_builds == r.dangerous_builds and r.dangerous_builds else "")
        print(f"{r.engine:<9} {r.knob:<12} {str(r.knob_value):<8} {r.status:<8} {wall} error {err}{flags}"
              + (f"  {r.note}" if r.status != "ok" else ""))
    if res["reused"]:
        print(res["reused"])
    print(f"recommended (cheapest within {res['max_error']:.1%}):")
    for line in res["lines"]:
        print("  " + line)
    print(out / "accuracy.csv")
    return 0
