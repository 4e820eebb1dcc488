"""`make bench`: the benchmarks behind benchmarks/RESULTS.md (never part of make test).

1. `lgh bench`: throughput of both engines on dense lattice beds of 10k, 100k
   and 900k particles, 1 and all workers, both reference force strategies,
   3 repeats (medians), peak memory, the machine recorded.
2. `lgh bench --models full,sliding,frictionless` on the 10k bed: what a lean contact model saves.
3. `lgh scaling cases/hopper_small.toml`: speedup curves from the settled
   hopper bed, LIGGGHTS ranks and reference threads.
4. benchmarks/threading_study.py: numba threading layers x chunking on that bed.
Results land in runs/bench, runs/bench-models, runs/scaling-hopper_small and
runs/threading; copy the tables
into RESULTS.md with the machine line they print.
"""
import subprocess
import sys
from pathlib import Path

LGH = str(Path(sys.executable).parent / "lgh")


def main() -> int:
    rc = subprocess.call([LGH, "bench", "--out", "runs/bench"])
    rc |= subprocess.call([LGH, "bench", "--sizes", "10000", "--models", "full,sliding,frictionless",
                           "--workers", "1", "--out", "runs/bench-models"])
    rc |= subprocess.call([LGH, "scaling", "cases/hopper_small.toml", "--out", "runs/scaling-hopper_small"])
    rc |= subprocess.call([sys.executable, str(Path(__file__).with_name("threading_study.py")),
                           "--out", "runs/threading"])
    return rc


if __name__ == "__main__":
    sys.exit(main())
