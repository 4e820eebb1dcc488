import os
from pathlib import Path

from ..bench import MODELS, bench_notes, machine_line, markdown_table, run_bench
from ..errors import LghError
from .args import add_round_checks, count, counts, strategies

HELP = "throughput of both engines on dense beds (10k, 100k, 900k particles)"


def add_arguments(p):
    p.add_argument("--sizes", type=counts, default=[10000, 100000, 900000],
                   help="bed sizes (default 10000,100000,900000)")
    p.add_argument("--workers", type=counts, default=None,
                   help=f"worker counts, LIGGGHTS ranks and solver threads (default 1,{os.cpu_count()})")
    p.add_argument("--repeats", type=count, default=3)
    p.add_argument("--steps", type=count, default=None,
                   help="timed steps a run (default: 2e7 particle-steps over the bed size, at least 20)")
    p.add_argument("--engine", action="append", choices=["liggghts", "reference"])
    p.add_argument("--models", default="sliding",
                   help=f"contact models of the same bed, comma list of {', '.join(MODELS)} (default sliding); "
                        "'full,sliding,frictionless' measures what modelling only what a scene needs saves")
    p.add_argument("--strategies", default="owner,pair", help="reference force strategies (default owner,pair)")
    add_round_checks(p)
    p.add_argument("--out", default="runs/bench")


def main(args) -> int:
    models = tuple(m.strip() for m in args.models.split(",") if m.strip())
    bad = [m for m in models if m not in MODELS]
    if bad:
        raise LghError(f"--models: unknown model {bad[0]!r}: use {', '.join(MODELS)}")
    table = run_bench(Path(args.out), sizes=args.sizes, workers=args.workers, repeats=args.repeats,
                      engines=tuple(args.engine or ("liggghts", "reference")), models=models,
                      strategies=strategies(args.strategies, "--strategies"), steps=args.steps,
                      round_checks=args.round_checks)
    md = "".join(f"{line}\n\n" for line in [f"Machine: {machine_line()}", *bench_notes(table)])
    md += markdown_table(table) + "\n"
    report = Path(args.out) / "bench.md"
    report.write_text(md)  # before the plot: a plot that fails loses no table
    from ..plots_scaling import bench_plot

    png = bench_plot(table, Path(args.out) / "bench.png", title=f"lgh bench: dense lattice beds ({machine_line()})")
    # the plot beside the table, as a scaling study's report.md has its speedup.png
    report.write_text(md + f"\n![throughput and efficiency]({png.name})\n")
    print(md)
    print(Path(args.out) / "bench.csv")
    print(png)
    return 0 if (table.status == "ok").all() else 1
