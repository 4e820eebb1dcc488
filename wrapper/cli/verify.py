from pathlib import Path

import pandas as pd

from ..verify import run_verify
from .args import parse_int_list

HELP = "particle-impact benchmarks (Chung & Ooi 2011 tests 1-4) on both engines against theory"


def add_arguments(p):
    p.add_argument("--out", default="runs/verify", help="output directory (default runs/verify)")
    p.add_argument("--engine", action="append", choices=["liggghts", "reference"],
                   help="engine(s) to run (default both)")
    p.add_argument("--tests", default="1,2,3,4", help="comma-separated test numbers (default 1,2,3,4)")


def main(args) -> int:
    engines = tuple(args.engine or ("liggghts", "reference"))
    tests = tuple(parse_int_list(args.tests, "--tests"))
    table = run_verify(Path(args.out), engines=engines, tests=tests)
    checked = table[table["passed"].notna()]
    failed = checked[checked["passed"] == False]  # noqa: E712
    for _, r in table.iterrows():
        mark = {True: "ok", False: "FAIL"}.get(r.passed if not pd.isna(r.passed) else None, "--")
        print(f"{mark:<4} t{r.test} {r.case:<24} {r.engine:<9} {r.quantity:<20} "
              f"measured {r.measured:<12.6g} expected {r.expected:<12.6g} rel {r.rel_err:.2e}")
    print(f"{len(checked) - len(failed)} of {len(checked)} analytic checks passed; "
          f"{len(table) - len(checked)} informative rows")
    print(Path(args.out) / "verify.csv")
    return 1 if len(failed) else 0
