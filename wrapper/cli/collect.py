import time
from pathlib import Path

from ..errors import RunFailed
from ..jobs import collect
from .status import print_rows

HELP = "parse finished Slurm jobs into Results (status ok/failed), refresh a sweep's sweep.csv"
# Between two looks at the queue while --wait runs; Slurm itself schedules every few seconds.
POLL_S = 2.0


def add_arguments(p):
    p.add_argument("dir", nargs="?", default="runs", help="run directory, sweep directory or parent (default runs/)")
    p.add_argument("--wait", type=float, default=0.0, metavar="SECONDS",
                   help="keep collecting until no job is queued or running, at most this long")


def main(args) -> int:
    deadline = time.monotonic() + args.wait
    while True:
        rows, summary = collect(Path(args.dir))
        waiting = [r for r in rows if r.status == "submitted"]
        if not waiting or time.monotonic() >= deadline:
            break
        time.sleep(POLL_S)
    print_rows(rows)
    if waiting:
        print(f"{len(waiting)} job(s) still queued or running: collect again later")
    failed = [r for r in rows if r.status == "failed"]
    print(summary if summary is not None else args.dir)
    if failed:
        f = failed[0]
        raise RunFailed(f"{len(failed)} of {len(rows)} runs failed; first: {f.error} (see {f.run_dir})")
    return 0
