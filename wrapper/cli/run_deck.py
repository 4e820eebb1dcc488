from pathlib import Path

from ..runs import run_deck
from .args import count
from .run import report

HELP = "run an existing LIGGGHTS deck (its folder is copied) and parse our tables"


def add_arguments(p):
    p.add_argument("deck", help="LIGGGHTS input deck; its folder (meshes, data) is copied")
    p.add_argument("--np", type=count, default=1, help="MPI ranks (default 1)")
    p.add_argument("--out", default="runs", help="parent directory of run directories (default runs/)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit in seconds")
    p.add_argument("--force", action="store_true", help="rerun even if an identical run finished ok")


def main(args) -> int:
    res = run_deck(Path(args.deck), out=Path(args.out), np=args.np, force=args.force,
                   timeout=args.timeout)
    report(res)
    return 0
