from pathlib import Path

from ..jobs import status

HELP = "show the state of run directories and their Slurm jobs (a run dir, a sweep dir, or their parent)"


def add_arguments(p):
    p.add_argument("dir", nargs="?", default="runs", help="run directory, sweep directory or parent (default runs/)")


def print_rows(rows) -> None:
    for r in rows:
        state = r.slurm_state or "-"
        extra = f"  ({r.reason})" if r.reason and (r.slurm_state == "PENDING" or r.status == "running") else ""
        extra += f"  {r.error}" if r.error and r.status in ("failed", "interrupted") else ""
        print(f"{r.status:<10} {state:<12} {r.job_id or '-':<12} {r.run_dir}{extra}")


def main(args) -> int:
    rows = status(Path(args.dir))
    print_rows(rows)
    counts = {}
    for r in rows:
        counts[r.status] = counts.get(r.status, 0) + 1
    print(", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    return 0
