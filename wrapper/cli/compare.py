import os
from pathlib import Path

import pandas as pd

from ..compare import compare_scene
from ..scene import load_scene
from .args import count, parse_int_list

HELP = "run a scene on both engines and write comparison.csv and a report"


def add_arguments(p):
    p.add_argument("case", help="scene file (TOML)")
    p.add_argument("--np", type=count, default=1, help="MPI ranks for LIGGGHTS (default 1)")
    p.add_argument("--threads", type=count, default=None,
                   help="reference solver threads (default: all cores, shared out among --jobs)")
    p.add_argument("--strategy", choices=["owner", "pair"], default="owner")
    p.add_argument("--out", default=None, help="output directory (default runs/compare-<scene>)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit per run (s)")
    p.add_argument("--force", action="store_true", help="rerun finished runs")
    p.add_argument("--seeds", default=None,
                   help="insertion seeds, e.g. 1,2,3: rates compared as seed means with a tolerance "
                        "from the seed-to-seed spread")
    p.add_argument("--jobs", type=count, default=1,
                   help="runs at a time, each in its own process (default 1): a seed study's rates "
                        "are the same, its speeds are then no measurement")


def main(args) -> int:
    scene = load_scene(args.case)
    out = Path(args.out or f"runs/compare-{scene.name}")
    threads = args.threads or max(1, (os.cpu_count() or 1) // args.jobs)
    report, table = compare_scene(scene, out, np=args.np, threads=threads,
                                  strategy=args.strategy, force=args.force, timeout=args.timeout,
                                  seeds=parse_int_list(args.seeds, "--seeds") if args.seeds else None,
                                  jobs=args.jobs)
    for _, r in table.iterrows():
        verdict = "" if pd.isna(r.passed) else ("  ok" if r.passed else "  DIFFERS")
        print(f"{r.metric:<24} liggghts {r.value_a:<12.5g} reference {r.value_b:<12.5g}{verdict}")
    print(report)
    return 0
