from pathlib import Path

from ..stress import ENGINES, resolve_cases, run_stress, summary_markdown

HELP = ("hard cases (cases/hard/*.toml) on both engines: each ends in a stable, checked run or "
        "a refusal before it starts; stress.csv and a summary table")


def add_arguments(p):
    p.add_argument("cases", nargs="*", help="case names in --dir or case files (default: all in --dir)")
    p.add_argument("--dir", default="cases/hard", help="folder of hard cases (default cases/hard)")
    p.add_argument("--engine", action="append", choices=list(ENGINES), help="engine(s) (default both)")
    p.add_argument("--timeout", type=float, default=600, help="wall-clock limit per run in s (default 600)")
    p.add_argument("--force", action="store_true", help="rerun finished cases")
    p.add_argument("--out", default="runs/stress", help="output directory (default runs/stress)")


def main(args) -> int:
    cases = resolve_cases(args.cases, Path(args.dir))
    table = run_stress(cases, Path(args.out), engines=tuple(args.engine or ENGINES),
                       timeout=args.timeout, force=args.force)
    print(summary_markdown(table), end="")
    print(f"{int(table.passed.sum())} of {len(table)} case-engine outcomes as expected")
    print(Path(args.out) / "stress.csv")
    return 0 if table.passed.all() else 1
