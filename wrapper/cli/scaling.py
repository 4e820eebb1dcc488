import os
from pathlib import Path

from ..scaling import median_table, need_one_worker, run_scaling, study_notes
from ..scene import load_scene
from .args import add_round_checks, count, counts

HELP = "speedup curves for a scene: LIGGGHTS MPI ranks and reference solver threads"


def default_workers(cores: int) -> list[int]:
    """Powers of two below ``cores``, then ``cores`` itself: 2 -> [1, 2]; 12 -> [1, 2, 4, 8, 12]."""
    out = [1]
    while out[-1] * 2 < cores:
        out.append(out[-1] * 2)
    if cores > 1:
        out.append(cores)
    return out


def add_arguments(p):
    p.add_argument("case", help="scene file (TOML) with fill and settle stages")
    p.add_argument("--engine", action="append", choices=["liggghts", "reference"],
                   help="engine(s) (default both)")
    p.add_argument("--np", type=counts, default=None,
                   help="LIGGGHTS MPI ranks, e.g. 1,2,4 (default 1, 2, 4, ... up to the core count)")
    p.add_argument("--threads", type=counts, default=None,
                   help="reference solver threads (default 1, 2, 4, ... up to the core count)")
    p.add_argument("--strategy", action="append", choices=["owner", "pair"],
                   help="reference force strategies (default both)")
    p.add_argument("--repeats", type=count, default=3, help="runs per point (default 3)")
    p.add_argument("--steps", type=count, default=2000, help="timed steps per run (default 2000)")
    p.add_argument("--out", default=None, help="output directory (default runs/scaling-<scene>)")
    p.add_argument("--bed", default=None,
                   help="start every run from this settled bed (a bed.dump of an earlier study "
                        "or of a save stage) instead of settling the scene with LIGGGHTS first; "
                        "with --engine reference no LIGGGHTS is needed")
    add_round_checks(p)


def engines_asked(args) -> dict[str, list[int]]:
    """The worker counts of each engine the command line asks for."""
    return {e: (args.np if e == "liggghts" else args.threads) or default_workers(os.cpu_count() or 1)
            for e in args.engine or ("liggghts", "reference")}


def check_args(args) -> None:
    """Before anything, numba's thread limit included (cli.main): a list without 1."""
    need_one_worker(engines_asked(args))


def main(args) -> int:
    scene = load_scene(args.case)
    engines = engines_asked(args)
    out = Path(args.out or f"runs/scaling-{scene.name}")
    table = run_scaling(scene, out, engines=engines, strategies=tuple(args.strategy or ("owner", "pair")),
                        repeats=args.repeats, steps=args.steps, bed=args.bed,
                        round_checks=args.round_checks)
    med = median_table(table)
    for r in med.itertuples():
        load = (f"  fullest rank {r.mpi_imbalance:.2f}x the mean"
                if r.mpi_imbalance == r.mpi_imbalance else "")
        print(f"{r.engine:<9} {r.strategy:<5} x{r.workers:<3} loop {r.loop_s:8.3f} s "
              f"(spread {100 * r.loop_spread:3.0f} %)  {r.particle_steps_per_s / 1e6:7.2f} M p-steps/s  "
              f"speedup {r.speedup:5.2f}  efficiency {100 * r.efficiency:5.1f} %  Karp-Flatt {r.karp_flatt:.3f}"
              + load)
    for note in study_notes(table, med, table.attrs.get("machine_check")):
        print(note)
    failed = table[table.status != "ok"]
    for _, r in failed.iterrows():
        print(f"FAILED {r.engine} {r.strategy} x{r.workers} repeat {r.repeat}: {r.error}")
    print(out / "scaling.csv")
    print(out / "report.html")
    return 1 if len(failed) else 0
